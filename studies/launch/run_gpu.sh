#!/usr/bin/env bash
# Learning runs on one GPU: OPAC², SAC and TD3 side by side on one card, each a separate train.py
# process with its 5 seeds vmapped. The runs are detached (setsid), so they outlive the shell that
# started them; `wait` packs their metrics (never checkpoints) into $OUT/<env>_runs.tgz, whether
# they have finished or not.
#   usage: [ALGOS="sac td3"] [SERIAL=1] [TAG=reset200k] bash studies/launch/run_gpu.sh start ENV TOTAL_STEPS NUM_ENVS [train.py flags]
#          [ALGOS=...] [TAG=...] bash studies/launch/run_gpu.sh wait ENV SECONDS
# TAG names a variant's folders (<algo>_<TAG>), so that e.g. runs with resets sit beside those without.
# Processes on one GPU time-slice it: three side by side took as long in total as one after another
# (results/README.md), so SERIAL=1 runs the algorithms in turn and finishes the first one soonest.
# The runs take the default physics engine (impl=auto: Warp on a CUDA GPU where warp-lang imports)
# unless the flags name one (--physics impl=jax); `start` says which one auto picks here, `wait`
# which one each run recorded. `start` refuses (exit 3) where the smoke job (`bench_gpu.sh smoke`)
# has not passed on this host at this commit; SKIP_SMOKE=1 starts anyway.
set -uo pipefail
MODE=$1; ENV=$2; shift 2
. "$(dirname "$0")/engine.sh"
ROOT=runs/gpu/$ENV
ALGOS=${ALGOS:-opac2 sac td3}
N_ALGOS=$(echo $ALGOS | wc -w)
run_dir() { echo "$ROOT/$1${TAG:+_$TAG}"; }  # one algorithm's run folder
if [ "$MODE" = start ]; then
  require_smoke || exit 3
  STEPS=$1; NENVS=$2; shift 2
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 JAX_DEFAULT_MATMUL_PRECISION=highest PYTHONUNBUFFERED=1
  COMMIT=$(this_commit | cut -c1-7)
  CARD=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -n 1)
  say_engine  # before the runs take their share of the card
  SCRIPT=""
  for ALGO in $ALGOS; do
    D=$(run_dir "$ALGO")
    rm -rf "$D"; mkdir -p "$D.meta"
    CMD="python3 train.py --algo $ALGO --env $ENV --num-seeds 5 --total-steps $STEPS --num-envs $NENVS --checkpoint-every 0 --no-progress --out $D $*"
    echo "$CMD" > "$D.meta/command.txt"; echo "$COMMIT" > "$D.meta/commit.txt"; echo "$CARD" > "$D.meta/card.txt"
    ONE="s=\$(date +%s); $CMD > $D.meta/train.log 2>&1; echo \"exit \$? wall_s \$((\$(date +%s) - s))\" >> $D.meta/train.log"
    if [ "${SERIAL:-0}" = 1 ]; then
      SCRIPT="$SCRIPT $ONE;"
    else
      setsid bash -c "$ONE" < /dev/null > /dev/null 2>&1 &
    fi
  done
  [ -n "$SCRIPT" ] && { setsid bash -c "$SCRIPT" < /dev/null > /dev/null 2>&1 & }
  echo "started $N_ALGOS runs ($ALGOS) of $ENV at $STEPS steps on $CARD (serial: ${SERIAL:-0})"
elif [ "$MODE" = wait ]; then
  END=$(( $(date +%s) + $1 ))
  while [ "$(date +%s)" -lt "$END" ]; do
    done_n=0
    for ALGO in $ALGOS; do grep -q "^exit " "$(run_dir "$ALGO").meta/train.log" 2>/dev/null && done_n=$((done_n + 1)); done
    [ "$done_n" -ge "$N_ALGOS" ] && break
    sleep 15
  done
  for ALGO in $ALGOS; do
    D=$(run_dir "$ALGO")
    echo "== $D (engine $(recorded_engine "$D"))"; tail -n 4 "$D.meta/train.log" 2>/dev/null
    [ -d "$D" ] && cp "$D.meta/"* "$D/"
  done
  nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader
  tar czf "$OUT/${ENV}_runs.tgz" --exclude=checkpoints -C runs/gpu "$ENV"
else
  echo "usage: run_gpu.sh start|wait ENV ..." >&2; exit 2
fi
