# Data-efficient Rainbow (van Hasselt et al. 2019) with a Model-augmented Critic Network (MaCN) and
# Model-augmented Prioritized Experience Replay (MaPER), Oh et al., ICLR 2022, on Atari. Equation
# numbers refer to the MaPER paper; Table B.1 gives the defaults; the decisions it leaves open are in
# docs/decisions.md. Run: python maper_rainbow.py --env-id ALE/Pong-v5
# Read top to bottom: flags, the Atari env and the frame replay, the network and MaPER's losses, the gradient step
# (`update`), then the training loop; the run's plumbing (checkpoints, stop signals, logs) is in common/'s run layer
# (common/__init__.py).
import signal
import sys

if __name__ == "__main__":  # Ctrl-C during the imports (seconds) or start-up: one line, not their traceback
    signal.signal(signal.SIGINT,
                  lambda *_: sys.exit("maper_rainbow.py: interrupted by Ctrl-C outside the training loop"))
import math
import os
import random
import time
from dataclasses import asdict, dataclass
from typing import Literal, NamedTuple, Optional

import ale_py
import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from tqdm import tqdm

from common import DynamicLossWeights, InvalidPriorities, SumTree, checkpoint, importance_weights
from common.buffer import host_copy
from common.evaluation import record_video
from common.logs import WindowSums, log_window, open_writer

gym.register_envs(ale_py)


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
    """write a checkpoint (both networks, the optimizer, the loss weights, the counters, the random states) to
    runs/{run_name}/{exp_name}.pt at the end"""
    checkpoint_frequency: int = 0
    """agent steps between checkpoints to runs/{run_name}/{exp_name}.pt, each replacing the last (0: none). With
    checkpoints on (this or --save-model) one is also written at the end, after an error and on SIGTERM/SIGINT"""
    save_buffer: bool = False
    """put the frame replay into the checkpoints too (7 kB per stored step: 0.7 GB at Atari 100k), so that a
    resumed run goes on exactly; without it a resumed run refills the replay before learning again"""
    resume: Optional[str] = None
    """continue the run saved in this checkpoint, in its own run folder; give the run's flags again
    (only run-control flags such as --total-timesteps or --eval-frequency may change)"""

    # Algorithm: data-efficient Rainbow with the paper's Table B.1 settings, on the Atari 100k protocol
    env_id: str = "ALE/Pong-v5"
    """an Atari game: ALE/<Game>-v5 or <Game>NoFrameskip-v4 (run with no sticky actions and 30 no-op starts either
    way)"""
    total_timesteps: int = 100_000
    """agent steps (4 frames each): 100,000 is Atari 100k"""
    buffer_size: int = 1_000_000
    """replay capacity in steps; each 84x84 frame is stored once (about 7 KB a step)"""
    gamma: float = 0.99
    """discount factor"""
    batch_size: int = 32
    """transitions per gradient step"""
    learning_starts: int = 1_600
    """agent steps of uniformly random actions before learning starts (DER's 1,600; the paper's Table B.1
    says 5,000 for its 2M-step runs: see docs/decisions.md)"""
    learning_rate: float = 1e-4
    """Adam learning rate"""
    adam_eps: float = 1.5e-4
    """Adam epsilon"""
    max_grad_norm: float = 10.0
    """gradient-norm clipping"""
    train_frequency: int = 1
    """agent steps between gradient steps (the replay period)"""
    target_network_frequency: int = 2_000
    """gradient steps between hard copies of the online network into the target network"""
    n_step: int = 20
    """length of the multi-step return"""
    num_atoms: int = 51
    """atoms of the return distribution (C51)"""
    v_min: float = -10.0
    """lowest atom"""
    v_max: float = 10.0
    """highest atom"""
    noisy_std: float = 0.1
    """initial noise scale sigma_0 of the noisy linear layers"""
    hidden_size: int = 256
    """hidden units of the dueling heads"""
    model_hidden_size: int = 64
    """hidden units of MaCN's model head (reward and transition outputs); small, so that MaCN costs little"""
    model_head: Literal["mlp", "linear"] = "mlp"
    """MaCN's model head: mlp (one hidden layer on the feature and the one-hot action, docs/decisions.md) or linear (one
    linear map of the feature alone, not of the action: the paper's own Rainbow code)"""

    # MaCN and MaPER (Sec. 2.2 of the paper; docs/decisions.md for the choices it leaves open)
    replay: Literal["uniform", "per", "maper"] = "maper"
    """uniform (the paper's RANDOM), per (priority = the C51 cross-entropy), maper (priority Eq. (10))"""
    model_heads: Literal["both", "reward", "transition", "none"] = "both"
    """MaCN's model heads; `none` is DER's original network"""
    loss_weighting: Literal["dynamic", "fixed"] = "dynamic"
    """dynamic loss weights xi (magnitude scales and DWA) or all xi = 1"""
    reward_error: Literal["sample", "paper"] = "sample"
    """MaCN's reward error: per sample, delta_R^2 = (R_hat_i - G_i)^2 (Eq. (10), docs/decisions.md), or as the
    paper's own Rainbow code computes it, 1/2 sum_j (R_hat_i - G_j)^2 over the batch (its (B, 1) prediction minus
    the (B,) returns broadcasts: the head learns the batch's mean return; docs/decisions.md). `paper` is for
    comparisons with that code only"""
    td_reward: Literal["model", "real"] = "real"
    """n-step return in the TD target: the real one (the paper's choice for Rainbow) or MaCN's prediction (detached)"""
    per_alpha: float = 0.5
    """priority exponent alpha, Eq. (8)"""
    per_beta: float = 0.4
    """initial importance-sampling exponent beta, Eq. (9), raised linearly to 1 over the run"""
    per_eps: float = 1e-6
    """added to every raw priority: p = (sigma + eps)^alpha"""
    is_weight_norm: Literal["batch", "buffer"] = "batch"
    """importance weights, Eq. (9), divided by the batch's largest (DER's rule) or the whole buffer's"""
    dwa_temperature: float = 50.0
    """temperature T of the dynamic weight averaging"""
    loss_window: int = 64
    """gradient steps per update window of the dynamic loss weights"""
    loss_scale_cap: bool = True
    """cap each model loss's magnitude scale so that its gradient on the CNN is no larger than the C51 loss's
    (docs/decisions.md: on sparse games the window-0 scales let the reward loss swamp the C51 loss);
    --no-loss-scale-cap: the SAC/TD3 rule"""

    # Evaluation
    eval_frequency: int = 0
    """agent steps between evaluations with the noise off (0: only at the end, as Atari 100k does)"""
    eval_episodes: int = 10
    """episodes per evaluation, scored on the game's real score (0: no evaluation)"""
    eval_epsilon: float = 0.001
    """evaluation acts greedily in the noise-free network, but at random with this probability (DER's protocol)"""
    eval_max_steps: int = 0
    """agent steps after which an evaluation episode is cut and scored as it stands (0: the game's own cap of
    108,000 frames = 27,000 steps); set e.g. 2000 to bound the evaluation of a quick run"""


HISTORY = 4  # frames per state
FEATURES = 64 * 3 * 3  # DER's CNN feature size on 84x84 inputs


def fail(message: str):
    """Stop at start-up with a clear message and exit code 1: nothing has been run or written."""
    raise SystemExit(f"maper_rainbow.py: error: {message}")


def check_args(args: Args):
    not_finite = [name for name, value in asdict(args).items() if isinstance(value, float) and not math.isfinite(value)]
    if not_finite:  # tyro reads "inf" and "nan" as floats; no flag of this script means anything by them
        fail(f"--{not_finite[0].replace('_', '-')} must be a finite number")
    if min(args.total_timesteps, args.buffer_size, args.batch_size, args.train_frequency, args.n_step,
           args.target_network_frequency, args.loss_window, args.hidden_size, args.model_hidden_size) < 1:
        fail("--total-timesteps, --buffer-size, --batch-size, --train-frequency, --n-step, "
             "--target-network-frequency, --loss-window, --hidden-size and --model-hidden-size must all be positive")
    if args.buffer_size < args.n_step + HISTORY + 2:
        fail(f"--buffer-size {args.buffer_size} cannot hold one {args.n_step}-step transition and its frames")
    if args.total_timesteps // args.train_frequency * args.train_frequency <= args.learning_starts:
        fail(f"no gradient step would run: --learning-starts {args.learning_starts} leaves no multiple of "
             f"--train-frequency {args.train_frequency} before --total-timesteps {args.total_timesteps}")
    if args.learning_starts < args.n_step + 1:
        fail(f"--learning-starts {args.learning_starts} must exceed --n-step {args.n_step}: "
             "the first sample needs a finished n-step window")
    if args.num_atoms < 2 or args.v_min >= args.v_max:
        fail("need --num-atoms >= 2 and --v-min < --v-max")
    if not (0 <= args.gamma <= 1 and args.learning_rate > 0 and args.adam_eps > 0 and args.max_grad_norm > 0):
        fail("need 0 <= --gamma <= 1 and positive --learning-rate, --adam-eps and --max-grad-norm")
    if args.checkpoint_frequency < 0:
        fail(f"--checkpoint-frequency must be >= 0 (0: no periodic checkpoints), got {args.checkpoint_frequency}")
    if args.save_buffer and not (args.save_model or args.checkpoint_frequency):
        fail("--save-buffer needs checkpoints: add --save-model or --checkpoint-frequency N")
    if args.noisy_std < 0:
        fail("--noisy-std must be >= 0")
    if args.per_alpha < 0:
        fail(f"--per-alpha must be >= 0 (0 is uniform sampling), got {args.per_alpha}")
    if not 0 <= args.per_beta <= 1:
        fail(f"--per-beta must lie in [0, 1], got {args.per_beta}")
    if args.per_eps <= 0 or args.dwa_temperature <= 0:
        fail("--per-eps and --dwa-temperature must be positive")
    if args.replay == "maper" and args.model_heads == "none":
        fail("--replay maper needs at least one model head: use --model-heads both|reward|transition, "
             "or --replay uniform|per for DER's original network")
    if args.reward_error == "paper" and args.model_heads in ("none", "transition"):
        fail("--reward-error paper needs the reward head: --model-heads both|reward")
    if args.td_reward == "model" and args.model_heads in ("none", "transition"):
        fail("--td-reward model needs the reward head: --model-heads both|reward")
    if args.eval_frequency < 0 or args.eval_episodes < 0 or args.eval_max_steps < 0:
        fail("--eval-frequency, --eval-episodes and --eval-max-steps must be >= 0")
    if not 0 <= args.eval_epsilon <= 1:
        fail(f"--eval-epsilon must lie in [0, 1], got {args.eval_epsilon}")


def check_env(env_id: str):
    """Refuse anything but an Atari game on the Atari 100k protocol, before anything runs."""
    if not (env_id.startswith("ALE/") or env_id.endswith("NoFrameskip-v4")):
        game = env_id.split("-v")[0]
        hint = "continuous-control envs are for maper_sac.py, maper_td3.py and maper_mbpo.py"
        if f"{game}NoFrameskip-v4" in gym.registry:  # e.g. Pong-v4: a random frame skip and sticky actions
            hint = f"use ALE/{game}-v5 or {game}NoFrameskip-v4"
        fail(f"{env_id} is not an Atari game id that maper_rainbow.py takes (ALE/<Game>-v5 or "
             f"<Game>NoFrameskip-v4); {hint}")
    try:
        gym.spec(env_id)
    except gym.error.Error as e:
        fail(f"unknown Atari id {env_id!r} ({e}); e.g. ALE/Pong-v5, ALE/RoadRunner-v5, BreakoutNoFrameskip-v4")


def make_env(env_id: str, render_mode: Optional[str] = None):
    """The Atari 100k protocol: no sticky actions, the minimal action set, 30 no-op starts, frame skip
    4 with max-pooling of the last two frames, 84x84 grey, at most 108,000 frames per episode.
    Rewards and episode ends stay the game's: clipping and life-loss terminals are for learning only
    and happen in the training loop; RecordEpisodeStatistics therefore sees the real score."""
    env = gym.make(env_id, frameskip=1, repeat_action_probability=0.0, full_action_space=False,
                   max_num_frames_per_episode=108_000, render_mode=render_mode)
    env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84, terminal_on_life_loss=False,
                                          grayscale_obs=True, scale_obs=False)
    return gym.wrappers.RecordEpisodeStatistics(env)


class NStepBatch(NamedTuple):
    obs: torch.Tensor  # (B, HISTORY, 84, 84) uint8
    actions: torch.Tensor  # (B,)
    returns: torch.Tensor  # (B,) n-step returns of clipped rewards
    discounts: torch.Tensor  # (B,) gamma^m, 0 where the window ended in a terminal
    next_obs: torch.Tensor  # the bootstrap states s_{t+m}
    weights: torch.Tensor  # (B,) importance weights, Eq. (9); all 1 for uniform replay
    slots: np.ndarray  # (B,) for update_priorities


class FrameReplay:
    """Prioritised (or uniform) replay of n-step transitions that stores every 84x84 frame once.

    Slot t holds the newest frame of s_t, a_t, the clipped r_t, `terminal` (no bootstrap after this
    step: game over or a lost life) and `end` (the episode ends here; slot t+1 then holds its final
    frame, which starts no transition). A state is rebuilt from the HISTORY frames up to its slot,
    with zeros before the start of its episode (as the agent saw it). The n-step window of slot t
    runs until n steps or its first terminal/end: G = sum_k gamma^k r_{t+k}, and the bootstrap state is
    the slot after it, with discount gamma^m (0 after a terminal). A slot is sampleable (priority > 0
    in the sum tree) only once its window is complete, so no transition crosses an episode boundary
    and none at an episode's end is dropped; overwriting a slot empties it and the HISTORY - 1 slots
    after it, whose states have lost a frame. Uniform replay uses the same tree with priority 1."""

    def __init__(self, capacity: int, n_step: int, gamma: float, device, prioritized: bool, alpha: float = 0.5,
                 eps: float = 1e-6, seed: Optional[int] = None, is_weight_norm: str = "batch"):
        self.capacity, self.n_step, self.gamma, self.device = capacity, n_step, gamma, device
        self.prioritized, self.alpha, self.eps, self.is_weight_norm = prioritized, alpha, eps, is_weight_norm
        # CPU: its pages fill as they are used; GPU: all at once
        self.frames = torch.empty((capacity, 84, 84), dtype=torch.uint8, device=device)
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminals = np.zeros(capacity, bool)
        self.ends = np.zeros(capacity, bool)
        self.step_in_episode = np.zeros(capacity, np.int64)  # frames of the same episode before this one
        self.tree = SumTree(capacity)
        self.max_sigma = 1.0
        self.rng = np.random.default_rng(seed)
        self.pos, self.episode_step, self.size = 0, 0, 0  # next slot, frames of the open episode, slots written

    def bytes_per_slot(self) -> float:
        arrays = (self.actions, self.rewards, self.terminals, self.ends, self.step_in_episode)
        tree = (self.tree.sums.nbytes + self.tree.mins.nbytes) / self.capacity
        return self.frames[0].numel() * self.frames.element_size() + sum(a.itemsize for a in arrays) + tree

    def _write(self, frame, action: int, reward: float, terminal: bool, end: bool):
        p = self.pos
        self.frames[p] = torch.as_tensor(frame, device=self.device)
        self.actions[p], self.rewards[p], self.terminals[p], self.ends[p] = action, reward, terminal, end
        self.step_in_episode[p] = self.episode_step
        # the old transition at p, and the old states that used its frame, are gone
        self.tree.update((p + np.arange(HISTORY)) % self.capacity, np.zeros(HISTORY))
        self.pos = (p + 1) % self.capacity
        self.episode_step += 1
        self.size = min(self.size + 1, self.capacity)
        return p

    def _complete(self, slots: np.ndarray):
        """These slots' windows are complete: they enter the tree with the largest priority so far."""
        if len(slots):
            priority = self.max_sigma**self.alpha if self.prioritized else 1.0
            self.tree.update(slots % self.capacity, np.full(len(slots), priority))

    def add(self, frame, action: int, reward: float, terminal: bool, end: bool, final_frame=None):
        """One agent step from state s_t (whose newest frame is `frame`); at an episode end also the
        final frame of s_{t+1}."""
        p = self._write(frame, action, reward, terminal, end)
        if self.step_in_episode[p] >= self.n_step:  # s_t is the bootstrap state of slot t - n
            self._complete(np.array([p - self.n_step]))
        if end:
            if final_frame is None:
                raise ValueError("an episode end needs the final frame, the bootstrap state of a truncated episode")
            self._write(final_frame, 0, 0.0, False, False)
            pending = min(self.n_step, self.step_in_episode[p] + 1)  # slots p - pending + 1 .. p
            self._complete(p - np.arange(pending))
            self.episode_step = 0

    ARRAYS = ("actions", "rewards", "terminals", "ends", "step_in_episode")

    def state_dict(self) -> dict:
        """The written slots, their priorities (the tree's filled leaves) and the positions, as CPU tensors (for a
        checkpoint). The frames are copied: a view would make torch.save write the whole storage (7 GB for 1e6)."""
        n = self.size
        return dict(capacity=self.capacity, pos=self.pos, size=n, episode_step=self.episode_step,
                    max_sigma=self.max_sigma, frames=host_copy(self.frames[:n]),
                    leaves=torch.from_numpy(self.tree.leaves(n)),
                    **{name: torch.from_numpy(getattr(self, name)[:n].copy()) for name in self.ARRAYS})

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"a replay of capacity {state['capacity']} cannot be loaded into one of {self.capacity}")
        n = state["size"]
        self.frames[:n] = state["frames"].to(self.device)
        for name in self.ARRAYS:
            getattr(self, name)[:n] = state[name].numpy()
        if "leaves" in state:
            self.tree.load_leaves(state["leaves"].numpy())
        else:  # an older checkpoint: the whole trees
            self.tree.sums[:], self.tree.mins[:] = state["sums"].numpy(), state["mins"].numpy()
        self.pos, self.size = state["pos"], n
        self.episode_step, self.max_sigma = state["episode_step"], state["max_sigma"]

    def start_new_episode(self) -> None:
        """The open episode is cut without its last frame (after a resume): its last n transitions, whose
        windows are incomplete, never become sampleable, and the next frame starts a new episode."""
        self.episode_step = 0

    def states(self, slots: np.ndarray) -> torch.Tensor:
        """The stacked states (B, HISTORY, 84, 84) at these slots, zeros before their episode's start."""
        back = np.arange(HISTORY - 1, -1, -1)  # oldest frame first
        index = torch.from_numpy(((slots[:, None] - back) % self.capacity).reshape(-1)).to(self.device)
        frames = self.frames.index_select(0, index).view(len(slots), HISTORY, 84, 84)
        inside = back[None] <= self.step_in_episode[slots][:, None]
        if inside.all():  # most batches: no state reaches back before its episode's start
            return frames
        return frames * torch.from_numpy(inside).to(self.device)[:, :, None, None]

    def sample(self, batch_size: int, beta: float):
        """Stratified proportional sampling (Eq. 8) over complete slots; returns states, actions,
        n-step returns, bootstrap discounts gamma^m (0 after a terminal), bootstrap states,
        importance weights (Eq. 9; ones for uniform replay) and the slots."""
        total = self.tree.total
        if total <= 0:
            raise ValueError("no complete n-step transition in the replay yet")
        points = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        slots = self.tree.find(np.minimum(points, np.nextafter(total, 0.0)))
        if self.prioritized:  # divided by the batch's or the buffer's largest weight
            weights = importance_weights(self.tree[slots], self.tree.min, beta, self.is_weight_norm)
        else:
            weights = np.ones(batch_size)
        weights = torch.as_tensor(weights, dtype=torch.float32, device=self.device)
        return NStepBatch(*self.transitions(slots), weights, slots)

    def transitions(self, slots: np.ndarray):
        """States, actions, n-step returns, discounts and bootstrap states of these slots."""
        batch_size = len(slots)
        window = (slots[:, None] + np.arange(self.n_step)) % self.capacity  # (B, n)
        stop = self.terminals[window] | self.ends[window]
        counted = (np.cumsum(stop, 1) - stop) == 0  # steps up to and including the first stop
        returns = (self.rewards[window] * self.gamma ** np.arange(self.n_step) * counted).sum(1)
        stopped, first = stop.any(1), stop.argmax(1)
        m = np.where(stopped, first + 1, self.n_step)
        no_bootstrap = stopped & self.terminals[window[np.arange(batch_size), first]]
        discounts = np.where(no_bootstrap, 0.0, self.gamma**m)
        f32 = dict(dtype=torch.float32, device=self.device)
        return (self.states(slots), torch.as_tensor(self.actions[slots], device=self.device),
                torch.as_tensor(returns, **f32), torch.as_tensor(discounts, **f32),
                self.states((slots + m) % self.capacity))

    def update_priorities(self, slots: np.ndarray, sigma) -> None:
        """Store p = (sigma + eps)^alpha for the sampled slots (Eqs. 7-8). No-op for uniform replay."""
        if not self.prioritized:
            return
        sigma = np.asarray(sigma.detach().cpu().numpy() if isinstance(sigma, torch.Tensor) else sigma, np.float64)
        bad = ~np.isfinite(sigma) | (sigma < 0)
        if bad.any():
            raise InvalidPriorities(f"refusing to store {int(bad.sum())} invalid priorities (NaN, inf or negative), "
                                    f"e.g. {sigma[bad][:3].tolist()}: the network has diverged; try a lower "
                                    "--learning-rate")
        raw = sigma + self.eps
        self.max_sigma = max(self.max_sigma, float(raw.max()))
        self.tree.update(slots, raw**self.alpha)


class NoisyLinear(nn.Module):
    """Linear layer with factorised Gaussian noise on its weights (Fortunato et al. 2018); in eval()
    mode it uses the mean weights only (noise off)."""

    def __init__(self, in_features: int, out_features: int, std_init: float):
        super().__init__()
        bound = in_features**-0.5
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), std_init * bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), std_init * bound))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.register_buffer("eps_weight", torch.zeros(out_features, in_features))  # outer(eps_out, eps_in)
        self.reset_noise()

    def reset_noise(self):
        f = lambda x: x.sign() * x.abs().sqrt()  # noqa: E731
        self.eps_in.copy_(f(torch.randn_like(self.eps_in)))
        self.eps_out.copy_(f(torch.randn_like(self.eps_out)))
        torch.outer(self.eps_out, self.eps_in, out=self.eps_weight)  # once per noise draw, not per forward

    def forward(self, x):
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        weight = torch.addcmul(self.weight_mu, self.weight_sigma, self.eps_weight)  # mu + sigma * eps, one pass
        return F.linear(x, weight, torch.addcmul(self.bias_mu, self.bias_sigma, self.eps_out))


def scale(obs: torch.Tensor) -> torch.Tensor:
    """uint8 frames to floats in [0, 1], the network's input, laid out channels-last (NHWC in memory; the
    same (B, C, H, W) tensor to every op): on CPU the first conv's backward runs ~5x faster so (MaCN)."""
    return obs.contiguous(memory_format=torch.channels_last).float().div_(255.0)


class MaCN(nn.Module):
    """DER's network with MaCN's model heads (Sec. 2.2): the CNN feature phi(s) feeds the dueling noisy
    C51 heads, and (phi(s), one-hot a) feeds one small head whose outputs are [R_hat, phi_hat(s_{t+n})]
    (only the heads that are on): the predicted n-step return and the predicted feature n steps on.
    With --model-head linear the head is one linear map of phi(s) alone, as in the paper's own code."""

    def __init__(self, num_actions: int, args: Args, reward_head: bool, transition_head: bool):
        super().__init__()
        self.num_actions, self.num_atoms = num_actions, args.num_atoms
        self.reward_head, self.transition_head = reward_head, transition_head
        self.components = ["q"] + ["r"] * reward_head + ["t"] * transition_head  # the errors losses() stacks
        self.features = nn.Sequential(nn.Conv2d(HISTORY, 32, 5, stride=5), nn.ReLU(), nn.Conv2d(32, 64, 5, stride=5),
                                      nn.ReLU(), nn.Flatten())
        self.features.to(memory_format=torch.channels_last)  # oneDNN's fast kernels; the same math (see `scale`)
        h, std = args.hidden_size, args.noisy_std
        self.value = nn.Sequential(NoisyLinear(FEATURES, h, std), nn.ReLU(), NoisyLinear(h, args.num_atoms, std))
        self.advantage = nn.Sequential(NoisyLinear(FEATURES, h, std), nn.ReLU(),
                                       NoisyLinear(h, num_actions * args.num_atoms, std))
        outputs = int(reward_head) + FEATURES * int(transition_head)
        mh, self.linear_model = args.model_hidden_size, args.model_head == "linear"
        if not outputs:
            self.model = None
        elif self.linear_model:  # the paper's code: R_hat and phi_hat linear in phi(s), the action not an input
            self.model = nn.Linear(FEATURES, outputs)
        else:
            self.model = nn.Sequential(nn.Linear(FEATURES + num_actions, mh), nn.ReLU(), nn.Linear(mh, outputs))

    def forward(self, obs):
        """Log-probabilities of the return distribution (B, A, atoms) and the feature phi(s) (B, 576).
        obs: uint8 frames (B, HISTORY, 84, 84), or the same already scaled by `scale`."""
        phi = self.features(obs if obs.is_floating_point() else scale(obs))
        value = self.value(phi).view(-1, 1, self.num_atoms)
        advantage = self.advantage(phi).view(-1, self.num_actions, self.num_atoms)
        return (value + advantage - advantage.mean(1, keepdim=True)).log_softmax(-1), phi

    def predict(self, phi, actions):
        """R_hat(s, a) (B,) or None and phi_hat(s_{t+n}) (B, 576) or None."""
        if self.model is None:
            return None, None
        inputs = phi if self.linear_model else torch.cat([phi, F.one_hot(actions, self.num_actions).float()], 1)
        out = self.model(inputs)
        r_hat = out[:, 0] if self.reward_head else None
        phi_hat = out[:, int(self.reward_head):] if self.transition_head else None
        return r_hat, phi_hat

    def reset_noise(self):
        for module in self.modules():
            if isinstance(module, NoisyLinear):
                module.reset_noise()


def project_distribution(returns, discounts, next_probs, support, v_min: float, v_max: float):
    """C51's projection (Bellemare et al. 2017) of G + discount * Z, Z ~ next_probs on `support` (the
    atoms from v_min to v_max, as floats: no read-back from the device), back onto `support`: each
    atom's mass is split between the two nearest atoms (all of it on one when it lands exactly), after
    clamping to [v_min, v_max]. returns, discounts (B,); next_probs (B, N)."""
    n = len(support)
    delta = (v_max - v_min) / (n - 1)
    tz = (returns[:, None] + discounts[:, None] * support[None]).clamp(v_min, v_max)
    b = (tz - v_min) / delta
    lower, upper = b.floor().long(), b.ceil().long()
    # b on an atom: lower == upper would give it no mass; move one of them by one atom
    # (arithmetic on the masks, not mask indexing: that would read the mask back from a GPU, every step)
    lower = lower - ((upper > 0) & (lower == upper)).long()
    upper = upper + ((lower < n - 1) & (lower == upper)).long()
    m = torch.zeros_like(next_probs)
    m.scatter_add_(1, lower, next_probs * (upper.float() - b))
    m.scatter_add_(1, upper, next_probs * (b - lower.float()))
    return m


def losses(q_network, target_network, batch, support, td_reward: str, v_min: float, v_max: float,
           reward_error: str = "sample"):
    """Per-sample errors on a batch: the components that are on, stacked (K, B) in the order Q, R, T:
    the C51 cross-entropy (Rainbow's TD error, the Q part of Eqs. 5 and 10), delta_R^2 with
    delta_R = R_hat(s, a) - G^(n) (reward_error "paper": 1/2 sum_j (R_hat_i - G_j)^2 over the batch, the
    paper's own code), and mean_dims((phi_hat - phi(s_{t+n}))^2) against the detached
    feature of the bootstrap state; and, for logging, the batch's mean Q(s, a) and the spread of the
    features, the variance over the batch of phi(s_{t+n}) averaged over the 576 dims (what the transition
    error is small against: a trunk whose features stop varying makes that error small too)."""
    obs, actions, returns, discounts = batch.obs, batch.actions, batch.returns, batch.discounts
    log_probs, phi = q_network(obs)
    rows = torch.arange(len(actions), device=actions.device)
    log_probs_a = log_probs[rows, actions]
    r_hat, phi_hat = q_network.predict(phi, actions)
    with torch.no_grad():
        next_obs = scale(batch.next_obs)  # once, for both networks
        next_log_probs, next_phi = q_network(next_obs)
        next_actions = (next_log_probs.exp() * support).sum(-1).argmax(1)  # double Q: the online net picks
        target_log_probs, _ = target_network(next_obs)
        next_probs = target_log_probs[rows, next_actions].exp()
        g = r_hat if td_reward == "model" else returns  # the paper keeps the real n-step return
        m = project_distribution(g, discounts, next_probs, support, v_min, v_max)
        spread = (next_phi - next_phi.mean(0)).square().sum(0).div(len(next_phi) - 1).mean()  # var(0): 10x slower
        stats = torch.stack([(log_probs_a.exp() * support).sum(-1).mean(), spread])
    errors = [-(m * log_probs_a).sum(-1)]
    if r_hat is not None:
        if reward_error == "sample":
            errors.append((r_hat - returns).square())
        else:  # the paper's code: (B, 1) - (B,) is a (B, B) matrix, summed over the batch's returns, halved
            errors.append(0.5 * (r_hat[:, None] - returns[None]).square().sum(1))
    if phi_hat is not None:
        errors.append((phi_hat - next_phi).square().mean(1))
    return torch.stack(errors), stats


def priorities(errors, xi, replay: str):
    """Raw priority sigma_i per sampled transition. PER: the cross-entropy (Rainbow's choice). MaPER,
    Eq. (10): sum_k xi_k * error of component k, the cross-entropy standing in for delta_Q^2."""
    if replay == "per":
        return errors[0]
    return (xi[:, None] * errors).sum(0)


@dataclass
class Agent:
    """Rainbow's learning parts: what one gradient step reads and changes (the checkpoints save them by these names)."""
    q_network: MaCN
    target_network: MaCN
    optimizer: torch.optim.Optimizer
    support: torch.Tensor  # C51's atoms z_1..z_N

    def modules(self) -> dict:
        """The networks and the optimizer by name."""
        return {name: part for name, part in vars(self).items() if isinstance(part, (nn.Module, torch.optim.Optimizer))}


ERROR_TAGS = {"q": "losses/td_error", "r": "losses/reward_error", "t": "losses/transition_error"}


def update(agent: Agent, batch, xi, rb, loss_weights, args, gradient_norms: bool = False) -> tuple:
    """One gradient step of Rainbow with MaCN and MaPER on a sampled n-step batch (Algorithm 1, lines 7 and 9); `xi`
    the loss weights of Eq. (5). With `gradient_norms` (once a window) each L_k's gradient norm on the CNN is measured
    first, for --loss-scale-cap. Returns the step's statistics (0-d tensors on the device) and those norms (or None)."""
    q_network, w = agent.q_network, batch.weights
    errors, (q_estimate, feature_variance) = losses(q_network, agent.target_network, batch, agent.support,
                                                    args.td_reward, args.v_min, args.v_max, args.reward_error)
    component_losses = (w * errors).mean(1)  # L_k = E[w * err_k]
    loss = (xi * component_losses).sum()  # Eq. (5)
    norms = None
    if gradient_norms:  # each L_k's gradient on the CNN, shared by the C51 heads and the model head
        trunk = list(q_network.features.parameters())
        norms = [torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in torch.autograd.grad(
            component, trunk, retain_graph=True)])).item() for component in component_losses]
        loss_weights.observe_gradients(norms)  # for --loss-scale-cap
    agent.optimizer.zero_grad()
    loss.backward()
    grad_norm = nn.utils.clip_grad_norm_(q_network.parameters(), args.max_grad_norm)
    agent.optimizer.step()

    with torch.no_grad():
        if args.replay != "uniform":  # Algorithm 1, line 9: the sampled transitions' new priorities, Eq. (10)
            rb.update_priorities(batch.slots, priorities(errors, xi, args.replay))
        loss_weights.add(component_losses)  # MaPER's loss weights (Sec. 2.2): this step's losses into the window
        stats = {"losses/qf_loss": loss, "losses/c51_loss": component_losses[0], "charts/q_estimate": q_estimate,
                 "charts/clip_fraction": (grad_norm > args.max_grad_norm).float(),
                 "charts/feature_variance": feature_variance}
        stats.update(zip([ERROR_TAGS[c] for c in q_network.components], errors.mean(1)))
        if args.replay != "uniform":
            stats["charts/is_weight_mean"] = w.mean()
    return stats, norms


def make_optimizer(q_network, args: Args):
    """DER's Adam; fused (one kernel over all parameters, the same update) where torch has it, on CPU and CUDA."""
    return torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, eps=args.adam_eps, fused=True)


def act(q_network, stack: np.ndarray, support, device) -> int:
    with torch.no_grad():
        log_probs, _ = q_network(torch.as_tensor(stack, device=device)[None])
        return int((log_probs.exp() * support).sum(-1).argmax(1).item())


def evaluate(q_network, env, episodes: int, seed: int, support, device, epsilon: float = 0.001,
             max_steps: int = 0, log=None) -> list:
    """DER's evaluation: the game's real score over `episodes` episodes with the noise off, acting
    greedily except for a random action with probability `epsilon`; episode i starts from
    reset(seed=seed + i) and is cut after `max_steps` agent steps if that is > 0. Its own random
    generator: evaluating never changes the training run. `log(line)` gets one line per episode."""
    q_network.eval()
    rng = np.random.default_rng(seed)
    num_actions = int(env.action_space.n)
    scores = []
    for i in range(episodes):
        frame, _ = env.reset(seed=seed + i)
        stack = np.zeros((HISTORY, 84, 84), np.uint8)
        stack[-1] = frame
        done, total, steps, t0 = False, 0.0, 0, time.time()
        while not done:
            explore = rng.random() < epsilon
            action = int(rng.integers(num_actions)) if explore else act(q_network, stack, support, device)
            frame, reward, terminated, truncated, _ = env.step(action)
            stack = np.roll(stack, -1, 0)
            stack[-1] = frame
            total, steps = total + float(reward), steps + 1
            done = terminated or truncated or steps == max_steps
        scores.append(total)
        if log is not None:
            log(f"evaluation episode {i + 1}/{episodes}: score {total:.0f}, {steps} steps"
                + (" (cut at --eval-max-steps)" if steps == max_steps and not (terminated or truncated) else "")
                + f", {time.time() - t0:.0f} s")
    q_network.train()
    return scores


if __name__ == "__main__":
    args = tyro.cli(Args)
    check_args(args)
    check_env(args.env_id)
    resumed, run_name, checkpoint_path, checkpointing = checkpoint.resolve_run(args, "maper_rainbow.py")
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    env = make_env(args.env_id)
    env.action_space.seed(args.seed)
    if not isinstance(env.action_space, gym.spaces.Discrete):
        fail(f"{args.env_id} has a {env.action_space} action space; Rainbow needs discrete actions")
    eval_env = make_env(args.env_id, "rgb_array" if args.capture_video else None)
    if args.capture_video:  # the first episode of every evaluation, tried before anything is written
        eval_env = record_video(eval_env, args.env_id, f"videos/{run_name}", args.eval_episodes, args.seed,
                                "maper_rainbow.py")

    num_actions = int(env.action_space.n)
    heads = dict(reward_head=args.model_heads in ("both", "reward"),
                 transition_head=args.model_heads in ("both", "transition"))
    q_network = MaCN(num_actions, args, **heads).to(device)
    target_network = MaCN(num_actions, args, **heads).to(device)
    target_network.load_state_dict(q_network.state_dict())
    support = torch.linspace(args.v_min, args.v_max, args.num_atoms, device=device)
    agent = Agent(q_network, target_network, make_optimizer(q_network, args), support)

    rb = FrameReplay(args.buffer_size, args.n_step, args.gamma, device, prioritized=args.replay != "uniform",
                     alpha=args.per_alpha, eps=args.per_eps, seed=args.seed, is_weight_norm=args.is_weight_norm)
    components = q_network.components  # the loss weights' components, in the order of the errors: q, then r and t
    loss_weights = DynamicLossWeights(len(components), args.dwa_temperature, args.loss_weighting == "dynamic",
                                      cap_scales=args.loss_scale_cap)
    xi = torch.ones(len(components), device=device)
    window = WindowSums()  # the logged statistics, summed on the device over each update window and read once a window
    # what every checkpoint holds besides the loop's state (common/checkpoint.py), the replay and random generators
    # looked up when used (seeding an env or a space replaces its generator)
    parts = checkpoint.RunParts(
        "maper_rainbow.py", args, run_name, device, path=checkpoint_path, modules=agent.modules(),
        loss_weights=loss_weights, save_buffers=args.save_buffer, buffers=lambda: dict(replay=(rb, "frame replay")),
        generators=lambda: dict(replay=rb.rng, action_space=env.action_space.np_random, env=env.np_random))

    next_eval = args.eval_frequency if args.eval_frequency > 0 else None
    start_step, updates, train_seconds, last_eval_step = 0, 0, 0.0, None
    # learning begins after agent step `first_update_after`: --learning-starts (which also ends the random actions), or,
    # resumed without the replay, that many steps after the checkpoint (refilled by the policy)
    first_update_after = args.learning_starts
    if resumed:  # everything the loop depends on, as it was after agent step `start_step`
        xi, window.sums = parts.restore(resumed)
        if resumed["replay"] is not None:
            rb.start_new_episode()  # (a fresh episode begins below)
        start_step, updates, train_seconds = resumed["global_step"], resumed["updates"], resumed["train_seconds"]
        last_eval_step = resumed["last_eval_step"]
        next_eval = (start_step // args.eval_frequency + 1) * args.eval_frequency if next_eval else None
        if resumed["replay"] is None:  # an empty replay: collect as many steps as at the start, with the policy
            first_update_after = start_step + args.learning_starts

    # β rises to 1 over the run that was started: a resume with another --total-timesteps keeps its schedule
    beta_horizon = resumed.get("beta_horizon", resumed["args"]["total_timesteps"]) if resumed else args.total_timesteps

    def save_checkpoint(global_step: int, path: str = checkpoint_path):
        """Everything the loop needs to go on after agent step `global_step` (docs/usage.md: Checkpoints)."""
        parts.save(path, global_step, updates=updates, train_seconds=train_seconds, last_eval_step=last_eval_step,
                   xi=xi.cpu(), window_stats=window.sums, beta_horizon=beta_horizon)

    # TensorBoard (and W&B with --track); a resumed run drops whatever its earlier run logged after the checkpoint
    writer = open_writer(args, run_name, purge_step=start_step + 1 if resumed else None)

    start_time, sps_since = time.time(), None  # sps_since: (time, agent step) before the first gradient step
    if resumed:  # a fresh episode, its start drawn from the saved random states, then those restored again
        # docs/usage.md: Checkpoints
        frame, info = checkpoint.reset_as_saved(env.reset, resumed["rng"], parts.generators)
    else:
        frame, info = env.reset(seed=args.seed)
    lives = info.get("lives", 0)
    stack = np.zeros((HISTORY, 84, 84), np.uint8)  # zeros before the episode's first frame, as in the replay
    stack[-1] = frame
    progress = tqdm(total=args.total_timesteps, initial=start_step, unit="step", mininterval=2.0, disable=None)
    global_step = start_step
    # the run's lifecycle (common/checkpoint.py): stop signals, periodic checkpoints, the state at an error, the final
    # checkpoint, the logs and envs closed at the end; the loop holds the algorithm
    with checkpoint.Lifecycle("maper_rainbow.py", save_checkpoint, checkpoint_path, checkpointing=checkpointing,
                              frequency=args.checkpoint_frequency, start=start_step, end=args.total_timesteps,
                              close=(writer.close, env.close, eval_env.close)) as run:
        for global_step in range(start_step + 1, args.total_timesteps + 1):
            learning = global_step > first_update_after
            acting = global_step > args.learning_starts  # random actions before, the policy after
            action = act(q_network, stack, support, device) if acting else int(env.action_space.sample())
            frame, reward, terminated, truncated, info = env.step(action)
            # for learning only: rewards clipped to [-1, 1], and a lost life is terminal (no bootstrap)
            life_lost = info.get("lives", 0) < lives
            lives = info.get("lives", 0)
            end = terminated or truncated
            rb.add(stack[-1], action, float(np.clip(reward, -1.0, 1.0)), terminated or life_lost, end,
                   final_frame=frame if end else None)
            if end:
                writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)
                writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)
                progress.set_postfix(episodic_return=f"{float(info['episode']['r']):.0f}", refresh=False)
                frame, info = env.reset()
                lives = info.get("lives", 0)
                stack[:] = 0
            else:
                stack = np.roll(stack, -1, 0)
            stack[-1] = frame

            if learning and global_step % args.train_frequency == 0:
                if sps_since is None:
                    sps_since = (time.time(), global_step - 1)
                t0 = time.time()
                beta = args.per_beta + (1.0 - args.per_beta) * min(1.0, global_step / beta_horizon)
                q_network.reset_noise()  # new noise for acting and learning, every replay period
                target_network.reset_noise()
                batch = rb.sample(args.batch_size, beta)  # Algorithm 1, lines 6-7: Eqs. (8) and (9)
                window_start = updates % args.loss_window == 0  # measures each L_k's gradient norm, once a window
                stats, norms = update(agent, batch, xi, rb, loss_weights, args, gradient_norms=window_start)
                window.add(stats)
                updates += 1
                if updates % args.target_network_frequency == 0:
                    target_network.load_state_dict(q_network.state_dict())
                if window_start:
                    for c, norm, x in zip(components, norms, xi.tolist()):
                        writer.add_scalar(f"losses/grad_norm_{c}", x * norm, global_step)  # of xi_k * L_k

                if loss_weights.steps == args.loss_window:  # an update window's end: new loss weights xi (Sec. 2.2)
                    xi_values = loss_weights.end_window()
                    xi = torch.as_tensor(xi_values, dtype=torch.float32, device=device)
                    means = window.means(args.loss_window)  # waits for the device: the timings below are true
                    sps = (global_step - sps_since[1]) / max(time.time() - sps_since[0], 1e-9)
                    # gradient steps alone (sampling and priority updates included)
                    gps = updates / max(train_seconds + time.time() - t0, 1e-9)
                    xi_tags = {f"charts/xi_{c}": value for c, value in zip(components, xi_values)}
                    log_window(writer, global_step, means, {**xi_tags, "charts/beta": beta, "charts/SPS": sps,
                                                            "charts/gradient_steps_per_second": gps})
                if device.type == "cuda":  # the step's kernels done before its time is read
                    torch.cuda.synchronize(device)
                train_seconds += time.time() - t0

            if args.eval_episodes > 0 and next_eval is not None and global_step >= next_eval:
                scores = evaluate(q_network, eval_env, args.eval_episodes, args.seed + 10_000, support, device,
                                  args.eval_epsilon, args.eval_max_steps, progress.write)
                writer.add_scalar("eval/episodic_return", np.mean(scores), global_step)
                if progress.disable:  # no terminal, so no progress bar: one line per evaluation
                    elapsed = time.time() - start_time
                    print(f"step {global_step}: evaluation return {np.mean(scores):.1f}, "
                          f"{(global_step - start_step) / max(elapsed, 1e-9):.0f} steps/s, {elapsed:.0f} s",
                          file=sys.stderr, flush=True)
                next_eval, last_eval_step = next_eval + args.eval_frequency, global_step
            progress.update(1)
            run.save_if_due(global_step)
            if run.stop:
                break
        progress.close()
        if args.eval_episodes > 0 and last_eval_step != args.total_timesteps and not run.stop:  # the final policy
            scores = evaluate(q_network, eval_env, args.eval_episodes, args.seed + 10_000, support, device,
                              args.eval_epsilon, args.eval_max_steps,
                              lambda line: print(line, file=sys.stderr, flush=True))
            writer.add_scalar("eval/episodic_return", np.mean(scores), args.total_timesteps)
            print(f"final evaluation: {np.mean(scores):.1f} (scores {scores})", file=sys.stderr)
            last_eval_step = args.total_timesteps
    print(f"done: {args.total_timesteps} steps in {time.time() - start_time:.0f} s, runs/{run_name}", file=sys.stderr)
