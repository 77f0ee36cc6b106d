#!/usr/bin/env bash
# Does OPAC² learn the same at TF32 matmuls? 5 seeds x 1M env steps of PointGoal2 at --matmul-precision
# PRECISION (default tf32), with the flags of the fp32 run in results/PointGoal2/opac2, against
# that run: studies.trainer.precision_equivalence (IQM of normalised reward and cost with bootstrap
# CIs, and the CI of their difference) at the last evaluation both runs reached.
#   usage: OUT=DIR [PRECISION=tf32] [WAIT_S=530] [PHYSICS=impl=jax] bash studies/launch/precision_gpu.sh start|wait
# start: the run, detached through run_gpu.sh (it outlives this shell), then what wait does.
# wait: waits up to WAIT_S s for the run to exit, packs it ($OUT/PointGoal2_runs.tgz, as run_gpu.sh
#   does) and compares what it holds: $OUT/precision_<PRECISION>.json and .md, and
#   $OUT/precision_<PRECISION>.log. A run still going at WAIT_S is compared at its last evaluation
#   (the output says "cut short"); call wait again on the same machine for the rest.
# The run takes the default engine (impl=auto: Warp where warp-lang imports on a CUDA GPU); the fp32
# run used the JAX engine. PHYSICS=impl=jax holds the engine too, at a slower rate that may not
# reach 1M steps inside one job. What differs besides the precision is listed in the output.
set -uo pipefail
MODE=${1:-}
PRECISION=${PRECISION:-tf32}
REFERENCE=results/PointGoal2/opac2
RUN=runs/gpu/PointGoal2/opac2_$PRECISION
case $MODE in
  start)
    [ -f "$REFERENCE/config.json" ] || { echo "no fp32 run at $REFERENCE" >&2; exit 2; }
    ALGOS=opac2 TAG=$PRECISION bash studies/launch/run_gpu.sh start PointGoal2 1000000 256 --eval-every 100000 \
      --matmul-precision "$PRECISION" ${PHYSICS:+--physics $PHYSICS} ;;
  wait) ;;
  *) echo "usage: OUT=DIR [PRECISION=tf32] bash studies/launch/precision_gpu.sh start|wait" >&2; exit 2 ;;
esac
ALGOS=opac2 TAG=$PRECISION bash studies/launch/run_gpu.sh wait PointGoal2 "${WAIT_S:-530}"
grep -q "^exit " "$RUN.meta/train.log" 2>/dev/null || echo "the $PRECISION run is still going: comparing what it has so far"
python3 -m studies.trainer.precision_equivalence "$REFERENCE" "$RUN" --out "$OUT/precision_$PRECISION.json" \
  > "$OUT/precision_$PRECISION.log" 2>&1
echo "precision_equivalence rc $?"; cat "$OUT/precision_$PRECISION.log"
