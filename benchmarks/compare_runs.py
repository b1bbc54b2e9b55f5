"""Several runs' logged scalars side by side: for each tag, the mean of each run's values in equal bins of
env steps (one row per run). Meant for reading two variants of one run against each other, e.g. DER's
PER against MaCN + PER on one game and seed:

  python benchmarks/compare_runs.py benchmarks/results/atari100k_der_ls1600/runs/ALE_KungFuMaster-v5__maper__1 \\
      benchmarks/results/atari100k_diag/runs/ALE_KungFuMaster-v5__macn-per__1 \\
      --tags charts/episodic_return losses/td_error charts/q_estimate --bins 5

A tag a run did not log shows as "-".
"""

import argparse
from pathlib import Path

import numpy as np

from run import read_scalars  # benchmarks/run.py, beside this file


def binned_means(points: list, edges: np.ndarray) -> list:
    """Mean of the values whose step falls in [edges[i], edges[i+1]) (the last bin includes its end); NaN
    where a bin is empty."""
    steps = np.array([s for s, _ in points], dtype=float)
    values = np.array([v for _, v in points], dtype=float)
    bins = np.clip(np.searchsorted(edges, steps, side="right") - 1, 0, len(edges) - 2)
    inside = (steps >= edges[0]) & (steps <= edges[-1])
    return [float(values[inside & (bins == i)].mean()) if (inside & (bins == i)).any() else float("nan")
            for i in range(len(edges) - 1)]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="TensorBoard folders")
    parser.add_argument("--tags", nargs="+", default=["charts/episodic_return", "losses/td_error", "charts/q_estimate"])
    parser.add_argument("--bins", type=int, default=5, help="equal bins of env steps")
    parser.add_argument("--total", type=int, default=100_000, help="last env step of the bins")
    args = parser.parse_args()
    if args.bins < 1:
        parser.error("--bins must be at least 1")
    missing = [str(run) for run in args.runs if not run.is_dir()]
    if missing:
        parser.error(f"not a folder: {', '.join(missing)}")
    edges = np.linspace(0, args.total, args.bins + 1)
    scalars = {run: read_scalars(run) for run in args.runs}
    header = " | ".join(f"{edges[i] / 1000:g}k-{edges[i + 1] / 1000:g}k" for i in range(args.bins))
    for tag in args.tags:
        print(f"\n{tag}\n| run | {header} |\n|---|" + "---|" * args.bins)
        for run in args.runs:
            points = scalars[run].get(tag)
            cells = ["-"] * args.bins if not points else [f"{m:.3g}" for m in binned_means(points, edges)]
            print(f"| {run.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
