"""The paper's env variants (common/envs.py) on scripted trajectories, and the noisy-env wrapper."""

import gymnasium as gym
import numpy as np
import pytest

import common.envs
from helpers import SMOKE, run_script


def pendulum_rewards(start_angle: float, torques) -> list:
    env = gym.make("SparsePendulum-v1")
    env.reset(seed=0)
    env.unwrapped.state = np.array([start_angle, 0.0])
    return [env.step(np.array([u], np.float32))[1] for u in torques]


def test_sparse_pendulum_pays_only_after_100_upright_steps_in_a_row():
    # balanced exactly at the top with no torque, the rod stays there: steps 1..100 pay 0, then 1 each
    rewards = pendulum_rewards(0.0, [0.0] * 150)
    assert rewards == [0.0] * 100 + [1.0] * 50
    # hanging at the bottom: never upright, never paid
    assert sum(pendulum_rewards(np.pi, [0.0] * 200)) == 0.0
    # 0.19 rad from the top counts as upright only while it stays inside 0.2 rad: it falls within steps
    tilted = pendulum_rewards(0.19, [0.0] * 150)
    assert sum(tilted) == 0.0
    assert gym.spec("SparsePendulum-v1").max_episode_steps == 200


def test_the_upright_count_restarts_when_the_rod_leaves_the_top():
    env = gym.make("SparsePendulum-v1")
    env.reset(seed=0)
    env.unwrapped.state = np.array([0.0, 0.0])
    rewards = [env.step(np.zeros(1, np.float32))[1] for _ in range(120)]
    env.unwrapped.state = np.array([1.0, 0.0])  # knocked away
    rewards.append(env.step(np.zeros(1, np.float32))[1])
    env.unwrapped.state = np.array([0.0, 0.0])  # and put back: the count starts again
    rewards += [env.step(np.zeros(1, np.float32))[1] for _ in range(101)]
    assert rewards[100:120] == [1.0] * 20 and rewards[120] == 0.0
    assert rewards[121:221] == [0.0] * 100 and rewards[221] == 1.0


class ScriptedFall(gym.Env):
    """Stands for HumanoidBulletEnv-v0: a constant dense reward of 5, a fall (termination) at step `fall`."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, fall: int):
        self.fall, self.t = fall, 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), 5.0, self.t == self.fall, False, {}


def test_sparse_humanoid_pays_one_at_every_200th_step_while_standing():
    env = common.envs.SparseHumanoid(ScriptedFall(fall=600))
    env.reset()
    rewards = [env.step(np.zeros(1))[1] for _ in range(600)]
    assert [t + 1 for t, r in enumerate(rewards) if r] == [200, 400] and sum(rewards) == 2.0  # 600: fallen
    env.reset()  # a new episode counts from 0 again
    assert [env.step(np.zeros(1))[1] for _ in range(200)][-1] == 1.0


def test_sparse_humanoid_is_humanoid_bullet_with_the_sparse_reward():
    env = gym.make("SparseHumanoidBulletEnv-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (44,) and env.action_space.shape == (17,)
    assert isinstance(env.unwrapped, gym.Env) and isinstance(env.env.env, common.envs.SparseHumanoid)
    rewards = [env.step(env.action_space.sample())[1] for _ in range(20)]
    assert set(rewards) == {0.0}


def test_noisy_transitions_add_gaussian_noise_of_the_given_std_to_observations_and_rewards():
    std = 0.1
    clean, noisy = gym.make("Pendulum-v1"), common.envs.NoisyTransitions(gym.make("Pendulum-v1"), std)
    obs_noise, reward_noise = [], []
    for episode in range(5):
        o_clean, _ = clean.reset(seed=episode)
        o_noisy, _ = noisy.reset(seed=episode)
        obs_noise.append(o_noisy - o_clean)
        for _ in range(200):
            o_clean, r_clean, *_ = clean.step(np.zeros(1, np.float32))
            o_noisy, r_noisy, *_ = noisy.step(np.zeros(1, np.float32))
            obs_noise.append(o_noisy - o_clean)
            reward_noise.append(r_noisy - r_clean)
    obs_noise, reward_noise = np.array(obs_noise), np.array(reward_noise)
    assert o_noisy.dtype == np.float32
    n = len(reward_noise)  # 1000 rewards, 1005 x 3 observation entries: 4 standard errors
    assert abs(reward_noise.mean()) < 4 * std / np.sqrt(n) and abs(reward_noise.std() / std - 1) < 4 / np.sqrt(2 * n)
    assert abs(obs_noise.mean()) < 4 * std / np.sqrt(obs_noise.size)
    assert abs(obs_noise.std() / std - 1) < 4 / np.sqrt(2 * obs_noise.size)
    # the noise comes from the env's own generator: the same seed, the same noise
    again = common.envs.NoisyTransitions(gym.make("Pendulum-v1"), std)
    assert np.array_equal(again.reset(seed=0)[0], common.envs.NoisyTransitions(gym.make("Pendulum-v1"), std).reset(seed=0)[0])
    with pytest.raises(ValueError, match=">= 0"):
        common.envs.NoisyTransitions(gym.make("Pendulum-v1"), -1.0)


FLAGS = ["--total-timesteps", "300", "--learning-starts", "200", "--batch-size", "16", "--buffer-size", "500",
         "--hidden-sizes", "16", "16", "--train-frequency", "50", "--gradient-steps", "5", "--loss-window", "5",
         "--eval-episodes", "1", "--no-cuda"]


@pytest.mark.parametrize("script", ["maper_sac.py", "maper_td3.py"])
@pytest.mark.parametrize("env_id,extra", [("SparsePendulum-v1", ["--env-noise-std", "0.1"]),
                                          ("BipedalWalkerHardcore-v3", [])])
def test_the_scripts_run_the_sparse_noisy_and_hardcore_envs(tmp_path, script, env_id, extra):
    run_script(script, tmp_path, "--env-id", env_id, *FLAGS, *extra, "--run-name", "r")
    assert (tmp_path / "runs" / "r").is_dir()


@pytest.mark.parametrize("script", ["maper_sac.py", "maper_td3.py"])
def test_a_negative_noise_std_is_refused_at_start_up(tmp_path, script):
    result = run_script(script, tmp_path, "--env-id", "Pendulum-v1", *FLAGS, "--env-noise-std", "-0.1", check=False)
    assert result.returncode != 0 and "--env-noise-std must be >= 0" in result.stderr


def test_pybullet_prints_nothing_into_a_redirected_runs_output(tmp_path):
    """PyBullet's C code prints its build time on stderr at import and two "argv[0]=" lines on stdout at each env's
    first reset (the training env's and the evaluation env's): a run redirected to files has none of them."""
    flags = [f if f != "Pendulum-v1" else "HopperBulletEnv-v0" for f in SMOKE]
    flags[flags.index("--total-timesteps") + 1] = "300"
    result = run_script("maper_td3.py", tmp_path, *flags)
    assert "argv[0]=" not in result.stdout + result.stderr and "pybullet build time" not in result.stderr
    bare = gym.make("HopperBulletEnv-v0")
    assert common.envs.quiet(bare) is not bare and isinstance(common.envs.quiet(bare), common.envs.QuietFirstReset)
    pendulum = gym.make("Pendulum-v1")
    assert common.envs.quiet(pendulum) is pendulum  # only PyBullet envs are wrapped
