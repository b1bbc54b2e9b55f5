"""What every continuous-control script must do the same way: smoke runs in every replay mode with
gradient steps happening, finite logs, loadable checkpoints, episode boundaries, seeding, video, and
bad input refused at start-up."""

import importlib

import gymnasium as gym
import numpy as np
import pytest
import torch

from common import ReplayBuffer
from helpers import (SMOKE, SMOKE_EVALS, SMOKE_GRADIENT_STEPS, SMOKE_WINDOWS, check_episode_boundaries,
                     expected_keys, run_script, scalars)

KEYS = {"charts/episodic_return", "charts/episodic_length", "charts/SPS", "charts/gradient_steps_per_second",
        "losses/qf_loss", "losses/actor_loss",
        "losses/td_error", "charts/xi_q", "charts/beta", "charts/q_estimate", "eval/episodic_return", "eval/q_estimate", "eval/discounted_return"}
SCRIPTS = {  # script: (its extra log keys, actor updates in a smoke run)
    "maper_sac.py": ({"losses/alpha", "losses/alpha_loss"}, SMOKE_GRADIENT_STEPS),
    "maper_td3.py": (set(), SMOKE_GRADIENT_STEPS // 2),  # the delayed policy update: every 2nd critic update
}
MODES = [("uniform", "none"), ("per", "none"), ("uniform", "both"), ("per", "both"), ("maper", "both"),
         ("maper", "reward"), ("maper", "transition")]


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("replay,heads", MODES)
def test_smoke_every_replay_mode_logs_finite_values(tmp_path, script, replay, heads):
    result = run_script(script, tmp_path, *SMOKE, "--replay", replay, "--model-heads", heads, "--run-name", "smoke",
                        "--save-model")
    logged = scalars(tmp_path / "runs" / "smoke")
    # stderr is no terminal here (no progress bar): one line per evaluation, with the logged return
    lines = [line for line in result.stderr.splitlines() if line.startswith("step ")]
    assert [line.split(":")[0] for line in lines] == ["step 300", "step 600"], result.stderr[-2000:]
    assert lines[-1].split("evaluation return ")[1].split(",")[0] == f"{logged['eval/episodic_return'][-1]:.1f}"
    extra_keys, actor_updates = SCRIPTS[script]
    wanted, unwanted = expected_keys(KEYS | extra_keys, heads, replay)
    assert wanted <= set(logged), wanted - set(logged)
    assert not unwanted & set(logged)  # no model error without its head
    assert len(logged["losses/qf_loss"]) == SMOKE_WINDOWS
    assert len(logged["eval/episodic_return"]) == SMOKE_EVALS
    if replay != "uniform":  # Eq. (9) weights, divided by the buffer-wide largest: in (0, 1]
        assert all(0 < w <= 1 for w in logged["charts/is_weight_mean"])
    for tag, values in logged.items():
        assert np.all(np.isfinite(values)), tag
    saved = torch.load(tmp_path / "runs" / "smoke" / script.replace(".py", ".pt"), weights_only=True)
    assert saved["args"]["replay"] == replay and saved["args"]["model_heads"] == heads
    assert saved["q_optimizer"]["state"][0]["step"] == SMOKE_GRADIENT_STEPS  # gradient steps happened
    assert saved["actor_optimizer"]["state"][0]["step"] == actor_updates
    module = importlib.import_module(script[:-3])
    module.Actor(3, gym.spaces.Box(-2, 2, (1,)), (32, 32)).load_state_dict(saved["actor"])
    with_reward, with_transition = heads in ("both", "reward"), heads in ("both", "transition")
    module.MaCN(3, 1, (32, 32), with_reward, with_transition).load_state_dict(saved["qf1"])


@pytest.mark.parametrize("script", SCRIPTS)
def test_vector_envs_train_at_the_same_rate(tmp_path, script):
    # 2 envs: 25 iterations of 2 steps between bursts, so the same 160 gradient steps as with 1 env
    run_script(script, tmp_path, *SMOKE, "--num-envs", "2", "--eval-episodes", "0", "--run-name", "vec", "--save-model")
    logged = scalars(tmp_path / "runs" / "vec")
    assert len(logged["charts/episodic_return"]) == 2  # 300 steps in each env: one 200-step episode each
    saved = torch.load(tmp_path / "runs" / "vec" / script.replace(".py", ".pt"), weights_only=True)
    assert saved["q_optimizer"]["state"][0]["step"] == SMOKE_GRADIENT_STEPS


@pytest.mark.parametrize("script", SCRIPTS)
def test_truncation_bootstraps_from_the_true_final_obs_and_no_transition_spans_two_episodes(script):
    module = importlib.import_module(script[:-3])
    check_episode_boundaries(module.make_envs, module.real_next_obs, ReplayBuffer)


@pytest.mark.parametrize("script", SCRIPTS)
def test_pybullet_humanoid_runs_with_gradient_steps(tmp_path, script):
    run_script(script, tmp_path, "--env-id", "HumanoidBulletEnv-v0", "--total-timesteps", "300", "--learning-starts",
               "100", "--batch-size", "32", "--buffer-size", "1000", "--hidden-sizes", "32", "32",
               "--train-frequency", "50", "--gradient-steps", "10", "--loss-window", "10", "--eval-episodes", "0",
               "--run-name", "hum", "--no-cuda")
    logged = scalars(tmp_path / "runs" / "hum")
    assert len(logged["losses/qf_loss"]) == 4 and np.all(np.isfinite(logged["losses/transition_error"]))


@pytest.mark.parametrize("script", SCRIPTS)
def test_same_seed_gives_the_same_run_and_evaluating_does_not_change_it(tmp_path, script):
    logged = {}
    for name, evals in (("a", "1"), ("b", "1"), ("no_eval", "0")):  # a, b: evaluations at 300 and 600
        run_script(script, tmp_path, *SMOKE, "--seed", "3", "--run-name", name, "--eval-episodes", evals)
        logged[name] = scalars(tmp_path / "runs" / name)
    assert len(logged["a"]["eval/episodic_return"]) == SMOKE_EVALS and "eval/episodic_return" not in logged["no_eval"]
    assert len(logged["a"]["charts/episodic_return"]) == 3
    for key in ("charts/episodic_return", "losses/qf_loss", "losses/actor_loss", "eval/episodic_return"):
        assert logged["a"][key] == logged["b"][key], key
        if key != "eval/episodic_return":  # evaluating draws nothing from the training run's random streams
            assert logged["a"][key] == logged["no_eval"][key], key


@pytest.mark.parametrize("script", SCRIPTS)
def test_capture_video_records_the_first_episode_of_every_evaluation(tmp_path, script):
    run_script(script, tmp_path, "--env-id", "Pendulum-v1", "--total-timesteps", "400", "--learning-starts", "300",
               "--batch-size", "32", "--hidden-sizes", "16", "16", "--eval-frequency", "200", "--eval-episodes", "2",
               "--capture-video", "--run-name", "video", "--no-cuda")
    videos = sorted(p.name for p in (tmp_path / "videos" / "video").glob("*.mp4"))
    assert videos == ["rl-video-episode-0.mp4", "rl-video-episode-2.mp4"]  # evaluations at 200 and 400


BAD_INPUT = [
    (["--env-id", "CartPole-v1"], "continuous (Box) actions"),
    (["--env-id", "ALE/Pong-v5"], "is an Atari game"),
    (["--env-id", "NoSuchEnv-v0"], "unknown env id 'NoSuchEnv-v0'"),
    (["--env-id", "Pendulum-v1", "--batch-size", "512", "--buffer-size", "100"], "larger than --buffer-size"),
    (["--env-id", "Pendulum-v1", "--replay", "maper", "--model-heads", "none"], "needs at least one model head"),
    (["--env-id", "Pendulum-v1", "--per-beta", "1.5"], "--per-beta must lie in [0, 1]"),
    (["--env-id", "Pendulum-v1", "--per-alpha", "-1"], "--per-alpha must be >= 0"),
    (["--env-id", "Pendulum-v1", "--replay", "maper", "--per-priority", "squared"], "--replay maper does not use it"),
    (["--env-id", "Pendulum-v1", "--train-frequency", "3", "--num-envs", "2"], "multiple of --num-envs"),
    (["--env-id", "Pendulum-v1", "--total-timesteps", "1000", "--learning-starts", "1000"], "no gradient step would run"),
    (["--env-id", "Pendulum-v1", "--total-timesteps", "1000", "--learning-starts", "900", "--train-frequency", "128"],
     "no gradient step would run"),  # 896 is the last burst's step, before learning starts
]


@pytest.mark.parametrize("script", [*SCRIPTS, "maper_mbpo.py"])
def test_per_priority_is_the_absolute_or_squared_td_error_averaged_over_the_twins(script):
    priorities = importlib.import_module(script[:-3]).priorities
    delta_q = torch.tensor([[-1.5, 0.5, 2.0], [0.5, -0.5, 1.0]])  # twin x sample
    squared = torch.stack([delta_q**2, torch.ones(2, 3), torch.full((2, 3), 4.0)])  # TD, reward, transition
    xi = torch.tensor([1.0, 2.0, 0.5])
    np.testing.assert_allclose(priorities(delta_q, squared, xi, "per").numpy(), [1.0, 0.5, 1.5])  # |dQ|
    np.testing.assert_allclose(priorities(delta_q, squared, xi, "per", "squared").numpy(), [1.25, 0.25, 2.5])
    # Eq. (10): the squared one is its TD part; here + 2 * 1 + 0.5 * 4
    np.testing.assert_allclose(priorities(delta_q, squared, xi, "maper").numpy(), [5.25, 4.25, 6.5])


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("flags,message", BAD_INPUT)
def test_bad_input_is_refused_at_start_up(tmp_path, script, flags, message):
    result = run_script(script, tmp_path, *flags, check=False)
    assert result.returncode != 0 and message in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "runs").exists()  # nothing was started or written


def test_td3_refuses_a_zero_policy_frequency(tmp_path):
    result = run_script("maper_td3.py", tmp_path, "--env-id", "Pendulum-v1", "--policy-frequency", "0", check=False)
    assert result.returncode != 0 and "--policy-frequency must be >= 1" in result.stderr


class ThreeStepEnv(gym.Env):
    """Reward 1, 2, 4 at the three steps of every episode, then termination."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(3, self.t, np.float32), float(2 ** (self.t - 1)), self.t == 3, False, {}


class StateCritic(torch.nn.Module):
    """Q(s, a) = q + 10 s[0]: q at the start state (zeros), 10 t more at step t."""

    def __init__(self, q: float):
        super().__init__()
        self.q0 = q

    def forward(self, obs, actions):
        return self.q(obs, actions), None, None

    def q(self, obs, actions):
        return self.q0 + 10 * obs[:, 0]


class WalkingThreeStepEnv(ThreeStepEnv):
    """ThreeStepEnv whose body is at x = 0.5 at the start and moves 0.25 t forward by step t (MuJoCo's info key)."""

    def reset(self, *, seed=None, options=None):
        obs, _ = super().reset(seed=seed)
        return obs, {"x_position": 0.5}

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {"x_position": 0.5 + 0.25 * self.t}


@pytest.mark.parametrize("script", [*SCRIPTS, "maper_mbpo.py"])
def test_evaluation_measures_the_discounted_return_the_q_estimate_the_length_and_the_forward_distance(script):
    module = importlib.import_module(script[:-3])
    env = ThreeStepEnv()
    actor = module.Actor(3, env.action_space, (8,))
    evaluation = module.evaluate(actor, StateCritic(5.0), StateCritic(3.0), env, 2, 0, "cpu", gamma=0.5)
    assert evaluation["returns"] == [7.0, 7.0]
    assert evaluation["discounted"] == [1 + 0.5 * 2 + 0.25 * 4] * 2
    assert evaluation["q_estimates"] == [3.0, 3.0]  # min(Q1, Q2) at s_0 only
    assert evaluation["lengths"] == [3, 3] and evaluation["forward"] == []  # no x position reported: none measured
    walking = module.evaluate(actor, StateCritic(5.0), StateCritic(3.0), WalkingThreeStepEnv(), 2, 0, "cpu", gamma=0.5)
    assert walking["lengths"] == [3, 3]
    assert walking["forward"] == [0.75, 0.75]  # x at the end (0.5 + 0.75) minus x at the start (0.5)
