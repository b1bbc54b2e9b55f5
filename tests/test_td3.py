"""maper_td3.py: the TD3 target by hand, the detached predicted reward, the delayed actor update.
(What every script must do is in test_scripts.py.)"""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import maper_td3
from helpers import SMOKE, SMOKE_GRADIENT_STEPS, run_script


class Critic:
    """A critic with outputs fixed, or given by a function of the actions."""

    def __init__(self, q, r=None, s=None):
        self.q_out, self.r, self.s = q, r, s

    def __call__(self, obs, actions):
        r = None if self.r is None else torch.tensor(self.r)
        s = None if self.s is None else torch.tensor(self.s)
        return self.q(obs, actions), r, s

    def q(self, obs, actions):
        return self.q_out(actions) if callable(self.q_out) else torch.tensor(self.q_out)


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


def test_policy_frequency_sets_the_actor_update_rate(tmp_path):
    run_script("maper_td3.py", tmp_path, *SMOKE, "--policy-frequency", "4", "--eval-episodes", "0", "--run-name", "pf",
               "--save-model")
    saved = torch.load(tmp_path / "runs" / "pf" / "maper_td3.pt", weights_only=True)
    assert saved["q_optimizer"]["state"][0]["step"] == SMOKE_GRADIENT_STEPS
    assert saved["actor_optimizer"]["state"][0]["step"] == SMOKE_GRADIENT_STEPS // 4
