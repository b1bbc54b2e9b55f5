"""maper_sac.py: MaCN, the TD target and Eq. (10) by hand, the detached predicted reward.
(What every script must do is in test_scripts.py.)"""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import maper_sac
import maper_td3


# ---------------------------------------------------------------- MaCN
@pytest.mark.parametrize("heads", [(True, True), (True, False), (False, True), (False, False)])
def test_macn_output_shapes(heads):
    critic = maper_sac.MaCN(5, 2, (16, 8), *heads)
    q, r, s = critic(torch.zeros(7, 5), torch.zeros(7, 2))
    assert q.shape == (7,)
    assert (r.shape == (7,)) if heads[0] else r is None
    assert (s.shape == (7, 5)) if heads[1] else s is None


def test_macn_parameter_overhead_is_n_times_one_plus_state_dim():
    obs_dim, action_dim, n = 11, 3, 300
    plain = maper_sac.MaCN(obs_dim, action_dim, (400, n), False, False)
    macn = maper_sac.MaCN(obs_dim, action_dim, (400, n), True, True)
    weights = lambda m: sum(p.numel() for name, p in m.named_parameters() if name.endswith("weight"))
    count = lambda m: sum(p.numel() for p in m.parameters())
    assert weights(macn) - weights(plain) == n * (1 + obs_dim)  # the paper's N(1 + |S|)
    assert count(macn) - count(plain) == (n + 1) * (1 + obs_dim)  # and one bias per extra output


@pytest.mark.parametrize("script", [maper_sac, maper_td3])
def test_separate_model_networks_are_the_original_critic_plus_a_model_of_the_same_shape(script):
    """--model-sharing separate (Fig. 4(c)): Q from the original critic, [R, s'] from a network of the
    critic's architecture of their own; the model's loss does not touch the critic, and `q` skips it."""
    obs_dim, action_dim = 5, 2
    torch.manual_seed(0)
    separate = script.MaCN(obs_dim, action_dim, (16, 8), True, True, separate=True)
    plain = script.MaCN(obs_dim, action_dim, (16, 8), False, False)
    plain.load_state_dict({k: v for k, v in separate.state_dict().items() if k.startswith("net.")})
    assert [p.shape for p in separate.model.parameters()][-2:] == [(1 + obs_dim, 8), (1 + obs_dim,)]
    obs, actions = torch.randn(7, obs_dim), torch.randn(7, action_dim)
    q, r, s = separate(obs, actions)
    torch.testing.assert_close(q, plain(obs, actions)[0])  # the critic is the original one
    torch.testing.assert_close(torch.cat([r[:, None], s], 1), separate.model(torch.cat([obs, actions], 1)))
    ((r ** 2).sum() + (s ** 2).sum()).backward()  # a model loss: no gradient reaches the critic
    assert all(p.grad is None or not p.grad.any() for p in separate.net.parameters())
    assert all(p.grad is not None for p in separate.model.parameters())
    torch.testing.assert_close(separate.q(obs, actions), q)  # Q alone: the model network is not run
    torch.testing.assert_close(plain.q(obs, actions), plain(obs, actions)[0])
    with pytest.raises(SystemExit):  # nothing to separate without model heads
        script.check_args(script.Args(model_sharing="separate", model_heads="none", replay="per"))


class Stub:
    """A critic or actor with fixed outputs, so that the target and priorities can be done by hand."""

    def __init__(self, *outputs):
        self.outputs = [None if o is None else torch.tensor(o, dtype=torch.float32) for o in outputs]

    def __call__(self, obs, actions):
        return tuple(self.outputs)

    def q(self, obs, actions):
        return self.outputs[0]

    def get_action(self, obs):
        return torch.zeros(len(obs), 1), self.outputs[0]


def tiny_batch():
    return SimpleNamespace(
        obs=torch.zeros(2, 2), actions=torch.zeros(2, 1),
        rewards=torch.tensor([2.0, -1.0]), terminations=torch.tensor([0.0, 1.0]),
        next_obs=torch.tensor([[1.0, 0.0], [0.0, 1.0]]), weights=torch.ones(2),
    )


def tiny_critics():
    qf1 = Stub([1.0, 2.0], [0.5, 0.0], [[1.0, 1.0], [0.0, 0.0]])
    qf2 = Stub([2.0, 0.0], [1.5, 1.0], [[0.0, 1.0], [0.0, 2.0]])
    return qf1, qf2, Stub([3.0, 1.0], None, None), Stub([2.0, 4.0], None, None), Stub([0.5, -0.5])


def test_td_target_and_eq10_priorities_by_hand():
    delta_q, squared, _ = maper_sac.critic_errors(*tiny_critics(), alpha=0.2, batch=tiny_batch(), gamma=0.9, td_reward="model")
    # R_hat averaged over twins: [1.0, 0.5]; V(s') = min([3, 1], [2, 4]) - 0.2 * [0.5, -0.5] = [1.9, 1.1]
    # target = R_hat + 0.9 * (1 - d) * V = [1.0 + 1.71, 0.5 + 0] = [2.71, 0.5]
    np.testing.assert_allclose(delta_q.numpy(), [[1 - 2.71, 2 - 0.5], [2 - 2.71, 0 - 0.5]], rtol=1e-6)
    np.testing.assert_allclose(squared[1].numpy(), [[1.5**2, 1.0], [0.5**2, 2.0**2]])  # (R_hat - r)^2
    np.testing.assert_allclose(squared[2].numpy(), [[0.5, 0.5], [1.0, 0.5]])  # mean_dims (s'_hat - s')^2
    xi = torch.tensor([1.0, 2.0, 0.5])
    sigma = maper_sac.priorities(delta_q, squared, xi, "maper")
    # Eq. (10) averaged over twins: Q [1.7141, 1.25] + 2 * R [1.25, 2.5] + 0.5 * T [0.75, 0.5]
    np.testing.assert_allclose(sigma.numpy(), [1.7141 + 2.5 + 0.375, 1.25 + 5.0 + 0.25], rtol=1e-5)
    np.testing.assert_allclose(maper_sac.priorities(delta_q, squared, xi, "per").numpy(), [1.21, 1.0], rtol=1e-5)


def test_td_reward_real_uses_the_environment_reward():
    delta_q, _, _ = maper_sac.critic_errors(*tiny_critics(), alpha=0.2, batch=tiny_batch(), gamma=0.9, td_reward="real")
    np.testing.assert_allclose(delta_q[0].numpy(), [1 - 3.71, 2 + 1.0], rtol=1e-6)  # target [2 + 1.71, -1]


def test_predicted_reward_is_detached_in_the_td_target():
    torch.manual_seed(0)
    obs_space = gym.spaces.Box(-1, 1, (1,))
    qf1, qf2, t1, t2 = (maper_sac.MaCN(3, 1, (8,), True, True) for _ in range(4))
    actor = maper_sac.Actor(3, obs_space, (8,))
    batch = SimpleNamespace(obs=torch.randn(5, 3), actions=torch.rand(5, 1), rewards=torch.randn(5),
                            terminations=torch.zeros(5), next_obs=torch.randn(5, 3))
    delta_q, _, _ = maper_sac.critic_errors(qf1, qf2, t1, t2, actor, 0.1, batch, 0.9, "model")
    delta_q[0].sum().backward()  # d(delta_Q)/d(theta) must be dQ/d(theta) alone
    grad_td = [p.grad.clone() for p in qf1.parameters()]
    qf1.zero_grad()
    qf1(batch.obs, batch.actions)[0].sum().backward()
    for g_td, p in zip(grad_td, qf1.parameters()):
        torch.testing.assert_close(g_td, p.grad)
