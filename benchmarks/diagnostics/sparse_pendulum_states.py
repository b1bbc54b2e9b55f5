"""Where SAC's rod went on SparsePendulum-v1 (the paper's Fig. C.6: with no reward found, did the agent
try the upright, horizontal and downward positions?), from the replay buffers that a benchmarks/run.py
sweep left in its checkpoints (`--extra="--checkpoint-frequency N --save-buffer"`).

For every run: the share of its stored states (after the random steps) in each quarter of the circle
(upright: |theta| < pi/4, horizontal, down: |theta| > 3 pi/4), the share inside SparsePendulum's
"upright" band (|theta| < 0.2 rad), and the longest run of consecutive upright steps within an
episode, which must exceed 100 for any reward.

  python benchmarks/diagnostics/sparse_pendulum_states.py --results benchmarks/results/sac_sparse_pendulum
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from common.envs import SparsePendulum  # noqa: E402

UPRIGHT = SparsePendulum.UPRIGHT  # the env's own band, rad from the top


def longest_run(mask: np.ndarray, episode: int = 200) -> int:
    """The longest run of True within an episode (Pendulum's episodes are 200 steps, never cut short, so
    the stored states fall into episodes of 200 from the first)."""
    best = current = 0
    for t, upright in enumerate(mask):
        current = current + 1 if upright and t % episode else int(upright)
        best = max(best, current)
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--skip", type=int, default=10_000, help="the random steps at the start, left out")
    args = parser.parse_args()
    rows = []
    for path in sorted(args.results.glob("runs/*/maper_sac.pt")):
        state = torch.load(path, map_location="cpu", weights_only=True)
        obs = state["buffer"]["obs"].numpy()[args.skip:]  # [cos theta, sin theta, theta_dot], in order of storing
        theta = np.arctan2(obs[:, 1], obs[:, 0])
        quarter = np.abs(theta)
        rows.append(dict(run=path.parent.name, states=len(theta), up=float(np.mean(quarter < np.pi / 4)),
                         horizontal=float(np.mean((quarter >= np.pi / 4) & (quarter <= 3 * np.pi / 4))),
                         down=float(np.mean(quarter > 3 * np.pi / 4)), band=float(np.mean(quarter < UPRIGHT)),
                         longest=longest_run(quarter < UPRIGHT)))
    print(f"`python benchmarks/diagnostics/sparse_pendulum_states.py --results {args.results}` (states after the first {args.skip})\n")
    print("| run | states | upright quarter | horizontal | down | in the upright band (< 0.2 rad) | longest upright run |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['states']} | {r['up']:.3f} | {r['horizontal']:.3f} | {r['down']:.3f} | {r['band']:.4f} | "
              f"{r['longest']} |")
    (args.results / "states.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
