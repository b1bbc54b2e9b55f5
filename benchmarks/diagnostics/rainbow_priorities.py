"""How far does MaPER's priority (Eq. 10) move Rainbow's sampling away from PER's? From checkpoints of
maper_rainbow.py runs with MaCN's two heads that saved their replay (`--checkpoint-frequency N
--save-buffer`, or `--save-model --save-buffer`): on a uniform sample of the replay's complete
transitions, each component's error under the checkpoint's own networks (and their last noise draw) and
xi, then

  * the mean and spread of xi_k * err_k: what each component adds to the priority sigma;
  * Spearman's rank correlation of the C51 cross-entropy (PER's priority) with MaPER's sigma and with each
    model term alone;
  * the share of the 10% highest-priority transitions the two rules have in common;
  * the total-variation distance between the two sampling distributions, P(i) = p_i / sum p over the
    sample with p = (sigma + eps)^alpha (Eq. 8): the share of the sampling mass MaPER puts elsewhere;
  * from the stored tree: the priority a new transition enters with (the largest sigma seen so far,
    docs/decisions.md) over the median stored priority, and the share of the mass on transitions still at it
    (never sampled since they came in).

Any mode's checkpoint will do as long as both heads are on (`macn-per` trains them without using them for
sampling: then the xi of that run's loss is what MaPER would have used).

  python benchmarks/diagnostics/rainbow_priorities.py runs/kfm_maper/maper_rainbow.pt runs/kfm_macn_per/maper_rainbow.pt
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import maper_rainbow as rainbow  # noqa: E402


def sample_errors(path: Path, samples: int, seed: int) -> tuple:
    """(xi (3,), errors (3, samples), alpha, eps, env step, new transitions' priority) of one checkpoint."""
    saved = torch.load(path, map_location="cpu", weights_only=False)
    if saved.get("script") != "maper_rainbow.py":
        raise SystemExit(f"{path}: not a maper_rainbow.py checkpoint")
    args = rainbow.Args(**{k: v for k, v in saved["args"].items() if k in rainbow.Args.__dataclass_fields__})
    if args.model_heads != "both" or saved["replay"] is None:
        raise SystemExit(f"{path}: needs both model heads and the replay (--save-buffer); "
                         f"this run has --model-heads {args.model_heads} and {'a' if saved['replay'] else 'no'} replay")
    num_actions = saved["q_network"]["advantage.2.bias_mu"].numel() // args.num_atoms
    net, target = (rainbow.MaCN(num_actions, args, True, True) for _ in range(2))
    net.load_state_dict(saved["q_network"])  # with the noise of the run's last step
    target.load_state_dict(saved["target_network"])
    replay = rainbow.FrameReplay(args.buffer_size, args.n_step, args.gamma, "cpu", True, alpha=args.per_alpha,
                                 eps=args.per_eps)
    replay.load_state_dict(saved["replay"])
    stored = replay.tree[np.arange(replay.size)]
    complete = np.flatnonzero(stored > 0)
    p_new, p = (replay.max_sigma + args.per_eps) ** args.per_alpha, stored[complete]
    entry = dict(ratio=p_new / np.median(p), share=p[np.isclose(p, p_new)].sum() / p.sum())
    slots = np.random.default_rng(seed).choice(complete, min(samples, len(complete)), replace=False)
    support = torch.linspace(args.v_min, args.v_max, args.num_atoms)
    errors = []
    with torch.no_grad():
        for chunk in np.array_split(slots, max(1, len(slots) // 128)):
            batch = rainbow.NStepBatch(*replay.transitions(chunk), torch.ones(len(chunk)), chunk)
            errors.append(rainbow.losses(net, target, batch, support, "real", args.v_min, args.v_max)[0])
    return (saved["xi"].numpy(), torch.cat(errors, 1).numpy().astype(np.float64), args.per_alpha, args.per_eps,
            saved["global_step"], entry)


def compare(xi: np.ndarray, errors: np.ndarray, alpha: float, eps: float) -> dict:
    """The statistics of the module docstring, from xi (3,) and per-sample errors (3, N)."""
    parts = xi[:, None] * errors
    sigma = parts.sum(0)
    p_per, p_maper = (errors[0] + eps) ** alpha, (sigma + eps) ** alpha
    k = max(1, len(sigma) // 10)
    top = lambda p: set(np.argsort(p)[-k:].tolist())  # noqa: E731
    return dict(mean=parts.mean(1), std=parts.std(1), rho_sigma=spearmanr(errors[0], sigma)[0],
                rho_r=spearmanr(errors[0], parts[1])[0], rho_t=spearmanr(errors[0], parts[2])[0],
                top_overlap=len(top(p_per) & top(p_maper)) / k,
                tv=0.5 * np.abs(p_per / p_per.sum() - p_maper / p_maper.sum()).sum())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--samples", type=int, default=2048, help="transitions drawn uniformly from each replay")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| checkpoint | env step | ξ_R, ξ_T | mean (sd) of CE, ξ_R·δR², ξ_T·δT² | ρ(CE, σ) | ρ(CE, ξ_R·δR²) | ρ(CE, ξ_T·δT²) "
          "| top-10% shared | TV distance | new / median priority | mass at the new priority |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")
    for path in args.checkpoints:
        xi, errors, alpha, eps, step, entry = sample_errors(path, args.samples, args.seed)
        s = compare(xi, errors, alpha, eps)
        spread = ", ".join(f"{m:.3f} ({d:.3f})" for m, d in zip(s["mean"], s["std"]))
        print(f"| {path} | {step} | {xi[1]:.2f}, {xi[2]:.2f} | {spread} | {s['rho_sigma']:.2f} | {s['rho_r']:.2f} | "
              f"{s['rho_t']:.2f} | {s['top_overlap']:.0%} | {s['tv']:.3f} | {entry['ratio']:.1f} | {entry['share']:.1%} |")


if __name__ == "__main__":
    main()
