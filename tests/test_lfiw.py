"""LfIW's pieces (common/lfiw.py) against known answers: the weights by hand, the classifier's loss by
hand, and the trained estimator's ratio on two Gaussians against the true density ratio."""

import math

import torch

from common import lfiw


def test_weights_are_w_to_the_one_over_t_normalised_to_batch_mean_one():
    log_w = torch.log(torch.tensor([1.0, 2.0, 4.0]))
    torch.testing.assert_close(lfiw.weights(log_w, 1.0), torch.tensor([3 / 7, 6 / 7, 12 / 7]))  # w / mean(w)
    root = torch.tensor([1.0, math.sqrt(2), 2.0])  # T = 2: w^(1/2)
    torch.testing.assert_close(lfiw.weights(log_w, 2.0), root / root.mean())
    w = lfiw.weights(torch.randn(256) * 30, 5.0)  # extreme logits: no overflow, mean 1
    assert torch.isfinite(w).all() and abs(w.mean().item() - 1) < 1e-5
    log_w = torch.zeros(3, requires_grad=True)
    assert not lfiw.weights(log_w, 5.0).requires_grad  # detached: the weights get no gradient


class Constant(torch.nn.Module):
    def forward(self, obs, actions):
        return torch.full((len(obs),), 0.0)


def test_classifier_loss_by_hand():
    # a classifier that always says logit 0 (p = 1/2) pays log 2 on each batch
    obs, actions = torch.zeros(4, 2), torch.zeros(4, 1)
    assert abs(lfiw.classifier_loss(Constant(), obs, actions, obs, actions).item() - 2 * math.log(2)) < 1e-6


def test_the_trained_ratio_matches_the_density_ratio_of_two_gaussians():
    """slow: s ~ N(0, 1), fast: s ~ N(1, 1), actions ~ N(0, 1) in both, so log(d_fast / d_slow) = s - 1/2
    whatever the action. 1,500 steps of 256 + 256 samples fit it to within 0.07 on s in [-1, 2]
    (where both densities are at least 0.05) for this seed; 0.2 (the ratio within 22%) leaves room for
    other seeds and torch versions, while swapped labels (1/2 - s) or an untrained net (about 0) miss by
    0.5 or more at the ends of the range."""
    torch.manual_seed(0)
    ratio = lfiw.DensityRatio(1, 1, (64, 64))
    optimizer = torch.optim.Adam(ratio.parameters(), lr=1e-3)
    for _ in range(1500):
        slow_obs, fast_obs = torch.randn(256, 1), torch.randn(256, 1) + 1
        loss = lfiw.classifier_loss(ratio, slow_obs, torch.randn(256, 1), fast_obs, torch.randn(256, 1))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    s = torch.linspace(-1, 2, 31)[:, None]
    with torch.no_grad():
        for action in (-1.0, 0.0, 1.0):
            error = ratio(s, torch.full_like(s, action)) - (s[:, 0] - 0.5)
            assert error.abs().max() < 0.2, (action, error)
