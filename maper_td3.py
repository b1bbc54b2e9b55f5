# TD3 with a Model-augmented Critic Network (MaCN) and Model-augmented Prioritized Experience Replay
# (MaPER), Oh et al., ICLR 2022. Equation numbers refer to the paper; the decisions it leaves open are
# in docs/decisions.md. Run: python maper_td3.py --env-id HumanoidBulletEnv-v0
# Read top to bottom: flags, start-up checks, envs, the networks (MaCN, the actor), the errors and priorities, the
# gradient step (`update`, with `variants` where LfIW plugs in), then the training loop; the run's plumbing
# (checkpoints, stop signals, logs, the evaluation protocol) is in common/'s run layer (common/__init__.py).
import signal
import sys

if __name__ == "__main__":  # Ctrl-C during the imports (seconds) or start-up: one line, not their traceback
    signal.signal(signal.SIGINT, lambda *_: sys.exit("maper_td3.py: interrupted by Ctrl-C outside the training loop"))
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
import tyro
from tqdm import tqdm

import common.envs  # registers PyBullet's *BulletEnv-v0 ids, SparsePendulum-v1 and SparseHumanoidBulletEnv-v0
from common import DynamicLossWeights, ReplayBuffer, checkpoint, lfiw
from common.envs import real_next_obs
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
    """write a checkpoint (every network, optimizer and counter, the loss weights, the random states) to
    runs/{run_name}/{exp_name}.pt at the end"""
    checkpoint_frequency: int = 0
    """env steps between checkpoints to runs/{run_name}/{exp_name}.pt, each replacing the last (0: none). With
    checkpoints on (this or --save-model) one is also written at the end, after an error and on SIGTERM/SIGINT"""
    save_buffer: bool = False
    """put the replay buffer into the checkpoints too, so that a resumed run goes on exactly (large: ~0.4 GB for
    HumanoidBulletEnv-v0 at 1e6 transitions); without it a resumed run refills the buffer before learning again"""
    resume: Optional[str] = None
    """continue the run saved in this checkpoint, in its own run folder; give the run's flags again
    (only run-control flags such as --total-timesteps or --eval-frequency may change)"""

    # Algorithm: TD3 (Fujimoto et al. 2018) with the paper's Table B.1 settings
    env_id: str = "HumanoidBulletEnv-v0"
    """a continuous-control gymnasium id: PyBullet *BulletEnv-v0, MuJoCo (Hopper-v5, ...), Pendulum-v1,
    BipedalWalkerHardcore-v3, or the paper's sparse variants SparsePendulum-v1, SparseHumanoidBulletEnv-v0"""
    env_noise_std: float = 0.0
    """std of Gaussian noise added to every observation and reward of the training envs (Fig. C.5(c); its
    N(0, 0.01) is a variance: 0.1 here). Evaluation runs on the noise-free env"""
    total_timesteps: int = 1_000_000
    """total environment steps (over all vector envs)"""
    num_envs: int = 1
    """number of parallel environments collecting experience"""
    buffer_size: int = 1_000_000
    """replay buffer capacity"""
    gamma: float = 0.98
    """discount factor"""
    tau: float = 0.02
    """target network soft-update coefficient, applied with every actor update"""
    batch_size: int = 100
    """transitions per gradient step"""
    learning_starts: int = 10_000
    """environment steps of uniformly random actions before learning starts"""
    learning_rate: float = 1e-3
    """Adam learning rate of actor and critics"""
    hidden_sizes: tuple[int, ...] = (400, 300)
    """hidden layers of actor and critics"""
    train_frequency: int = 64
    """environment steps between two bursts of gradient steps (the paper's replay period)"""
    gradient_steps: int = 64
    """gradient steps per burst"""
    policy_frequency: int = 2
    """critic updates per actor (and target) update: TD3's delayed policy update"""
    exploration_noise: float = 0.1
    """std of the Gaussian exploration noise, as a fraction of the action range's half-width"""
    policy_noise: float = 0.2
    """std of the target policy smoothing noise (same units)"""
    noise_clip: float = 0.5
    """the target policy smoothing noise is clipped to [-noise_clip, noise_clip] (same units)"""

    # MaCN and MaPER (Sec. 2.2 of the paper; docs/decisions.md for the choices it leaves open)
    replay: Literal["uniform", "per", "maper", "lfiw"] = "maper"
    """uniform (the paper's RANDOM), per (priority |TD error|), maper (priority Eq. (10)), lfiw (uniform, the
    critic's errors weighted by likelihood-free importance weights, Sinha et al. 2020; common/lfiw.py)"""
    model_heads: Literal["both", "reward", "transition", "none"] = "both"
    """MaCN's model heads; `none` is TD3's original critic"""
    loss_weighting: Literal["dynamic", "fixed"] = "dynamic"
    """dynamic loss weights xi (magnitude scales and DWA) or all xi = 1"""
    model_sharing: Literal["shared", "separate"] = "shared"
    """shared: MaCN, the model heads on the critic's trunk; separate: the original critic, and R and T
    from a network of their own with the critic's architecture (Fig. 4(c))"""
    td_reward: Literal["model", "real"] = "model"
    """reward in the TD target, Eq. (4): MaCN's predicted reward (detached) or the real one"""
    per_alpha: float = 0.7
    """priority exponent alpha, Eq. (8)"""
    per_beta: float = 0.4
    """initial importance-sampling exponent beta, Eq. (9), raised linearly to 1 over the run"""
    per_eps: float = 1e-6
    """added to every raw priority: p = (sigma + eps)^alpha"""
    per_priority: Literal["abs", "squared"] = "abs"
    """PER's raw priority sigma_i: |delta_Q| (Schaul et al.) or delta_Q^2, the paper's own SAC/TD3 code's PER
    and the power of delta_Q in MaPER's Eq. (10) (docs/decisions.md); --replay per only"""
    is_weight_norm: Literal["buffer", "batch"] = "buffer"
    """importance weights, Eq. (9), divided by the whole buffer's largest (Schaul et al.) or the batch's"""
    lfiw_temperature: float = 5.0
    """LfIW: temperature T of the weights w^(1/T) / mean(w^(1/T)) (Table B.1)"""
    lfiw_fast_size: int = 10_000
    """LfIW: capacity of the fast buffer, the most recent transitions (Table B.1)"""
    lfiw_hidden_sizes: tuple[int, ...] = (256, 256)
    """LfIW: hidden layers of the density-ratio network on (s, a) (Table B.1)"""
    dwa_temperature: float = 50.0
    """temperature T of the dynamic weight averaging"""
    loss_window: int = 64
    """gradient steps per update window of the dynamic loss weights (64 = one burst by default)"""

    # Evaluation
    eval_frequency: int = 10_000
    """environment steps between evaluations of the deterministic policy (0: only at the end)"""
    eval_episodes: int = 10
    """episodes per evaluation (0: no evaluation)"""


def fail(message: str):
    """Stop at start-up with a clear message and exit code 1: nothing has been run or written."""
    raise SystemExit(f"maper_td3.py: error: {message}")


def check_args(args: Args):
    not_finite = [name for name, value in asdict(args).items() if isinstance(value, float) and not math.isfinite(value)]
    if not_finite:  # tyro reads "inf" and "nan" as floats; no flag of this script means anything by them
        fail(f"--{not_finite[0].replace('_', '-')} must be a finite number")
    if args.total_timesteps < 1 or args.num_envs < 1 or args.buffer_size < 1 or args.batch_size < 1:
        fail("--total-timesteps, --num-envs, --buffer-size and --batch-size must all be positive")
    if args.batch_size > args.buffer_size:
        fail(f"--batch-size {args.batch_size} is larger than --buffer-size {args.buffer_size}")
    if args.learning_starts < 0 or args.gradient_steps < 1 or args.loss_window < 1:
        fail("--learning-starts must be >= 0, --gradient-steps and --loss-window >= 1")
    if args.train_frequency < 1 or args.train_frequency % args.num_envs:
        fail(f"--train-frequency {args.train_frequency} must be a positive multiple of --num-envs {args.num_envs}")
    last_step = -(-args.total_timesteps // args.num_envs) * args.num_envs
    if last_step // args.train_frequency * args.train_frequency <= args.learning_starts:
        fail(f"no gradient step would run: the first burst comes at the first multiple of --train-frequency "
             f"{args.train_frequency} after --learning-starts {args.learning_starts}, beyond --total-timesteps "
             f"{args.total_timesteps}")
    if not args.env_noise_std >= 0:
        fail(f"--env-noise-std must be >= 0, got {args.env_noise_std}")
    if not (0 <= args.gamma <= 1 and 0 < args.tau <= 1 and args.learning_rate > 0):
        fail("need 0 <= --gamma <= 1, 0 < --tau <= 1 and --learning-rate > 0")
    if not args.hidden_sizes or min(args.hidden_sizes) < 1:
        fail("--hidden-sizes needs at least one positive layer width")
    if args.per_alpha < 0:
        fail(f"--per-alpha must be >= 0 (0 is uniform sampling), got {args.per_alpha}")
    if not 0 <= args.per_beta <= 1:
        fail(f"--per-beta must lie in [0, 1], got {args.per_beta}")
    if args.per_eps <= 0 or args.dwa_temperature <= 0:
        fail("--per-eps and --dwa-temperature must be positive")
    if args.per_priority != "abs" and args.replay != "per":
        fail(f"--per-priority {args.per_priority} is PER's priority; --replay {args.replay} does not use it")
    if args.replay == "lfiw" and not (args.lfiw_temperature > 0 and 1 <= args.lfiw_fast_size):
        fail(f"--lfiw-temperature must be > 0 and --lfiw-fast-size >= 1, got {args.lfiw_temperature}, "
             f"{args.lfiw_fast_size}")
    if args.model_sharing == "separate" and args.model_heads == "none":
        fail("--model-sharing separate needs model heads to put in their own network: --model-heads both, "
             "reward or transition")
    if args.replay == "maper" and args.model_heads == "none":
        fail("--replay maper needs at least one model head: use --model-heads both|reward|transition, "
             "or --replay uniform|per for TD3's original critic")
    if args.eval_frequency < 0 or args.eval_episodes < 0:
        fail("--eval-frequency and --eval-episodes must be >= 0")
    if args.policy_frequency < 1 or min(args.exploration_noise, args.policy_noise, args.noise_clip) < 0:
        fail("--policy-frequency must be >= 1 and the noise settings >= 0")
    if args.checkpoint_frequency < 0:
        fail(f"--checkpoint-frequency must be >= 0 (0: no periodic checkpoints), got {args.checkpoint_frequency}")
    if args.save_buffer and not (args.save_model or args.checkpoint_frequency):
        fail("--save-buffer needs checkpoints: add --save-model or --checkpoint-frequency N")


def make_env(env_id: str, render_mode: Optional[str] = None, noise_std: float = 0.0):
    def thunk():
        env = common.envs.quiet(gym.make(env_id, render_mode=render_mode))  # no PyBullet lines on stdout
        return common.envs.NoisyTransitions(env, noise_std) if noise_std > 0 else env

    return thunk


def make_envs(env_id: str, num_envs: int, noise_std: float = 0.0) -> gym.vector.VectorEnv:
    """The training envs. SAME_STEP autoreset: the step that ends an episode already returns the reset
    observation and puts the true last one in infos["final_obs"] (gymnasium 1.x's default, NEXT_STEP,
    would instead hand over a step from the last observation of one episode to the first of the next)."""
    envs = gym.vector.SyncVectorEnv([make_env(env_id, noise_std=noise_std) for _ in range(num_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return gym.wrappers.vector.RecordEpisodeStatistics(envs)


class MaCN(nn.Module):
    """Model-augmented critic C(s, a) = (Q, R, T), Sec. 2.2: one trunk, and the last linear layer
    outputs [Q, R_hat, s'_hat] (only the heads that are on). With both heads the extra weights are
    exactly N(1 + |S|) for N units in the last hidden layer (plus 1 + |S| biases). With `separate`
    (Fig. 4(c), --model-sharing separate) the critic is the original one and [R_hat, s'_hat] come from
    a network of their own with the critic's architecture."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes, reward_head: bool, transition_head: bool,
                 separate: bool = False):
        super().__init__()
        self.reward_head, self.transition_head = reward_head, transition_head
        self.components = ["q"] + ["r"] * reward_head + ["t"] * transition_head  # the errors critic_errors stacks
        model_outputs = int(reward_head) + obs_dim * int(transition_head)
        separate = separate and model_outputs > 0
        self.net = mlp(obs_dim + action_dim, hidden_sizes, 1 + (0 if separate else model_outputs))
        self.model = mlp(obs_dim + action_dim, hidden_sizes, model_outputs) if separate else None

    def forward(self, obs, actions):
        """Q(s, a) of shape (B,), R_hat(s, a) (B,) or None, s'_hat (B, |S|) or None."""
        x = torch.cat([obs, actions], 1)
        out = self.net(x)
        if self.model is not None:  # Fig. 4(c): the model heads from their own network
            out = torch.cat([out, self.model(x)], 1)
        q = out[:, 0]
        r_hat = out[:, 1] if self.reward_head else None
        s_hat = out[:, 1 + int(self.reward_head):] if self.transition_head else None
        return q, r_hat, s_hat

    def q(self, obs, actions):
        """Q(s, a) alone (B,), for the targets, the actor's loss and evaluation: a separate model network is not run."""
        return self.net(torch.cat([obs, actions], 1))[:, 0]


class Actor(nn.Module):
    """Deterministic policy: a = tanh(f(s)) rescaled to the action bounds."""

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, hidden_sizes):
        super().__init__()
        self.net = mlp(obs_dim, hidden_sizes, int(np.prod(action_space.shape)))
        high, low = np.asarray(action_space.high, np.float32), np.asarray(action_space.low, np.float32)
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0))

    def forward(self, obs):
        return torch.tanh(self.net(obs)) * self.action_scale + self.action_bias


def critic_errors(qf1, qf2, qf1_target, qf2_target, actor_target, batch, gamma: float, td_reward: str,
                  policy_noise: float, noise_clip: float):
    """Per-sample errors of both twin critics on a batch.

    Returns delta_q (2, B), Eq. (4), and the squared errors of the components that are on, stacked
    as (K, 2, B) in the order Q, R, T: delta_q^2, delta_r^2 = (R_hat - r)^2 and
    mean_dims((s'_hat - s')^2), and Q(s, a) of the first critic for logging.
    """
    q1, r1, s1 = qf1(batch.obs, batch.actions)
    q2, r2, s2 = qf2(batch.obs, batch.actions)
    with torch.no_grad():
        # target policy smoothing: clipped Gaussian noise on the target action, kept within bounds
        scale, bias = actor_target.action_scale, actor_target.action_bias
        noise = (torch.randn_like(batch.actions) * policy_noise).clamp(-noise_clip, noise_clip) * scale
        next_actions = torch.max(torch.min(actor_target(batch.next_obs) + noise, bias + scale), bias - scale)
        q1_next = qf1_target.q(batch.next_obs, next_actions)
        q2_next = qf2_target.q(batch.next_obs, next_actions)
        v_next = torch.min(q1_next, q2_next)  # clipped double Q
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
    """TD3's learning parts: what one gradient step reads and changes (the checkpoints save them by these names)."""
    actor: Actor
    actor_target: Actor
    qf1: MaCN
    qf2: MaCN
    qf1_target: MaCN
    qf2_target: MaCN
    q_optimizer: torch.optim.Optimizer  # both critics
    actor_optimizer: torch.optim.Optimizer
    actor_loss: torch.Tensor  # the loss of the latest actor step, logged at every step (0 before the first one)

    def modules(self) -> dict:
        """The networks and optimizers by name."""
        return {name: part for name, part in vars(self).items() if isinstance(part, (nn.Module, torch.optim.Optimizer))}


def make_agent(obs_dim: int, action_space: gym.spaces.Box, args: Args, device) -> Agent:
    """TD3's networks (the actor, the twin MaCNs, each with its target) and their optimizers, built in this order (the
    seed's draws depend on it)."""
    action_dim = int(np.prod(action_space.shape))
    heads = dict(reward_head=args.model_heads in ("both", "reward"),
                 transition_head=args.model_heads in ("both", "transition"), separate=args.model_sharing == "separate")
    actor = Actor(obs_dim, action_space, args.hidden_sizes).to(device)
    actor_target = Actor(obs_dim, action_space, args.hidden_sizes).to(device)
    actor_target.load_state_dict(actor.state_dict())
    qf1 = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf2 = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf1_target = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf2_target = MaCN(obs_dim, action_dim, args.hidden_sizes, **heads).to(device)
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    # fused Adam: the same update, one kernel over all parameters (CPU and CUDA)
    return Agent(actor, actor_target, qf1, qf2, qf1_target, qf2_target,
                 q_optimizer=torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], args.learning_rate, fused=True),
                 actor_optimizer=torch.optim.Adam(actor.parameters(), lr=args.learning_rate, fused=True),
                 actor_loss=torch.zeros((), device=device))


def optimizer_step(optimizer, loss) -> None:
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


ERROR_TAGS = {"q": "losses/td_error", "r": "losses/reward_error", "t": "losses/transition_error"}


def update(agent: Agent, batch, critic_weights, xi, rb, loss_weights, args, policy_step: bool) -> dict:
    """One gradient step of TD3 with MaCN and MaPER on a sampled batch (Algorithm 1, lines 7-9); the actor and the
    targets move only when `policy_step` (TD3's delayed policy update). `critic_weights` are the critics' per-sample
    weights (the batch's importance weights, Eq. (9), or LfIW's), `xi` the loss weights of Eq. (5). Returns the
    step's statistics, 0-d tensors on the device."""
    qf1, qf2 = agent.qf1, agent.qf2
    # the critics: the errors of Q, R and T (Eq. (4)), L_k = sum over the twins of E[w * err_k^2], and Eq. (5)
    delta_q, squared_errors, q_values = critic_errors(qf1, qf2, agent.qf1_target, agent.qf2_target,
                                                      agent.actor_target, batch, args.gamma, args.td_reward,
                                                      args.policy_noise, args.noise_clip)
    component_losses = (critic_weights * squared_errors).mean(2).sum(1)
    qf_loss = (xi * component_losses).sum()  # Eq. (5)
    optimizer_step(agent.q_optimizer, qf_loss)

    # the delayed policy update: the actor's loss importance-weighted too (Algorithm 1, line 8), LfIW's not (its
    # authors' code forbids it; batch.weights are all 1 there); then every target network
    if policy_step:
        qf1.requires_grad_(False)  # the actor's loss needs no gradients of the critics' weights
        actor_loss = -(batch.weights * qf1.q(batch.obs, agent.actor(batch.obs))).mean()
        optimizer_step(agent.actor_optimizer, actor_loss)
        qf1.requires_grad_(True)
        agent.actor_loss = actor_loss.detach()
        soft_update([*agent.actor_target.parameters(), *agent.qf1_target.parameters(), *agent.qf2_target.parameters()],
                    [*agent.actor.parameters(), *qf1.parameters(), *qf2.parameters()], args.tau)

    with torch.no_grad():
        if rb.prioritized:  # Algorithm 1, line 9: the sampled transitions' new priorities, Eq. (10)
            rb.update_priorities(batch.indices, priorities(delta_q, squared_errors, xi, args.replay, args.per_priority))
        loss_weights.add(component_losses)  # MaPER's loss weights (Sec. 2.2): this step's losses into the window
        stats = {"losses/qf_loss": qf_loss, "losses/actor_loss": agent.actor_loss, "charts/q_estimate": q_values.mean()}
        # unweighted, averaged over the twins: Figure 1(b)'s curves
        stats.update(zip([ERROR_TAGS[c] for c in qf1.components], squared_errors.mean((1, 2))))
        if rb.prioritized:
            stats["charts/is_weight_mean"] = batch.weights.mean()
    return stats


def variants(batch, lfiw_sampler=None) -> tuple:
    """Where the paper's variant plugs into the gradient step: LfIW's weights for the critics in place of the
    importance weights (Fig. 4(a), --replay lfiw; common/lfiw.py). Off, as in TD3 + MaCN + MaPER: the batch's
    importance weights. Returns (critic_weights, its statistics)."""
    if lfiw_sampler is None:
        return batch.weights, {}
    return lfiw_sampler.critic_weights(batch)


def evaluate(actor, qf1, qf2, env, episodes: int, seed: int, device, gamma: float) -> dict:
    """`episodes` episodes of the policy without exploration noise, and the critics' estimate min(Q1, Q2) at each
    start (common/evaluation.py)."""
    q_value = lambda s, a: torch.min(qf1.q(s, a), qf2.q(s, a))  # noqa: E731
    return evaluate_policy(actor, q_value, env, episodes, seed, device, gamma)


if __name__ == "__main__":
    args = tyro.cli(Args)
    check_args(args)
    common.envs.check_continuous_env(args.env_id, "maper_td3.py")
    resumed, run_name, checkpoint_path, checkpointing = checkpoint.resolve_run(args, "maper_td3.py")
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    envs = make_envs(args.env_id, args.num_envs, args.env_noise_std)
    envs.action_space.seed(args.seed)
    eval_env = make_env(args.env_id, "rgb_array" if args.capture_video else None)()
    if args.capture_video:  # the first episode of every evaluation, tried before anything is written
        eval_env = record_video(eval_env, args.env_id, f"videos/{run_name}", args.eval_episodes, args.seed,
                                "maper_td3.py")
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    action_dim = int(np.prod(envs.single_action_space.shape))

    agent = make_agent(obs_dim, envs.single_action_space, args, device)
    actor, qf1, qf2 = agent.actor, agent.qf1, agent.qf2  # for acting and evaluating

    rb = ReplayBuffer(args.buffer_size, envs.single_observation_space.shape, envs.single_action_space.shape, device,
                      prioritized=args.replay in ("per", "maper"), alpha=args.per_alpha, eps=args.per_eps,
                      seed=args.seed, is_weight_norm=args.is_weight_norm)
    lfiw_sampler = None  # the variant, built here and called once in the loop, by variants() (None: off)
    if args.replay == "lfiw":  # the fast buffer and the density-ratio estimator (common/lfiw.py)
        lfiw_sampler = lfiw.Sampler(envs.single_observation_space.shape, envs.single_action_space.shape,
                                    args.lfiw_hidden_sizes, min(args.lfiw_fast_size, args.buffer_size),
                                    args.lfiw_temperature, args.batch_size, args.learning_rate, device, args.seed + 1)
    components = qf1.components  # the loss weights' components, in the order of `squared`: q, then r and t when on
    loss_weights = DynamicLossWeights(len(components), args.dwa_temperature, args.loss_weighting == "dynamic")
    xi = torch.ones(len(components), device=device)
    window = WindowSums()  # the logged statistics, summed on the device over each update window and read once a window
    modules = {**agent.modules(), **(lfiw_sampler.modules() if lfiw_sampler else {})}
    # what every checkpoint holds besides the loop's state (common/checkpoint.py), the buffers and random generators
    # looked up when used (seeding an env or a space replaces its generator)
    parts = checkpoint.RunParts(
        "maper_td3.py", args, run_name, device, path=checkpoint_path, modules=modules, loss_weights=loss_weights,
        save_buffers=args.save_buffer,
        buffers=lambda: dict(buffer=(rb, "replay buffer"),
                             **({"fast_buffer": (lfiw_sampler.fast, "LfIW's fast buffer")} if lfiw_sampler else {})),
        generators=lambda: dict(buffer=rb.rng, buffer_indices=rb.index_rng, action_space=envs.action_space.np_random,
                                **{f"env{i}": env.np_random for i, env in enumerate(envs.unwrapped.envs)},
                                **({"fast_buffer_indices": lfiw_sampler.fast.index_rng} if lfiw_sampler else {})))

    iterations = (args.total_timesteps + args.num_envs - 1) // args.num_envs
    train_every = args.train_frequency // args.num_envs
    next_eval = args.eval_frequency if args.eval_frequency > 0 else None
    start_iteration, critic_updates, train_seconds, last_eval_step = 0, 0, 0.0, None
    # gradient steps begin after env step `first_update_after`: --learning-starts (which also ends the random actions),
    # or, resumed without the replay, that many steps after the checkpoint (refilled by the policy)
    first_update_after = args.learning_starts
    if resumed:  # everything the loop depends on, as it was after iteration `start_iteration`
        xi, window.sums = parts.restore(resumed)
        agent.actor_loss = resumed["actor_loss"].to(device)
        start_iteration, critic_updates = resumed["iteration"], resumed["critic_updates"]
        train_seconds, last_eval_step = resumed["train_seconds"], resumed["last_eval_step"]
        if next_eval:  # the first evaluation step after the checkpoint's
            next_eval = (start_iteration * args.num_envs // args.eval_frequency + 1) * args.eval_frequency
        if resumed["buffer"] is None:  # an empty buffer: collect as many transitions as at the start, with the policy
            first_update_after = start_iteration * args.num_envs + args.learning_starts

    # β rises to 1 over the run that was started: a resume with another --total-timesteps keeps its schedule
    beta_horizon = resumed.get("beta_horizon", resumed["args"]["total_timesteps"]) if resumed else args.total_timesteps

    def save_checkpoint(iteration: int, path: str = checkpoint_path):
        """Everything the loop needs to go on after `iteration` (docs/usage.md: Checkpoints)."""
        parts.save(path, iteration * args.num_envs, iteration=iteration, critic_updates=critic_updates,
                   train_seconds=train_seconds, last_eval_step=last_eval_step, actor_loss=agent.actor_loss.cpu(),
                   xi=xi.cpu(), window_stats=window.sums, beta_horizon=beta_horizon)

    # TensorBoard (and W&B with --track); a resumed run drops whatever its earlier run logged after the checkpoint
    writer = open_writer(args, run_name, purge_step=start_iteration * args.num_envs + 1 if resumed else None)

    start_time, sps_since = time.time(), None  # sps_since: (time, env step) of the first gradient step
    if resumed:  # a fresh episode, its start drawn from the saved random states, then those restored again
        obs, _ = checkpoint.reset_as_saved(envs.reset, resumed["rng"], parts.generators)  # docs/usage.md: Checkpoints
    else:
        obs, _ = envs.reset(seed=args.seed)
    global_step = start_iteration * args.num_envs
    progress = tqdm(total=iterations * args.num_envs, initial=global_step, unit="step", mininterval=2.0, disable=None)
    print_evaluations = (start_time, global_step) if progress.disable else None  # no terminal: a line per evaluation
    # the run's lifecycle (common/checkpoint.py): stop signals, periodic checkpoints, the state at an error, the final
    # checkpoint, the logs and envs closed at the end; the loop holds the algorithm
    with checkpoint.Lifecycle("maper_td3.py", save_checkpoint, checkpoint_path, checkpointing=checkpointing,
                              frequency=args.checkpoint_frequency, start=start_iteration, end=iterations,
                              steps_per_iteration=args.num_envs,
                              close=(writer.close, envs.close, eval_env.close)) as run:
        for iteration in range(start_iteration + 1, iterations + 1):
            global_step += args.num_envs
            if global_step <= args.learning_starts:
                actions = envs.action_space.sample()
            else:
                with torch.no_grad():
                    actions = actor(torch.as_tensor(obs, dtype=torch.float32, device=device))
                    actions += torch.randn_like(actions) * args.exploration_noise * actor.action_scale
                actions = actions.cpu().numpy().clip(envs.single_action_space.low, envs.single_action_space.high)

            next_obs, rewards, terminations, truncations, infos = envs.step(actions)
            if "episode" in infos:
                for i in np.flatnonzero(infos["_episode"]):
                    writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                    writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)
                    progress.set_postfix(episodic_return=f"{infos['episode']['r'][i]:.1f}", refresh=False)
            # store s_{t+1} (the true last observation at an episode end) and `terminated`: a truncated
            # step bootstraps, a terminal one does not, and no stored transition spans two episodes
            transition = (obs, real_next_obs(next_obs, infos), actions, rewards, terminations)
            rb.add(*transition)
            if lfiw_sampler:  # and into LfIW's fast buffer of the newest transitions
                lfiw_sampler.add(*transition)
            obs = next_obs

            # Algorithm 1, lines 6-10: once training has started, --gradient-steps updates every --train-frequency steps
            updates = args.gradient_steps if global_step > first_update_after and iteration % train_every == 0 else 0
            if updates and sps_since is None:
                sps_since = (time.time(), global_step)
            burst_start = time.time()
            beta = args.per_beta + (1.0 - args.per_beta) * min(1.0, global_step / beta_horizon)
            for _ in range(updates):
                batch = rb.sample(args.batch_size, beta)  # Algorithm 1, lines 6-7: Eqs. (8) and (9)
                critic_weights, variant_stats = variants(batch, lfiw_sampler)
                critic_updates += 1
                policy_step = critic_updates % args.policy_frequency == 0  # the actor and targets every few steps
                window.add({**update(agent, batch, critic_weights, xi, rb, loss_weights, args, policy_step),
                            **variant_stats})

                if loss_weights.steps == args.loss_window:  # an update window's end: new loss weights xi (Sec. 2.2)
                    xi_values = loss_weights.end_window()
                    xi = torch.as_tensor(xi_values, dtype=torch.float32, device=device)
                    means = window.means(args.loss_window)  # waits for the device: the timings below are true
                    sps = (global_step - sps_since[1]) / max(time.time() - sps_since[0], 1e-9)
                    # gradient steps alone (sampling and priority updates included)
                    gps = critic_updates / max(train_seconds + time.time() - burst_start, 1e-9)
                    xi_tags = {f"charts/xi_{c}": value for c, value in zip(components, xi_values)}
                    log_window(writer, global_step, means, {**xi_tags, "charts/beta": beta, "charts/SPS": sps,
                                                            "charts/gradient_steps_per_second": gps})
            if updates and device.type == "cuda":  # the burst's kernels done before its time is read (once a burst)
                torch.cuda.synchronize(device)
            train_seconds += time.time() - burst_start if updates else 0.0

            if args.eval_episodes > 0 and next_eval is not None and global_step >= next_eval:
                evaluation = evaluate(actor, qf1, qf2, eval_env, args.eval_episodes, args.seed + 10_000, device,
                                      args.gamma)
                log_evaluation(writer, evaluation, global_step, print_evaluations)
                next_eval, last_eval_step = next_eval + args.eval_frequency, global_step
            progress.update(args.num_envs)
            run.save_if_due(iteration)
            if run.stop:
                break
        progress.close()
        if args.eval_episodes > 0 and last_eval_step != global_step and not run.stop:
            evaluation = evaluate(actor, qf1, qf2, eval_env, args.eval_episodes, args.seed + 10_000, device,
                                  args.gamma)  # the final policy
            log_evaluation(writer, evaluation, global_step, print_evaluations)
            last_eval_step = global_step
    print(f"done: {global_step} steps in {time.time() - start_time:.0f} s, runs/{run_name}", file=sys.stderr)
