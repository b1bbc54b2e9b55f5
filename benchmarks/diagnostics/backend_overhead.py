"""What a cluster backend adds to a sweep's wall-clock time: the same 4 short runs of maper_sac.py (Pendulum-v1,
2 modes x 2 seeds, 2 at a time) through benchmarks/run.py with --backend local, ray (a Ray cluster of this
machine, started and stopped by run.py) and slurm (submitit's local executor), the backends alternating.

  python benchmarks/diagnostics/backend_overhead.py --rounds 3
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
BACKENDS = {"local": [], "ray": ["--backend", "ray"], "slurm": ["--backend", "slurm", "--slurm-cluster", "local"]}


def sweep_seconds(backend: str, out: Path) -> float:
    command = [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_sac.py", "--env-ids",
               "Pendulum-v1", "--modes", "uniform", "per", "--seeds", "1", "2", "--total-timesteps", "300",
               "--workers", "2", "--cpus-per-run", "1", "--out", str(out), *BACKENDS[backend],
               "--extra=--learning-starts 200 --batch-size 32 --hidden-sizes 32 32 --train-frequency 50 "
               "--gradient-steps 20 --eval-episodes 1 --no-cuda"]
    start = time.perf_counter()
    subprocess.run(command, cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    times = {name: [] for name in BACKENDS}
    with tempfile.TemporaryDirectory() as tmp:
        for round_ in range(args.rounds):
            for name in BACKENDS:
                times[name].append(sweep_seconds(name, Path(tmp) / f"{name}{round_}"))
    local = np.median(times["local"])
    print(f"`python benchmarks/diagnostics/backend_overhead.py {' '.join(sys.argv[1:])}`\n")
    print("| backend | 4-run sweep, s (median of rounds) | rounds | minus local, s |\n|---|---|---|---|")
    for name, values in times.items():
        print(f"| {name} | {np.median(values):.1f} | {', '.join(f'{v:.1f}' for v in values)} | "
              f"{np.median(values) - local:+.1f} |")


if __name__ == "__main__":
    main()
