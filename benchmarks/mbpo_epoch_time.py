"""Wall-clock per epoch of maper_mbpo.py, split into model training, rollouts and SAC updates, from the
`time/*` scalars of runs made by benchmarks/run.py. The Hopper figures of docs/results.md:

  python benchmarks/run.py --script maper_mbpo.py --env-ids Hopper-v5 --modes uniform maper --seeds 1 \
      --total-timesteps 7000 --workers 1 --out benchmarks/results/mbpo_hopper_time --extra="--eval-episodes 0"
  python benchmarks/mbpo_epoch_time.py --results benchmarks/results/mbpo_hopper_time

With the default 5,000 random steps, epochs 5 and 6 (steps 5,001-7,000) are the first two epochs of
training: model updates on 5-7k real transitions, 100k rollouts of horizon 1, 20,000 SAC updates each.
"""

import argparse
import sys
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

PARTS = ["model_training", "rollouts", "sac_updates"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, required=True, help="an --out folder of benchmarks/run.py")
    args = parser.parse_args()
    runs = sorted(p for p in (args.results / "runs").iterdir() if p.is_dir())
    if not runs:
        sys.exit(f"no runs under {args.results / 'runs'}")
    print(f"`python benchmarks/mbpo_epoch_time.py {' '.join(sys.argv[1:])}`\n")
    print("| run | epoch (ending at step) | model training, s | rollouts, s | SAC updates, s | total, s | SAC updates/s |")
    print("|---|---|---|---|---|---|---|")
    for run in runs:
        events = EventAccumulator(str(run), size_guidance={"scalars": 0})
        events.Reload()
        series = {part: {e.step: e.value for e in events.Scalars(f"time/{part}_s")} for part in PARTS}
        gps = {e.step: e.value for e in events.Scalars("charts/gradient_steps_per_second")}
        for step in sorted(series["sac_updates"]):
            values = [series[part][step] for part in PARTS]
            if values[2] == 0:  # an epoch of random steps only
                continue
            print(f"| {run.name} | {(step - 1) // 1000} ({step}) | {values[0]:.1f} | {values[1]:.1f} | {values[2]:.1f} | "
                  f"{sum(values):.1f} | {gps.get(step, float('nan')):.1f} |")


if __name__ == "__main__":
    main()
