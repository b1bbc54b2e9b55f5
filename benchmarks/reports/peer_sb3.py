"""Stable-Baselines3's SAC and TD3 beside ours: the same settings, our evaluation protocol, run.py's records.

The base check of the continuous-control results (docs/results.md): is our plain agent (`--replay uniform
--model-heads none`) as good as a peer implementation of the same algorithm with the same settings? This
runs SB3 (benchmarks/reports/requirements-sb3.txt, its own virtual environment outside the repository; nothing else
here needs SB3) and writes each run as benchmarks/run.py does, records/{env}__sb3__{seed}.json in --out, so
that aggregate.py and the figures treat it as one more mode, `sb3`, beside the sweep's own in that folder.

  python3 -m venv ../venv-sb3 && ../venv-sb3/bin/pip install -r benchmarks/reports/requirements-sb3.txt
  ../venv-sb3/bin/python benchmarks/reports/peer_sb3.py --algo td3 --env-id HopperBulletEnv-v0 --seeds 1 2 3 \
      --total-timesteps 150000 --out benchmarks/results/cc150k/td3_hopper

A seed whose record exists (exit code 0, the same command) is skipped, so the command picks a stopped set
of runs up where it stopped; a record made with another command is refused, as run.py refuses it.

Settings (ours are maper_sac.py's and maper_td3.py's defaults: Table B.1, the RL Zoo PyBullet set):
  both  networks (400, 300) for actor and critics, ReLU; Adam; buffer 1e6; gamma 0.98; tau 0.02; 10,000
        uniformly random steps first; 64 gradient steps every 64 env steps; a truncated episode bootstraps
        (SB3's handle_timeout_termination); one env
  SAC   lr 7.3e-4 (actor, critics, temperature); batch 256; two critics, target update every gradient step;
        temperature learnt from 1.0 towards the target entropy -dim(A)
  TD3   lr 1e-3; batch 100; policy delay 2 (target update with each actor update); target policy noise 0.2
        clipped at 0.5; exploration noise N(0, 0.1) (the action range is [-1, 1] in every Bullet env, so
        SB3's absolute noise is our fraction of the half-width)
What SB3 does not match, and is left as SB3 does it (the point is a peer, not a copy):
  - SAC's log-std: SB3 clips it to [-20, 2]; ours squashes it with tanh into [-5, 2] (CleanRL's form)
  - SAC's losses: SB3 halves the sum of the twin critics' squared errors (Adam makes that the same step, but
    for its epsilon) and learns the temperature by -log(alpha) * (log pi + target entropy) (SAC's authors'
    form); ours by -alpha * (...) (CleanRL's), a gradient alpha times SB3's. With both forms (and the log-std)
    on our side the updates agree to 3e-15 in float64 (benchmarks/diagnostics/peer_step_check.py --algo sac)
  - initialisation: both use torch's default Linear init; SB3's SAC actor has its own last layers (mean,
    log-std) on a shared (400, 300) trunk, as ours does
  - Adam's epsilon: torch's default 1e-8 on both sides
  - the schedule's phase: SB3 trains after every 64 collected steps once past learning_starts, we after
    every env step that is a multiple of 64 past learning_starts; both do 64 gradient steps per 64 env steps
  - TD3's warm-up: SB3 adds its exploration noise N(0, 0.1) to the 10,000 uniformly random warm-up actions too
    (OffPolicyAlgorithm._sample_action adds the noise after either branch, then clips to [-1, 1]), ours adds
    it to the policy's actions only, so SB3's first episodes differ from ours and its warm-up actions sit a
    little more at the bounds; SAC has no action noise, so its warm-up is the same on both sides. It is left as
    SB3 does it in mode `sb3`; `--warmup-noise off` removes it (SB3's TD3 with _sample_action passing no noise
    before learning_starts), recorded as mode `sb3-quiet-warmup`
Evaluation: ours exactly, 10 episodes of the deterministic policy every 10,000 env steps and at the end,
episode i of every evaluation from reset(seed=seed + 10,000 + i) of a separate, plain env.
"""

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers the *BulletEnv-v0 ids)
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tools one folder up: run.py
from run import environment, git_commit, stamp, write_atomically  # noqa: E402  (the same provenance and records)

PACKAGES = ("torch", "gymnasium", "numpy", "pybullet", "pybullet_envs_gymnasium", "stable-baselines3")


def settings(algo: str, learning_starts: int = 10_000) -> dict:
    """The keyword arguments of SB3's SAC or TD3 that give our defaults (see the module docstring)."""
    common = dict(buffer_size=1_000_000, gamma=0.98, tau=0.02, learning_starts=learning_starts, train_freq=64,
                  gradient_steps=64, policy_kwargs=dict(net_arch=[400, 300]))
    if algo == "sac":
        return dict(common, learning_rate=7.3e-4, batch_size=256, ent_coef="auto_1.0", target_entropy="auto",
                    target_update_interval=1)
    return dict(common, learning_rate=1e-3, batch_size=100, policy_delay=2, target_policy_noise=0.2,
                target_noise_clip=0.5)


def evaluate(model, env, episodes: int, seed: int) -> float:
    """Our protocol: the mean return of `episodes` deterministic episodes, episode i from reset(seed=seed + i)."""
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def mode(args) -> str:
    """The records' mode: `sb3`, or `sb3-quiet-warmup` for SB3's TD3 without noise on its warm-up actions."""
    return "sb3" if args.warmup_noise == "on" else "sb3-quiet-warmup"


def td3_with_quiet_warmup():
    """SB3's TD3 with ours' warm-up: no exploration noise on the uniformly random actions before learning_starts."""
    from stable_baselines3 import TD3

    class TD3QuietWarmup(TD3):
        def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
            quiet = self.num_timesteps < learning_starts
            return super()._sample_action(learning_starts, None if quiet else action_noise, n_envs)

    return TD3QuietWarmup


def run_one(args, seed: int, command: str, commit: str) -> dict:
    """Train SB3's agent for one seed with our evaluation, and return its record."""
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    class Evaluation(BaseCallback):
        """Our evaluation every --eval-frequency env steps; the training episodes' returns, as run.py keeps them."""

        def __init__(self):
            super().__init__()
            self.curve, self.train_returns, self.return_, self.learning_start = [], [], 0.0, None

        def _on_step(self) -> bool:
            self.return_ += float(self.locals["rewards"][0])
            if self.locals["dones"][0]:
                self.train_returns.append([self.num_timesteps, self.return_])
                self.return_ = 0.0
            if self.learning_start is None and self.num_timesteps > args_sb3["learning_starts"]:
                self.learning_start = (time.time(), self.num_timesteps)
            if args.eval_frequency > 0 and self.num_timesteps % args.eval_frequency == 0:
                self.curve.append([self.num_timesteps, evaluate(self.model, eval_env, args.eval_episodes, seed + 10_000)])
            return True

    args_sb3 = settings(args.algo, args.learning_starts)
    env, eval_env = gym.make(args.env_id), gym.make(args.env_id)
    if args.algo == "td3":
        dims = env.action_space.shape[0]
        args_sb3["action_noise"] = NormalActionNoise(np.zeros(dims), 0.1 * np.ones(dims))
    algorithm = SAC if args.algo == "sac" else TD3 if args.warmup_noise == "on" else td3_with_quiet_warmup()
    agent = algorithm("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **args_sb3)
    callback = Evaluation()
    start = time.time()
    agent.learn(total_timesteps=args.total_timesteps, callback=callback)
    if not callback.curve or callback.curve[-1][0] != args.total_timesteps:  # the final policy
        callback.curve.append([args.total_timesteps, evaluate(agent, eval_env, args.eval_episodes, seed + 10_000)])
    end = time.time()
    learning = callback.learning_start
    sps = (args.total_timesteps - learning[1]) / (end - learning[0]) if learning else None
    return dict(env_id=args.env_id, mode=mode(args), seed=seed, command=command, commit=commit.removesuffix("+dirty"),
                dirty=commit.endswith("+dirty"), **environment(PACKAGES), start=stamp(start), end=stamp(end), returncode=0,
                status="finished", failure=None, resumed_from=None, attempts=1, wall_s=end - start, sps=sps,
                gps=sps, curve=callback.curve, train_returns=callback.train_returns, learning={},
                sb3_settings={k: repr(v) for k, v in args_sb3.items()})


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["sac", "td3"], required=True)
    parser.add_argument("--env-id", required=True)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--total-timesteps", type=int, required=True)
    parser.add_argument("--eval-frequency", type=int, default=10_000, help="env steps between evaluations (0: at the end)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--learning-starts", type=int, default=10_000,
                        help="uniformly random steps before learning (our default; smaller only for tests)")
    parser.add_argument("--warmup-noise", choices=["on", "off"], default="on",
                        help="TD3: SB3's exploration noise on the random warm-up actions too (on, SB3's way) or not "
                             "(off, ours; mode sb3-quiet-warmup)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (one run at a time)")
    parser.add_argument("--out", type=Path, required=True, help="the sweep's folder: records/ go there")
    args = parser.parse_args()
    if args.warmup_noise == "off" and args.algo != "td3":
        parser.error("--warmup-noise off is TD3's: SAC has no action noise, so its warm-up is ours already")
    try:
        import stable_baselines3
    except ImportError:
        parser.error("Stable-Baselines3 is not installed here; make its environment with: python3 -m venv ../venv-sb3 "
                     "&& ../venv-sb3/bin/pip install -r benchmarks/reports/requirements-sb3.txt")
    try:
        gym.spec(args.env_id)
    except gym.error.Error as e:
        parser.error(f"unknown env id {args.env_id!r} ({e})")
    torch.set_num_threads(args.threads)
    records = args.out / "records"
    records.mkdir(parents=True, exist_ok=True)
    commit = git_commit()  # of the code that runs, taken before it runs
    print(f"stable-baselines3 {stable_baselines3.__version__}, {args.algo} on {args.env_id}, seeds {args.seeds}", flush=True)
    for seed in args.seeds:
        command = shlex.join(["benchmarks/reports/peer_sb3.py", "--algo", args.algo, "--env-id", args.env_id,
                              "--seed", str(seed), "--total-timesteps", str(args.total_timesteps),
                              "--learning-starts", str(args.learning_starts), "--eval-frequency",
                              str(args.eval_frequency), "--eval-episodes", str(args.eval_episodes)]
                             + (["--warmup-noise", "off"] if args.warmup_noise == "off" else []))
        path = records / f"{args.env_id.replace('/', '_')}__{mode(args)}__{seed}.json"
        if path.exists():
            old = json.loads(path.read_text())
            if shlex.split(old["command"])[1:] != shlex.split(command)[1:]:  # the script's path aside: it moved once
                sys.exit(f"peer_sb3.py: error: {path} was made with another command: {old['command']} (now {command})")
            if old["returncode"] == 0:
                print(f"seed {seed}: done already ({path})", flush=True)
                continue
        record = run_one(args, seed, command, commit)
        write_atomically(path, json.dumps(record))
        print(f"seed {seed}: final evaluation {record['curve'][-1][1]:.1f} after {record['wall_s']:.0f} s -> {path}",
              flush=True)


if __name__ == "__main__":
    main()
