#!/usr/bin/env bash
# The continuous-control sweep's report, from the records in its cell folders (benchmarks/reports/continuous_control.sh
# and continuous_control_sb3.sh write them): per cell, cells.md with every mode's curve, final and mean
# evaluation return per seed and the base check against sb3; over the cells, aggregate_final.md and
# aggregate_mean.md (rliable: IQM, mean, P(X > Y), each mode over maper beside Table C.3), scores normalised by
# reference.json; per cell, figure1.md/png (Figure 1's TD error and Q estimate minus return, per mode).
# With the diagnostic's records in ${OUT}_per_squared/{td3_hopper,td3_halfcheetah} (mode per-squared, docs/results.md),
# also its report there: cells.md with per-squared beside the sweep's modes, and aggregate_{final,mean}.md over the
# two TD3 cells for uniform, per, per-squared and maper (complete seeds only); with the sampler experiment's records in
# ${OUT}_sampler/{td3_hopper,td3_halfcheetah} (macn-per, maper-flat), the same over all six modes there; with the
# base check's extra TD3 Hopper runs in ${OUT}_base10/td3_hopper (our uniform seeds 6-10, SB3's seeds 6-10 and its
# quiet-warm-up TD3), cells.md, aggregate_{final,mean}.md and late_lows.md of that cell there.
# Usage: benchmarks/reports/continuous_control_report.sh   (PYTHON, OUT as for continuous_control.sh)
set -euo pipefail
cd "$(dirname "$0")/../.."  # the repository root
PYTHON=${PYTHON:-python}
OUT=${OUT:-benchmarks/results/cc150k}
CELLS=("$OUT/td3_hopper" "$OUT/td3_halfcheetah" "$OUT/sac_hopper")
"$PYTHON" benchmarks/cells.py --cells "${CELLS[@]}" --out "$OUT/cells.md" > /dev/null
for score in final mean; do
  "$PYTHON" benchmarks/aggregate.py --results "${CELLS[@]}" --cells --score "$score" --table-c3 mfrl-continuous \
    --reference-file "$OUT/reference.json" --out "$OUT/aggregate_$score.md" > /dev/null
done
for cell in "${CELLS[@]}"; do
  "$PYTHON" benchmarks/reports/figure1.py --out "$cell" --from-records > /dev/null
done
DIAG="${OUT}_per_squared"
if [[ -d "$DIAG/td3_hopper/records" && -d "$DIAG/td3_halfcheetah/records" ]]; then
  TD3=("$OUT/td3_hopper" "$OUT/td3_halfcheetah" "$DIAG/td3_hopper" "$DIAG/td3_halfcheetah")
  "$PYTHON" benchmarks/cells.py --cells "${TD3[@]}" --out "$DIAG/cells.md" > /dev/null
  for score in final mean; do
    "$PYTHON" benchmarks/aggregate.py --results "${TD3[@]}" --cells --score "$score" --modes uniform per per-squared maper \
      --reference-file "$OUT/reference.json" --out "$DIAG/aggregate_$score.md" > /dev/null
  done
  echo "wrote $DIAG/cells.md and $DIAG/aggregate_{final,mean}.md"
fi
SAMPLER="${OUT}_sampler"  # the 2 x 2 over the sampler (docs/results.md): macn-per and maper-flat beside the rest
if [[ -d "$SAMPLER/td3_hopper/records" && -d "$SAMPLER/td3_halfcheetah/records" ]]; then
  ALL=("$OUT/td3_hopper" "$OUT/td3_halfcheetah" "$DIAG/td3_hopper" "$DIAG/td3_halfcheetah" "$SAMPLER/td3_hopper"
       "$SAMPLER/td3_halfcheetah")
  "$PYTHON" benchmarks/cells.py --cells "${ALL[@]}" --out "$SAMPLER/cells.md" > /dev/null
  SIX=(uniform per per-squared maper)  # and each new mode once both cells have a run of it
  for mode in macn-per maper-flat; do
    if compgen -G "$SAMPLER/td3_hopper/records/*__${mode}__*.json" > /dev/null &&
       compgen -G "$SAMPLER/td3_halfcheetah/records/*__${mode}__*.json" > /dev/null; then SIX+=("$mode"); fi
  done
  for score in final mean; do
    "$PYTHON" benchmarks/aggregate.py --results "${ALL[@]}" --cells --score "$score" --modes "${SIX[@]}" \
      --reference-file "$OUT/reference.json" --out "$SAMPLER/aggregate_$score.md" > /dev/null
  done
  echo "wrote $SAMPLER/cells.md and $SAMPLER/aggregate_{final,mean}.md"
fi
BASE="${OUT}_base10"  # the base check's TD3 Hopper at more seeds (docs/results.md, "The base check")
if [[ -d "$BASE/td3_hopper/records" ]]; then
  HOPPER=("$OUT/td3_hopper" "$BASE/td3_hopper")
  "$PYTHON" benchmarks/cells.py --cells "${HOPPER[@]}" --out "$BASE/cells.md" > /dev/null
  MODES=(uniform sb3) PAIRS=(--compare uniform sb3)
  if compgen -G "$BASE/td3_hopper/records/*__sb3-quiet-warmup__*.json" > /dev/null; then
    MODES+=(sb3-quiet-warmup) PAIRS+=(--compare uniform sb3-quiet-warmup)
  fi
  for score in final mean; do
    "$PYTHON" benchmarks/aggregate.py --results "${HOPPER[@]}" --cells --score "$score" --modes "${MODES[@]}" \
      --reference-file "$OUT/reference.json" --out "$BASE/aggregate_$score.md" > /dev/null
  done
  "$PYTHON" benchmarks/diagnostics/late_lows.py --cells "${HOPPER[@]}" "${PAIRS[@]}" > "$BASE/late_lows.md"
  echo "wrote $BASE/cells.md, $BASE/aggregate_{final,mean}.md and $BASE/late_lows.md"
fi
echo "wrote $OUT/cells.md, $OUT/aggregate_final.md, $OUT/aggregate_mean.md and $OUT/{cell}/figure1.md"
