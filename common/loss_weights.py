"""Dynamic loss weights xi_k for the MaCN loss (Eq. 5) and the MaPER priority (Eq. 10).

The paper adapts xi "by a dynamic method" (Liu et al. 2019, DWA; Liang & Zhang 2020) with temperature
50. The details it leaves open are fixed here (and in README.md):

* the components are k = Q (always first), then the model errors (reward, transition) that are on;
* an update window is a fixed number of gradient steps; L_k(e) is the mean batch loss of component k
  over window e (`add` each step's losses, `end_window` at the end);
* magnitude scales: after window 0, s_Q = 1 and s_k = L_Q(0) / L_k(0), fixed from then on;
* DWA: from window 2 on, r_k = L_k(e-1) / L_k(e-2) and lambda_k = K exp(r_k / T) / sum_j exp(r_j / T);
* xi_k = lambda_k * s_k. With `dynamic=False` every xi_k stays 1 (the ablation of Fig. C.5(b)).

At T = 50 the DWA factors stay within about 1% of 1 (ratios 0.5 / 1.5 / 1.0 give 0.990 / 1.010 /
1.000), so the scales do most of the balancing; a smaller temperature (Liu et al. used 2) makes DWA bite.
"""

import numpy as np


def _safe_ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """numerator / denominator where both are finite and positive, else 1 (a zero loss, a NaN)."""
    ok = np.isfinite(numerator) & np.isfinite(denominator) & (numerator > 0) & (denominator > 0)
    return np.where(ok, numerator / np.where(ok, denominator, 1.0), 1.0)


class DynamicLossWeights:
    """Call `add` after every gradient step with that step's component losses, and `end_window`
    at the end of each update window; `xi` holds the weights to use in the next window."""

    def __init__(self, num_components: int, temperature: float = 50.0, dynamic: bool = True):
        if num_components < 1 or temperature <= 0:
            raise ValueError(f"need >= 1 component and temperature > 0, got {num_components}, {temperature}")
        self.temperature, self.dynamic = temperature, dynamic
        self.scales = np.ones(num_components)  # s_k
        self.lambdas = np.ones(num_components)  # DWA factors
        self.previous = None  # L_k of the last finished window
        self.windows = 0  # finished windows
        self.sum, self.steps = 0.0, 0  # the current window so far

    @property
    def xi(self) -> np.ndarray:
        return self.lambdas * self.scales

    def add(self, losses) -> None:
        """One gradient step's losses L_k, Q first: a detached tensor (it stays on its device until the
        window ends, so adding never waits for a GPU) or an array."""
        self.sum, self.steps = self.sum + losses, self.steps + 1

    def end_window(self) -> np.ndarray:
        """Close the window: its mean losses give the scales (window 0) or the DWA factors; returns xi."""
        if self.steps == 0:
            raise ValueError("end_window called on an empty window")
        means = np.asarray((self.sum / self.steps).tolist(), dtype=np.float64)
        if means.shape != self.scales.shape:
            raise ValueError(f"expected {self.scales.size} losses per step, got shape {means.shape}")
        if self.dynamic:
            if self.windows == 0:  # magnitude scales, fixed from window 0 on
                self.scales = _safe_ratio(np.full_like(means, means[0]), means)
                self.scales[0] = 1.0
            else:  # DWA for the next window, from the ratio of the last two windows
                ratios = _safe_ratio(means, self.previous) / self.temperature
                exp = np.exp(ratios - ratios.max())  # softmax, shifted for stability
                self.lambdas = means.size * exp / exp.sum()
        self.previous, self.windows = means, self.windows + 1
        self.sum, self.steps = 0.0, 0
        return self.xi
