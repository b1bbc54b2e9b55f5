"""Likelihood-free importance weights (LfIW; Sinha et al. 2020, "Experience Replay with Likelihood-free
Importance Weights"), the paper's third sampler (Fig. 2, Fig. 4(a), Table C.3).

Every transition goes into the main ("slow") buffer and into a small "fast" buffer of the most recent
ones; both are sampled uniformly. A network on (s, a) learns to tell fast samples from slow ones, and
its density ratio w(s, a) ~ d_fast / d_slow weights the slow batch's per-sample critic errors:
w~ = w^(1/T) / mean_batch(w^(1/T)), detached, with temperature T (Table B.1: 5).

What is weighted (this is the one place that says it; maper_sac.py and maper_td3.py do it): every
component of the critic's Eq. (5) loss, the squared TD error and, with MaCN's heads (`--model-heads`,
"MaCN with LfIW" of Fig. 4(a)), the squared reward and transition errors too, exactly where PER's
importance weights go. Sinha et al. weight the Bellman error, the only critic loss they have; MaCN's
model heads share the critic's trunk, so weighting only the TD part would train that trunk on two
different distributions at once, the reweighted one (near the current policy's) and the buffer's. The
actor and SAC's temperature are not weighted (as in the TD3 authors' LfIW code).

The estimator is trained as a binary classifier (slow = 0, fast = 1, equal batch sizes) with the
logistic loss, the objective of the code attributed to the LfIW paper's first author, rather than the
paper's f-divergence bound. Both are minimised by the true ratio; the classifier's logit is log w
itself (at the optimum, D = d_fast / (d_fast + d_slow), so logit D = log(d_fast / d_slow)), which
makes w^(1/T) / mean(w^(1/T)) = B * softmax(logit / T): no exponential of a raw network output, no
overflow, and the logistic loss's gradients stay bounded where the ratio is extreme. docs/decisions.md.
"""

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from common.buffer import ReplayBuffer
from common.networks import mlp


class DensityRatio(nn.Module):
    """log w(s, a): an MLP on the concatenated state and action (Table B.1: hidden 256, 256)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes=(256, 256)):
        super().__init__()
        self.net = mlp(obs_dim + action_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, actions], 1)).squeeze(1)


def weights(log_ratio: torch.Tensor, temperature: float) -> torch.Tensor:
    """w~_i = w_i^(1/T) / mean_j w_j^(1/T) over the batch, from log w; detached, batch mean 1."""
    return torch.softmax(log_ratio.detach() / temperature, 0) * len(log_ratio)


def classifier_loss(ratio: DensityRatio, slow_obs, slow_actions, fast_obs, fast_actions) -> torch.Tensor:
    """Logistic loss of telling a fast batch (label 1) from a slow batch (label 0) of the same size."""
    slow, fast = ratio(slow_obs, slow_actions), ratio(fast_obs, fast_actions)
    return F.binary_cross_entropy_with_logits(slow, torch.zeros_like(slow)) + \
        F.binary_cross_entropy_with_logits(fast, torch.ones_like(fast))


def step(ratio: DensityRatio, optimizer, batch, fast, temperature: float):
    """One LfIW step of SAC's or TD3's loop: the critic's weights for `batch` from the ratio network, taken before
    its classifier step on `batch` (slow) against `fast` (the newest transitions). Returns them and the loss."""
    critic_weights = weights(ratio(batch.obs, batch.actions), temperature)
    loss = classifier_loss(ratio, batch.obs, batch.actions, fast.obs, fast.actions)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return critic_weights, loss.detach()


class Sampler:
    """LfIW as SAC's and TD3's loops use it, built in one place: the fast buffer of the newest transitions (`add`
    takes every stored transition), the ratio network and its optimizer. `critic_weights(batch)` hands back the
    critic's weights for the batch, in place of its importance weights, and what to log."""

    def __init__(self, obs_shape: tuple, action_shape: tuple, hidden_sizes, fast_size: int, temperature: float,
                 batch_size: int, learning_rate: float, device, seed: int):
        self.fast = ReplayBuffer(fast_size, obs_shape, action_shape, device, seed=seed)
        self.ratio_net = DensityRatio(math.prod(obs_shape), math.prod(action_shape), hidden_sizes).to(device)
        self.optimizer = torch.optim.Adam(self.ratio_net.parameters(), lr=learning_rate, fused=True)
        self.temperature, self.batch_size = temperature, batch_size

    def add(self, *transition) -> None:
        self.fast.add(*transition)

    def critic_weights(self, batch) -> tuple:
        """The weights for `batch` (taken before the classifier's step on it) and the statistics to log."""
        weights, loss = step(self.ratio_net, self.optimizer, batch, self.fast.sample(self.batch_size), self.temperature)
        return weights, {"losses/lfiw_loss": loss, "charts/lfiw_weight_max": weights.max()}

    def modules(self) -> dict:
        """The parts a checkpoint saves, by their names there."""
        return dict(ratio_net=self.ratio_net, ratio_optimizer=self.optimizer)
