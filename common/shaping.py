"""Reward shaping for the sparse-reward tasks (the paper's Table 2, Table B.3): curiosity-driven
exploration (CE; Pathak et al. 2017) and incentivized exploration (IE; Stadie et al. 2015). Each has
networks of its own, trained on the SAC batches apart from the actor and the critics.

Both bonuses are computed when a transition is sampled, from the shaping networks as they are then
(before their own step on the same batch), and added to the reward of the TD target only: MaCN's
reward head keeps predicting the env's reward (Eq. 4's delta_R). A transition stored early is so not
stuck with the large bonus its novelty earned then. docs/decisions.md.
"""

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from common.networks import mlp


def encoder(obs_dim: int) -> nn.Sequential:
    """Table B.3's feature network: |O| -> ceil(|O|/2) -> ceil(|O|/4), the last layer linear (the feature)."""
    half, quarter = math.ceil(obs_dim / 2), math.ceil(obs_dim / 4)
    return nn.Sequential(nn.Linear(obs_dim, half), nn.ReLU(), nn.Linear(half, quarter))


class Curiosity(nn.Module):
    """CE: features phi, an inverse model predicting a_t from (phi(s_t), phi(s_t+1)) and a forward model
    predicting phi(s_t+1) from (phi(s_t), a_t), both (256, 256). Loss (Pathak et al.'s form):
    (1 - beta) L_inverse + beta L_forward, beta = 0.2, L_inverse the squared error of the (continuous)
    action, L_forward = 1/2 ||phi_hat(s') - phi(s')||^2 with the target phi(s') detached. phi learns from
    both losses: from the inverse model through phi(s_t) and phi(s_t+1), and from the forward model
    through its input phi(s_t); only the forward loss's target is held fixed, so that it cannot pull
    phi(s_t+1) towards the prediction (the inverse loss keeps the features informative of the action).
    Intrinsic reward r_i = eta / 2 ||phi_hat(s') - phi(s')||^2."""

    def __init__(self, obs_dim: int, action_dim: int, beta: float = 0.2, eta: float = 0.01):
        super().__init__()
        self.beta, self.eta = beta, eta
        self.phi = encoder(obs_dim)
        features = self.phi[-1].out_features
        self.inverse = mlp(2 * features, (256, 256), action_dim)
        self.forward_model = mlp(features + action_dim, (256, 256), features)

    def _errors(self, obs, actions, next_obs):
        phi, phi_next = self.phi(obs), self.phi(next_obs)
        predicted = self.forward_model(torch.cat([phi, actions], 1))
        forward_error = 0.5 * (predicted - phi_next.detach()).pow(2).sum(1)  # (B,)
        return phi, phi_next, forward_error

    def loss(self, obs, actions, next_obs) -> torch.Tensor:
        phi, phi_next, forward_error = self._errors(obs, actions, next_obs)
        inverse_error = F.mse_loss(self.inverse(torch.cat([phi, phi_next], 1)), actions)
        return (1 - self.beta) * inverse_error + self.beta * forward_error.mean()

    @torch.no_grad()
    def bonus(self, obs, actions, next_obs, step: int) -> torch.Tensor:
        return self.eta * self._errors(obs, actions, next_obs)[2]  # eta/2 ||.||^2: the 1/2 is in the error


class Incentive(nn.Module):
    """IE: an autoencoder's encoder zeta (Table B.3's feature network, trained by reconstruction with a
    mirrored decoder, as Stadie et al. train theirs) and a predictive model M, (ceil(|O|/2), ceil(|O|/2)),
    trained on the detached codes. Error e_t = ||zeta(s_t+1) - M(zeta(s_t), a_t)||^2; bonus
    e_t / (C * T * max_{t' <= t} e_t'), C = 1, T the current env step, the maximum over every error
    computed so far (kept in the module, so checkpoints carry it)."""

    def __init__(self, obs_dim: int, action_dim: int, c: float = 1.0):
        super().__init__()
        self.c = c
        self.zeta = encoder(obs_dim)
        code, half = self.zeta[-1].out_features, math.ceil(obs_dim / 2)
        self.decoder = nn.Sequential(nn.Linear(code, half), nn.ReLU(), nn.Linear(half, obs_dim))
        self.model = mlp(code + action_dim, (half, half), code)
        self.register_buffer("max_error", torch.zeros(()))

    def _errors(self, obs, actions, next_obs):
        code, code_next = self.zeta(obs), self.zeta(next_obs)
        predicted = self.model(torch.cat([code.detach(), actions], 1))
        return code, (predicted - code_next.detach()).pow(2).sum(1)

    def loss(self, obs, actions, next_obs) -> torch.Tensor:
        code, error = self._errors(obs, actions, next_obs)
        return F.mse_loss(self.decoder(code), obs) + error.mean()

    @torch.no_grad()
    def bonus(self, obs, actions, next_obs, step: int) -> torch.Tensor:
        error = self._errors(obs, actions, next_obs)[1]
        self.max_error.copy_(torch.maximum(self.max_error, error.max()))
        return error / (self.c * max(step, 1) * self.max_error.clamp_min(1e-12))


class Bonus:
    """A shaping variant as SAC's loop uses it, built in one place: the networks of `kind` (ce or ie) and their
    optimizer. `step(batch, env_step)` hands back the bonus for the batch's TD target, taken before the networks'
    own step on the batch, and what to log."""

    def __init__(self, kind: str, obs_dim: int, action_dim: int, eta: float, learning_rate: float, device):
        shaper = Curiosity(obs_dim, action_dim, eta=eta) if kind == "ce" else Incentive(obs_dim, action_dim)
        self.shaper = shaper.to(device)
        self.optimizer = torch.optim.Adam(self.shaper.parameters(), lr=learning_rate, fused=True)

    def step(self, batch, env_step: int) -> tuple:
        bonus = self.shaper.bonus(batch.obs, batch.actions, batch.next_obs, env_step)
        loss = self.shaper.loss(batch.obs, batch.actions, batch.next_obs)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return bonus, {"losses/shaping_loss": loss.detach(), "charts/shaping_bonus": bonus.mean()}

    def modules(self) -> dict:
        """The parts a checkpoint saves, by their names there."""
        return dict(shaper=self.shaper, shaper_optimizer=self.optimizer)
