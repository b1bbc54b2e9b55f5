"""The MBPO check's report (docs/reproducing.md): plain MBPO, MBPO + MaPER and plain SAC on Hopper-v5 beside
MBPO's published curve, at a budget that one 3-hour work period can finish (30k env steps here; 60k on a machine
that keeps a process 4-6 h):

  python benchmarks/reports/mbpo_hopper.py --budget 30000 --mbpo benchmarks/results/mbpo_hopper30k \
      --sac benchmarks/results/sac_hopper30k --out benchmarks/results/mbpo_hopper30k/report.md

From the records of benchmarks/run.py (only runs of exit code 0 that reached the budget count), per seed at
each published step up to the budget: the evaluation return, the episode length and the forward distance (a
Hopper that stands still for 1,000 steps scores ~1,000 without moving), each mode's mean and std (ddof 0) over
seeds, what a run cost (its wall-clock and, for MBPO, the minutes of an epoch's model training, rollouts and
SAC updates), the criterion, MBPO + MaPER against plain MBPO over the same window (Figure 3's comparison: each
mode's mean and rliable's probability of improvement), and a figure of every mode's mean curve with its 95%
interval over seeds (rliable's bootstrap) and the published points with their std.

The published curve is MBPO's official one on Hopper-v2: the authors' TensorFlow mean ± std over seeds, from their
released results as plotted in Xingyu-Lin/mbpo_pytorch (results/hopper.png), read off the plot's pixels to about
± 20. The criterion: plain MBPO's mean over seeds of its mean evaluation return over the evaluations from 20k to
the budget is at least 550 (the published 20k point, the window's lowest), and above plain SAC's over the same
evaluation steps, with the hoppers moving forward (a mean forward distance of at least 0.5 m at those evaluations).

Writes --out (markdown, also printed) and the figure beside it, its name with .png (report.md: report.png).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tools one folder up: cells.py
import cells  # noqa: E402  (benchmarks/cells.py: one run's evaluation curve and score)

PUBLISHED = {10_000: (360, 150), 15_000: (480, 180), 20_000: (550, 195), 25_000: (610, 170), 30_000: (710, 150),
             40_000: (920, 305), 50_000: (1_770, 770), 60_000: (2_660, None)}  # MBPO, Hopper-v2: (mean, std or None)
WINDOW_START = 20_000  # the criterion's window: the evaluations from here to the budget
GOOD = 550  # the published mean at 20k, the lowest in the window
FORWARD_MIN = 0.5  # metres: a hopper that moves at all goes further in an episode than this
SEEDS = 3  # the protocol's seeds per mode: fewer give a partial verdict
MODES = {("maper_mbpo.py", "uniform"): "MBPO", ("maper_mbpo.py", "maper"): "MBPO + MaPER",
         ("maper_sac.py", "uniform"): "SAC"}
PARTS = ["model_training", "rollouts", "sac_updates"]  # maper_mbpo.py's time/{part}_s, one value per epoch


def load(budget: int, *folders: Path) -> tuple:
    """({label: {seed: record}} of the finished Hopper-v5 runs in the folders' records/ that reached `budget`,
    labelled by MODES; [names of the finished runs that stopped short of it])."""
    runs, short = {}, []
    for path in [p for folder in folders for p in sorted((folder / "records").glob("*.json"))]:
        record = json.loads(path.read_text())
        script = next((s for s, _ in MODES if s in record.get("command", "")), None)
        label = MODES.get((script, record.get("mode")))
        if record.get("returncode") != 0 or label is None or record.get("env_id") != "Hopper-v5":
            continue
        if not record["curve"] or record["curve"][-1][0] < budget:
            short.append(f"{label} seed {record['seed']} ({path})")
            continue
        seeds = runs.setdefault(label, {})
        if int(record["seed"]) in seeds:
            raise SystemExit(f"mbpo_hopper.py: error: {label} seed {record['seed']} has two records (the second: {path})")
        seeds[int(record["seed"])] = record
    return {label: runs[label] for label in MODES.values() if label in runs}, short


def at(series: list, step: int) -> float:
    """The value at `step` of a [(step, value), ...] series (nan when it has none there)."""
    return next((float(v) for s, v in series if s == step), float("nan"))


def window_steps(runs: dict, budget: int) -> list:
    """The evaluation steps from WINDOW_START to the budget that every run of every mode has."""
    sets = [{s for s, _ in r["curve"] if WINDOW_START <= s <= budget} for seeds in runs.values() for r in seeds.values()]
    return sorted(set.intersection(*sets)) if sets else []


def window_mean(series: list, steps: list) -> float:
    return float(np.mean([at(series, s) for s in steps])) if steps else float("nan")


def window_means(seeds: dict, steps: list, key: str = "curve") -> np.ndarray:
    """Each seed's (in seed order) mean over `steps` of its record's `key` series."""
    return np.array([window_mean(r.get(key, []), steps) for _, r in sorted(seeds.items())])


def seeds(n: int) -> str:
    return f"{n} seed" + ("" if n == 1 else "s")


def verdict(runs: dict, budget: int) -> list:
    """The criterion's lines: plain MBPO's mean evaluation return over the window against 550 and our SAC's, and
    its forward distance."""
    if "MBPO" not in runs:
        return ["criterion: no finished plain MBPO run at this budget yet"]
    steps = window_steps(runs, budget)
    mean = lambda label, key: float(window_means(runs[label], steps, key).mean())  # noqa: E731
    mbpo, forward = mean("MBPO", "curve"), mean("MBPO", "eval_forward")
    sac = mean("SAC", "curve") if "SAC" in runs else float("nan")
    where = f"over the {len(steps)} evaluations {steps[0] // 1000}k-{steps[-1] // 1000}k that every run has"
    lines = [f"criterion ({where}): MBPO's mean evaluation return {mbpo:,.0f} ({seeds(len(runs['MBPO']))}) is "
             f"{'at or above' if mbpo >= GOOD else 'BELOW'} {GOOD} (the published 20k point)",
             f"- and {'above' if mbpo > sac else 'NOT above'} our SAC's {sac:,.0f} "
             f"({seeds(len(runs.get('SAC', {})))})",
             "- its hoppers' mean forward distance there: "
             + (f"{forward:.2f} m, {'at least' if forward >= FORWARD_MIN else 'BELOW'} {FORWARD_MIN} m"
                if np.isfinite(forward) else "not in the records (run before evaluations logged it)")]
    met = mbpo >= GOOD and mbpo > sac and np.isfinite(forward) and forward >= FORWARD_MIN
    partial = (f" on {len(runs['MBPO'])} of the protocol's {SEEDS} seeds: not yet the check's verdict"
               if len(runs["MBPO"]) < SEEDS else "")
    return lines + [f"criterion {'MET' if met else 'NOT MET'}{partial}"]


def against_plain(runs: dict, budget: int) -> list:
    """Figure 3's comparison at this budget: MBPO + MaPER's mean evaluation return over the window against plain
    MBPO's, each mode's mean ± std over seeds and rliable's P(MBPO + MaPER > MBPO) with its 95% interval."""
    if "MBPO" not in runs or "MBPO + MaPER" not in runs:
        return ["Figure 3 (MBPO + MaPER against MBPO): not both modes have a finished run at this budget yet"]
    from aggregate import improvement  # benchmarks/aggregate.py, one folder up: the reports' one P(X > Y)

    steps = window_steps(runs, budget)
    scores = {label: window_means(runs[label], steps)[:, None] for label in ("MBPO + MaPER", "MBPO")}  # (seeds, 1 env)
    p, low, high = improvement(scores, "MBPO + MaPER", "MBPO")
    means = ", ".join(f"{label} {v.mean():,.0f} ± {v.std():,.0f} ({seeds(len(v))})" for label, v in scores.items())
    few = [f"{label} has {len(v)} of the protocol's {SEEDS} seeds" for label, v in scores.items() if len(v) < SEEDS]
    partial = f"; not yet the check's comparison: {' and '.join(few)}" if few else ""
    return [f"Figure 3 (MBPO + MaPER against MBPO), the mean evaluation return over the same {len(steps)} "
            f"evaluations: {means}; P(MBPO + MaPER > MBPO) = {p:.2f} [{low:.2f}, {high:.2f}] (rliable, 95% "
            f"stratified bootstrap over seeds){partial}"]


def epoch_minutes(record: dict) -> str:
    """'model training / rollouts / SAC updates / total' minutes of a training epoch (the mean over the epochs that
    trained), from the record's time/ series; '-' when the record has none (SAC, or a record made before them)."""
    series = [dict(map(tuple, record.get("timing", {}).get(f"time/{part}_s", []))) for part in PARTS]
    epochs = [s for s in series[2] if series[2][s] > 0]  # epochs of random steps only make no SAC updates
    if not epochs:
        return "- | - | - | -"
    minutes = [np.mean([part.get(s, np.nan) for s in epochs]) / 60 for part in series]
    return " | ".join(f"{m:.1f}" for m in [*minutes, sum(minutes)])


def figure(runs: dict, budget: int, path: Path) -> None:
    """cells.py's curves (each mode's mean and 95% interval over seeds) to the budget, the published points marked."""
    fig = cells.figure([("Hopper-v5", {label: {seed: [p for p in r["curve"] if p[0] <= budget] for seed, r in seeds.items()}
                                       for label, seeds in runs.items()})])
    ax = fig.axes[0]
    shown = {s: v for s, v in PUBLISHED.items() if s <= budget}
    ax.errorbar(list(shown), [m for m, _ in shown.values()], yerr=[s or 0 for _, s in shown.values()], fmt="k*",
                markersize=9, capsize=4, label="MBPO, published (Hopper-v2, ± std)")
    ax.legend(fontsize=8)
    cells.save(fig, path)


def table(runs: dict, steps: list, cell, digits: int = 0, extra_header: str = "", extra=None) -> list:
    """A markdown table: a row per (mode, seed) of `cell(record, step)` at each step (`digits` decimals), then each
    mode's mean ± std; `extra(record)` fills the row's last columns, named by `extra_header`."""
    lines = ["| mode | seed | " + " | ".join(f"{s // 1000}k" for s in steps) + f" |{extra_header}",
             "|---" * (len(steps) + 2 + extra_header.count("|")) + "|"]
    for label, seeds in runs.items():
        values = np.array([[cell(r, s) for s in steps] for _, r in sorted(seeds.items())])
        for (seed, r), row in zip(sorted(seeds.items()), values):
            lines.append(f"| {label} | {seed} | " + " | ".join(f"{v:,.{digits}f}" for v in row)
                         + (f" | {extra(r)} |" if extra else " |"))
        lines.append(f"| {label}, mean ± std | | " + " | ".join(
            f"{m:,.{digits}f} ± {d:,.{digits}f}" for m, d in zip(values.mean(0), values.std(0)))
            + (" |" + " |" * extra_header.count("|") if extra else " |"))
    return lines


def report(runs: dict, short: list, budget: int, out: Path) -> str:
    steps = sorted({s for s in PUBLISHED if s <= budget} | {budget})
    window = window_steps(runs, budget)
    cost = lambda r: (f"{window_mean(r['curve'], window):,.0f} | {(r.get('run_wall_s') or r['wall_s']) / 60:.0f} | "  # noqa: E731
                      f"{epoch_minutes(r)}")
    lines = [f"Evaluation return (10 deterministic episodes) at the published steps; the mean over the window "
             f"{WINDOW_START // 1000}k-{budget // 1000}k; the run's wall-clock; an MBPO epoch's minutes by part:", "",
             *table(runs, steps, lambda r, s: at(r["curve"], s), 0,
                    " mean, window | run, min | model training, min | rollouts, min | SAC updates, min | epoch, min |", cost),
             "| MBPO, published (Hopper-v2) | | " + " | ".join(
                 f"{PUBLISHED[s][0]:,}" + (f" ± {PUBLISHED[s][1]}" if PUBLISHED[s][1] else "") if s in PUBLISHED else "n/a"
                 for s in steps) + " | | | | | | |",
             "", "Episode length (steps; 1,000 is the time limit):", "",
             *table(runs, steps, lambda r, s: at(r.get("eval_lengths", []), s)),
             "", "Forward distance (m; x at the episode's end minus at its start):", "",
             *table(runs, steps, lambda r, s: at(r.get("eval_forward", []), s), 2),
             "", *verdict(runs, budget), "", *against_plain(runs, budget), "",
             "(± is the standard deviation over seeds, ddof 0; nan: the record has no value there. Only finished runs "
             f"that reached {budget:,} steps count" + (f"; stopped short: {', '.join(short)}" if short else "") + ".)"]
    if runs:
        png = out.with_suffix(".png")  # not curves.png: run.py's report of the same folder writes that
        figure(runs, budget, png)
        lines += ["", f"![Hopper-v5]({png.name})"]
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", type=int, default=30_000, help="env steps every counted run reached (from 20,000)")
    parser.add_argument("--mbpo", type=Path, required=True, help="run.py's --out of the MBPO runs")
    parser.add_argument("--sac", type=Path, required=True, help="run.py's --out of the plain SAC runs")
    parser.add_argument("--out", type=Path, required=True, help="the markdown report (its figure beside it, as .png)")
    args = parser.parse_args()
    if args.budget < WINDOW_START:
        parser.error(f"--budget must be at least {WINDOW_START:,} (the criterion's window starts there)")
    missing = [str(f) for f in (args.mbpo, args.sac) if not (f / "records").is_dir()]
    if missing:
        parser.error(f"no records/ in {missing}")
    if not args.out.parent.is_dir():
        parser.error(f"--out {args.out}: the folder {args.out.parent} does not exist")
    text = report(*load(args.budget, args.mbpo, args.sac), args.budget, args.out)
    args.out.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
