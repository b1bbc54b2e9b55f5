"""Are one mode's late evaluations less steady than another's? (The base check's TD3 Hopper final return.)

Our plain TD3 on HopperBulletEnv-v0 learns as fast as Stable-Baselines3's (the mean evaluation return) but ends
lower (the final return), by runs that fall apart late. This counts, per mode of a cell, the evaluations from
--from-step on (and their mean per run: a late score steadier than the final one), those that fall below --below,
and the runs that have one, and says how unlikely the split between two modes is were a low as likely in both
(one-sided hypergeometric tails: of the N items of both modes, K low, the chance that the first mode's n hold k or
more of them); and each late evaluation's mean over the runs, step by step, with how many runs reach --good. Counted
by runs, the items are independent; counted by evaluations they are not (one run's evaluations follow one policy),
so that chance understates the real one.

  python benchmarks/diagnostics/late_lows.py --cells benchmarks/results/cc150k/td3_hopper \
      benchmarks/results/cc150k_base10/td3_hopper --compare uniform sb3 --compare uniform sb3-quiet-warmup

Folders of the same name are one cell, as in cells.py. Only records of exit code 0 count.
"""

import argparse
import sys
from math import comb
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: cells.py
from cells import load_cell  # noqa: E402


def upper_tail(total: int, lows: int, drawn: int, at_least: int) -> float:
    """P(X >= at_least) for X hypergeometric: `drawn` items of `total`, of which `lows` are low."""
    ways = sum(comb(lows, k) * comb(total - lows, drawn - k) for k in range(at_least, min(lows, drawn) + 1))
    return ways / comb(total, drawn)


def late_lows(curves: dict, from_step: int, below: float) -> dict:
    """One mode's {seed: curve}: its late evaluations, the low ones as (seed, step, return), and the runs with one."""
    late = [(seed, step, value) for seed, curve in sorted(curves.items()) for step, value in curve if step >= from_step]
    lows = [item for item in late if item[2] < below]
    per_run = ([value for step, value in curve if step >= from_step] for curve in curves.values())
    run_means = [np.mean(values) for values in per_run if values]
    return dict(runs=len(curves), evaluations=len(late), lows=lows, low_runs=len({seed for seed, _, _ in lows}),
                late_mean=(float(np.mean(run_means)), float(np.std(run_means))) if run_means else (float("nan"),) * 2,
                low_finals=[(seed, curve[-1][1]) for seed, curve in sorted(curves.items()) if curve[-1][1] < below])


def split_chance(first: dict, second: dict, unit: str) -> float:
    """The chance of the first mode holding its share of the lows or more (unit: "runs" or "evaluations")."""
    count = (lambda m: m["low_runs"]) if unit == "runs" else (lambda m: len(m["lows"]))
    return upper_tail(first[unit] + second[unit], count(first) + count(second), first[unit], count(first))


def report(cell: dict, title: str, from_step: int, below: float, pairs: list, good: float = 2000.0) -> str:
    modes = {mode: late_lows(curves, from_step, below) for mode, curves in cell.items()}
    lines = [f"## {title}: evaluations from {from_step:,} steps on below {below:,.0f}", "",
             "| mode | runs | late evaluations | their mean per run, mean ± std | below | runs with one | finals below | "
             "the low ones: return (seed, step) |", "|---|---|---|---|---|---|---|---|"]
    for mode, m in modes.items():
        which = ", ".join(f"{value:,.0f} ({seed}, {step // 1000}k)" for seed, step, value in m["lows"]) or "none"
        lines.append(f"| {mode} | {m['runs']} | {m['evaluations']} | {m['late_mean'][0]:,.0f} ± {m['late_mean'][1]:,.0f} | "
                     f"{len(m['lows'])} | {m['low_runs']} | {len(m['low_finals'])} | {which} |")
    lines.append("")
    for a, b in pairs:
        if a not in modes or b not in modes:
            raise SystemExit(f"late_lows.py: error: --compare {a} {b}: the cell has modes {', '.join(modes)}")
        lines.append(f"- {a} against {b}: P(as many lows in {a} or more | as likely in both) = "
                     f"{split_chance(modes[a], modes[b], 'runs'):.3f} by runs, "
                     f"{split_chance(modes[a], modes[b], 'evaluations'):.3f} by evaluations (not independent)")
    lines += ["", f"Each late evaluation's mean over the runs (how many of them at {good:,.0f} or more):", "",
              "| step | " + " | ".join(modes) + " |", "|---|" + "---|" * len(modes)]
    steps = sorted({step for curves in cell.values() for curve in curves.values() for step, _ in curve
                    if step >= from_step})
    for step in steps:
        cells = []
        for curves in cell.values():
            values = [value for curve in curves.values() for s, value in curve if s == step]
            cells.append(f"{np.mean(values):,.0f} ({sum(v >= good for v in values)}/{len(values)})" if values else "")
        lines.append(f"| {step:,} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", type=Path, nargs="+", required=True, help="the cell's folders (one name)")
    parser.add_argument("--from-step", type=int, default=90_000, help="count the evaluations at this step and later")
    parser.add_argument("--below", type=float, default=800.0, help="an evaluation below this return is a low one")
    parser.add_argument("--good", type=float, default=2000.0,
                        help="the step-by-step table counts the runs at or above this return")
    parser.add_argument("--compare", nargs=2, action="append", default=[], metavar=("MODE", "OTHER"),
                        help="the chance that MODE holds its share of the lows or more, were they as likely in both")
    args = parser.parse_args()
    if len({folder.name for folder in args.cells}) != 1:
        parser.error("--cells takes the folders of one cell (one name), as cells.py joins them")
    cell, _, title = load_cell(*args.cells)
    print(report(cell, title, args.from_step, args.below, args.compare, args.good), end="")


if __name__ == "__main__":
    main()
