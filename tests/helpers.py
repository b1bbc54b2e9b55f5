"""What the script tests share: running a script, reading its TensorBoard scalars, a counting env."""

import os
import runpy
import subprocess
import sys

import gymnasium as gym
import numpy as np
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from conftest import ROOT

# a few hundred Pendulum steps with small networks: learning starts at 200, 20 gradient steps every
# 50 env steps from 250 to 600 (160 in all, 16 windows of 10), evaluations at 300 and 600
SMOKE = ["--env-id", "Pendulum-v1", "--total-timesteps", "600", "--learning-starts", "200", "--batch-size", "32",
         "--buffer-size", "1000", "--hidden-sizes", "32", "32", "--train-frequency", "50", "--gradient-steps", "20",
         "--loss-window", "10", "--eval-frequency", "300", "--eval-episodes", "1", "--no-cuda"]
SMOKE_GRADIENT_STEPS, SMOKE_WINDOWS, SMOKE_EVALS = 160, 16, 2
HEAD_KEYS = {"reward": {"losses/reward_error", "charts/xi_r"}, "transition": {"losses/transition_error", "charts/xi_t"}}


def run_script(script: str, cwd, *flags, check=True) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, str(ROOT / script), *flags], cwd=cwd, capture_output=True, text=True,
                            timeout=600)
    if check:
        assert result.returncode == 0, result.stderr[-3000:]
    return result


def run_in_process(script: str, cwd, *flags):
    """Run a script's main block in this process (so a test can patch what it uses), from `cwd`."""
    old_argv, old_cwd = sys.argv, os.getcwd()
    sys.argv = [script, *flags]
    os.chdir(cwd)
    try:
        runpy.run_path(str(ROOT / script), run_name="__main__")
    except SystemExit as e:
        if e.code not in (None, 0):
            raise
    finally:
        sys.argv = old_argv
        os.chdir(old_cwd)


def scalars(run_dir, with_steps=False) -> dict:
    """Every scalar a run logged, by tag: the values (or (step, value) pairs) in the order logged."""
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) if with_steps else e.value for e in events.Scalars(tag)]
            for tag in events.Tags()["scalars"]}


def expected_keys(common: set, heads: str, replay: str) -> tuple:
    """The keys a run with these model heads and this replay must log, and those it must not."""
    wanted, unwanted = set(common), set()
    for head, keys in HEAD_KEYS.items():
        (wanted if heads in ("both", head) else unwanted).update(keys)
    (wanted if replay != "uniform" else unwanted).add("charts/is_weight_mean")  # prioritised modes only
    return wanted, unwanted


class CountingEnv(gym.Env):
    """obs = [episode number, step in the episode]; odd episodes terminate at step 3, the others are
    truncated by the TimeLimit at step 5 (registered with max_episode_steps=5)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, render_mode=None):
        self.episode, self.t = -1, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return np.array([self.episode, 0], np.float32), {}

    def step(self, action):
        self.t += 1
        terminated = self.episode % 2 == 1 and self.t == 3
        return np.array([self.episode, self.t], np.float32), 1.0, terminated, False, {}


def check_episode_boundaries(make_envs, real_next_obs, buffer_cls):
    """Drive 3 counting envs through the script's own vector env and storage rule: every stored
    transition stays inside one episode, truncated steps keep their true final obs and are not terminal."""
    if "tests/Counting-v0" not in gym.registry:
        gym.register("tests/Counting-v0", entry_point=CountingEnv, max_episode_steps=5)
    envs = make_envs("tests/Counting-v0", 3)
    rb = buffer_cls(200, (2,), (1,), torch.device("cpu"))
    obs, _ = envs.reset(seed=0)
    for _ in range(40):
        actions = envs.action_space.sample()
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        rb.add(obs, real_next_obs(next_obs, infos), actions, rewards, terminations)
        obs = next_obs
    envs.close()
    n = len(rb)
    s, s_next, done = rb.obs[:n].numpy(), rb.next_obs[:n].numpy(), rb.terminations[:n].numpy()
    assert n == 120
    np.testing.assert_array_equal(s_next[:, 0], s[:, 0])  # the same episode on both sides
    np.testing.assert_array_equal(s_next[:, 1], s[:, 1] + 1)  # and the next step of it
    terminal = (s_next[:, 0] % 2 == 1) & (s_next[:, 1] == 3)
    truncated = (s_next[:, 0] % 2 == 0) & (s_next[:, 1] == 5)
    assert terminal.sum() > 5 and truncated.sum() > 5
    np.testing.assert_array_equal(done, terminal.astype(np.float32))  # truncated steps are not terminal
