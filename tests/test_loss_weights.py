"""Dynamic loss weights (the rule in docs/decisions.md, "Dynamic loss weights") against hand computations."""

import numpy as np
import pytest
import torch

from common import DynamicLossWeights


def run_windows(weights, windows):
    for window in windows:
        for step in window:
            weights.add(torch.tensor(step, dtype=torch.float64))
        xi = weights.end_window()
    return xi


def test_window_mean_of_the_added_losses():
    w = DynamicLossWeights(3)
    run_windows(w, [[[1.0, 2.0, 6.0], [3.0, 4.0, 0.0], [2.0, 0.0, 3.0]]])
    np.testing.assert_allclose(w.previous, [2.0, 2.0, 3.0])
    assert w.steps == 0 and w.windows == 1
    with pytest.raises(ValueError):
        w.end_window()  # a window without steps has no mean


def test_scales_after_window_zero():
    w = DynamicLossWeights(3)
    xi = run_windows(w, [[[2.0, 4.0, 0.5]]])
    np.testing.assert_allclose(w.scales, [1.0, 0.5, 4.0])  # s_k = L_Q(0) / L_k(0)
    np.testing.assert_allclose(xi, [1.0, 0.5, 4.0])  # lambda = 1 before window 2
    run_windows(w, [[[1.0, 1.0, 1.0]]])
    np.testing.assert_allclose(w.scales, [1.0, 0.5, 4.0])  # fixed from then on


def test_scales_are_guarded_against_zero_and_nan():
    w = DynamicLossWeights(3)
    run_windows(w, [[[1.0, 0.0, float("nan")]]])
    np.testing.assert_allclose(w.scales, [1.0, 1.0, 1.0])


def test_dwa_at_temperature_50_matches_the_spec_note():
    w = DynamicLossWeights(3, temperature=50.0)
    xi = run_windows(w, [[[1.0, 1.0, 1.0]], [[0.5, 1.5, 1.0]]])
    np.testing.assert_allclose(xi, [0.990, 1.010, 1.000], atol=5e-4)


def test_dwa_against_hand_computation():
    T = 2.0
    w = DynamicLossWeights(2, temperature=T)
    windows = [[[4.0, 1.0]], [[2.0, 1.0]], [[1.0, 2.0]]]
    xi = run_windows(w, windows)
    scales = np.array([1.0, 4.0])  # L_Q(0) / L_k(0)
    r = np.array([1.0 / 2.0, 2.0 / 1.0])  # L(2) / L(1)
    lam = 2 * np.exp(r / T) / np.exp(r / T).sum()
    np.testing.assert_allclose(w.lambdas, lam)
    np.testing.assert_allclose(xi, lam * scales)
    assert lam[0] == pytest.approx(2 / (1 + np.exp(0.75)))


def test_fixed_mode_keeps_every_xi_at_one():
    w = DynamicLossWeights(3, dynamic=False)
    xi = run_windows(w, [[[2.0, 4.0, 0.5]], [[1.0, 9.0, 0.1]], [[5.0, 0.1, 3.0]]])
    np.testing.assert_array_equal(xi, [1.0, 1.0, 1.0])


def test_wrong_number_of_losses_is_an_error():
    w = DynamicLossWeights(2)
    w.add(np.array([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="expected 2"):
        w.end_window()


def test_gradient_capped_scales_against_hand_computation():
    # RoadRunner's pattern: window 0's reward and transition losses are tiny, so their scales are huge
    w = DynamicLossWeights(3, temperature=1e9, cap_scales=True, ema=0.5)  # lambda = 1 to 1e-9
    w.observe_gradients([1.0, 0.5, 0.01])  # g_Q / g_k = 2 and 100
    run_windows(w, [[[2.0, 0.01, 0.1]]])
    np.testing.assert_allclose(w.scales, [1.0, 200.0, 20.0])  # window 0: L_Q(0) / L_k(0), uncapped
    w.observe_gradients([1.0, 2.0, 0.1])  # g_Q / g_k = 0.5 and 10
    xi = run_windows(w, [[[1.0, 0.1, 0.01]]])
    # running geometric means over the two observations: sqrt(2 * 0.5) = 1 and sqrt(100 * 10)
    np.testing.assert_allclose(w.scales, [1.0, 1.0, 20.0])  # min(200, 1), min(20, 31.6)
    np.testing.assert_allclose(xi, [1.0, 1.0, 20.0], rtol=1e-6)
    w.observe_gradients([1.0, 0.0, float("nan")])  # undefined ratios leave the running means as they are
    run_windows(w, [[[1.0, 0.1, 0.01]]])
    np.testing.assert_allclose(w.scales, [1.0, 1.0, 20.0])
    w.observe_gradients([1.0, 1e-6, 1.0])  # the reward gradient shrinks: G_R = sqrt(1 * 1e6) = 1000
    run_windows(w, [[[1.0, 0.1, 0.01]]])
    # reward back up to its window-0 scale, min(200, 1000); transition: G_T = sqrt(31.6 * 1) = 5.6
    np.testing.assert_allclose(w.scales, [1.0, 200.0, np.sqrt(np.sqrt(1000.0))])
    uncapped = DynamicLossWeights(3, temperature=1e9)
    uncapped.observe_gradients([1.0, 2.0, 0.1])
    run_windows(uncapped, [[[2.0, 0.01, 0.1]], [[1.0, 0.1, 0.01]]])
    np.testing.assert_allclose(uncapped.scales, [1.0, 200.0, 20.0])  # the SAC/TD3 rule: fixed
