#!/usr/bin/env bash
# Stable-Baselines3 beside the continuous-control sweep (benchmarks/reports/continuous_control.sh): SB3's TD3 on
# HopperBulletEnv-v0 and HalfCheetahBulletEnv-v0 and SAC on HopperBulletEnv-v0, seeds 1-3, 150,000 steps,
# our settings and evaluation (benchmarks/reports/peer_sb3.py), seed-major, one run at a time on one thread, into
# the sweep's cell folders as mode `sb3`. A seed with a record is skipped, so the same command picks up where
# it stopped. Its environment, outside the repository (docs/benchmarks.md):
#   python3 -m venv ../venv-sb3 && ../venv-sb3/bin/pip install -r benchmarks/reports/requirements-sb3.txt
# Usage: benchmarks/reports/continuous_control_sb3.sh [seeds...]   (default: 1 2 3)
set -euo pipefail
cd "$(dirname "$0")/../.."  # the repository root
PYTHON=${PYTHON:-../venv-sb3/bin/python}
OUT=${OUT:-benchmarks/results/cc150k}
SEEDS=("${@:-1 2 3}")
CELLS=("td3 HopperBulletEnv-v0 td3_hopper" "td3 HalfCheetahBulletEnv-v0 td3_halfcheetah" "sac HopperBulletEnv-v0 sac_hopper")
for seed in ${SEEDS[*]}; do
  for cell in "${CELLS[@]}"; do
    read -r algo env_id folder <<<"$cell"
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$PYTHON" benchmarks/reports/peer_sb3.py --algo "$algo" --env-id "$env_id" \
      --seeds "$seed" --total-timesteps 150000 --threads 1 --out "$OUT/$folder"
  done
done
