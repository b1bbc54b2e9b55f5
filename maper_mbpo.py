# MBPO (Janner et al. 2019) whose SAC has a Model-augmented Critic Network (MaCN) and samples both of
# its replay pools with Model-augmented Prioritized Experience Replay (MaPER), Oh et al., ICLR 2022.
# Equation numbers refer to the MaPER paper; Table B.2 gives the defaults; the decisions it leaves
# open are in docs/decisions.md. Run: python maper_mbpo.py --env-id Hopper-v5
# Read top to bottom: flags, the dynamics ensemble and its rollouts, SAC with MaCN and MaPER's pieces, SAC's gradient
# step (`update`), then the training loop; the run's plumbing (checkpoints, stop signals, logs, the evaluation
# protocol) is in common/'s run layer (common/__init__.py).
import signal
import sys

if __name__ == "__main__":  # Ctrl-C during the imports (seconds) or start-up: one line, not their traceback
    signal.signal(signal.SIGINT, lambda *_: sys.exit("maper_mbpo.py: interrupted by Ctrl-C outside the training loop"))
import copy
import math
import os
import random
import time
from dataclasses import asdict, dataclass
from typing import Literal, Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from tqdm import tqdm

from common import Batch, DynamicLossWeights, ReplayBuffer, checkpoint
from common.evaluation import evaluate_policy, log_evaluation, record_video
from common.logs import WindowSums, log_window, open_writer
from common.networks import mlp


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    run_name: Optional[str] = None
    """folder under runs/ for TensorBoard and the saved model (default: {env}__{exp_name}__{seed}__{time})"""
    seed: int = 1
    """seed of the experiment: the same seed gives the same run on CPU"""
    torch_deterministic: bool = True
    """sets `torch.backends.cudnn.deterministic`"""
    cuda: bool = True
    """use a GPU when there is one (everything runs on CPU without one)"""
    track: bool = False
    """log to Weights & Biases as well as TensorBoard"""
    wandb_project_name: str = "maper"
    """the Weights & Biases project"""
    wandb_entity: Optional[str] = None
    """the Weights & Biases entity (team)"""
    capture_video: bool = False
    """record the first episode of every evaluation to videos/{run_name}"""
    save_model: bool = False
    """write a checkpoint (SAC's networks, the dynamics model and its elites, every optimizer, the loss weights, the
    counters, the random states) to runs/{run_name}/{exp_name}.pt at the end"""
    checkpoint_frequency: int = 0
    """env steps between checkpoints to runs/{run_name}/{exp_name}.pt, each replacing the last (0: none). With
    checkpoints on (this or --save-model) one is also written at the end, after an error and on SIGTERM/SIGINT"""
    save_buffer: bool = False
    """put both pools (real and model) into the checkpoints too, so that a resumed run goes on exactly; without
    them a resumed run refills the real pool before the model and SAC learn again"""
    resume: Optional[str] = None
    """continue the run saved in this checkpoint, in its own run folder; give the run's flags again
    (only run-control flags such as --epochs, --total-timesteps or --eval-frequency may change)"""

    # Algorithm: MBPO with the paper's Table B.2 settings (Janner et al.'s, less the PER exponents)
    env_id: str = "Hopper-v5"
    """an env with a termination function here: Hopper, Walker2d, HalfCheetah, Humanoid, Ant, InvertedPendulum
    (MuJoCo -v4/-v5), Pendulum-v1"""
    epochs: Optional[int] = None
    """epochs of --steps-per-epoch env steps, the first ones of random actions included (default per env: Hopper
    125, Walker2d 300, Humanoid 300, HalfCheetah 400, ...)"""
    total_timesteps: Optional[int] = None
    """total environment steps; overrides --epochs"""
    steps_per_epoch: int = 1000
    """environment steps per epoch (the unit of the rollout schedule)"""
    buffer_size: int = 1_000_000
    """capacity of the real-environment pool"""
    gamma: float = 0.99
    """discount factor"""
    tau: float = 0.005
    """target network soft-update coefficient, applied after every SAC update"""
    batch_size: int = 256
    """transitions per SAC update, real and model ones together"""
    real_ratio: float = 0.05
    """share of each SAC batch drawn from the real pool; the rest comes from the model pool"""
    learning_starts: int = 5_000
    """environment steps of uniformly random actions before the model, the rollouts and SAC start"""
    updates_per_step: Optional[int] = None
    """SAC updates per environment step (default 20; HalfCheetah 40)"""
    learning_rate: float = 3e-4
    """Adam learning rate of actor, critics and entropy temperature"""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """hidden layers of actor and critics"""
    autotune: bool = True
    """learn the entropy temperature alpha towards --target-entropy"""
    alpha: float = 1.0
    """initial (with --autotune) or fixed entropy temperature (1: MBPO's softlearning starts log alpha at 0)"""
    target_entropy: Optional[float] = None
    """entropy target of the temperature (default MBPO's per env: Hopper -1, Walker2d -3, HalfCheetah -3, Ant -4,
    Humanoid -2; else -dim(A))"""

    # The dynamics model: a probabilistic ensemble trained on all real data
    ensemble_size: int = 7
    """networks in the ensemble"""
    num_elites: int = 5
    """members with the lowest held-out error, the only ones used in rollouts"""
    model_hidden_sizes: Optional[tuple[int, ...]] = None
    """hidden layers of each member (default 4 x 200; 4 x 400 for Humanoid)"""
    model_learning_rate: float = 1e-3
    """Adam learning rate of the ensemble"""
    model_batch_size: int = 256
    """transitions per ensemble update (per member)"""
    model_holdout_ratio: float = 0.2
    """share of the real data held out for early stopping and elite selection (at most --model-max-holdout)"""
    model_max_holdout: int = 5_000
    """largest held-out set"""
    model_patience: int = 5
    """stop training after this many epochs in which no member's held-out error improved by 1%"""
    model_max_epochs: Optional[int] = None
    """cap on training epochs per model update (default: until early stopping)"""
    model_train_frequency: int = 250
    """environment steps between model updates; each is followed by a batch of rollouts"""
    rollouts_per_step: int = 400
    """model rollouts per environment step: each batch starts --rollouts-per-step x --model-train-frequency of them"""
    rollout_schedule: Optional[tuple[int, int, int, int]] = None
    """epoch_a epoch_b h_a h_b: the horizon goes from h_a to h_b over epochs a..b (default: Hopper 20 100 1 15,
    Humanoid 20 300 1 25, else 1)"""
    model_retain_epochs: int = 1
    """epochs of rollouts the model pool holds"""

    # MaCN and MaPER (Sec. 2.2 of the paper; docs/decisions.md for the choices it leaves open)
    replay: Literal["uniform", "per", "maper"] = "maper"
    """uniform (the paper's RANDOM), per (priority |TD error|), maper (priority Eq. (10)), on both pools"""
    model_heads: Literal["both", "reward", "transition", "none"] = "both"
    """MaCN's model heads; `none` is SAC's original critic"""
    loss_weighting: Literal["dynamic", "fixed"] = "dynamic"
    """dynamic loss weights xi (magnitude scales and DWA) or all xi = 1"""
    td_reward: Literal["model", "real"] = "model"
    """reward in the TD target, Eq. (4): MaCN's predicted reward (detached) or the stored one"""
    per_alpha: Optional[float] = None
    """priority exponent alpha, Eq. (8) (default 0.5; Humanoid 1.0)"""
    per_beta: Optional[float] = None
    """initial importance-sampling exponent beta, Eq. (9), raised linearly to 1 (default 1.0; Humanoid 0.4)"""
    per_eps: float = 1e-6
    """added to every raw priority: p = (sigma + eps)^alpha"""
    per_priority: Literal["abs", "squared"] = "abs"
    """PER's raw priority sigma_i: |delta_Q| (Schaul et al.) or delta_Q^2, the paper's own SAC/TD3 code's PER
    and the power of delta_Q in MaPER's Eq. (10) (docs/decisions.md); --replay per only"""
    is_weight_norm: Literal["buffer", "batch"] = "buffer"
    """importance weights, Eq. (9), divided by the whole buffer's largest (Schaul et al.) or the batch's"""
    dwa_temperature: float = 50.0
    """temperature T of the dynamic weight averaging"""
    loss_window: int = 64
    """SAC updates per update window of the dynamic loss weights"""

    # Evaluation
    eval_frequency: int = 1_000
    """environment steps between evaluations of the deterministic policy (0: only at the end)"""
    eval_episodes: int = 10
    """episodes per evaluation (0: no evaluation)"""


# Termination functions of the supported envs, on s_{t+1} (B, |S|): the rules of gymnasium's own envs,
# on their default observations (for the MuJoCo walkers obs[0] is the torso height z, obs[1] its angle).
# Hopper's "healthy state" check reads qvel unclipped, the observation clips it to +-10: a velocity
# beyond 100 ends a real episode but not a rolled-out one.
def _never(next_obs):
    return torch.zeros(len(next_obs), dtype=torch.bool, device=next_obs.device)


def _hopper(s):
    healthy = (s[:, 1:].abs() < 100).all(1) & (s[:, 0] > 0.7) & (s[:, 1].abs() < 0.2)
    return ~healthy  # a NaN fails every comparison: unhealthy, so terminal


def _walker2d(s):
    return ~((s[:, 0] > 0.8) & (s[:, 0] < 2.0) & (s[:, 1] > -1.0) & (s[:, 1] < 1.0))


def _humanoid(s):
    return ~((s[:, 0] > 1.0) & (s[:, 0] < 2.0))


def _ant(s):
    return ~(torch.isfinite(s).all(1) & (s[:, 0] >= 0.2) & (s[:, 0] <= 1.0))


def _inverted_pendulum(s):
    return ~torch.isfinite(s).all(1) | (s[:, 1].abs() > 0.2)


TERMINATION = {"Hopper": _hopper, "Walker2d": _walker2d, "HalfCheetah": _never, "Humanoid": _humanoid,
               "Ant": _ant, "InvertedPendulum": _inverted_pendulum, "Pendulum": _never}
SUPPORTED = {f"{name}-v{v}": name for name in TERMINATION if name != "Pendulum" for v in (4, 5)}
SUPPORTED["Pendulum-v1"] = "Pendulum"
# per env: epochs, SAC updates per step, rollout schedule, target entropy, model width, PER (alpha, beta0).
# Table B.2 where it says; MBPO's configs for the target entropies; ours for the envs the paper omits.
ENV_DEFAULTS = {
    "Hopper": dict(epochs=125, schedule=(20, 100, 1, 15), target_entropy=-1.0),
    "Walker2d": dict(epochs=300, target_entropy=-3.0),
    "HalfCheetah": dict(epochs=400, updates=40, target_entropy=-3.0),
    "Humanoid": dict(epochs=300, schedule=(20, 300, 1, 25), target_entropy=-2.0, width=400, per=(1.0, 0.4)),
    "Ant": dict(epochs=300, target_entropy=-4.0),
    "InvertedPendulum": dict(epochs=15, target_entropy=-0.05),
    "Pendulum": dict(epochs=15),
}


def fail(message: str):
    """Stop at start-up with a clear message and exit code 1: nothing has been run or written."""
    raise SystemExit(f"maper_mbpo.py: error: {message}")


def resolve_defaults(args: Args) -> Args:
    """Fill the per-env defaults (Table B.2) into the arguments left unset."""
    if args.env_id not in SUPPORTED:
        if args.env_id.startswith("ALE/") or "NoFrameskip" in args.env_id:
            fail(f"{args.env_id} is an Atari game; MBPO needs a continuous-control env. Atari games are for "
                 "maper_rainbow.py")
        fail(f"maper_mbpo.py has no termination function for {args.env_id!r}, so its model rollouts could not "
             f"stop where the env does. Supported: {', '.join(sorted(SUPPORTED))}. "
             "For other continuous-control envs use maper_sac.py")
    d = ENV_DEFAULTS[SUPPORTED[args.env_id]]
    args = copy.copy(args)
    if args.epochs is None:
        args.epochs = d["epochs"]
    if args.total_timesteps is None:
        args.total_timesteps = args.epochs * args.steps_per_epoch
    if args.updates_per_step is None:
        args.updates_per_step = d.get("updates", 20)
    if args.rollout_schedule is None:
        args.rollout_schedule = d.get("schedule", (1, 1, 1, 1))
    if args.model_hidden_sizes is None:
        args.model_hidden_sizes = (d.get("width", 200),) * 4
    alpha, beta = d.get("per", (0.5, 1.0))
    args.per_alpha = alpha if args.per_alpha is None else args.per_alpha
    args.per_beta = beta if args.per_beta is None else args.per_beta
    if args.target_entropy is None:
        args.target_entropy = d.get("target_entropy")  # None: -dim(A), filled in once the env is made
    return args


def check_args(args: Args):
    not_finite = [name for name, value in asdict(args).items() if isinstance(value, float) and not math.isfinite(value)]
    if not_finite:  # tyro reads "inf" and "nan" as floats; no flag of this script means anything by them
        fail(f"--{not_finite[0].replace('_', '-')} must be a finite number")
    positive = ["total_timesteps", "steps_per_epoch", "buffer_size", "batch_size", "updates_per_step", "ensemble_size",
                "num_elites", "model_batch_size", "model_patience", "model_train_frequency", "rollouts_per_step",
                "model_retain_epochs", "loss_window"]
    bad = [f"--{name.replace('_', '-')}" for name in positive if getattr(args, name) < 1]
    if bad:
        fail(f"{', '.join(bad)} must be positive")
    if args.num_elites > args.ensemble_size:
        fail(f"--num-elites {args.num_elites} is larger than --ensemble-size {args.ensemble_size}")
    if args.learning_starts < 2:
        fail("--learning-starts must be >= 2: the model needs real data to train and to hold out")
    if args.learning_starts >= args.total_timesteps:
        fail(f"--learning-starts {args.learning_starts} leaves no training steps in --total-timesteps "
             f"{args.total_timesteps}")
    if not 0 <= args.real_ratio <= 1:
        fail(f"--real-ratio must lie in [0, 1], got {args.real_ratio}")
    a, b, h_a, h_b = args.rollout_schedule
    if b < a or min(h_a, h_b) < 1:
        fail(f"--rollout-schedule {a} {b} {h_a} {h_b}: needs epoch_b >= epoch_a and horizons >= 1")
    if not 0 < args.model_holdout_ratio < 1 or args.model_max_holdout < 1:
        fail("need 0 < --model-holdout-ratio < 1 and --model-max-holdout >= 1")
    if args.model_max_epochs is not None and args.model_max_epochs < 1:
        fail("--model-max-epochs must be >= 1")
    if min(args.hidden_sizes, default=0) < 1 or min(args.model_hidden_sizes, default=0) < 1:
        fail("--hidden-sizes and --model-hidden-sizes need at least one positive layer width")
    if not (0 <= args.gamma <= 1 and 0 < args.tau <= 1 and args.learning_rate > 0 and args.model_learning_rate > 0):
        fail("need 0 <= --gamma <= 1, 0 < --tau <= 1 and positive learning rates")
    if args.per_alpha < 0:
        fail(f"--per-alpha must be >= 0 (0 is uniform sampling), got {args.per_alpha}")
    if not 0 <= args.per_beta <= 1:
        fail(f"--per-beta must lie in [0, 1], got {args.per_beta}")
    if args.per_eps <= 0 or args.dwa_temperature <= 0:
        fail("--per-eps and --dwa-temperature must be positive")
    if args.per_priority != "abs" and args.replay != "per":
        fail(f"--per-priority {args.per_priority} is PER's priority; --replay {args.replay} does not use it")
    if args.replay == "maper" and args.model_heads == "none":
        fail("--replay maper needs at least one model head: use --model-heads both|reward|transition, "
             "or --replay uniform|per for SAC's original critic")
    if args.eval_frequency < 0 or args.eval_episodes < 0 or args.alpha <= 0:
        fail("--eval-frequency and --eval-episodes must be >= 0, --alpha > 0")
    if args.checkpoint_frequency < 0:
        fail(f"--checkpoint-frequency must be >= 0 (0: no periodic checkpoints), got {args.checkpoint_frequency}")
    if args.save_buffer and not (args.save_model or args.checkpoint_frequency):
        fail("--save-buffer needs checkpoints: add --save-model or --checkpoint-frequency N")


def check_env(env_id: str):
    """The supported ids are known; what can still fail is the simulator (MuJoCo) itself."""
    try:
        gym.make(env_id).close()
    except Exception as e:
        fail(f"cannot make {env_id} here ({type(e).__name__}: {e}); MuJoCo envs need `pip install mujoco`")


def horizon(schedule, epoch: int) -> int:
    """Rollout length at an epoch: h_a up to epoch_a, then linear to h_b at epoch_b (MBPO's schedule)."""
    a, b, h_a, h_b = schedule
    if epoch <= a or b == a:
        return h_a if epoch <= a else h_b
    return int(h_a + min(1.0, (epoch - a) / (b - a)) * (h_b - h_a))


def model_pool_capacity(args: Args, h: int) -> int:
    """Room for the rollouts of --model-retain-epochs epochs at horizon h."""
    return args.model_retain_epochs * args.rollouts_per_step * args.steps_per_epoch * h


def make_env(env_id: str, render_mode: Optional[str] = None):
    def thunk():
        return gym.wrappers.RecordEpisodeStatistics(gym.make(env_id, render_mode=render_mode))

    return thunk


class MaCN(nn.Module):
    """Model-augmented critic C(s, a) = (Q, R, T), Sec. 2.2: one trunk, and the last linear layer
    outputs [Q, R_hat, s'_hat] (only the heads that are on). With both heads the extra weights are
    exactly N(1 + |S|) for N units in the last hidden layer (plus 1 + |S| biases)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes, reward_head: bool, transition_head: bool):
        super().__init__()
        self.reward_head, self.transition_head = reward_head, transition_head
        self.components = ["q"] + ["r"] * reward_head + ["t"] * transition_head  # the errors critic_errors stacks
        self.net = mlp(obs_dim + action_dim, hidden_sizes, 1 + int(reward_head) + obs_dim * int(transition_head))

    def forward(self, obs, actions):
        """Q(s, a) of shape (B,), R_hat(s, a) (B,) or None, s'_hat (B, |S|) or None."""
        out = self.net(torch.cat([obs, actions], 1))
        q = out[:, 0]
        r_hat = out[:, 1] if self.reward_head else None
        s_hat = out[:, 1 + int(self.reward_head):] if self.transition_head else None
        return q, r_hat, s_hat


LOG_STD_MIN, LOG_STD_MAX = -5, 2


class Actor(nn.Module):
    """Squashed Gaussian policy: a = tanh(u) rescaled to the action bounds, u ~ N(mu(s), sigma(s))."""

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, hidden_sizes):
        super().__init__()
        action_dim = int(np.prod(action_space.shape))
        self.net = mlp(obs_dim, hidden_sizes, 2 * action_dim)
        high, low = np.asarray(action_space.high, np.float32), np.asarray(action_space.low, np.float32)
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0))

    def forward(self, obs):
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        return mean, log_std

    def get_action(self, obs):
        """A sampled action and its log-probability (B,)."""
        mean, log_std = self(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)  # reparameterised sample
        y = torch.tanh(u)
        action = y * self.action_scale + self.action_bias
        # log N(u; mean, std) minus the log-Jacobian of the squashing and the rescaling
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(1)
        log_prob = log_prob - torch.log(self.action_scale * (1 - y.pow(2)) + 1e-6).sum(1)
        return action, log_prob

    def mean_action(self, obs):
        """The deterministic action tanh(mu(s)), for evaluation: no random draw, so evaluating leaves
        the training run's random stream untouched."""
        return torch.tanh(self(obs)[0]) * self.action_scale + self.action_bias


class Ensemble(nn.Module):
    """The probabilistic dynamics model: `size` networks, each a Gaussian over y = (r, s' - s) given
    (s, a), with learned bounds on the log-variance. All members run in one batched matmul per layer
    (weights of shape (size, in, out)); inputs are normalised with the training data's mean and std."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes, size: int):
        super().__init__()
        dims = [obs_dim + action_dim, *hidden_sizes, 2 * (1 + obs_dim)]
        # nn.Linear's default initialisation, per member
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(size, i, o).uniform_(-i**-0.5, i**-0.5)) for i, o in zip(dims[:-1], dims[1:]))
        self.biases = nn.ParameterList(
            nn.Parameter(torch.empty(size, 1, o).uniform_(-i**-0.5, i**-0.5)) for i, o in zip(dims[:-1], dims[1:]))
        self.max_logvar = nn.Parameter(torch.full((1, 1, 1 + obs_dim), 0.5))
        self.min_logvar = nn.Parameter(torch.full((1, 1, 1 + obs_dim), -10.0))
        self.register_buffer("input_mean", torch.zeros(dims[0]))
        self.register_buffer("input_std", torch.ones(dims[0]))

    def forward(self, x, members=None):
        """x (M, B, |S|+|A|) -> mean and log-variance (M, B, 1+|S|), for all members (M = size) or
        for the listed ones (M = len(members))."""
        x = (x - self.input_mean) / self.input_std
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if members is not None:
                w, b = w[members], b[members]
            x = torch.baddbmm(b, x, w)
            if i < len(self.weights) - 1:
                x = F.silu(x)  # swish, as in MBPO
        mean, logvar = x.chunk(2, dim=-1)
        logvar = self.max_logvar - F.softplus(self.max_logvar - logvar)  # soft bounds (Chua et al. 2018)
        logvar = self.min_logvar + F.softplus(logvar - self.min_logvar)
        return mean, logvar


# MBPO's weight decay of the five layers (4 hidden + output), spread over other depths by interpolation
MODEL_WEIGHT_DECAY = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)


def model_loss(model: Ensemble, x, y, decays):
    """Gaussian negative log-likelihood (up to constants), mean over samples and outputs, summed over
    members; plus the log-variance bound penalty and weight decay, as in MBPO."""
    mean, logvar = model(x)
    nll = (((mean - y) ** 2) * torch.exp(-logvar) + logvar).mean((1, 2)).sum()
    bounds = 0.01 * (model.max_logvar.sum() - model.min_logvar.sum())
    decay = sum(d * 0.5 * w.square().sum() for d, w in zip(decays, model.weights))
    return nll + bounds + decay, nll / len(x)


@torch.no_grad()
def holdout_errors(model: Ensemble, x, y):
    """Mean squared error of each member's mean prediction on held-out data, (size,)."""
    mean, _ = model(x.expand(len(model.weights[0]), *x.shape))
    return ((mean - y) ** 2).mean((1, 2))


def train_model(model: Ensemble, optimizer, inputs, targets, args: Args, rng: np.random.Generator):
    """Fit the ensemble to all real data (MBPO): a held-out split, one bootstrap resample of the rest
    per member, epochs of minibatches until no member's held-out error improves by 1% for
    --model-patience epochs; each member keeps its best parameters. Returns the elites (the members
    with the lowest held-out error), the last epoch's mean NLL, the elites' held-out MSE, the epochs."""
    n, size = len(inputs), args.ensemble_size
    n_holdout = max(1, min(int(n * args.model_holdout_ratio), args.model_max_holdout))
    order = torch.from_numpy(rng.permutation(n)).to(inputs.device)
    holdout, train = order[:n_holdout], order[n_holdout:]
    model.input_mean.copy_(inputs[train].mean(0))
    model.input_std.copy_(inputs[train].std(0, unbiased=False).clamp_min(1e-6))
    x_hold, y_hold = inputs[holdout], targets[holdout]
    depth = len(model.weights)
    decays = np.interp(np.linspace(0, 1, depth), np.linspace(0, 1, len(MODEL_WEIGHT_DECAY)), MODEL_WEIGHT_DECAY)
    boot = train[torch.from_numpy(rng.integers(len(train), size=(size, len(train)))).to(inputs.device)]
    params = [*model.weights, *model.biases]
    best = torch.full((size,), float("inf"), device=inputs.device)  # as MBPO: the first epoch always counts
    best_params = [p.detach().clone() for p in params]
    epoch, stale, nll_sum = 0, 0, None
    while stale <= args.model_patience and (args.model_max_epochs is None or epoch < args.model_max_epochs):
        boot = torch.gather(boot, 1, torch.argsort(torch.rand(boot.shape, device=boot.device), 1))  # reshuffle rows
        nll_sum = torch.zeros((), device=inputs.device)
        for start in range(0, len(train), args.model_batch_size):
            idx = boot[:, start:start + args.model_batch_size]  # (size, b): each member its own minibatch
            loss, nll = model_loss(model, inputs[idx], targets[idx], decays)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            nll_sum += nll.detach() * idx.shape[1]
        epoch += 1
        errors = holdout_errors(model, x_hold, y_hold)
        improved = errors < 0.99 * best  # (best - error) / best > 1%
        if improved.any():  # the epoch's one read-back: the patience counter needs it
            best = torch.where(improved, errors, best)
            with torch.no_grad():  # the improved members' parameters, without mask indexing (no read-back)
                for p, saved in zip(params, best_params):
                    saved.copy_(torch.where(improved.view(-1, *[1] * (p.dim() - 1)), p, saved))
            stale = 0
        else:
            stale += 1
    with torch.no_grad():
        for p, saved in zip(params, best_params):
            p.copy_(saved)
    elites = torch.argsort(best)[: args.num_elites]
    train_nll = nll_sum.item() / len(train) if nll_sum is not None else float("nan")  # the last epoch's, read once
    return elites, train_nll, best[elites].mean().item(), epoch


@torch.no_grad()
def model_step(model: Ensemble, elites, obs, actions):
    """Sample (r, s') for every row from one elite picked at random per row (MBPO): the rows are put
    in random order and cut into equal groups, one elite each, so all elites run in one batched call."""
    n, k = len(obs), len(elites)
    order = torch.randperm(n, device=obs.device)
    pad = torch.arange((-n) % k, device=obs.device) % n  # to a multiple of k (also when n < k); dropped below
    order = torch.cat([order, order[pad]])
    x = torch.cat([obs, actions], 1)[order].view(k, -1, obs.shape[1] + actions.shape[1])
    mean, logvar = model(x, members=elites)
    y = (mean + torch.randn_like(mean) * (0.5 * logvar).exp()).reshape(-1, mean.shape[-1])[:n]
    sample = torch.empty_like(y)
    sample[order[:n]] = y
    return sample[:, 0], obs + sample[:, 1:]


@torch.no_grad()
def rollout(model: Ensemble, elites, actor, rb: ReplayBuffer, pool: ReplayBuffer, num: int, h: int, terminal_fn, gen):
    """Branched rollouts (MBPO): `num` start states drawn uniformly from the real pool, `h` steps of
    the current policy in the model, every step stored in the model pool; a branch stops where the
    env's termination function says the episode would. Returns the transitions stored."""
    obs = rb.obs[torch.randint(len(rb), (num,), generator=gen).to(rb.device)]
    stored = 0
    for _ in range(h):
        actions, _ = actor.get_action(obs)
        rewards, next_obs = model_step(model, elites, obs, actions)
        done = terminal_fn(next_obs)
        pool.add(obs, next_obs, actions, rewards, done)
        stored += len(obs)
        obs = next_obs[~done]
        if len(obs) == 0:
            break
    return stored


RESIZE_CHUNK = 1 << 16  # rows copied at once when the model pool is resized


def resized(pool: ReplayBuffer, capacity: int) -> ReplayBuffer:
    """A model pool of a new capacity holding the newest transitions of `pool` and their priorities
    (the rollout horizon changed, and with it the room that --model-retain-epochs epochs need)."""
    new = ReplayBuffer(capacity, pool.obs.shape[1:], pool.actions.shape[1:], pool.device, pool.prioritized,
                       pool.alpha, pool.eps, is_weight_norm=pool.is_weight_norm)
    new.rng, new.index_rng = pool.rng, pool.index_rng
    keep = min(len(pool), capacity)
    slots = (pool.pos - keep + np.arange(keep)) % pool.capacity  # oldest kept first
    # row by row into the new storage, a chunk at a time: the old pool, the new one and one chunk in memory at once
    # (gathering every field and concatenating them would hold ~4 pools: past a GPU's memory late in a Humanoid run)
    for start in range(0, keep, RESIZE_CHUNK):
        rows = torch.from_numpy(slots[start:start + RESIZE_CHUNK]).to(pool.device)
        new.storage[start:start + len(rows)] = pool.storage.index_select(0, rows)
    new.pos, new.size = keep % capacity, keep
    if pool.prioritized:
        new.tree.update(np.arange(keep), pool.tree[slots])
        new.max_sigma = pool.max_sigma
    return new


def mixed_batch(rb: ReplayBuffer, pool: ReplayBuffer, n_real: int, n_model: int, beta: float) -> Batch:
    """One SAC batch: n_real transitions from the real pool and n_model from the model pool, each part
    drawn from its own sum tree with its own importance weights (Eqs. 8-9). `indices` holds the slots
    of the model part after those of the real part; split them at n_real."""
    parts = [p.sample(n, beta) for p, n in ((rb, n_real), (pool, n_model)) if n > 0]
    if len(parts) == 1:
        return parts[0]
    indices = [p.indices for p in parts]  # numpy slots from a sum tree; uniform replay's are tensors
    return Batch(*(torch.cat(fields) for fields in zip(*(p[:6] for p in parts))),
                 torch.cat(indices) if isinstance(indices[0], torch.Tensor) else np.concatenate(indices))


def critic_errors(qf1, qf2, qf1_target, qf2_target, actor, alpha, batch, gamma: float, td_reward: str):
    """Per-sample errors of both twin critics on a batch.

    Returns delta_q (2, B), Eq. (4), and the squared errors of the components that are on, stacked
    as (K, 2, B) in the order Q, R, T: delta_q^2, delta_r^2 = (R_hat - r)^2 and
    mean_dims((s'_hat - s')^2), and Q(s, a) of the first critic for logging.
    """
    q1, r1, s1 = qf1(batch.obs, batch.actions)
    q2, r2, s2 = qf2(batch.obs, batch.actions)
    with torch.no_grad():
        next_actions, next_log_pi = actor.get_action(batch.next_obs)
        q1_next, _, _ = qf1_target(batch.next_obs, next_actions)
        q2_next, _, _ = qf2_target(batch.next_obs, next_actions)
        v_next = torch.min(q1_next, q2_next) - alpha * next_log_pi  # soft value of s'
        # Eq. (4): the TD target uses MaCN's predicted reward, averaged over the twins and detached
        # (computed under no_grad), so the Q loss trains no reward head
        reward = batch.rewards
        if r1 is not None and td_reward == "model":
            reward = 0.5 * (r1 + r2)
        target = reward + gamma * (1.0 - batch.terminations) * v_next
    delta_q = torch.stack([q1, q2]) - target
    squared_errors = [delta_q.square()]
    if r1 is not None:  # delta_R = R_hat(s, a) - r
        squared_errors.append((torch.stack([r1, r2]) - batch.rewards).square())
    if s1 is not None:  # delta_T = T(s, a) - s', its square averaged over state dimensions
        squared_errors.append(torch.stack([(s - batch.next_obs).square().mean(1) for s in (s1, s2)]))
    return delta_q, torch.stack(squared_errors), q1


@torch.no_grad()
def soft_update(target_params, online_params, tau: float) -> None:
    """Polyak averaging of the targets, θ' ← θ' + τ(θ − θ'), as one foreach kernel over all parameters."""
    torch._foreach_lerp_(target_params, online_params, tau)


def priorities(delta_q, squared_errors, xi, replay: str, per_priority: str = "abs"):
    """Raw priority sigma_i per sampled transition, averaged over the twin critics.
    PER: |delta_Q| (Schaul et al.) or delta_Q^2, Eq. (10)'s TD part alone. MaPER, Eq. (10): sum_k xi_k * squared
    error of component k."""
    if replay == "per":
        return (delta_q.abs() if per_priority == "abs" else squared_errors[0]).mean(0)
    return (xi[:, None] * squared_errors.mean(1)).sum(0)


@dataclass
class Agent:
    """SAC's learning parts in MBPO: what one gradient step reads and changes (the checkpoints save them by these
    names)."""
    actor: Actor
    qf1: MaCN
    qf2: MaCN
    qf1_target: MaCN
    qf2_target: MaCN
    log_alpha: torch.Tensor  # log of the entropy temperature alpha
    q_optimizer: torch.optim.Optimizer  # both critics
    actor_optimizer: torch.optim.Optimizer
    alpha_optimizer: torch.optim.Optimizer
    target_entropy: float

    def modules(self) -> dict:
        """The networks and optimizers by name."""
        return {name: part for name, part in vars(self).items() if isinstance(part, (nn.Module, torch.optim.Optimizer))}


def make_agent(obs_dim: int, action_space: gym.spaces.Box, args: Args, device) -> Agent:
    """SAC's networks (the twin MaCNs and their targets, the actor), the temperature and their optimizers, built in this
    order (the seed's draws depend on it)."""
    action_dim = int(np.prod(action_space.shape))
    heads = dict(reward_head=args.model_heads in ("both", "reward"),
                 transition_head=args.model_heads in ("both", "transition"))
    actor = Actor(obs_dim, action_space, args.hidden_sizes).to(device)
    qf1 = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf2 = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf1_target = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf2_target = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    log_alpha = torch.tensor(np.log(args.alpha), dtype=torch.float32, device=device, requires_grad=True)
    # fused Adam: the same update, one kernel over all parameters (CPU and CUDA)
    return Agent(actor, qf1, qf2, qf1_target, qf2_target, log_alpha,
                 q_optimizer=torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], args.learning_rate, fused=True),
                 actor_optimizer=torch.optim.Adam(actor.parameters(), lr=args.learning_rate, fused=True),
                 alpha_optimizer=torch.optim.Adam([log_alpha], lr=args.learning_rate, fused=True),
                 target_entropy=-float(action_dim) if args.target_entropy is None else args.target_entropy)


def optimizer_step(optimizer, loss) -> None:
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


ERROR_TAGS = {"q": "losses/td_error", "r": "losses/reward_error", "t": "losses/transition_error"}


def update(agent: Agent, batch, xi, rb, pool, n_real: int, loss_weights, args) -> dict:
    """One SAC gradient step with MaCN and MaPER on a batch mixed from the real pool `rb` (its first n_real rows) and
    the model `pool` (Algorithm 1, lines 7-9, as Appendix B puts them into MBPO); `xi` the loss weights of Eq. (5).
    Returns the step's statistics, 0-d tensors on the device."""
    qf1, qf2, actor, w = agent.qf1, agent.qf2, agent.actor, batch.weights
    alpha = agent.log_alpha.exp().detach()
    # the critics: the errors of Q, R and T (Eq. (4)), L_k = sum over the twins of E[w * err_k^2], and Eq. (5)
    delta_q, squared_errors, q_values = critic_errors(qf1, qf2, agent.qf1_target, agent.qf2_target, actor, alpha,
                                                      batch, args.gamma, args.td_reward)
    component_losses = (w * squared_errors).mean(2).sum(1)
    qf_loss = (xi * component_losses).sum()  # Eq. (5)
    optimizer_step(agent.q_optimizer, qf_loss)

    # the actor and the temperature, importance-weighted too (Algorithm 1, line 8)
    qf1.requires_grad_(False)  # the actor's loss needs no gradients of the critics' weights
    qf2.requires_grad_(False)
    pi, log_pi = actor.get_action(batch.obs)
    actor_loss = (w * (alpha * log_pi - torch.min(qf1(batch.obs, pi)[0], qf2(batch.obs, pi)[0]))).mean()
    optimizer_step(agent.actor_optimizer, actor_loss)
    qf1.requires_grad_(True)
    qf2.requires_grad_(True)
    stats = {"losses/qf_loss": qf_loss, "losses/actor_loss": actor_loss}
    if args.autotune:
        alpha_loss = (w * (-agent.log_alpha.exp() * (log_pi.detach() + agent.target_entropy))).mean()
        optimizer_step(agent.alpha_optimizer, alpha_loss)
        stats["losses/alpha_loss"] = alpha_loss

    with torch.no_grad():
        soft_update([*agent.qf1_target.parameters(), *agent.qf2_target.parameters()],
                    [*qf1.parameters(), *qf2.parameters()], args.tau)
        if args.replay != "uniform":  # Algorithm 1, line 9: the new priorities, Eq. (10), each pool its own slots
            sigma = priorities(delta_q, squared_errors, xi, args.replay, args.per_priority).cpu().numpy()
            if n_real:
                rb.update_priorities(batch.indices[:n_real], sigma[:n_real])
            if n_real < len(sigma):
                pool.update_priorities(batch.indices[n_real:], sigma[n_real:])
        loss_weights.add(component_losses)  # MaPER's loss weights (Sec. 2.2): this step's losses into the window
        stats.update({"losses/alpha": agent.log_alpha.exp(), "charts/q_estimate": q_values.mean()})
        # unweighted, averaged over the twins: Figure 1(b)'s curves
        stats.update(zip([ERROR_TAGS[c] for c in qf1.components], squared_errors.mean((1, 2))))
        if args.replay != "uniform":
            stats["charts/is_weight_mean"] = w.mean()
    return stats


def evaluate(actor, qf1, qf2, env, episodes: int, seed: int, device, gamma: float) -> dict:
    """`episodes` episodes of SAC's deterministic policy tanh(mu(s)), and the critics' estimate min(Q1, Q2) at each
    start (common/evaluation.py)."""
    q_value = lambda s, a: torch.min(qf1(s, a)[0], qf2(s, a)[0])  # noqa: E731
    return evaluate_policy(actor.mean_action, q_value, env, episodes, seed, device, gamma)


if __name__ == "__main__":
    args = resolve_defaults(tyro.cli(Args))
    check_args(args)
    check_env(args.env_id)
    resumed, run_name, checkpoint_path, checkpointing = checkpoint.resolve_run(args, "maper_mbpo.py")
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    terminal_fn = TERMINATION[SUPPORTED[args.env_id]]

    env = make_env(args.env_id)()
    env.action_space.seed(args.seed)
    eval_env = make_env(args.env_id, "rgb_array" if args.capture_video else None)()
    if args.capture_video:  # the first episode of every evaluation, tried before anything is written
        eval_env = record_video(eval_env, args.env_id, f"videos/{run_name}", args.eval_episodes, args.seed,
                                "maper_mbpo.py")
    obs_shape, action_shape = env.observation_space.shape, env.action_space.shape
    obs_dim, action_dim = int(np.prod(obs_shape)), int(np.prod(action_shape))

    agent = make_agent(obs_dim, env.action_space, args, device)
    actor, qf1, qf2 = agent.actor, agent.qf1, agent.qf2  # for acting, rollouts and evaluating

    model = Ensemble(obs_dim, action_dim, args.model_hidden_sizes, args.ensemble_size).to(device)
    model_optimizer = torch.optim.Adam(model.parameters(), lr=args.model_learning_rate)
    model_rng = np.random.default_rng(args.seed)
    rollout_gen = torch.Generator().manual_seed(args.seed)  # start states of the rollouts
    elites = torch.arange(args.num_elites, device=device)

    # both pools are prioritised with the same scheme, each in its own sum tree (Appendix B)
    prioritized = dict(prioritized=args.replay != "uniform", alpha=args.per_alpha, eps=args.per_eps,
                       is_weight_norm=args.is_weight_norm)
    rb = ReplayBuffer(args.buffer_size, obs_shape, action_shape, device, seed=args.seed, **prioritized)
    h = resumed["horizon"] if resumed else horizon(args.rollout_schedule, 0)
    pool = ReplayBuffer(model_pool_capacity(args, h), obs_shape, action_shape, device, seed=args.seed + 1,
                        **prioritized)
    n_real = int(args.batch_size * args.real_ratio)
    n_model = args.batch_size - n_real
    components = qf1.components  # the loss weights' components, in the order of `squared`: q, then r and t when on
    loss_weights = DynamicLossWeights(len(components), args.dwa_temperature, args.loss_weighting == "dynamic")
    xi = torch.ones(len(components), device=device)
    window = WindowSums()  # the logged statistics, summed on the device over each update window and read once a window
    seconds = dict(model_training=0.0, rollouts=0.0, sac_updates=0.0)  # per epoch, logged under time/
    epoch_updates = 0
    modules = dict(agent.modules(), model=model, model_optimizer=model_optimizer)

    # what every checkpoint holds besides the loop's state (common/checkpoint.py), the pools and random generators
    # looked up when used (the model pool is replaced as the horizon grows; seeding an env replaces its generator)
    parts = checkpoint.RunParts(
        "maper_mbpo.py", args, run_name, device, path=checkpoint_path, modules=modules, loss_weights=loss_weights,
        save_buffers=args.save_buffer,
        buffers=lambda: dict(real_pool=(rb, "real pool"), model_pool=(pool, "model pool")),
        generators=lambda: dict(real_pool=rb.rng, real_pool_indices=rb.index_rng, model_pool=pool.rng,
                                model_pool_indices=pool.index_rng, model=model_rng,
                                action_space=env.action_space.np_random, env=env.np_random))

    next_eval = args.eval_frequency if args.eval_frequency > 0 else None
    start_step, last_eval_step = 0, None
    # learning begins after env step `first_update_after`: --learning-starts (which also ends the random actions), or,
    # resumed without the pools, that many steps after the checkpoint (refilled by the policy)
    first_update_after = args.learning_starts
    if resumed:  # everything the loop depends on, as it was after env step `start_step`
        xi, window.sums = parts.restore(resumed)
        with torch.no_grad():
            agent.log_alpha.copy_(resumed["log_alpha"])
        elites = resumed["elites"].to(device)
        rollout_gen.set_state(resumed["rollout_gen"])
        start_step, last_eval_step = resumed["global_step"], resumed["last_eval_step"]
        seconds, epoch_updates = resumed["seconds"], resumed["epoch_updates"]
        next_eval = (start_step // args.eval_frequency + 1) * args.eval_frequency if next_eval else None
        if resumed["real_pool"] is None:  # empty pools: collect as many real steps as at the start, with the policy
            first_update_after = start_step + args.learning_starts

    # β rises to 1 over the run that was started: a resume with another --total-timesteps keeps its schedule
    beta_horizon = resumed.get("beta_horizon", resumed["args"]["total_timesteps"]) if resumed else args.total_timesteps

    def save_checkpoint(global_step: int, path: str = checkpoint_path):
        """Everything the loop needs to go on after env step `global_step` (docs/usage.md: Checkpoints)."""
        parts.save(path, global_step, last_eval_step=last_eval_step, horizon=h, elites=elites.cpu(),
                   seconds=dict(seconds), epoch_updates=epoch_updates, log_alpha=agent.log_alpha.detach().cpu(),
                   xi=xi.cpu(), window_stats=window.sums, beta_horizon=beta_horizon,
                   rollout_gen=rollout_gen.get_state())

    # TensorBoard (and W&B with --track); a resumed run drops whatever its earlier run logged after the checkpoint
    writer = open_writer(args, run_name, purge_step=start_step + 1 if resumed else None)

    start_time, sps_since = time.time(), None  # sps_since: (time, env step) before the first learning step
    if resumed:  # a fresh episode, its start drawn from the saved random states, then those restored again
        obs, _ = checkpoint.reset_as_saved(env.reset, resumed["rng"], parts.generators)  # docs/usage.md: Checkpoints
    else:
        obs, _ = env.reset(seed=args.seed)
    progress = tqdm(total=args.total_timesteps, initial=start_step, unit="step", mininterval=2.0, disable=None)
    print_evaluations = (start_time, start_step) if progress.disable else None  # no terminal: a line per evaluation
    global_step = start_step
    # the run's lifecycle (common/checkpoint.py): stop signals, periodic checkpoints, the state at an error, the final
    # checkpoint, the logs and envs closed at the end; the loop holds the algorithm
    with checkpoint.Lifecycle("maper_mbpo.py", save_checkpoint, checkpoint_path, checkpointing=checkpointing,
                              frequency=args.checkpoint_frequency, start=start_step, end=args.total_timesteps,
                              close=(writer.close, env.close, eval_env.close)) as run:
        for global_step in range(start_step + 1, args.total_timesteps + 1):
            epoch = (global_step - 1) // args.steps_per_epoch
            learning = global_step > first_update_after
            if learning and sps_since is None:  # the first learning step (of this process: a resumed run too)
                sps_since = (time.time(), global_step - 1)
            if learning and (global_step - first_update_after - 1) % args.model_train_frequency == 0:
                # retrain the model on all real data, then a batch of branched rollouts from real states
                t0 = time.time()
                n = len(rb)
                inputs = torch.cat([rb.obs[:n], rb.actions[:n]], 1)
                targets = torch.cat([rb.rewards[:n, None], rb.next_obs[:n] - rb.obs[:n]], 1)
                elites, train_nll, holdout_mse, model_epochs = train_model(model, model_optimizer, inputs, targets,
                                                                           args, model_rng)
                t1 = time.time()
                if horizon(args.rollout_schedule, epoch) != h:
                    h = horizon(args.rollout_schedule, epoch)
                    pool = resized(pool, model_pool_capacity(args, h))
                rollout(model, elites, actor, rb, pool, args.rollouts_per_step * args.model_train_frequency, h,
                        terminal_fn, rollout_gen)
                if device.type == "cuda":  # the rollouts' kernels done before their time is read
                    torch.cuda.synchronize(device)
                seconds["model_training"] += t1 - t0
                seconds["rollouts"] += time.time() - t1
                writer.add_scalar("losses/model_train_loss", train_nll, global_step)
                writer.add_scalar("losses/model_holdout_loss", holdout_mse, global_step)
                writer.add_scalar("charts/model_epochs", model_epochs, global_step)
                writer.add_scalar("charts/rollout_horizon", h, global_step)
                writer.add_scalar("charts/model_pool_size", len(pool), global_step)

            if global_step > args.learning_starts:  # random actions before, the policy after
                with torch.no_grad():
                    action, _ = actor.get_action(torch.as_tensor(obs, dtype=torch.float32, device=device)[None])
                action = action[0].cpu().numpy()
            else:
                action = env.action_space.sample()
            next_obs, reward, terminated, truncated, info = env.step(action)
            # store s_{t+1} (the true last observation also at a truncation, which bootstraps) and
            # `terminated`; the next stored transition starts from the reset observation
            rb.add(obs[None], next_obs[None], action[None], [reward], [terminated])
            if terminated or truncated:
                writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)
                writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)
                progress.set_postfix(episodic_return=f"{float(info['episode']['r']):.1f}", refresh=False)
                obs, _ = env.reset()
            else:
                obs = next_obs

            # Algorithm 1, lines 6-10: once learning has started, --updates-per-step SAC updates every env step
            updates = args.updates_per_step if learning else 0
            t0 = time.time()
            beta = args.per_beta + (1.0 - args.per_beta) * min(1.0, global_step / beta_horizon)
            for _ in range(updates):
                batch = mixed_batch(rb, pool, n_real, n_model, beta)  # Algorithm 1, lines 6-7, per pool
                window.add(update(agent, batch, xi, rb, pool, n_real, loss_weights, args))
                epoch_updates += 1

                if loss_weights.steps == args.loss_window:  # an update window's end: new loss weights xi (Sec. 2.2)
                    xi_values = loss_weights.end_window()
                    xi = torch.as_tensor(xi_values, dtype=torch.float32, device=device)
                    means = window.means(args.loss_window)  # waits for the device: the timing below is true
                    sps = (global_step - sps_since[1]) / max(time.time() - sps_since[0], 1e-9)
                    xi_tags = {f"charts/xi_{c}": value for c, value in zip(components, xi_values)}
                    log_window(writer, global_step, means, {**xi_tags, "charts/beta": beta, "charts/SPS": sps})
            if updates and device.type == "cuda":  # the updates' kernels done before their time is read (once a step)
                torch.cuda.synchronize(device)
            seconds["sac_updates"] += time.time() - t0 if updates else 0.0

            if global_step % args.steps_per_epoch == 0 or global_step == args.total_timesteps:
                for name, value in seconds.items():  # wall-clock of this epoch's parts
                    writer.add_scalar(f"time/{name}_s", value, global_step)
                if epoch_updates:  # SAC updates alone, sampling and priority updates included
                    gps = epoch_updates / seconds["sac_updates"]
                    writer.add_scalar("charts/gradient_steps_per_second", gps, global_step)
                seconds, epoch_updates = dict.fromkeys(seconds, 0.0), 0
            if args.eval_episodes > 0 and next_eval is not None and global_step >= next_eval:
                evaluation = evaluate(actor, qf1, qf2, eval_env, args.eval_episodes, args.seed + 10_000, device,
                                      args.gamma)
                log_evaluation(writer, evaluation, global_step, print_evaluations)
                next_eval, last_eval_step = next_eval + args.eval_frequency, global_step
            progress.update(1)
            run.save_if_due(global_step)
            if run.stop:
                break
        progress.close()
        if args.eval_episodes > 0 and last_eval_step != args.total_timesteps and not run.stop:  # the final policy
            evaluation = evaluate(actor, qf1, qf2, eval_env, args.eval_episodes, args.seed + 10_000, device,
                                  args.gamma)
            log_evaluation(writer, evaluation, args.total_timesteps, print_evaluations)
            last_eval_step = args.total_timesteps
    print(f"done: {args.total_timesteps} steps in {time.time() - start_time:.0f} s, runs/{run_name}", file=sys.stderr)
