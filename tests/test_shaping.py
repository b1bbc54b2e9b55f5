"""Reward shaping (common/shaping.py): each intrinsic reward and loss against a hand computation on a tiny
batch, with networks whose outputs are fixed by their last biases."""

import pytest
import torch

from common import shaping


def constant(net: torch.nn.Sequential, value) -> None:
    """Every weight 0, the last layer's bias `value`: the network outputs `value` whatever its input."""
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net[-1].bias.copy_(torch.as_tensor(value, dtype=torch.float32))


OBS, ACTIONS = torch.randn(3, 8), torch.tensor([[0.5], [-0.5], [1.0]])  # |O| = 8: features of size 2


def test_feature_networks_have_table_b3s_sizes():
    ce, ie = shaping.Curiosity(8, 1), shaping.Incentive(8, 1)
    assert [layer.out_features for layer in ce.phi if isinstance(layer, torch.nn.Linear)] == [4, 2]
    assert [layer.out_features for layer in ie.zeta if isinstance(layer, torch.nn.Linear)] == [4, 2]
    assert [layer.out_features for layer in ie.model if isinstance(layer, torch.nn.Linear)] == [4, 4, 2]
    assert [layer.out_features for layer in ce.inverse if isinstance(layer, torch.nn.Linear)] == [256, 256, 1]


def test_curiosity_bonus_and_loss_by_hand():
    ce = shaping.Curiosity(8, 1, beta=0.2, eta=0.01)
    constant(ce.phi, [1.0, 2.0])  # phi(s) = phi(s') = (1, 2)
    constant(ce.forward_model, [0.0, 4.0])  # phi_hat(s') = (0, 4): squared error 1 + 4 = 5
    constant(ce.inverse, [0.25])  # a_hat = 0.25 for every transition
    bonus = ce.bonus(OBS, ACTIONS, OBS + 1, step=100)
    torch.testing.assert_close(bonus, torch.full((3,), 0.01 / 2 * 5))  # eta/2 ||phi_hat - phi||^2
    inverse = ((0.25 - 0.5) ** 2 + (0.25 + 0.5) ** 2 + (0.25 - 1.0) ** 2) / 3
    torch.testing.assert_close(ce.loss(OBS, ACTIONS, OBS + 1), torch.tensor(0.8 * inverse + 0.2 * 0.5 * 5))


def test_incentive_bonus_is_the_error_over_c_t_and_the_largest_error_so_far():
    ie = shaping.Incentive(8, 1, c=1.0)
    constant(ie.zeta, [1.0, 2.0])
    constant(ie.model, [0.0, 4.0])  # e = 1 + 4 = 5, the largest so far
    torch.testing.assert_close(ie.bonus(OBS, ACTIONS, OBS + 1, step=10), torch.full((3,), 5 / (1 * 10 * 5)))
    constant(ie.model, [0.5, 2.5])  # e = 0.25 + 0.25 = 0.5; the maximum stays 5
    torch.testing.assert_close(ie.bonus(OBS, ACTIONS, OBS + 1, step=20), torch.full((3,), 0.5 / (1 * 20 * 5)))
    assert ie.state_dict()["max_error"] == 5.0  # carried by checkpoints
    constant(ie.decoder, torch.zeros(8))  # reconstruction error mean(s^2), plus the mean prediction error
    torch.testing.assert_close(ie.loss(OBS, ACTIONS, OBS + 1), OBS.pow(2).mean() + 0.5)


@pytest.mark.parametrize("kind", ["ce", "ie"])
def test_the_bonus_takes_no_gradient_and_the_loss_trains_only_the_shaping_networks(kind):
    module = shaping.Curiosity(8, 1) if kind == "ce" else shaping.Incentive(8, 1)
    obs = OBS.clone().requires_grad_(True)
    assert not module.bonus(obs, ACTIONS, OBS + 1, step=5).requires_grad
    module.loss(OBS, ACTIONS, OBS + 1).backward()
    assert all(p.grad is not None for p in module.parameters())
