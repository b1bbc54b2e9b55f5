"""The paper's env variants, as gymnasium ids any continuous-control script accepts (importing `common`
registers them), the noisy-env wrapper behind `--env-noise-std`, and the env plumbing SAC and TD3 share: the
start-up check of an env id and the true next observations of a vector env's step.

- `SparsePendulum-v1` (Appendix A.3): Pendulum-v1 whose reward is +1 on every step once the rod has
  been upright for more than 100 consecutive steps, else 0. "Upright" is our definition (the paper
  gives none): |theta| < 0.2 rad (about 11 degrees), theta the rod's angle from the top in [-pi, pi),
  taken after the step. A rod balanced by a trained Pendulum policy stays well inside it; one that
  swings through the top leaves it within a few steps. 200-step episodes, as Pendulum-v1's.
- `SparseHumanoidBulletEnv-v0` (Appendix A.3): HumanoidBulletEnv-v0 whose reward is +1 at every 200th
  step of an episode while the robot has not fallen (that step does not end the episode by a fall),
  else 0; everything else, the 1000-step limit included, is HumanoidBulletEnv-v0's.

Importing it also registers PyBullet's `*BulletEnv-v0` ids, without the line PyBullet's C code prints on import;
`quiet(env)` keeps the two it prints at each env's first reset off stdout.
"""

import contextlib
import os
import sys

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv, angle_normalize


@contextlib.contextmanager
def to_devnull(fd: int):
    """File descriptor `fd` (1: stdout, 2: stderr, where C code writes) points at /dev/null for the block. PyBullet
    prints "pybullet build time: ..." on stderr when imported and "argv[0]=" twice on stdout when an env connects to
    its simulator (at the env's first reset): lines that would stand in a redirected run's logs before its own."""
    (sys.stdout if fd == 1 else sys.stderr).flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


with to_devnull(2):  # an import error's traceback is printed after the block, on the real stderr
    import pybullet  # noqa: F401  (prints its build time)
    import pybullet_envs_gymnasium  # noqa: F401  (registers the *BulletEnv-v0 ids)


class QuietFirstReset(gym.Wrapper):
    """`env` whose first reset, where a PyBullet env connects to its simulator, runs with stdout at /dev/null."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.connected = False

    def reset(self, **kwargs):
        if self.connected:
            return self.env.reset(**kwargs)
        with to_devnull(1):
            result = self.env.reset(**kwargs)
        self.connected = True
        return result


def quiet(env: gym.Env) -> gym.Env:
    """A PyBullet env wrapped in QuietFirstReset; any other env as it is."""
    return QuietFirstReset(env) if type(env.unwrapped).__module__.startswith("pybullet_envs") else env


class SparsePendulum(PendulumEnv):
    UPRIGHT = 0.2  # rad from the top
    HOLD = 100  # consecutive upright steps before rewards start

    def reset(self, *, seed=None, options=None):
        self.upright_steps = 0
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        upright = abs(angle_normalize(self.state[0])) < self.UPRIGHT
        self.upright_steps = self.upright_steps + 1 if upright else 0
        return obs, float(self.upright_steps > self.HOLD), terminated, truncated, info


class SparseHumanoid(gym.Wrapper):
    EVERY = 200  # steps between rewards

    def reset(self, **kwargs):
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, float(self.steps % self.EVERY == 0 and not terminated), terminated, truncated, info


def make_sparse_humanoid(**kwargs) -> gym.Env:
    return SparseHumanoid(gym.make("HumanoidBulletEnv-v0", **kwargs))


class NoisyTransitions(gym.Wrapper):
    """Adds independent N(0, std^2) noise to every observation and reward the agent receives (the paper's
    Fig. C.5(c): "Gaussian noise N(0, 0.01) to rewards and next states"; see docs/decisions.md for why
    --env-noise-std 0.1 is that setting). The noise is drawn from the env's own generator, which
    reset(seed) seeds and checkpoints save, so a seeded run is reproducible and resumes exactly."""

    def __init__(self, env: gym.Env, std: float):
        super().__init__(env)
        if not std >= 0:
            raise ValueError(f"the noise's standard deviation must be >= 0, got {std}")
        self.std = std

    def _noisy(self, obs):
        return (obs + self.np_random.normal(0.0, self.std, np.shape(obs))).astype(np.asarray(obs).dtype)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._noisy(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._noisy(obs), float(reward + self.np_random.normal(0.0, self.std)), terminated, truncated, info


def check_continuous_env(env_id: str, script: str) -> None:
    """Refuse, before anything runs, with one line and exit code 1: an Atari id, an unknown id, or an env without
    continuous (Box) actions and flat vector observations."""
    def fail(message):
        raise SystemExit(f"{script}: error: {message}")

    if env_id.startswith("ALE/") or "NoFrameskip" in env_id:
        fail(f"{env_id} is an Atari game (image observations, discrete actions); {script} needs continuous "
             "actions. Atari games are for maper_rainbow.py")
    try:
        gym.spec(env_id)
    except gym.error.Error as e:
        fail(f"unknown env id {env_id!r} ({e}). {script} takes continuous-control ids such as "
             "HumanoidBulletEnv-v0, HopperBulletEnv-v0, Hopper-v5 or Pendulum-v1")
    env = gym.make(env_id)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    if not isinstance(act_space, gym.spaces.Box):
        fail(f"{env_id} has a {act_space} action space; {script} needs continuous (Box) actions, "
             "e.g. Pendulum-v1, HopperBulletEnv-v0 or Hopper-v5")
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        fail(f"{env_id} has observations {obs_space}; {script} needs a flat vector (Box of rank 1). "
             "Use maper_rainbow.py for Atari images")


def real_next_obs(next_obs: np.ndarray, infos: dict) -> np.ndarray:
    """s_{t+1} of every env of a vector env with AutoresetMode.SAME_STEP: an env whose episode just ended
    (terminated or truncated) returns its reset observation; the true last observation is in infos["final_obs"],
    and a truncated step must bootstrap from it."""
    if "_final_obs" not in infos:
        return next_obs
    done = infos["_final_obs"]
    real = next_obs.copy()
    real[done] = np.stack(infos["final_obs"][done])
    return real


for _id, _entry, _steps in (("SparsePendulum-v1", "common.envs:SparsePendulum", 200),
                            ("SparseHumanoidBulletEnv-v0", "common.envs:make_sparse_humanoid", None)):
    if _id not in gym.registry:
        gym.register(_id, entry_point=_entry, max_episode_steps=_steps)
