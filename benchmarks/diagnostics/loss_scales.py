"""Is one part of MaCN's loss swamping the others? From Rainbow runs' TensorBoard folders, the medians over
the update windows after --after env steps of: each component's xi, its weighted gradient norm on the CNN
(`losses/grad_norm_q|r|t`, measured once per window) and the share of gradient steps whose norm was
clipped (`charts/clip_fraction`), and the features' spread (`charts/feature_variance`: what the transition
error is small against; a trunk whose features stop varying makes every model error small).

  python maper_rainbow.py --env-id ALE/RoadRunner-v5 --total-timesteps 12000 --eval-episodes 0 --run-name rr_cap
  python maper_rainbow.py --env-id ALE/RoadRunner-v5 --total-timesteps 12000 --eval-episodes 0 \\
      --no-loss-scale-cap --run-name rr_window0
  python benchmarks/diagnostics/loss_scales.py runs/rr_window0 runs/rr_cap
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/, for run.py's reader
from run import read_scalars  # noqa: E402

KEYS = ["charts/xi_r", "charts/xi_t", "losses/grad_norm_q", "losses/grad_norm_r", "losses/grad_norm_t",
        "charts/feature_variance", "charts/clip_fraction"]


def medians(run_dir: Path, after: int) -> tuple:
    scalars = read_scalars(run_dir)
    values = {key: [v for step, v in scalars.get(key, []) if step > after] for key in KEYS}
    windows = len(values["charts/clip_fraction"])
    return {key: float(np.median(v)) if v else float("nan") for key, v in values.items()}, windows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="TensorBoard folders of maper_rainbow.py runs")
    parser.add_argument("--after", type=int, default=5200, help="env steps to skip (learning starts at 5,000)")
    args = parser.parse_args()
    print("| run | windows | ξ_R | ξ_T | ‖∇ ξ_Q L_Q‖ | ‖∇ ξ_R L_R‖ | ‖∇ ξ_T L_T‖ | feature variance | clipped steps |\n"
          "|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        m, windows = medians(run, args.after)
        print(f"| {run.name} | {windows} | " + " | ".join(f"{m[k]:.3g}" for k in KEYS[:-1]) + f" | {m[KEYS[-1]]:.0%} |")


if __name__ == "__main__":
    main()
