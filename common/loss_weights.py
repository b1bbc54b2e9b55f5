"""Dynamic loss weights xi_k for the MaCN loss (Eq. 5) and the MaPER priority (Eq. 10).

The paper adapts xi "by a dynamic method" (Liu et al. 2019, DWA; Liang & Zhang 2020) with temperature
50. The details it leaves open are fixed here (and in docs/decisions.md):

* the components are k = Q (always first), then the model errors (reward, transition) that are on;
* an update window is a fixed number of gradient steps; L_k(e) is the mean batch loss of component k
  over window e (`add` each step's losses, `end_window` at the end);
* magnitude scales: after window 0, s_Q = 1 and s_k = L_Q(0) / L_k(0), fixed from then on;
* with `cap_scales` (Rainbow; docs/decisions.md), the caller hands over, once per window, the norms
  g_k of each unweighted loss's gradient on the shared network (`observe_gradients`); at the end of
  each window from window 1 on, s_k = min(L_Q(0) / L_k(0), G_k) (so window 1 itself still runs on the
  uncapped window-0 scales), G_k the running geometric mean (factor `ema` per window) of
  g_Q / g_k: no model loss moves the shared network harder than the Q loss does, and a model loss whose
  gradient shrinks keeps its window-0 scale (the paper's curriculum: the TD part takes over);
* DWA: from window 2 on, r_k = L_k(e-1) / L_k(e-2) and lambda_k = K exp(r_k / T) / sum_j exp(r_j / T);
* xi_k = lambda_k * s_k. With `dynamic=False` every xi_k stays 1 (the ablation of Fig. C.5(b)).

At T = 50 the DWA factors stay within about 1% of 1 (ratios 0.5 / 1.5 / 1.0 give 0.990 / 1.010 /
1.000), so the scales do most of the balancing; a smaller temperature (Liu et al. used 2) makes DWA bite.
"""

import numpy as np
import torch


def _safe_ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """numerator / denominator where both are finite and positive, else 1 (a zero loss, a NaN)."""
    ok = np.isfinite(numerator) & np.isfinite(denominator) & (numerator > 0) & (denominator > 0)
    return np.where(ok, numerator / np.where(ok, denominator, 1.0), 1.0)


class DynamicLossWeights:
    """Call `add` after every gradient step with that step's component losses, and `end_window`
    at the end of each update window; `xi` holds the weights to use in the next window."""

    def __init__(self, num_components: int, temperature: float = 50.0, dynamic: bool = True, cap_scales: bool = False,
                 ema: float = 0.9):
        if num_components < 1 or temperature <= 0 or not 0 <= ema < 1:
            raise ValueError(f"need >= 1 component, temperature > 0 and 0 <= ema < 1, got {num_components}, "
                             f"{temperature}, {ema}")
        self.temperature, self.dynamic, self.cap_scales, self.ema = temperature, dynamic, cap_scales, ema
        self.initial_scales = np.ones(num_components)  # s_k from window 0
        self.scales = np.ones(num_components)  # s_k in use
        self.log_gradient_ratio = np.full(num_components, np.nan)  # running mean of log(g_Q / g_k); NaN: none yet
        self.lambdas = np.ones(num_components)  # DWA factors
        self.previous = None  # L_k of the last finished window
        self.windows = 0  # finished windows
        self.sum, self.steps = 0.0, 0  # the current window so far

    def state_dict(self) -> dict:
        """Everything the next windows depend on, for a checkpoint: arrays as float64 tensors, the current
        window's running sum as it is (a tensor keeps its dtype, so a resumed window adds up bit for bit)."""
        array = lambda x: None if x is None else torch.from_numpy(np.asarray(x, dtype=np.float64))  # noqa: E731
        running = self.sum.detach().cpu() if torch.is_tensor(self.sum) else self.sum
        return dict(initial_scales=array(self.initial_scales), scales=array(self.scales),
                    log_gradient_ratio=array(self.log_gradient_ratio), lambdas=array(self.lambdas),
                    previous=array(self.previous), windows=self.windows, steps=self.steps,
                    sum=array(running) if isinstance(running, np.ndarray) else running,
                    sum_is_array=isinstance(running, np.ndarray))

    def load_state_dict(self, state: dict, device=None) -> None:
        """Restore `state_dict`'s state; a running sum saved as a tensor goes back to `device`."""
        if state["scales"].shape != self.scales.shape:
            raise ValueError(f"saved loss weights have {state['scales'].numel()} components, these {self.scales.size}")
        for name in ("initial_scales", "scales", "log_gradient_ratio", "lambdas"):
            setattr(self, name, state[name].numpy())
        self.previous = None if state["previous"] is None else state["previous"].numpy()
        self.windows, self.steps = state["windows"], state["steps"]
        running = state["sum"]
        if state["sum_is_array"]:
            self.sum = running.numpy()
        else:
            self.sum = running.to(device) if torch.is_tensor(running) else running

    @property
    def xi(self) -> np.ndarray:
        return self.lambdas * self.scales

    def add(self, losses) -> None:
        """One gradient step's losses L_k, Q first: a detached tensor (it stays on its device until the
        window ends, so adding never waits for a GPU) or an array."""
        self.sum, self.steps = self.sum + losses, self.steps + 1

    def observe_gradients(self, norms) -> None:
        """Norms g_k of the gradients of the unweighted losses L_k (Q first) on the shared network, at one
        step of the window; non-positive or non-finite norms are skipped."""
        norms = np.asarray(norms, dtype=np.float64)
        ratio = np.log(_safe_ratio(np.full_like(norms, norms[0]), norms))
        defined = np.isfinite(norms) & (norms > 0) & np.isfinite(norms[0]) & (norms[0] > 0)
        old = self.log_gradient_ratio
        mixed = np.where(np.isnan(old), ratio, self.ema * old + (1 - self.ema) * ratio)
        self.log_gradient_ratio = np.where(defined, mixed, old)

    def end_window(self) -> np.ndarray:
        """Close the window: its mean losses give the scales (window 0; later windows cap them with
        `cap_scales`) and the DWA factors; returns xi."""
        if self.steps == 0:
            raise ValueError("end_window called on an empty window")
        means = np.asarray((self.sum / self.steps).tolist(), dtype=np.float64)
        if means.shape != self.scales.shape:
            raise ValueError(f"expected {self.scales.size} losses per step, got shape {means.shape}")
        if self.dynamic:
            if self.windows == 0:  # magnitude scales, fixed from window 0 on
                self.initial_scales = _safe_ratio(np.full_like(means, means[0]), means)
                self.initial_scales[0] = 1.0
                self.scales = self.initial_scales.copy()
            else:  # DWA for the next window, from the ratio of the last two windows
                if self.cap_scales:  # gradients no larger than Q's; no observation yet caps nothing
                    cap = np.exp(np.nan_to_num(self.log_gradient_ratio, nan=np.inf))
                    self.scales = np.minimum(self.initial_scales, cap)
                    self.scales[0] = 1.0
                ratios = _safe_ratio(means, self.previous) / self.temperature
                exp = np.exp(ratios - ratios.max())  # softmax, shifted for stability
                self.lambdas = means.size * exp / exp.sum()
        self.previous, self.windows = means, self.windows + 1
        self.sum, self.steps = 0.0, 0
        return self.xi
