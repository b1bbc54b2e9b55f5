"""Time one gradient step of maper_rainbow.py per replay mode, the modes alternating every few steps
inside one process (as benchmarks/diagnostics/gradient_step.py does for SAC and TD3), so that a shared, noisy
machine slows all of them alike. The step mirrors the training loop with the script's own functions
(noise reset, sample, losses, Eq. (5), clipped Adam step, priority update, loss weights), at the
paper's sizes (batch 32, n = 20, 18 actions) on a frame replay holding 50k random frames.

  python benchmarks/diagnostics/rainbow_step.py
  python benchmarks/diagnostics/rainbow_step.py --model-hidden-size 256
  python benchmarks/diagnostics/rainbow_step.py --phases    (also where the time of a step goes)

--baseline DIR also times the maper_rainbow.py of another checkout (e.g. `git worktree add /tmp/base
572e0f3`), interleaved with this one, mode by mode, and reports this step's time over the baseline's.
"""

import argparse
import importlib.util
import inspect
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import maper_rainbow as m  # noqa: E402
from common import DynamicLossWeights  # noqa: E402

MODES = {"uniform": ("uniform", "none"), "per": ("per", "none"), "maper": ("maper", "both")}
ACTIONS = 18


def load_script(path: Path):
    """maper_rainbow.py of another checkout, as a module of its own (it imports this checkout's common/)."""
    spec = importlib.util.spec_from_file_location(f"maper_rainbow_{abs(hash(str(path)))}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_agent(m, replay: str, heads: str, stored: int, extra: dict):
    torch.manual_seed(0)
    args = m.Args(replay=replay, model_heads=heads, **extra)
    flags = dict(reward_head=heads == "both", transition_head=heads == "both")
    net, target = m.MaCN(ACTIONS, args, **flags), m.MaCN(ACTIONS, args, **flags)
    target.load_state_dict(net.state_dict())
    rb = m.FrameReplay(stored + 1000, args.n_step, args.gamma, "cpu", prioritized=replay != "uniform", alpha=args.per_alpha,
                       seed=0)
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (1000, 84, 84), dtype=np.uint8)
    for t in range(stored):
        end = t % 1000 == 999
        rb.add(frames[t % 1000], int(rng.integers(ACTIONS)), float(rng.choice([0.0, 1.0], p=[0.9, 0.1])), False, end,
               final_frame=frames[0] if end else None)
    k = 1 + 2 * (heads == "both")
    optimizer = (m.make_optimizer(net, args) if hasattr(m, "make_optimizer")  # older scripts: plain Adam
                 else torch.optim.Adam(net.parameters(), lr=args.learning_rate, eps=args.adam_eps))
    bounds = (args.v_min, args.v_max) if "v_min" in inspect.signature(m.losses).parameters else ()  # older: none
    return dict(m=m, args=args, net=net, target=target, rb=rb, xi=torch.ones(k), weights=DynamicLossWeights(k),
                optimizer=optimizer, support=torch.linspace(args.v_min, args.v_max, args.num_atoms), bounds=bounds)


PHASES = ["noise", "sample", "losses", "backward", "clip", "adam", "priorities"]


def gradient_step(a: dict, clock=None):
    """One step; with `clock` (a list) its start time and the time after each of PHASES are appended to it."""
    tick = clock.append if clock is not None else lambda _: None
    tick(time.perf_counter())
    m, args, net = a["m"], a["args"], a["net"]
    net.reset_noise()
    a["target"].reset_noise()
    tick(time.perf_counter())
    batch = a["rb"].sample(args.batch_size, 0.5)
    tick(time.perf_counter())
    errors, _ = m.losses(net, a["target"], batch, a["support"], args.td_reward, *a["bounds"])
    component_losses = (batch.weights * errors).mean(1)
    loss = (a["xi"] * component_losses).sum()
    tick(time.perf_counter())
    a["optimizer"].zero_grad()
    loss.backward()
    tick(time.perf_counter())
    torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
    tick(time.perf_counter())
    a["optimizer"].step()
    tick(time.perf_counter())
    with torch.no_grad():
        if args.replay != "uniform":
            a["rb"].update_priorities(batch.slots, m.priorities(errors, a["xi"], args.replay))
        a["weights"].add(component_losses)
    if a["weights"].steps == args.loss_window:
        a["xi"] = torch.as_tensor(a["weights"].end_window(), dtype=torch.float32)
    tick(time.perf_counter())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=20, help="rounds of --steps steps per mode")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--stored", type=int, default=50_000)
    parser.add_argument("--model-hidden-size", type=int, default=None, help="override the script's default")
    parser.add_argument("--baseline", type=Path, default=None, help="a checkout whose maper_rainbow.py to time alongside")
    parser.add_argument("--phases", action="store_true",
                        help="also time each phase of the step (noise, sample, losses, ...) in this checkout's modes")
    args = parser.parse_args()
    extra = {} if args.model_hidden_size is None else dict(model_hidden_size=args.model_hidden_size)
    scripts = {"": m}
    if args.baseline is not None:
        scripts["baseline "] = load_script(args.baseline.resolve() / "maper_rainbow.py")
    agents = {prefix + name: make_agent(module, *flags, stored=args.stored, extra=extra)
              for name, flags in MODES.items() for prefix, module in scripts.items()}
    times = {name: [] for name in agents}
    phases = {name: [] for name in MODES}  # (steps, len(PHASES)) seconds per mode
    for round_ in range(args.rounds + 2):  # the first two rounds warm up
        for name, agent in agents.items():
            clock = [] if args.phases and name in MODES else None
            start = time.perf_counter()
            for _ in range(args.steps):
                gradient_step(agent, clock)
            if round_ >= 2:
                times[name].append((time.perf_counter() - start) / args.steps)
                if clock is not None:
                    phases[name] += np.diff(np.reshape(clock, (args.steps, len(PHASES) + 1)), axis=1).tolist()
    print(f"`python benchmarks/diagnostics/rainbow_step.py {' '.join(sys.argv[1:])}` (torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, batch 32, model head width {agents['maper']['args'].model_hidden_size})\n")
    print("| mode | ms per gradient step (median of rounds) | time / per |" + (" time / baseline |" if args.baseline else "")
          + "\n|---|---|---|" + ("---|" if args.baseline else ""))
    for name, values in times.items():
        prefix = "baseline " if name.startswith("baseline ") else ""
        row = f"| {name} | {np.median(values) * 1e3:.2f} | {np.median(values) / np.median(times[prefix + 'per']):.3f} |"
        if args.baseline:
            row += f" {np.median(values) / np.median(times['baseline ' + name.removeprefix('baseline ')]):.3f} |"
        print(row)
    if args.phases:  # the phases' clock reads add a little to the timed steps above
        print("\n| mode | " + " | ".join(PHASES) + " | sum |\n|---|" + "---|" * (len(PHASES) + 1))
        for name, values in phases.items():
            medians = np.median(values, axis=0) * 1e3
            print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in medians) + f" | {medians.sum():.2f} |")
        print("\n(ms, medians over the steps)")


if __name__ == "__main__":
    main()
