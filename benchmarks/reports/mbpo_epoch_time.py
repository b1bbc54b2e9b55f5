"""Wall-clock per epoch of maper_mbpo.py, split into model training, rollouts and SAC updates, from the
`time/*` series of runs made by benchmarks/run.py: the records' `timing` (kept whole in every record since the
Hopper 30k check), or, for a folder whose runs still have their TensorBoard logs, `runs/`. The 30k check's:

  python benchmarks/reports/mbpo_epoch_time.py --results benchmarks/results/mbpo_hopper30k

A short timing run of its own (epochs 5 and 6, steps 5,001-7,000, are the first two epochs of training after the
default 5,000 random steps: model updates on 5-7k real transitions, 100k rollouts of horizon 1, 20,000 SAC
updates each):

  python benchmarks/run.py --script maper_mbpo.py --env-ids Hopper-v5 --modes uniform maper --seeds 1 \
      --total-timesteps 7000 --workers 1 --out mbpo_time --extra="--eval-episodes 0"
  python benchmarks/reports/mbpo_epoch_time.py --results mbpo_time
"""

import argparse
import json
import sys
from pathlib import Path

PARTS = ["model_training", "rollouts", "sac_updates"]
GPS = "charts/gradient_steps_per_second"


def from_records(folder: Path) -> dict:
    """{run name: {tag: {step: value}}} from the records that keep a `timing`."""
    runs = {}
    for path in sorted((folder / "records").glob("*.json")):
        timing = json.loads(path.read_text()).get("timing")
        if timing:
            runs[path.stem] = {tag: {int(s): v for s, v in series} for tag, series in timing.items()}
    return runs


def from_logs(folder: Path) -> dict:
    """The same from the TensorBoard logs under runs/."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = {}
    for run in sorted(p for p in (folder / "runs").iterdir() if p.is_dir()):
        events = EventAccumulator(str(run), size_guidance={"scalars": 0})
        events.Reload()
        tags = set(events.Tags()["scalars"])
        runs[run.name] = {tag: {e.step: e.value for e in events.Scalars(tag)}
                          for tag in [f"time/{part}_s" for part in PARTS] + [GPS] if tag in tags}
    return runs


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, required=True, help="an --out folder of benchmarks/run.py")
    args = parser.parse_args()
    runs = from_records(args.results) if (args.results / "records").is_dir() else {}
    if not runs and (args.results / "runs").is_dir():
        runs = from_logs(args.results)
    runs = {name: series for name, series in runs.items() if f"time/{PARTS[2]}_s" in series}
    if not runs:
        sys.exit(f"mbpo_epoch_time.py: error: {args.results} has no MBPO run's time/* series: neither records/ whose "
                 "records keep `timing` (run.py writes it since the Hopper 30k check) nor runs/ with TensorBoard logs")
    print(f"`python benchmarks/reports/mbpo_epoch_time.py {' '.join(sys.argv[1:])}`\n")
    print("| run | epoch (ending at step) | model training, s | rollouts, s | SAC updates, s | total, s | SAC updates/s |")
    print("|---|---|---|---|---|---|---|")
    for name, series in runs.items():
        for step in sorted(series[f"time/{PARTS[2]}_s"]):
            values = [series.get(f"time/{part}_s", {}).get(step, float("nan")) for part in PARTS]
            if values[2] == 0:  # an epoch of random steps only
                continue
            print(f"| {name} | {(step - 1) // 1000} ({step}) | {values[0]:.1f} | {values[1]:.1f} | {values[2]:.1f} | "
                  f"{sum(values):.1f} | {series.get(GPS, {}).get(step, float('nan')):.1f} |")


if __name__ == "__main__":
    main()
