"""Time one gradient step of maper_sac.py or maper_td3.py per replay mode, the modes alternating
every few steps inside one process, so that a shared, noisy machine slows all of them alike.

Whole-run speed comparisons (benchmarks/run.py --ratio-to per) also include env steps, and on a shared
machine two runs of the very same configuration can differ by 10-20%; this isolates what MaCN and
MaPER add to a gradient step. The step below mirrors the scripts' training loops (same functions,
same order: sample, critic errors, Eq. (5) loss and its step, the actor (SAC: and temperature)
update, target update, priority update), at HumanoidBulletEnv-v0's sizes (44-dim states, 17-dim
actions), a 1e6 buffer holding 200k random transitions, on the CPU.

  python benchmarks/diagnostics/gradient_step.py --script maper_sac.py
  python benchmarks/diagnostics/gradient_step.py --script maper_td3.py --batch-size 100

--baseline DIR also times the script of another checkout (e.g. `git worktree add /tmp/base 3da0402`), with
that checkout's own common/, interleaved with this one mode by mode, and reports this step's time over
the baseline's. A checkout without the script's `soft_update` is timed as those scripts ran: plain Adam
and one lerp_ per parameter for the targets.
"""

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
OBS_DIM, ACTION_DIM = 44, 17
MODES = {"uniform": ("uniform", "none"), "per": ("per", "none"), "maper": ("maper", "both")}


def load_script(script: str, checkout: Path):
    """`script` of `checkout` as a module, with the common/ of that checkout (each imported under its own
    name; sys.modules is left as it was for the other checkout)."""
    ours = {name: mod for name, mod in sys.modules.items() if name == "common" or name.startswith("common.")}
    for name in ours:
        del sys.modules[name]
    sys.path.insert(0, str(checkout))
    try:
        spec = importlib.util.spec_from_file_location(f"{script[:-3]}_{abs(hash(str(checkout)))}", checkout / script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        module.common = sys.modules["common"]  # that checkout's ReplayBuffer and DynamicLossWeights
    finally:
        sys.path.remove(str(checkout))
        for name in [name for name in sys.modules if name == "common" or name.startswith("common.")]:
            del sys.modules[name]
        sys.modules.update(ours)
    return module


def make_agent(m, script: str, replay: str, heads: str, rb_seed: int, stored: int):
    """The networks, optimizers and a buffer of 200k random transitions, as `m`'s training loop makes them."""
    torch.manual_seed(0)
    new_style = hasattr(m, "soft_update")  # fused Adam and one foreach lerp for the targets
    space = gym.spaces.Box(-1, 1, (ACTION_DIM,))
    flags = dict(reward_head=heads == "both", transition_head=heads == "both")
    critics = [m.MaCN(OBS_DIM, ACTION_DIM, (400, 300), **flags) for _ in range(4)]
    for online, target in zip(critics[:2], critics[2:]):
        target.load_state_dict(online.state_dict())
    actor = m.Actor(OBS_DIM, space, (400, 300))
    adam = dict(lr=1e-3, fused=True) if new_style else dict(lr=1e-3)
    agent = dict(m=m, critics=critics, actor=actor, replay=replay, steps=0, new_style=new_style,
                 q_opt=torch.optim.Adam([*critics[0].parameters(), *critics[1].parameters()], **adam),
                 actor_opt=torch.optim.Adam(actor.parameters(), **adam))
    if script == "maper_td3.py":
        agent["actor_target"] = m.Actor(OBS_DIM, space, (400, 300))
        agent["actor_target"].load_state_dict(actor.state_dict())
    else:
        agent["log_alpha"] = torch.zeros((), requires_grad=True)
        agent["alpha_opt"] = torch.optim.Adam([agent["log_alpha"]], **adam)
    rng = np.random.default_rng(rb_seed)
    rb = m.common.ReplayBuffer(1_000_000, (OBS_DIM,), (ACTION_DIM,), torch.device("cpu"), prioritized=replay != "uniform",
                      alpha=0.7, seed=rb_seed)
    for start in range(0, stored, 10_000):  # in chunks of 10,000, the last one shorter
        n = min(10_000, stored - start)
        rb.add(rng.standard_normal((n, OBS_DIM)), rng.standard_normal((n, OBS_DIM)),
               rng.uniform(-1, 1, (n, ACTION_DIM)), rng.standard_normal(n), np.zeros(n))
    agent["rb"] = rb
    k = 1 + 2 * (heads == "both")
    agent["xi"], agent["weights"] = torch.ones(k), m.common.DynamicLossWeights(k)
    return agent


def gradient_step(script: str, a: dict, batch_size: int):
    m = a["m"]
    qf1, qf2, qf1_t, qf2_t = a["critics"]
    batch = a["rb"].sample(batch_size, 0.5)
    w = batch.weights
    if script == "maper_td3.py":
        delta_q, squared, _ = m.critic_errors(qf1, qf2, qf1_t, qf2_t, a["actor_target"], batch, 0.98, "model", 0.2, 0.5)
    else:
        alpha = a["log_alpha"].exp().detach()
        delta_q, squared, _ = m.critic_errors(qf1, qf2, qf1_t, qf2_t, a["actor"], alpha, batch, 0.98, "model")
    component_losses = (w * squared).mean(2).sum(1)
    qf_loss = (a["xi"] * component_losses).sum()
    a["q_opt"].zero_grad()
    qf_loss.backward()
    a["q_opt"].step()
    a["steps"] += 1
    online, target = [*qf1.parameters(), *qf2.parameters()], [*qf1_t.parameters(), *qf2_t.parameters()]
    if script == "maper_td3.py":
        if a["steps"] % 2 == 0:
            qf1.requires_grad_(False)
            actor_loss = -(w * qf1(batch.obs, a["actor"](batch.obs))[0]).mean()
            a["actor_opt"].zero_grad()
            actor_loss.backward()
            a["actor_opt"].step()
            qf1.requires_grad_(True)
            online += list(a["actor"].parameters())
            target += list(a["actor_target"].parameters())
        else:
            online, target = [], []
    else:
        qf1.requires_grad_(False)
        qf2.requires_grad_(False)
        pi, log_pi = a["actor"].get_action(batch.obs)[:2]  # [:2]: older checkouts return 3
        actor_loss = (w * (alpha * log_pi - torch.min(qf1(batch.obs, pi)[0], qf2(batch.obs, pi)[0]))).mean()
        a["actor_opt"].zero_grad()
        actor_loss.backward()
        a["actor_opt"].step()
        qf1.requires_grad_(True)
        qf2.requires_grad_(True)
        alpha_loss = (w * (-a["log_alpha"].exp() * (log_pi.detach() - ACTION_DIM))).mean()
        a["alpha_opt"].zero_grad()
        alpha_loss.backward()
        a["alpha_opt"].step()
    with torch.no_grad():
        if a["new_style"] and online:
            m.soft_update(target, online, 0.02)
        else:
            for p, tp in zip(online, target):
                tp.lerp_(p, 0.02)
        if a["replay"] != "uniform":
            a["rb"].update_priorities(batch.indices, m.priorities(delta_q, squared, a["xi"], a["replay"]))
        a["weights"].add(component_losses)
    if a["weights"].steps == 64:
        a["xi"] = torch.as_tensor(a["weights"].end_window(), dtype=torch.float32)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--script", choices=["maper_sac.py", "maper_td3.py"], required=True)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=30, help="rounds of --steps steps per mode")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--stored", type=int, default=200_000)
    parser.add_argument("--baseline", type=Path, default=None, help="a checkout whose script to time alongside")
    args = parser.parse_args()
    if not args.batch_size <= args.stored <= 1_000_000:
        parser.error(f"--stored must be from --batch-size ({args.batch_size}) to the buffer's 1,000,000, got {args.stored}")
    scripts = {"": load_script(args.script, ROOT)}
    if args.baseline is not None:
        scripts["baseline "] = load_script(args.script, args.baseline.resolve())
    agents = {prefix + name: make_agent(module, args.script, *flags, rb_seed=0, stored=args.stored)
              for name, flags in MODES.items() for prefix, module in scripts.items()}
    times = {name: [] for name in agents}
    for round_ in range(args.rounds + 2):  # the first two rounds warm up
        for name, agent in agents.items():
            start = time.perf_counter()
            for _ in range(args.steps):
                gradient_step(args.script, agent, args.batch_size)
            if round_ >= 2:
                times[name].append((time.perf_counter() - start) / args.steps)
    print(f"`python benchmarks/diagnostics/gradient_step.py {' '.join(sys.argv[1:])}` (torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, batch {args.batch_size})\n")
    print("| mode | ms per gradient step (median of rounds) | time / per |" + (" time / baseline |" if args.baseline else "")
          + "\n|---|---|---|" + ("---|" if args.baseline else ""))
    for name, values in times.items():
        prefix = "baseline " if name.startswith("baseline ") else ""
        row = f"| {name} | {np.median(values) * 1e3:.2f} | {np.median(values) / np.median(times[prefix + 'per']):.3f} |"
        if args.baseline:
            row += f" {np.median(values) / np.median(times['baseline ' + name.removeprefix('baseline ')]):.3f} |"
        print(row)


if __name__ == "__main__":
    main()
