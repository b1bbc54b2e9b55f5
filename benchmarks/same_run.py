"""The same run from two checkouts: each script at a fixed seed, short, from this repository and from --baseline (a
git worktree of another commit), and every logged scalar compared but the timings. A refactor that changes no number
prints "identical" for every case and exits 0; otherwise it names the tags that differ and exits 1.

  git worktree add /tmp/before <commit>
  python benchmarks/same_run.py --baseline /tmp/before
  python benchmarks/same_run.py --baseline /tmp/before --scripts maper_sac.py    # one script's cases only

Cases: SAC (MaPER; uniform replay with the original critic), TD3 (MaPER; PER), every variant flag of SAC and TD3 at
least once (LfIW, CE/IE shaping, env noise, separate networks, fixed weights, the real reward in the TD target, the
squared priority, batch-normalised weights, two envs), MBPO (MaPER) and Rainbow (MaPER), a few hundred steps each on
Pendulum-v1 and ALE/Breakout-v5, one CPU thread, seed 3.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["--env-id", "Pendulum-v1", "--total-timesteps", "600", "--learning-starts", "200", "--batch-size", "32",
         "--buffer-size", "1000", "--hidden-sizes", "32", "32", "--loss-window", "10", "--eval-frequency", "300",
         "--eval-episodes", "1", "--no-cuda"]
OFF_POLICY = [*SHORT, "--train-frequency", "50", "--gradient-steps", "20"]
MBPO = [*SHORT, "--steps-per-epoch", "200", "--model-train-frequency", "100", "--rollouts-per-step", "2",
        "--updates-per-step", "2", "--model-hidden-sizes", "16", "16", "--ensemble-size", "3", "--num-elites", "2",
        "--model-max-epochs", "5"]
RAINBOW = ["--env-id", "ALE/Breakout-v5", "--total-timesteps", "400", "--learning-starts", "100", "--batch-size", "8",
           "--buffer-size", "1000", "--loss-window", "10", "--eval-episodes", "1", "--eval-max-steps", "200", "--no-cuda"]
CASES = [("maper_sac.py", [*OFF_POLICY, "--replay", "maper"]),
         ("maper_sac.py", [*OFF_POLICY, "--replay", "uniform", "--model-heads", "none"]),
         ("maper_td3.py", [*OFF_POLICY, "--replay", "maper"]),
         ("maper_td3.py", [*OFF_POLICY, "--replay", "per", "--model-heads", "none"]),
         # every variant flag of SAC and TD3 at least once
         ("maper_sac.py", [*OFF_POLICY, "--replay", "lfiw", "--reward-shaping", "ie"]),
         ("maper_sac.py", [*OFF_POLICY, "--replay", "maper", "--reward-shaping", "ce", "--env-noise-std", "0.1",
                           "--model-sharing", "separate"]),
         ("maper_sac.py", [*OFF_POLICY, "--replay", "per", "--per-priority", "squared", "--is-weight-norm", "batch",
                           "--loss-weighting", "fixed", "--td-reward", "real", "--num-envs", "2"]),
         ("maper_td3.py", [*OFF_POLICY, "--replay", "lfiw", "--model-sharing", "separate"]),
         ("maper_td3.py", [*OFF_POLICY, "--replay", "maper", "--env-noise-std", "0.1", "--loss-weighting", "fixed",
                           "--td-reward", "real", "--is-weight-norm", "batch", "--num-envs", "2"]),
         ("maper_mbpo.py", [*MBPO, "--replay", "maper"]),
         ("maper_rainbow.py", [*RAINBOW, "--replay", "maper"])]
TIMINGS = ("charts/SPS", "charts/gradient_steps_per_second", "time/")


def logged(checkout: Path, script: str, flags: list, folder: Path) -> dict:
    """Every scalar but the timings that one short run of `script` from `checkout` logs, by tag: [(step, value)]."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    result = subprocess.run([sys.executable, str(checkout / script), *flags, "--seed", "3", "--run-name", "r"], cwd=folder,
                            capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    if result.returncode != 0:
        raise SystemExit(f"same_run.py: {checkout / script} failed:\n{result.stderr[-2000:]}")
    events = EventAccumulator(str(folder / "runs" / "r"), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
            if not tag.startswith(TIMINGS)}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout of the commit to compare with")
    parser.add_argument("--scripts", nargs="+", choices=sorted({script for script, _ in CASES}),
                        help="only the cases of these scripts (default: every case)")
    args = parser.parse_args()
    if not all((args.baseline / script).is_file() for script, _ in CASES):
        parser.error(f"{args.baseline} is not a checkout of this repository (no maper_*.py there)")
    different = 0
    with tempfile.TemporaryDirectory() as scratch:
        for i, (script, flags) in enumerate(CASES):
            if args.scripts and script not in args.scripts:
                continue
            ours = logged(ROOT, script, flags, Path(scratch) / f"{i}-here")
            theirs = logged(args.baseline, script, flags, Path(scratch) / f"{i}-baseline")
            tags = sorted(set(ours) | set(theirs))
            differ = [t for t in tags if ours.get(t) != theirs.get(t)]
            different += bool(differ)
            case = f"{script} {' '.join(flags[flags.index('--replay'):])}"
            print(f"{case}: " + (f"identical ({len(tags)} tags)" if not differ else f"differ in {', '.join(differ[:6])}"))
    sys.exit(1 if different else 0)


if __name__ == "__main__":
    main()
