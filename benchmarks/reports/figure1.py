"""The paper's Figure 1(b) and 1(c) from a benchmarks/run.py results folder of maper_sac.py or maper_td3.py.

(b) the errors of the sampled batches against env steps, per mode, mean over seeds with the seeds' range
    shaded, log scale: the TD error (losses/td_error, the mean squared delta_Q of each update window),
    and for modes with model heads the reward and transition errors (dashed, dotted);
(c) the critics' estimate at the start of the evaluation episodes (eval/q_estimate, solid) against the
    discounted return those episodes got (eval/discounted_return, dashed), per mode.
Beside figure1.png it writes figure1.md with the numbers the figure is read by: per mode, the (smoothed)
TD error at given steps, the first env step at which it falls below half its peak (the peak taken after a
warm-up: the TD error spikes as learning starts, and that spike halves within a few thousand steps in
every mode), and Q estimate minus discounted return at the same steps; then the same read-outs of each
seed alone, the spread behind the means; then, with a maper mode, the paper's Figure 1 statements read seed
against seed (P(a MaPER seed halves its TD error sooner, has the lower TD error, the nearer Q estimate than a
seed of each other mode), rliable's probability of improvement with its interval). It reads the TensorBoard logs
in --out/runs (run folders named {env}__{mode}__{seed}), or, where those are gone (they are not committed)
or with --from-records, the runs' records in --out/records: their learning signals are thinned to at most
100 chunk means per series (the evaluations, 16 points in 150k steps, are kept whole), so the TD error is
smoothed a little more there.

  python benchmarks/reports/figure1.py --out benchmarks/results/sac_humanoid_fig1 --at 50000 100000 150000

The records of benchmarks/results/sac_humanoid_fig1 were made before records kept the learning signals, so that
folder's figure is rebuilt only from its runs' TensorBoard folders (not committed): run its sweep again; the
continuous-control cells' (benchmarks/results/cc150k/*) rebuild from their records.
"""

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tools one folder up: cells.py
from cells import ORDER  # noqa: E402  (the reports' one order of modes: the peer, then ours from the plain agent up)

ERRORS = {"losses/td_error": "TD", "losses/reward_error": "reward", "losses/transition_error": "transition"}
ALGORITHMS = {"maper_sac.py": "SAC", "maper_td3.py": "TD3"}
STYLES = {"losses/td_error": "-", "losses/reward_error": "--", "losses/transition_error": ":"}


def in_order(runs: dict) -> dict:
    """{mode: {seed: scalars}} with the modes in cells.py's ORDER (uniform, per, maper: the plain agent first, as in
    the paper's figure; other modes after, by name) and the seeds ascending."""
    rank = {mode: i for i, mode in enumerate(ORDER)}
    return {mode: dict(sorted(runs[mode].items())) for mode in sorted(runs, key=lambda m: (rank.get(m, len(ORDER)), m))}


def read_runs(out: Path) -> dict:
    """{mode: {seed: scalars of that seed's run}}, scalars as {tag: (steps, values)}, in_order."""
    runs = defaultdict(dict)
    for run_dir in sorted((out / "runs").iterdir()):
        parts = run_dir.name.split("__")
        if len(parts) != 3 or not parts[2].isdigit():
            continue
        events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
        events.Reload()
        runs[parts[1]][int(parts[2])] = {tag: (np.array([e.step for e in events.Scalars(tag)]),
                                               np.array([e.value for e in events.Scalars(tag)]))
                                         for tag in events.Tags()["scalars"]}
    return in_order(runs)


def read_records(out: Path) -> dict:
    """The same as read_runs, from the runs' records (benchmarks/run.py's records/{run}.json of exit code 0)."""
    import json

    runs = defaultdict(dict)
    for path in sorted((out / "records").glob("*.json")):
        record = json.loads(path.read_text())
        if record.get("returncode") != 0 or not record.get("learning"):
            continue  # a failed run, or a peer's (peer_sb3.py's `sb3`), which logs no learning signals
        series = dict(record.get("learning", {}), **{"eval/episodic_return": record["curve"]})
        runs[record["mode"]][int(record["seed"])] = {tag: (np.array([s for s, _ in points]),
                                                           np.array([v for _, v in points], float))
                                                     for tag, points in series.items() if points}
    return in_order(runs)


def title(out: Path, runs: dict) -> str:
    """"Figure 1: SAC on HumanoidBulletEnv-v0, uniform 5 seeds, maper 5 seeds": the algorithm from the runs' commands
    (their records, or their run.json), the env from the records or the run folders' names, the seeds as read."""
    import json

    records = [json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))]
    commands = [r.get("command", "") for r in records] + [p.read_text() for p in (out / "runs").glob("*/run.json")]
    algorithms = sorted({name for c in commands for script, name in ALGORITHMS.items() if script in c})
    envs = sorted({r["env_id"] for r in records if "env_id" in r} | {p.name.split("__")[0] for p in (out / "runs").glob("*__*__*")})
    seeds = ", ".join(f"{mode} {len(seed_runs)} seed{'s' * (len(seed_runs) != 1)}" for mode, seed_runs in runs.items())
    return f"Figure 1: {' and '.join(algorithms) or 'runs'} on {', '.join(envs) or out.name}, {seeds}"


def smooth(values: np.ndarray, width: int) -> np.ndarray:
    """Trailing moving average over `width` points (fewer at the start)."""
    if width <= 1:
        return values
    sums = np.cumsum(np.insert(values, 0, 0.0))
    counts = np.minimum(np.arange(1, len(values) + 1), width)
    return (sums[1:] - sums[np.maximum(np.arange(1, len(values) + 1) - width, 0)]) / counts


def across_seeds(seed_runs: dict, tag: str, width: int = 1):
    """Steps common to every seed, and the mean, min and max over seeds of the (smoothed) series."""
    series = [run[tag] for run in seed_runs.values() if tag in run]
    if not series:
        return None
    length = min(len(steps) for steps, _ in series)
    steps = series[0][0][:length]
    values = np.array([smooth(v[:length], width) for _, v in series])
    return steps, values.mean(0), values.min(0), values.max(0)


def half_peak_step(steps: np.ndarray, values: np.ndarray, warmup: int = 0):
    """The first step after the peak at which the series is below half the peak, or None; the peak is
    sought from `warmup` steps after the series' first step on."""
    start = int(np.searchsorted(steps, steps[0] + warmup))
    if start == len(steps):
        return None
    peak = start + int(np.argmax(values[start:]))
    below = np.flatnonzero(values[peak:] < values[peak] / 2)
    return int(steps[peak + below[0]]) if below.size else None


def value_at(steps: np.ndarray, values: np.ndarray, step: int):
    """The value at the logged step nearest `step` (None if none is within 5% of it)."""
    i = int(np.argmin(np.abs(steps - step)))
    return float(values[i]) if abs(int(steps[i]) - step) <= 0.05 * step else None


def readouts(seed_runs: dict, width: int, at: list, warmup: int) -> dict:
    """The figure's read-outs of some seeds' runs (their mean curves; one seed's own with one): the smoothed TD error
    at the `at` steps ("td"), the step at which it fell below half its peak ("half", None: never), Q - G at the same
    steps ("gap") and the final evaluation return ("final"); None where the runs have no such value."""
    td = across_seeds(seed_runs, "losses/td_error", width)
    q, g = across_seeds(seed_runs, "eval/q_estimate"), across_seeds(seed_runs, "eval/discounted_return")
    final = across_seeds(seed_runs, "eval/episodic_return")
    return {"td": [value_at(td[0], td[1], step) if td else None for step in at],
            "half": half_peak_step(td[0], td[1], warmup) if td else None,
            "gap": [value_at(q[0], q[1] - g[1], step) if q and g else None for step in at],
            "final": None if final is None else float(final[1][-1])}


def statements(runs: dict, width: int, at: list, warmup: int) -> list:
    """figure1.md's last table: the paper's Figure 1 statements read seed against seed. For MaPER against each other
    mode, P(a MaPER seed does better than a seed of the other mode) over every pair of seeds (rliable's probability
    of improvement: ties count half) with its 95% stratified-bootstrap interval, on: its TD error halving sooner (a
    run whose error never halves counts as later than any that does), a lower TD error at the first `at` step, and a
    Q estimate nearer the discounted return (a smaller |Q - G|) at each `at` step but the last. Empty without a
    maper mode and another one. The TD error is the sampled batches' (as in the paper's (b)): a prioritised sampler
    draws the high-error transitions, so against uniform its error reads higher for the same critic."""
    from aggregate import improvement  # benchmarks/aggregate.py: the reports' one P(X > Y)

    others = [mode for mode in runs if mode != "maper"]
    if "maper" not in runs or not others:
        return []
    per_seed = {mode: [readouts({seed: run}, width, at, warmup) for seed, run in seed_runs.items()]
                for mode, seed_runs in runs.items()}
    # each read-out as a score where higher is better: an earlier halving, a lower TD error, a smaller |Q - G|
    rows = [("its TD error halves sooner", lambda r: -np.inf if r["half"] is None else -r["half"])]
    rows.append((f"its TD error is lower at {at[0]:,}", lambda r: None if r["td"][0] is None else -r["td"][0]))
    rows += [(f"its Q estimate is nearer the return at {step:,} (smaller abs(Q - G))",
              lambda r, i=i: None if r["gap"][i] is None else -abs(r["gap"][i])) for i, step in enumerate(at[:-1])]
    lines = ["", "The paper's statements, MaPER seed against seed: P(a MaPER seed does better than a seed of the "
             "other mode), over every pair of seeds (ties count half), with its 95% stratified-bootstrap interval "
             "(rliable); 0.5 is no difference:", "",
             "| statement (MaPER's) | " + " | ".join(f"against {mode}" for mode in others) + " |",
             "|---|" + "---|" * len(others)]
    for name, score in rows:
        cells = []
        for mode in others:
            values = {m: [score(r) for r in per_seed[m]] for m in ("maper", mode)}
            if any(v is None for vs in values.values() for v in vs):
                cells.append("n/a")
                continue
            matrices = {m: np.array(vs, dtype=float)[:, None] for m, vs in values.items()}
            point, low, high = improvement(matrices, "maper", mode)
            cells.append(f"{point:.2f} [{low:.2f}, {high:.2f}]")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def summary(runs: dict, width: int, at: list, warmup: int) -> list:
    """figure1.md's tables: per mode (the figure's curves, means over seeds) and then per seed (the seeds' spread),
    the TD error at the `at` steps and when it halved, Q - G at the same steps, the final evaluation return; then
    the paper's statements seed against seed (statements())."""
    header = (" | " + " | ".join(f"TD error at {s:,}" for s in at)
              + f" | TD error below half its peak (after {warmup:,} steps) at step | "
              + " | ".join(f"Q - G at {s:,}" for s in at) + " | final eval return |")

    def fmt(value, spec: str) -> str:
        return "n/a" if value is None else format(value, spec)

    def cells(seed_runs: dict) -> str:
        r = readouts(seed_runs, width, at, warmup)
        half = "never" if r["half"] is None else f"{r['half']:,}"
        final = fmt(r["final"], ".1f")
        return (" | ".join(fmt(v, ".3g") for v in r["td"]) + f" | {half} | "
                + " | ".join(fmt(v, "+.1f") for v in r["gap"]) + f" | {final} |")

    lines = ["| mode | seeds" + header, "|---|---|" + "---|" * (2 * len(at) + 2)]
    lines += [f"| {mode} | {len(seed_runs)} | " + cells(seed_runs) for mode, seed_runs in runs.items()]
    lines += ["", "Each seed's own read-outs (its smoothed TD error, its Q - G), the spread behind the means above:", "",
              "| mode | seed" + header, "|---|---|" + "---|" * (2 * len(at) + 2)]
    lines += [f"| {mode} | {seed} | " + cells({seed: run}) for mode, seed_runs in runs.items() for seed, run in seed_runs.items()]
    return lines + statements(runs, width, at, warmup)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="a benchmarks/run.py results folder")
    parser.add_argument("--smooth", type=int, default=10, help="update windows in the moving average of panel (b)")
    parser.add_argument("--at", type=int, nargs="*", default=None,
                        help="env steps at which figure1.md gives the TD error and Q estimate minus discounted return; "
                             "default: a third, two thirds and all of the runs' length (50k, 100k, 150k for 150k steps)")
    parser.add_argument("--warmup", type=int, default=10_000,
                        help="env steps after the first logged TD error before its peak is sought (the spike as learning starts)")
    parser.add_argument("--from-records", action="store_true",
                        help="read the runs' records even where their TensorBoard folders are there")
    args = parser.parse_args()
    if args.warmup < 0 or args.smooth < 1:
        parser.error("--warmup must be >= 0 and --smooth >= 1")
    from_records = args.from_records or not (args.out / "runs").is_dir()
    runs = read_records(args.out) if from_records else read_runs(args.out)
    if not runs:
        if from_records and any((args.out / "records").glob("*.json")):
            parser.error(f"the records in {args.out / 'records'} hold no learning signals (`learning`: records made "
                         "before run.py kept them, or of runs that did not finish); figure1.py needs those, or the runs' "
                         f"TensorBoard folders in {args.out / 'runs'}, which are not committed: run the sweep again")
        parser.error(f"no finished runs in {args.out / ('records' if from_records else 'runs')}")
    if args.at is None:  # a third, two thirds and the end of the longest run
        last = max(int(steps[-1]) for seed_runs in runs.values() for scalars in seed_runs.values()
                   for tag, (steps, _) in scalars.items() if tag in ("eval/q_estimate", "losses/td_error") and len(steps))
        args.at = [round(last / 3), round(2 * last / 3), last]

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_b, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    for color, (mode, seed_runs) in zip(plt.rcParams["axes.prop_cycle"].by_key()["color"], runs.items()):
        for tag, name in ERRORS.items():
            curve = across_seeds(seed_runs, tag, args.smooth)
            if curve is not None:
                steps, mean, low, high = curve
                ax_b.plot(steps, mean, STYLES[tag], color=color, label=f"{mode}: {name} error")
                ax_b.fill_between(steps, low, high, color=color, alpha=0.15)
        for tag, style, name in (("eval/q_estimate", "-", "Q estimate"), ("eval/discounted_return", "--", "discounted return")):
            curve = across_seeds(seed_runs, tag)
            if curve is not None:
                steps, mean, low, high = curve
                ax_c.plot(steps, mean, style, color=color, marker=".", label=f"{mode}: {name}")
                ax_c.fill_between(steps, low, high, color=color, alpha=0.15)
    ax_b.set(yscale="log", xlabel="environment steps", ylabel="mean squared error of the sampled batches",
             title="(b) errors of the sampled transitions")
    ax_c.set(xlabel="environment steps", ylabel="Q(s0, a0) and discounted return from s0",
             title="(c) Q estimate against the discounted return")
    for ax in (ax_b, ax_c):
        ax.legend(fontsize=7)
    fig.suptitle(title(args.out, runs), fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out / "figure1.png", dpi=120)
    lines = summary(runs, args.smooth, args.at, args.warmup)
    (args.out / "figure1.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
