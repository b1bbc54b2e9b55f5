"""How concentrated a prioritised replay's sampling is, read off the priorities that a run's checkpoint saved
with its replay (`--save-buffer`): the sum tree's leaves are p_i = (sigma_i + eps)^alpha (Eqs. 7-8), and the
sampler draws transition i with probability P(i) = p_i / sum_j p_j.

  python benchmarks/diagnostics/priority_spread.py benchmarks/results/cc150k/*/runs/*/maper_*.pt

One row per checkpoint (one of uniform replay has no priorities and is left out): its step, the replay, the
number N of stored transitions, and
- how many transitions still hold the priority they were stored with, the largest sigma seen so far (Schaul et
  al.'s rule: the newest, not sampled since the last gradient burst), their share of the sampling mass, and
  how many times the median p theirs is;
- over the others, whose priority is their own error: ESS/N, the effective sample size of their P (Kish's
  (sum p)^2 / sum p^2) as a share of their number, 1 when every transition is equally likely, 1/N when one holds
  all the mass; and the share of their sampling mass on their 1% with the largest p;
- ESS/N again were every raw priority sigma_i squared, or square-rooted, before alpha is applied. For `per`
  (sigma = |dQ|) the square is the paper's code's PER (`--per-priority squared`); for `maper` (sigma = Eq. (10),
  mostly xi_Q dQ^2) the square root puts PER's power on its TD term. These are counterfactuals of the saved
  priorities, which the run's own sampler shaped: they say how much of a difference in spread the power alone
  makes, not what a run with that sampler would store.
SAC and TD3 checkpoints (`maper_sac.py`, `maper_td3.py`; MBPO's keeps two pools and is not read).
"""

import argparse
from pathlib import Path

import numpy as np
import torch

def leaf_priorities(buffer: dict) -> np.ndarray:
    """p_i of the stored transitions, slot by slot, from a buffer's `state_dict`: its `leaves`, or, in an older
    checkpoint, the whole sum tree `sums` (2 * capacity nodes, leaf i at node capacity + i)."""
    if "leaves" in buffer:
        return np.asarray(buffer["leaves"], dtype=np.float64)
    sums = np.asarray(buffer["sums"], dtype=np.float64)
    first = len(sums) // 2
    return sums[first:first + buffer["size"]]


def ess_share(p: np.ndarray) -> float:
    return float(p.sum() ** 2 / np.square(p).sum() / len(p))


def spread(buffer: dict, alpha: float, eps: float) -> dict:
    """The row's figures for one buffer's `state_dict` sampled with exponent `alpha` and offset `eps`."""
    p = leaf_priorities(buffer)
    new = np.isclose(p, buffer["max_sigma"] ** alpha, rtol=1e-9, atol=0)  # stored at the largest sigma, unsampled
    old = p[~new]
    top = np.sort(old)[::-1][: max(1, len(old) // 100)]
    sigma = np.maximum(old ** (1 / alpha) - eps, 0.0)
    return dict(n=len(p), new=int(new.sum()), new_mass=float(p[new].sum() / p.sum()),
                new_over_median=float(buffer["max_sigma"] ** alpha / np.median(p)), ess=ess_share(old),
                top=float(top.sum() / old.sum()), ess_squared=ess_share((np.square(sigma) + eps) ** alpha),
                ess_root=ess_share((np.sqrt(sigma) + eps) ** alpha))


def label(path: Path) -> str:
    """`{cell}/{run}` for a checkpoint in a sweep's `{cell}/runs/{run}/`, the run's folder otherwise."""
    run = path.parent
    return f"{run.parent.parent.name}/{run.name}" if run.parent.name == "runs" else run.name


SCRIPTS = ("maper_sac.py", "maper_td3.py")


def load(path: Path) -> dict:
    """A checkpoint of one of SCRIPTS saved with its replay, or a clear exit."""
    if not path.is_file():
        raise SystemExit(f"priority_spread.py: no checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # not a torch file, or one holding more than tensors and plain types
        raise SystemExit(f"priority_spread.py: {path} is not a checkpoint of {' or '.join(SCRIPTS)} "
                         f"({type(error).__name__})") from None
    if not isinstance(state, dict) or state.get("script") not in SCRIPTS:
        raise SystemExit(f"priority_spread.py: {path} is not a checkpoint of {' or '.join(SCRIPTS)}")
    if state.get("buffer") is None:
        raise SystemExit(f"priority_spread.py: {path} was saved without its replay (run with --save-buffer)")
    return state


def row(path: Path, state: dict) -> str:
    run_args = state["args"]
    replay = run_args["replay"]
    if run_args.get("per_priority", "abs") != "abs":
        replay += f" ({run_args['per_priority']})"
    s = spread(state["buffer"], run_args["per_alpha"], run_args["per_eps"])
    return (f"| {label(path)} | {state['global_step']:,} | {replay} | {s['n']:,} "
            f"| {s['new']}, {s['new_mass']:.3f}, {s['new_over_median']:,.0f} | {s['ess']:.3f} | {s['top']:.3f} "
            f"| {s['ess_squared']:.4f} | {s['ess_root']:.3f} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", type=Path, nargs="+", help="checkpoints saved with --save-buffer")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (markdown)")
    args = parser.parse_args()
    lines = ["| run | step | replay | N | not yet sampled: number, share of the mass, p over the median p "
             "| the others: ESS/N | their mass on their top 1% | ESS/N, sigma squared | ESS/N, sigma square-rooted |",
             "|---|---|---|---|---|---|---|---|---|"]
    for path in args.checkpoints:  # the table is printed once every checkpoint has been read
        state = load(path)
        if "leaves" in state["buffer"] or "sums" in state["buffer"]:  # uniform replay has no priorities
            lines.append(row(path, state))
    text = "\n".join(lines)
    print(text)
    if args.out:
        command = f"python benchmarks/diagnostics/priority_spread.py {' '.join(map(str, args.checkpoints))}"
        args.out.write_text(f"`{command}`\n\n{text}\n")


if __name__ == "__main__":
    main()
