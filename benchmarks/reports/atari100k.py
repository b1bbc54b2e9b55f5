"""Atari 100k with maper_rainbow.py: 100,000 agent steps (400k frames) per run, one evaluation of 10
episodes at the end, then the raw and human-normalised score of every run beside DER's published one.

The runs go through benchmarks/run.py (same pool, logs, results.csv, and a record per finished run, so
the same command issued again runs only what is missing: a sweep can span several sessions; each run
writes a checkpoint, replay included, every 10,000 steps, so one that was cut short goes on from its last
checkpoint, exactly, bar the episode it was playing). This adds
atari100k.md: every run's score and gradient steps per second; per game the mean and spread over seeds,
raw and human-normalised, beside DER's published score; over the games the IQM and mean human-normalised
score with 95% stratified-bootstrap intervals (rliable, via benchmarks/aggregate.py) and P(maper > per);
the MaPER / PER time per gradient step per game. Plots: training.png (the training episodes' scores) and
profile.png (the performance profile):

  python benchmarks/reports/atari100k.py --games RoadRunner KungFuMaster --modes maper per --seeds 1 2 \
      --workers 2 --out benchmarks/results/atari100k

Mode `per` is plain DER (original network, PER on the cross-entropy: --model-heads none --replay per);
`maper` is DER with MaCN and MaPER. --report-only rebuilds the tables from the runs already there.
Human-normalised score = (score - random) / (human - random).
"""

import argparse
import csv
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the tools one folder up: scores.py, aggregate.py
from scores import SCORES  # noqa: E402  (benchmarks/scores.py, the published scores' one home)


def normalised(game: str, score: float) -> float:
    _, random, human = SCORES[game]
    return (score - random) / (human - random)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--games", nargs="+", required=True, help=f"from {sorted(SCORES)}")
    parser.add_argument("--modes", nargs="+", default=["maper", "per"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "atari100k")
    parser.add_argument("--cpus-per-run", type=int, default=None,
                        help="torch threads per run (default: this machine's cores / --workers); give 1 when two "
                             "sweeps share the machine, or their threads outnumber the cores and every run crawls")
    parser.add_argument("--extra", default="", help="more flags for every run")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    unknown = [g for g in args.games if g not in SCORES]
    if unknown:
        parser.error(f"no published scores for {unknown}; choose from {sorted(SCORES)}")

    command = [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_rainbow.py",
               "--env-ids", *[f"ALE/{g}-v5" for g in args.games], "--modes", *args.modes,
               "--seeds", *map(str, args.seeds), "--total-timesteps", "100000", "--workers", str(args.workers),
               "--out", str(args.out), "--delete-checkpoints",
               # a checkpoint every 10k steps, replay included: a run cut short (a session's end, a pre-emption)
               # goes on from there when the sweep is issued again, and its checkpoint is removed when it ends
               f"--extra=--eval-episodes 10 --checkpoint-frequency 10000 --save-buffer {args.extra}"]
    if args.cpus_per_run is not None:
        command += ["--cpus-per-run", str(args.cpus_per_run)]
    if args.report_only:
        command.append("--report-only")
    subprocess.run(command, check=True)

    with open(args.out / "results.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["final_eval"] not in ("", "None")]
    for r in rows:  # no gradient step logged (learning never started): nan
        r["gps"] = float(r["gps"]) if r["gps"] not in ("", "None") else float("nan")
    invocation = "python benchmarks/reports/atari100k.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    lines = [f"`{invocation}`", "", "| game | mode | seed | score (10 episodes) | human-normalised | DER published (HNS) | gradient steps/s |",
             "|---|---|---|---|---|---|---|"]
    for game in args.games:
        der = SCORES[game][0]
        for mode in args.modes:
            for r in rows:
                if r["env_id"] == f"ALE/{game}-v5" and r["mode"] == mode:
                    score = float(r["final_eval"])
                    lines.append(f"| {game} | {mode} | {r['seed']} | {score:.1f} | {normalised(game, score):.3f} | "
                                 f"{der:.1f} ({normalised(game, der):.3f}) | {r['gps']:.2f} |")
    text = "\n".join(lines) + "\n\n" + summary(args, rows)
    (args.out / "atari100k.md").write_text(text)
    print(text)
    plot_training_returns(args)


def summary(args, rows: list) -> str:
    """Per game: mean and spread over seeds, raw and human-normalised, beside DER's published score; over
    the games: IQM and mean human-normalised score with 95% stratified-bootstrap intervals (rliable, through
    benchmarks/aggregate.py), P(maper > per), and profile.png."""
    import aggregate  # benchmarks/aggregate.py, one folder up

    envs = [f"ALE/{g}-v5" for g in args.games]
    scores = {key: by_seed for key, by_seed in aggregate.load_scores(args.out).items()
              if key[0] in envs and key[1] in args.modes}
    reference = aggregate.atari_reference()
    per_env = aggregate.per_env_intervals(scores)
    lines = ["| game | mode | runs | mean score ± std [95% CI] | mean HNS | DER published (HNS) | mean / DER's | gradient steps/s |",
             "|---|---|---|---|---|---|---|---|"]
    speed = {}  # (game, mode): mean gradient steps per second over the runs
    for game, env in zip(args.games, envs):
        der = SCORES[game][0]
        for mode in args.modes:
            if (env, mode) not in scores:
                continue
            values = list(scores[env, mode].values())
            mean, low, high, runs = per_env[env, mode]
            speed[game, mode] = np.mean([r["gps"] for r in rows if r["env_id"] == env and r["mode"] == mode])
            lines.append(f"| {game} | {mode} | {runs} | {mean:.1f} ± {np.std(values):.1f} [{low:.1f}, {high:.1f}] | "
                         f"{normalised(game, mean):.3f} | {der:.1f} ({normalised(game, der):.3f}) | {mean / der:.2f} | "
                         f"{speed[game, mode]:.2f} |")
    # the games in aggregate.py's order (sorted): a stratified bootstrap's draws follow the column order, so this
    # report's intervals are then aggregate.py's for the same runs
    matrices = aggregate.score_matrices(scores, aggregate.normaliser(scores, reference), sorted(envs), args.modes)
    if matrices:
        der_hns = np.array([normalised(g, SCORES[g][0]) for g in args.games])
        lines += ["", f"Across {len(envs)} games, human-normalised (95% stratified-bootstrap intervals over seeds; "
                  "a mode's seeds that lack a game are left out):", "", "| | runs per game | IQM | mean |", "|---|---|---|---|"]
        for mode, stats in aggregate.aggregates(matrices).items():
            lines.append(f"| {mode} | {len(matrices[mode])} | " + " | ".join(
                f"{p:.3f} [{lo:.3f}, {hi:.3f}]" for p, lo, hi in stats.values()) + " |")
        from rliable import metrics

        lines.append(f"| DER published (one score per game) | | {metrics.aggregate_iqm(der_hns[None]):.3f} | "
                     f"{der_hns.mean():.3f} |")
        if "maper" in matrices and "per" in matrices:
            p, lo, hi = aggregate.improvement(matrices, "maper", "per")
            lines.append(f"\nP(maper > per) = {p:.3f} [{lo:.3f}, {hi:.3f}]")
        aggregate.plot_profile(matrices, args.out / "profile.png", "human-normalised score τ")
    ratios = [f"{game}: time per gradient step, maper / per = {speed[game, 'per'] / speed[game, 'maper']:.3f}"
              for game in args.games if (game, "maper") in speed and (game, "per") in speed]
    return "\n".join(lines) + "\n" + "".join(f"\n{r}\n" for r in ratios)


def plot_training_returns(args):
    """training.png: each run's training episode scores (real game score, mean of the last 10 episodes)
    against agent steps, one panel per game."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.games), figsize=(5 * len(args.games), 3.6), squeeze=False)
    for ax, game in zip(axes[0], args.games):
        for mode in args.modes:
            for seed in args.seeds:
                record = args.out / "records" / f"ALE_{game}-v5__{mode}__{seed}.json"  # written by run.py
                if not record.exists():
                    continue
                points = json.loads(record.read_text())["train_returns"]
                if not points:
                    continue
                steps, values = np.array(points).T
                smooth = np.array([values[max(0, i - 9): i + 1].mean() for i in range(len(values))])
                ax.plot(steps, smooth, label=f"{mode} seed {seed}")
        ax.axhline(SCORES[game][0], color="grey", linestyle="--", label="DER published")
        ax.set(title=game, xlabel="agent steps", ylabel="training episode score (last 10)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "training.png", dpi=120)


if __name__ == "__main__":
    main()
