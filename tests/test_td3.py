"""maper_td3.py: the TD3 target by hand, the delayed actor update, episode boundaries, smoke runs, bad input."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import helpers
import maper_td3
from common import ReplayBuffer
from helpers import SMOKE, check_episode_boundaries, expected_keys, scalars


class Critic:
    """A critic with outputs fixed, or given by a function of the actions."""

    def __init__(self, q, r=None, s=None):
        self.q, self.r, self.s = q, r, s

    def __call__(self, obs, actions):
        q = self.q(actions) if callable(self.q) else torch.tensor(self.q)
        r = None if self.r is None else torch.tensor(self.r)
        s = None if self.s is None else torch.tensor(self.s)
        return q, r, s


class TargetActor:
    action_scale, action_bias = torch.tensor([1.0]), torch.tensor([0.0])  # bounds [-1, 1]

    def __call__(self, obs):
        return torch.tensor([[0.8], [0.9]])


def tiny_batch():
    return SimpleNamespace(obs=torch.zeros(2, 2), actions=torch.zeros(2, 1), rewards=torch.tensor([2.0, -1.0]),
                           terminations=torch.tensor([0.0, 1.0]), next_obs=torch.tensor([[1.0, 0.0], [0.0, 1.0]]))


def test_td3_target_by_hand():
    qf1 = Critic([1.0, 2.0], [0.5, 0.0], [[1.0, 1.0], [0.0, 0.0]])
    qf2 = Critic([2.0, 0.0], [1.5, 1.0], [[0.0, 1.0], [0.0, 2.0]])
    qf1_target = Critic(lambda a: 2 * a[:, 0] + 1)
    qf2_target = Critic(lambda a: -a[:, 0] + 3)
    torch.manual_seed(0)
    noise = torch.randn(2, 1)  # the draw critic_errors will make after the same seed
    assert noise[0, 0] > 0.5 and abs(noise[1, 0]) < 0.5  # seed 0: the first is clipped, the second not
    torch.manual_seed(0)
    delta_q, squared, _ = maper_td3.critic_errors(qf1, qf2, qf1_target, qf2_target, TargetActor(), tiny_batch(),
                                                  gamma=0.9, td_reward="model", policy_noise=1.0, noise_clip=0.5)
    # smoothed target actions: 0.8 + 0.5 (clipped noise) -> 1.0 at the bound; 0.9 + noise[1]
    a2 = 0.9 + noise[1, 0].item()
    v_next = [min(2 * 1.0 + 1, -1.0 + 3), min(2 * a2 + 1, -a2 + 3)]  # min of the target critics
    target = [1.0 + 0.9 * v_next[0], 0.5]  # predicted reward (0.5 + 1.5) / 2; the second step is terminal
    np.testing.assert_allclose(delta_q.numpy(), [[1 - target[0], 2 - target[1]], [2 - target[0], 0 - target[1]]],
                               rtol=1e-6)
    assert target[0] == pytest.approx(2.8)
    np.testing.assert_allclose(squared[1].numpy(), [[1.5**2, 1.0], [0.5**2, 2.0**2]])
    np.testing.assert_allclose(squared[2].numpy(), [[0.5, 0.5], [1.0, 0.5]])
    sigma = maper_td3.priorities(delta_q, squared, torch.tensor([1.0, 2.0, 0.5]), "maper")  # Eq. (10)
    expected = 0.5 * (delta_q.numpy() ** 2).sum(0) + 2 * np.array([1.25, 2.5]) + 0.5 * np.array([0.75, 0.5])
    np.testing.assert_allclose(sigma.numpy(), expected, rtol=1e-6)


def test_td_reward_real_and_no_reward_head_use_the_environment_reward():
    qf1_target, qf2_target = Critic(lambda a: 0 * a[:, 0]), Critic(lambda a: 0 * a[:, 0])
    for td_reward, heads in (("real", ([0.5, 0.0], None)), ("model", (None, None))):
        qf1, qf2 = Critic([1.0, 2.0], *heads), Critic([2.0, 0.0], *heads)
        delta_q, _, _ = maper_td3.critic_errors(qf1, qf2, qf1_target, qf2_target, TargetActor(), tiny_batch(),
                                                0.9, td_reward, 0.2, 0.5)
        np.testing.assert_allclose(delta_q[0].numpy(), [1 - 2.0, 2 + 1.0])  # target = r


def test_predicted_reward_is_detached_in_the_td_target():
    torch.manual_seed(0)
    qf1, qf2, t1, t2 = (maper_td3.MaCN(3, 1, (8,), True, True) for _ in range(4))
    actor_target = maper_td3.Actor(3, gym.spaces.Box(-1, 1, (1,)), (8,))
    batch = SimpleNamespace(obs=torch.randn(5, 3), actions=torch.rand(5, 1), rewards=torch.randn(5),
                            terminations=torch.zeros(5), next_obs=torch.randn(5, 3))
    delta_q, _, _ = maper_td3.critic_errors(qf1, qf2, t1, t2, actor_target, batch, 0.9, "model", 0.2, 0.5)
    delta_q[0].sum().backward()
    grad_td = [p.grad.clone() for p in qf1.parameters()]
    qf1.zero_grad()
    qf1(batch.obs, batch.actions)[0].sum().backward()
    for g_td, p in zip(grad_td, qf1.parameters()):
        torch.testing.assert_close(g_td, p.grad)


def test_truncation_bootstraps_from_the_true_final_obs_and_no_transition_spans_two_episodes():
    check_episode_boundaries(maper_td3.make_envs, maper_td3.real_next_obs, ReplayBuffer)


COMMON_KEYS = {"charts/episodic_return", "charts/episodic_length", "charts/SPS", "losses/qf_loss", "losses/actor_loss",
               "losses/td_error", "charts/xi_q", "charts/beta", "charts/q_estimate", "eval/episodic_return"}


def run_script(cwd, *flags, check=True):
    return helpers.run_script("maper_td3.py", cwd, *flags, check=check)


@pytest.mark.parametrize("replay,heads", [("uniform", "none"), ("per", "none"), ("per", "both"), ("maper", "both"),
                                          ("maper", "reward")])
def test_smoke_every_replay_mode_logs_finite_values(tmp_path, replay, heads):
    run_script(tmp_path, *SMOKE, "--replay", replay, "--model-heads", heads, "--run-name", "smoke", "--save-model")
    logged = scalars(tmp_path / "runs" / "smoke")
    wanted, unwanted = expected_keys(COMMON_KEYS, heads)
    assert wanted <= set(logged), wanted - set(logged)
    assert not unwanted & set(logged)
    assert len(logged["losses/qf_loss"]) == helpers.SMOKE_WINDOWS
    assert len(logged["eval/episodic_return"]) == helpers.SMOKE_EVALS
    for tag, values in logged.items():
        assert np.all(np.isfinite(values)), tag
    saved = torch.load(tmp_path / "runs" / "smoke" / "maper_td3.pt", weights_only=True)
    assert saved["args"]["replay"] == replay
    # the delayed policy update: one actor update every 2nd of the 160 critic updates
    assert saved["q_optimizer"]["state"][0]["step"] == helpers.SMOKE_GRADIENT_STEPS
    assert saved["actor_optimizer"]["state"][0]["step"] == helpers.SMOKE_GRADIENT_STEPS // 2
    maper_td3.Actor(3, gym.spaces.Box(-2, 2, (1,)), (32, 32)).load_state_dict(saved["actor"])


def test_policy_frequency_sets_the_actor_update_rate(tmp_path):
    run_script(tmp_path, *SMOKE, "--policy-frequency", "4", "--eval-episodes", "0", "--run-name", "pf", "--save-model")
    saved = torch.load(tmp_path / "runs" / "pf" / "maper_td3.pt", weights_only=True)
    assert saved["actor_optimizer"]["state"][0]["step"] == helpers.SMOKE_GRADIENT_STEPS // 4


def test_pybullet_humanoid_runs_with_gradient_steps(tmp_path):
    run_script(tmp_path, "--env-id", "HumanoidBulletEnv-v0", "--total-timesteps", "300", "--learning-starts", "100",
               "--batch-size", "32", "--buffer-size", "1000", "--hidden-sizes", "32", "32", "--train-frequency", "50",
               "--gradient-steps", "10", "--loss-window", "10", "--eval-episodes", "0", "--run-name", "hum", "--no-cuda")
    logged = scalars(tmp_path / "runs" / "hum")
    assert len(logged["losses/qf_loss"]) == 4 and np.all(np.isfinite(logged["losses/transition_error"]))


def test_same_seed_gives_the_same_returns(tmp_path):
    returns = []
    for name in ("a", "b"):
        run_script(tmp_path, *SMOKE, "--seed", "3", "--run-name", name, "--eval-frequency", "0")
        logged = scalars(tmp_path / "runs" / name)
        returns.append(logged["charts/episodic_return"] + logged["eval/episodic_return"])
    assert len(returns[0]) == 4 and returns[0] == returns[1]


@pytest.mark.parametrize("flags,message", [
    (["--env-id", "CartPole-v1"], "continuous (Box) actions"),
    (["--env-id", "NoSuchEnv-v0"], "unknown env id 'NoSuchEnv-v0'"),
    (["--env-id", "Pendulum-v1", "--batch-size", "512", "--buffer-size", "100"], "larger than --buffer-size"),
    (["--env-id", "Pendulum-v1", "--replay", "maper", "--model-heads", "none"], "needs at least one model head"),
    (["--env-id", "Pendulum-v1", "--policy-frequency", "0"], "--policy-frequency must be >= 1"),
])
def test_bad_input_is_refused_at_start_up(tmp_path, flags, message):
    result = run_script(tmp_path, *flags, check=False)
    assert result.returncode != 0 and message in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "runs").exists()
