#!/usr/bin/env bash
# The paper's headline environment (issue 55): SAC on HumanoidBulletEnv-v0, uniform / PER / MaPER (and maper-flat
# once it has runs), 150k steps, seeds 1-5. RUN=1 runs the sweep first (two one-thread runs at a time, about an
# hour each on this machine; issued again it runs only what has no record); then, from the records alone:
#   cells.md, curves.png      every mode's curve with its 95% interval, final and mean evaluation return per seed,
#                             the episode length and forward distance at the evaluations
#   aggregate_{final,mean}.md rliable on the raw returns (no honest reference score exists at 150k): each mode's mean
#                             with its interval and P(X > Y) for every pair (P(maper > uniform), P(maper > per))
#   figure1.md, figure1.png   the paper's Figure 1(b, c) and its read-outs, the means and each seed's, and the
#                             paper's statements seed against seed (P(a MaPER seed's TD error halves sooner ...))
# Usage: RUN=1 benchmarks/reports/humanoid.sh   (PYTHON: the interpreter, OUT: the results folder, RUN_MODES: the
# modes to run, default uniform per maper; once they are in, RUN_MODES=maper-flat; MAX_RUNS=N: start only the next N
# runs without a record, e.g. the four that fit a 3-hour work period)
set -euo pipefail
cd "$(dirname "$0")/../.."
PYTHON=${PYTHON:-python}
OUT=${OUT:-benchmarks/results/sac_humanoid150k}
if [[ "${RUN:-0}" == 1 ]]; then
  read -r -a RUN_MODES <<< "${RUN_MODES:-uniform per maper}"  # then RUN_MODES=maper-flat: MaPER at alpha 0.35
  "$PYTHON" benchmarks/run.py --script maper_sac.py --env-ids HumanoidBulletEnv-v0 --modes "${RUN_MODES[@]}" \
    --seeds 1 2 3 4 5 --total-timesteps 150000 --workers 2 --cpus-per-run 1 --out "$OUT" \
    ${MAX_RUNS:+--max-runs "$MAX_RUNS"}
fi
MODES=()
for mode in uniform per maper maper-flat; do
  if compgen -G "$OUT/records/*__${mode}__*.json" > /dev/null; then MODES+=("$mode"); fi
done
"$PYTHON" benchmarks/cells.py --cells "$OUT" --out "$OUT/cells.md" > /dev/null
for score in final mean; do
  "$PYTHON" benchmarks/aggregate.py --results "$OUT" --score "$score" --reference raw --modes "${MODES[@]}" \
    --out "$OUT/aggregate_$score.md" > /dev/null
done
"$PYTHON" benchmarks/reports/figure1.py --out "$OUT" --from-records > /dev/null
echo "wrote $OUT/cells.md, $OUT/aggregate_final.md, $OUT/aggregate_mean.md and $OUT/figure1.md ($OUT/records: ${MODES[*]})"
