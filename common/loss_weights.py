"""Dynamic loss weights xi_k for the MaCN loss (Eq. 5) and the MaPER priority (Eq. 10).

The paper adapts xi "by a dynamic method" (Liu et al. 2019, DWA; Liang & Zhang 2020) with temperature
50. SPEC.md section 2 fixes the details, implemented here:

* the components are k = Q (always first), then the model errors (reward, transition) that are on;
* an update window is a fixed number of gradient steps; L_k(e) is the mean batch loss of component k
  over window e, handed to `update` once at the end of each window;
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
    def __init__(self, num_components: int, temperature: float = 50.0, dynamic: bool = True):
        if num_components < 1 or temperature <= 0:
            raise ValueError(f"need >= 1 component and temperature > 0, got {num_components}, {temperature}")
        self.temperature, self.dynamic = temperature, dynamic
        self.scales = np.ones(num_components)  # s_k
        self.lambdas = np.ones(num_components)  # DWA factors
        self.previous = None  # L_k of the last finished window
        self.windows = 0  # finished windows

    @property
    def xi(self) -> np.ndarray:
        return self.lambdas * self.scales

    def update(self, window_means) -> np.ndarray:
        """End of an update window: take its mean losses L_k (Q first), return the new xi."""
        means = np.asarray(window_means, dtype=np.float64)
        if means.shape != self.scales.shape:
            raise ValueError(f"expected {self.scales.size} window means, got shape {means.shape}")
        if self.dynamic:
            if self.windows == 0:  # magnitude scales, fixed from window 0 on
                self.scales = _safe_ratio(np.full_like(means, means[0]), means)
                self.scales[0] = 1.0
            else:  # DWA for the next window, from the ratio of the last two windows
                ratios = _safe_ratio(means, self.previous) / self.temperature
                exp = np.exp(ratios - ratios.max())  # softmax, shifted for stability
                self.lambdas = means.size * exp / exp.sum()
        self.previous, self.windows = means, self.windows + 1
        return self.xi
