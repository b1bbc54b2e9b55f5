"""How much of a gradient step `common/` costs: the prioritised buffer's sample and priority update
and the loss-weight bookkeeping, timed alone at the sizes of maper_sac.py on HumanoidBulletEnv-v0
(1e6 capacity, 44-dim states, 17-dim actions, batch 256; --batch-size 100 for TD3), on the CPU.

With --results pointing at a speed benchmark's results.csv (benchmarks/run.py), it also reports
common/'s share of the time per gradient step measured there (1 / charts/gradient_steps_per_second,
which includes sampling and priority updates), for each mode.

  python benchmarks/diagnostics/common_share.py --results benchmarks/results/sac_humanoid_speed/results.csv
"""

import argparse
import csv
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from common import DynamicLossWeights, ReplayBuffer  # noqa: E402


def time_per_call(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, help="results.csv of a speed benchmark with 64/64 steps")
    parser.add_argument("--stored", type=int, default=200_000, help="transitions in the buffer")
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--batch-size", type=int, default=256, help="256 for SAC, 100 for TD3")
    args = parser.parse_args()
    if not args.batch_size <= args.stored <= 1_000_000:
        parser.error(f"--stored must be from --batch-size ({args.batch_size}) to the buffer's 1,000,000, got {args.stored}")
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    device = torch.device("cpu")
    buffers = {}
    for prioritized in (False, True):
        rb = ReplayBuffer(1_000_000, (44,), (17,), device, prioritized=prioritized, alpha=0.7, seed=0)
        for start in range(0, args.stored, 10_000):  # in chunks of 10,000, the last one shorter
            n = min(10_000, args.stored - start)
            rb.add(rng.standard_normal((n, 44)), rng.standard_normal((n, 44)), rng.uniform(-1, 1, (n, 17)),
                   rng.standard_normal(n), np.zeros(n))
        buffers[prioritized] = rb
    buffers[True].update_priorities(np.arange(args.stored), rng.exponential(size=args.stored))  # a spread
    weights = DynamicLossWeights(3)
    batch_size = args.batch_size
    sigma = torch.rand(batch_size).exp()
    losses = torch.rand(3)

    def prioritized_step():
        batch = buffers[True].sample(batch_size, 0.5)
        buffers[True].update_priorities(batch.indices, sigma)
        weights.add(losses)

    def uniform_step():
        buffers[False].sample(batch_size, 0.5)
        weights.add(losses)

    timings = {
        "uniform: sample + loss weights": time_per_call(uniform_step, args.repeats),
        "prioritised: sample + update_priorities + loss weights": time_per_call(prioritized_step, args.repeats),
        "prioritised: sample alone": time_per_call(lambda: buffers[True].sample(batch_size, 0.5), args.repeats),
        "add one transition (prioritised)": time_per_call(
            lambda: buffers[True].add(np.zeros((1, 44)), np.zeros((1, 44)), np.zeros((1, 17)), np.zeros(1),
                                      np.zeros(1)), args.repeats),
    }
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {len(buffers[True])} stored of 1e6, "
          f"batch {batch_size}\n")
    print("| common/ per gradient step | µs |\n|---|---|")
    for name, seconds in timings.items():
        print(f"| {name} | {seconds * 1e6:.0f} |")

    if args.results:
        gps = defaultdict(list)  # gradient steps per second after learning starts, per mode
        with open(args.results) as f:
            for row in csv.DictReader(f):
                if row.get("gps"):
                    gps[row["mode"]].append(float(row["gps"]))
        prioritized = timings["prioritised: sample + update_priorities + loss weights"]
        uniform = timings["uniform: sample + loss weights"]
        print("\n| mode | time per gradient step (1/gradient steps per s), ms | common/ per gradient step, ms | share |")
        print("|---|---|---|---|")
        for mode, values in gps.items():
            step = 1.0 / np.mean(values)
            mine = uniform if mode in ("uniform", "macn") else prioritized
            print(f"| {mode} | {step * 1e3:.2f} | {mine * 1e3:.3f} | {mine / step:.1%} |")

if __name__ == "__main__":
    main()
