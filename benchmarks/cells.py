"""Per-cell report of a sweep whose cells are folders (the continuous-control sweep: td3_hopper, ...): for each
cell, every mode's evaluation curve with its 95% interval over seeds on one plot (Stable-Baselines3's `sb3`
records among them), a table of the final return and the mean evaluation return (the area under the curve over
its length) per mode, every seed, the wall-clock time of a run (what a run costs: the mean of the records'
`run_wall_s`, the whole run's time over its driver calls, or, in records made before it existed, of `wall_s` over
the runs that were not resumed, since that is the last call's alone), where the records keep them the episode
length and forward distance at the evaluations, and, in a cell with Stable-Baselines3's `sb3` runs, the base check:
is our plain agent (`uniform`) within the peer's 95% bootstrap interval of the mean, or above it?

  python benchmarks/cells.py --cells benchmarks/results/cc150k/td3_hopper benchmarks/results/cc150k/td3_halfcheetah \
      benchmarks/results/cc150k/sac_hopper --out benchmarks/results/cc150k/cells.md

Writes --out (markdown) and, beside it, {cell}_curves.png per cell and curves.png with every cell as a panel
(the README's figure). Only records of exit code 0 count. Folders of the same name are one cell, as in
aggregate.py --cells: a diagnostic's runs, kept in a sweep of their own, join the cell they belong to:

  python benchmarks/cells.py --cells benchmarks/results/cc150k/td3_hopper benchmarks/results/cc150k_per_squared/td3_hopper \
      --out benchmarks/results/cc150k_per_squared/cells.md
"""

import argparse
import json
import re
from pathlib import Path

import numpy as np
from aggregate import curve_interval, per_env_intervals

ORDER = ("sb3", "uniform", "per", "maper")  # the peer, then ours from the plain agent up; other modes after


def load_cell(*folders: Path) -> tuple:
    """{mode: {seed: [(step, return), ...]}} of the cell's finished runs (in one folder or in several of the
    cell's name), {mode: [wall-clock minutes]} of those made in one attempt (a resumed run's record holds its last
    attempt's time only), and the cell's title ("TD3, HopperBulletEnv-v0": the algorithm of our script's runs,
    their env; the folder's name without them)."""
    runs, minutes, title = {}, {}, folders[0].name
    for path in [path for folder in folders for path in sorted((folder / "records").glob("*.json"))]:
        record = json.loads(path.read_text())
        if record.get("returncode") != 0:
            continue
        algo = re.search(r"maper_(\w+)\.py", record.get("command", ""))
        if algo:
            title = f"{algo.group(1).upper()}, {record['env_id']}"
        if record.get("curve"):
            seeds = runs.setdefault(record["mode"], {})
            if int(record["seed"]) in seeds:
                raise SystemExit(f"cells.py: error: {record['mode']} seed {record['seed']} of cell {title} is in two "
                                 f"folders (the second: {path}); a cell's run must be in one only")
            seeds[int(record["seed"])] = [tuple(p) for p in record["curve"]]
        whole = record.get("run_wall_s") or (record.get("wall_s") if not record.get("resumed_from") else None)
        if whole:  # the whole run's time; a resumed run's from before records kept it is not known
            minutes.setdefault(record["mode"], []).append(whole / 60)
    order = sorted(runs.items(), key=lambda kv: (ORDER.index(kv[0]) if kv[0] in ORDER else len(ORDER), kv[0]))
    return dict(order), minutes, title


def load_gaits(*folders: Path) -> dict:
    """{mode: {seed: (lengths, forwards)}} of the finished runs whose records keep their evaluations' mean episode
    length and forward distance (eval_lengths, eval_forward: records made after the MBPO check added them), each
    the values at the evaluations in order; a return alone cannot tell a walker from one that stands or falls."""
    gaits = {}
    for path in [path for folder in folders for path in sorted((folder / "records").glob("*.json"))]:
        record = json.loads(path.read_text())
        if record.get("returncode") == 0 and record.get("eval_lengths"):
            gaits.setdefault(record["mode"], {})[int(record["seed"])] = (
                [v for _, v in record["eval_lengths"]], [v for _, v in record.get("eval_forward") or []])
    return gaits


def gait_table(gaits: dict, order: list) -> list:
    """Per mode: the episode length and the forward distance at the last evaluation and over all of them (mean ±
    std over seeds), each seed's final length; [] when no record keeps them."""
    if not gaits:
        return []
    lines = ["| mode | seeds | final episode length, mean ± std | every seed | mean episode length over the evaluations "
             "| final forward distance, m | mean forward distance, m |", "|---|---|---|---|---|---|---|"]

    def spread(values: list, spec: str) -> str:
        return f"{np.mean(values):{spec}} ± {np.std(values):{spec}}" if values else "n/a"

    for mode in [m for m in order if m in gaits] + sorted(set(gaits) - set(order)):
        by_seed = dict(sorted(gaits[mode].items()))
        lengths, forwards = [g[0] for g in by_seed.values()], [g[1] for g in by_seed.values() if g[1]]
        lines.append(f"| {mode} | {len(by_seed)} | {spread([l[-1] for l in lengths], '.0f')} | "
                     + ", ".join(f"{l[-1]:.0f} ({s})" for s, (l, _) in by_seed.items())
                     + f" | {spread([np.mean(l) for l in lengths], '.0f')} | {spread([f[-1] for f in forwards], '.2f')} "
                     f"| {spread([np.mean(f) for f in forwards], '.2f')} |")
    return lines


def scores(curves: dict) -> tuple:
    """{seed: final return}, {seed: mean of the evaluations} of one mode's curves."""
    return ({seed: c[-1][1] for seed, c in curves.items()}, {seed: float(np.mean([v for _, v in c])) for seed, c in curves.items()})


def base_check(runs: dict) -> list:
    """Lines saying, for the final return and the mean evaluation, whether uniform's mean over seeds lies within
    sb3's 95% bootstrap interval (rliable, over seeds) or above it."""
    if "sb3" not in runs:
        return []  # a cell with no peer runs (Humanoid) has no base check to make
    if "uniform" not in runs:
        return ["base check: needs both `uniform` and `sb3` runs"]
    lines = []
    for i, name in enumerate(("final return", "mean evaluation return")):
        ours = float(np.mean(list(scores(runs["uniform"])[i].values())))
        _, low, high, n = per_env_intervals({("cell", "sb3"): scores(runs["sb3"])[i]})[("cell", "sb3")]
        verdict = "within" if low <= ours <= high else "above" if ours > high else "BELOW"
        lines.append(f"base check, {name}: uniform {ours:.1f} is {verdict} sb3's 95% interval [{low:.1f}, {high:.1f}] "
                     f"({n} seed{'s' * (n != 1)})")
    return lines


def figure(cells: list):
    """One panel per (title, runs) of `cells`, in a row: every mode's mean evaluation curve over its seeds with
    the 95% interval (rliable's bootstrap, `curve_interval`), over the steps all its seeds reached."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cells), figsize=(5.5 * len(cells), 3.8), squeeze=False)
    for ax, (title, runs) in zip(axes[0], cells):
        for mode, curves in runs.items():
            length = min(len(c) for c in curves.values())
            steps = np.array([s for s, _ in next(iter(curves.values()))[:length]])
            values = np.array([[v for _, v in c[:length]] for c in curves.values()])
            mean, low, high = curve_interval(values)
            ax.plot(steps, mean, label=f"{mode} ({len(curves)} seed{'s' * (len(curves) != 1)})")
            ax.fill_between(steps, low, high, alpha=0.2)
        ax.set(title=title, xlabel="environment steps", ylabel="evaluation return (10 episodes)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(folders: list, out: Path) -> str:
    lines, panels = [], []
    cells = {}  # name: its folders, in the order given
    for folder in folders:
        cells.setdefault(folder.name, []).append(folder)
    for name, group in cells.items():
        runs, minutes, title = load_cell(*group)
        lines += [f"## {name}", "", "| mode | seeds | final return, mean ± std | every seed | mean evaluation return, "
                  "mean ± std | every seed | wall-clock per run, min (runs) |", "|---|---|---|---|---|---|---|"]
        for mode, curves in runs.items():
            final, mean = scores(curves)
            row = f"| {mode} | {len(curves)} |"
            for by_seed in (final, mean):
                values = list(by_seed.values())
                row += f" {np.mean(values):.1f} ± {np.std(values):.1f} | " + ", ".join(
                    f"{v:.0f} ({s})" for s, v in sorted(by_seed.items())) + " |"
            cost = minutes.get(mode, [])
            lines.append(row + (f" {np.mean(cost):.0f} ({len(cost)}) |" if cost else " n/a |"))
        gaits = gait_table(load_gaits(*group), list(runs))
        lines += (["", "Episode length and forward distance at the evaluations:", ""] + gaits) if gaits else []
        check = base_check(runs)
        lines += [""] + (check + [""] if check else [])
        if runs:
            save(figure([(title, runs)]), out.with_name(f"{name}_curves.png"))
            lines += [f"![{title}]({name}_curves.png)", ""]
            panels.append((title, runs))
    if panels:
        save(figure(panels), out.with_name("curves.png"))
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", type=Path, nargs="+", required=True, help="a sweep's cell folders")
    parser.add_argument("--out", type=Path, required=True, help="the markdown report")
    args = parser.parse_args()
    missing = [str(f) for f in args.cells if not (f / "records").is_dir()]
    if missing:
        parser.error(f"no records/ in {missing}")
    if not args.out.parent.is_dir():
        parser.error(f"--out {args.out}: the folder {args.out.parent} does not exist")
    text = report(args.cells, args.out)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
