"""Aggregate statistics of a benchmarks/run.py results folder, the way Agarwal et al. (2021, "Deep RL at
the edge of the statistical precipice") ask for them, computed with their `rliable` library:

  per env and mode   the mean final score over seeds with a 95% bootstrap interval (over seeds)
  across envs        IQM and mean of normalised scores with 95% stratified-bootstrap intervals, and the
                     probability that one mode improves on another; with a `maper` mode, each mode's mean
                     score over maper's, the paper's Table C.3 (its published row beside, with --table-c3)
  profile.png        the performance profile: the fraction of runs above each normalised score

Scores are normalised per env by given reference scores (Atari: (score - random) / (human - random),
with --reference atari), or else by the min and max of all the runs of that env (--reference minmax); one
env with no honest reference (Humanoid at 150k) is compared on its raw returns (--reference raw).
Only complete seeds enter the aggregates across envs: a mode's seeds must have a result in every env.

  python benchmarks/aggregate.py --results benchmarks/results/atari100k_der --reference atari

Several folders compare variants that ran into different folders (a mode found in more than one is
named mode@folder), restricted with --envs to the envs they share, the report going to --out:

  python benchmarks/aggregate.py --results benchmarks/results/atari100k_der_ls1600
      benchmarks/results/atari100k_paperhead --envs ALE/KungFuMaster-v5 --reference atari --out variants.md

(--modes keeps a report to the modes it compares when its folders later gain others.) Every report starts
with the command that wrote it; rerun on the same records, that command gives the same file.
"""

import argparse
import contextlib
import csv
import json
import shlex
import sys
from pathlib import Path

import numpy as np
from scores import SCORES, TABLE_C3  # benchmarks/scores.py, beside this file

REPS = 10_000  # bootstrap replications (rliable's default is 50,000; 10,000 moves a 95% bound by < 1% here)


@contextlib.contextmanager
def numpy_seed(seed: int):
    """rliable 1.2's stratified bootstraps draw their resamples from numpy's global generator (np.random.choice in
    update_indices) and ignore their random_state (so none is passed): seeded here for each estimate, so that the
    same scores give the same intervals in every run of a report, and the global state restored after."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def interval_estimates(score_dict: dict, statistic, reps: int = REPS, seed: int = 0) -> tuple:
    """rliable's get_interval_estimates (95% stratified bootstrap) under numpy_seed(seed): (points, intervals)."""
    from rliable import library as rly

    with numpy_seed(seed):
        return rly.get_interval_estimates(score_dict, statistic, reps=reps)


def atari_reference() -> dict:
    """{env_id: (random, human)} of benchmarks/scores.py, the bounds of the human-normalised score."""
    return {f"ALE/{game}-v5": (random, human) for game, (_, random, human) in SCORES.items()}


def load_scores(results: Path, score: str = "final") -> dict:
    """{(env_id, mode): {seed: score}} from the run records (or, for older folders, results.csv): the final
    evaluation return (score="final"), or the mean of every evaluation of the run (score="mean": the area
    under the learning curve over its length, the sample-efficiency score)."""
    scores = {}
    records = sorted((results / "records").glob("*.json")) if (results / "records").exists() else []
    summary = {"final": lambda curve: curve[-1][1], "mean": lambda curve: float(np.mean([v for _, v in curve]))}[score]
    if records:
        rows = [json.loads(path.read_text()) for path in records]
        rows = [dict(r, final_eval=summary(r["curve"]) if r["curve"] else None) for r in rows if r["returncode"] == 0]
    elif score != "final":
        raise ValueError(f"{results} has no records: only the final score (results.csv) is known")
    else:
        with open(results / "results.csv") as f:
            rows = [r for r in csv.DictReader(f) if r["final_eval"] not in ("", "None")]
    for r in rows:
        if r["final_eval"] is not None:
            scores.setdefault((r["env_id"], r["mode"]), {})[int(r["seed"])] = float(r["final_eval"])
    return scores


def load_folders(folders: list, score: str = "final", cells: bool = False) -> dict:
    """load_scores of several folders into one dict; a mode that more than one folder holds is renamed
    mode@folder-name in every folder that holds it. With cells=True each folder is one cell of a sweep (e.g.
    td3_hopper and sac_hopper, both on HopperBulletEnv-v0): its runs' env is the folder's name instead, and folders
    of one name are one cell, their seeds of a mode joined (a seed in two of them is refused)."""
    loaded = [(folder, load_scores(folder, score)) for folder in folders]
    if cells:
        joined = {}
        for folder, scores in loaded:
            for (_, mode), by_seed in scores.items():
                cell = joined.setdefault((folder.name, mode), {})
                twice = set(cell) & set(by_seed)
                if twice:
                    raise ValueError(f"{mode} seed {min(twice)} of cell {folder.name} is in two "
                                     f"folders (the second: {folder}); a cell's run must be in one only")
                cell.update(by_seed)
        return joined
    holders = {}
    for folder, scores in loaded:
        for _, mode in scores:
            holders.setdefault(mode, set()).add(folder)
    merged = {}
    for folder, scores in loaded:
        for (env, mode), by_seed in scores.items():
            merged[env, mode if len(holders[mode]) == 1 else f"{mode}@{folder.name}"] = by_seed
    return merged


def normaliser(scores: dict, reference: dict | None):
    """score -> normalised score per env: (s - low) / (high - low) with reference (low, high) per env, or
    the min and max over every run of the env when there is no reference for it."""
    bounds = {}
    for (env, _), by_seed in scores.items():
        low, high = bounds.get(env, (np.inf, -np.inf))
        bounds[env] = (min(low, *by_seed.values()), max(high, *by_seed.values()))
    if reference:
        bounds.update({env: reference[env] for env in bounds if env in reference})
    return lambda env, s: (s - bounds[env][0]) / (bounds[env][1] - bounds[env][0] or 1.0)


def per_env_intervals(scores: dict, seed: int = 0) -> dict:
    """{(env, mode): (mean, low, high, runs)}: the mean over seeds and its 95% percentile-bootstrap interval."""
    out = {}
    for key, by_seed in scores.items():
        x = np.array(list(by_seed.values()), float)[:, None]  # (runs, 1 task)
        point, interval = interval_estimates({"m": x}, lambda s: np.array([s.mean()]), seed=seed)
        out[key] = (float(point["m"][0]), float(interval["m"][0, 0]), float(interval["m"][1, 0]), len(x))
    return out


def curve_interval(values: np.ndarray, reps: int = 2_000, seed: int = 0) -> tuple:
    """A learning curve's mean over seeds at each step and its 95% percentile-bootstrap interval
    (rliable, resampling seeds). values: (seeds, steps). Returns mean, low, high, each (steps,)."""
    x = np.asarray(values, float)[:, None, :]  # (runs, 1 task, steps)
    point, interval = interval_estimates({"c": x}, lambda s: s.mean(axis=(0, 1)), reps, seed)
    return point["c"], interval["c"][0], interval["c"][1]


def score_matrices(scores: dict, normalise, envs: list, modes: list) -> dict:
    """{mode: (runs x envs) normalised scores} over the seeds that every env has for that mode."""
    matrices = {}
    for mode in modes:
        seeds = set.intersection(*(set(scores.get((env, mode), {})) for env in envs))
        if seeds:
            matrices[mode] = np.array([[normalise(env, scores[env, mode][s]) for env in envs] for s in sorted(seeds)])
    return matrices


def aggregates(matrices: dict, seed: int = 0) -> dict:
    """{mode: {"IQM": (point, low, high), "mean": (...)}} with 95% stratified-bootstrap intervals. Each mode's
    bootstrap is seeded on its own, so its interval does not depend on which other modes a report holds."""
    from rliable import metrics

    funcs = {"IQM": metrics.aggregate_iqm, "mean": metrics.aggregate_mean}
    out = {}
    for mode, matrix in matrices.items():
        point, interval = interval_estimates({mode: matrix}, lambda x: np.array([f(x) for f in funcs.values()]), seed=seed)
        out[mode] = {name: (float(point[mode][i]), float(interval[mode][0, i]), float(interval[mode][1, i]))
                     for i, name in enumerate(funcs)}
    return out


def paired(matrices: dict, x: str, y: str, statistic, seed: int = 0) -> tuple:
    """statistic(x's matrix, y's matrix), with its 95% stratified-bootstrap interval (point, low, high)."""
    point, interval = interval_estimates({"xy": (matrices[x], matrices[y])}, statistic, 2_000, seed)
    low, high = np.ravel(interval["xy"])
    return float(np.ravel(point["xy"])[0]), float(low), float(high)


def improvement(matrices: dict, x: str, y: str, seed: int = 0) -> tuple:
    """P(X > Y): the probability that a run of mode x scores above a run of mode y on a random env, with
    its 95% stratified-bootstrap interval (point, low, high)."""
    from rliable import metrics

    return paired(matrices, x, y, metrics.probability_of_improvement, seed)


def relative(matrices: dict, x: str, to: str = "maper", seed: int = 0) -> tuple:
    """Table C.3's view: mode x's mean normalised score over all runs and envs divided by mode `to`'s, with its
    95% stratified-bootstrap interval (point, low, high). The paper divides by MaPER's score per domain; we
    divide normalised scores, since raw returns of different envs (and negative ones) do not divide."""
    return paired(matrices, x, to, lambda a, b: a.mean() / b.mean(), seed)


def plot_profile(matrices: dict, path: Path, xlabel: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly

    top = max(1.0, max(m.max() for m in matrices.values()))
    taus = np.linspace(min(0.0, min(m.min() for m in matrices.values())), top, 101)
    with numpy_seed(0):
        profiles, intervals = rly.create_performance_profile(matrices, taus, reps=2_000)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for mode, profile in profiles.items():
        ax.plot(taus, profile, label=mode)
        ax.fill_between(taus, intervals[mode][0], intervals[mode][1], alpha=0.2)
    ax.set(xlabel=xlabel, ylabel="fraction of runs with score > τ", ylim=(0, 1.02))
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def report(scores: dict, envs: list, modes: list, reference: dict | None, label: str, published: dict | None = None) -> tuple:
    """Markdown tables of the per-env intervals and the aggregates, and the score matrices; with a `maper` mode,
    every mode relative to it (Table C.3's view), beside `published`, a row of TABLE_C3, when given."""
    normalise = normaliser(scores, reference)
    per_env = per_env_intervals(scores)
    lines = [f"| env | mode | runs | mean score [95% CI] | {label} of the mean |", "|---|---|---|---|---|"]
    for env in envs:
        for mode in modes:
            if (env, mode) in per_env:
                mean, low, high, runs = per_env[env, mode]
                lines.append(f"| {env} | {mode} | {runs} | {mean:.1f} [{low:.1f}, {high:.1f}] | {normalise(env, mean):.3f} |")
    matrices = score_matrices(scores, normalise, envs, modes)
    if matrices:
        lines += ["", f"Across {len(envs)} envs ({label}; 95% stratified-bootstrap intervals):", "",
                  "| mode | runs per env | IQM | mean |", "|---|---|---|---|"]
        for mode, stats in aggregates(matrices).items():
            lines.append(f"| {mode} | {len(matrices[mode])} | " + " | ".join(
                f"{p:.3f} [{lo:.3f}, {hi:.3f}]" for p, lo, hi in stats.values()) + " |")
        ordered = [m for m in modes if m in matrices]
        for i, x in enumerate(ordered):
            for y in ordered[i + 1:]:
                p, lo, hi = improvement(matrices, x, y)
                lines.append(f"\nP({x} > {y}) = {p:.3f} [{lo:.3f}, {hi:.3f}]")
        if "maper" in matrices:
            lines += ["", "Each mode's mean normalised score over maper's (Table C.3 divides each method's performance by "
                      "MaPER's; 95% stratified-bootstrap intervals):", "", "| mode | over maper | Table C.3 |", "|---|---|---|"]
            for mode in ordered:
                p, lo, hi = relative(matrices, mode)
                paper = (published or {}).get(mode)
                lines.append(f"| {mode} | {p:.3f} [{lo:.3f}, {hi:.3f}] | {'' if paper is None else f'{paper:.2f}'} |")
    return "\n".join(lines) + "\n", matrices


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, nargs="+", required=True, help="benchmarks/run.py --out folders")
    parser.add_argument("--reference", choices=["atari", "minmax", "raw"], default="minmax",
                        help="atari: human-normalised (random and human scores of benchmarks/scores.py); minmax: per env; "
                             "raw: the returns themselves, for one env that has no honest reference score")
    parser.add_argument("--reference-file", type=Path, default=None,
                        help="a JSON file {env (or cell): [low, high]} to normalise by, (score - low) / (high - low); "
                             "e.g. a random policy's score and a published one")
    parser.add_argument("--score", choices=["final", "mean"], default="final",
                        help="a run's score: its final evaluation return, or the mean of all its evaluations (the area "
                             "under its learning curve)")
    parser.add_argument("--cells", action="store_true",
                        help="each --results folder is one cell of a sweep: its folder name stands for the env")
    parser.add_argument("--table-c3", choices=sorted(TABLE_C3), default=None,
                        help="the row of the paper's Table C.3 to print beside each mode's score over maper's")
    parser.add_argument("--envs", nargs="+", default=None, help="only these envs (default: every env found)")
    parser.add_argument("--modes", nargs="+", default=None,
                        help="only these modes, named as the report names them (mode@folder for a mode that several "
                             "folders hold; default: every mode found), so that a report stays the same when its "
                             "folders gain runs of other modes")
    parser.add_argument("--out", type=Path, default=None,
                        help="the markdown report (default: aggregate.md in the folder; needed with several folders)")
    args = parser.parse_args()
    if len(args.results) > 1 and args.out is None:
        parser.error("with several --results folders, say where the report goes with --out")
    try:
        scores = load_folders(args.results, args.score, args.cells)
    except ValueError as e:
        parser.error(str(e))
    if args.envs:
        missing = sorted(set(args.envs) - {env for env, _ in scores})
        if missing:
            parser.error(f"no finished runs of {missing} in {[str(f) for f in args.results]}")
        scores = {key: value for key, value in scores.items() if key[0] in args.envs}
    if args.modes:
        missing = sorted(set(args.modes) - {mode for _, mode in scores})
        if missing:
            parser.error(f"no finished runs of modes {missing} (found: {sorted({mode for _, mode in scores})})")
        scores = {key: value for key, value in scores.items() if key[1] in args.modes}
    if not scores:
        parser.error(f"no finished runs in {[str(f) for f in args.results]}")
    envs = sorted({env for env, _ in scores})
    modes = sorted({mode for _, mode in scores})
    reference, label = None, "min-max normalised"
    if args.reference == "atari":
        reference = atari_reference()
        label = "human-normalised"
    if args.reference == "raw":  # (s - 0) / (1 - 0): the returns as they are; only one env's may be pooled
        if len(envs) > 1:
            parser.error(f"--reference raw pools the returns of one env only (found {envs}): raw returns of "
                         "different envs are on different scales; give --envs, or normalise")
        reference, label = {env: (0.0, 1.0) for env in envs}, "raw return"
    if args.reference_file:
        reference = {key: tuple(bounds) for key, bounds in json.loads(args.reference_file.read_text()).items()}
        label = f"normalised by {args.reference_file.name}"
    if args.score == "mean":
        label += ", mean over the run's evaluations"
    text, matrices = report(scores, envs, modes, reference, label, TABLE_C3.get(args.table_c3))
    out = args.out or args.results[0] / "aggregate.md"
    # the report says what made it: the same command on the same records gives it again, byte for byte
    out.write_text(f"`python benchmarks/aggregate.py {shlex.join(sys.argv[1:])}`\n\n" + text)
    if matrices:
        plot_profile(matrices, out.with_name(out.stem + "_profile.png") if args.out else out.parent / "profile.png",
                     label + " score τ")
    print(text)


if __name__ == "__main__":
    main()
