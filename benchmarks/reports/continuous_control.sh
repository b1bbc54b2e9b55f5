#!/usr/bin/env bash
# The continuous-control sweep (docs/results.md, "Continuous control"): TD3 on HopperBulletEnv-v0 and
# HalfCheetahBulletEnv-v0, SAC on HopperBulletEnv-v0; replay modes uniform, per, maper; seeds 1-5;
# 150,000 env steps each, the paper's settings otherwise; a checkpoint with the replay every 25,000 steps.
# Seed-major: seed 1 of every mode and cell first, then seed 2, ...; within a seed, each mode in all three
# cells before the next mode. benchmarks/run.py skips a run whose record (same command) exists, so the
# same command picks a stopped sweep up where it stopped. One run at a time, one thread: the other core
# stays free. Usage: benchmarks/reports/continuous_control.sh [seeds...]   (default: 1 2 3 4 5)
# MODES="macn-per maper-flat" runs those modes instead of the sweep's three (the sampler experiment, docs/results.md).
# ONLY="td3_hopper td3_halfcheetah" runs just those cells: two instances on disjoint cells fill two cores
# (each cell folder takes one driver at a time; the SAC cell costs ~1.4x the TD3 pair per seed, docs/benchmarks.md).
set -euo pipefail
cd "$(dirname "$0")/../.."  # the repository root
PYTHON=${PYTHON:-python}
OUT=${OUT:-benchmarks/results/cc150k}
SEEDS=("${@:-1 2 3 4 5}")
ONLY=${ONLY:-}
MODES=${MODES:-uniform per maper}
CELLS=("maper_td3.py HopperBulletEnv-v0 td3_hopper"
       "maper_td3.py HalfCheetahBulletEnv-v0 td3_halfcheetah"
       "maper_sac.py HopperBulletEnv-v0 sac_hopper")
for seed in ${SEEDS[*]}; do
  for mode in $MODES; do
    for cell in "${CELLS[@]}"; do
      read -r script env_id folder <<<"$cell"
      [[ -z "$ONLY" || " $ONLY " == *" $folder "* ]] || continue
      "$PYTHON" benchmarks/run.py --script "$script" --env-ids "$env_id" --modes "$mode" --seeds "$seed" \
        --total-timesteps 150000 --workers 1 --cpus-per-run 1 --out "$OUT/$folder" \
        --extra="--checkpoint-frequency 25000 --save-buffer"
    done
  done
done
