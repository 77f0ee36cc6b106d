#!/usr/bin/env bash
# The sharded trainer on 1, 2, 4 and 8 GPUs of one host (as many as the machine has), OPAC² on
# PointGoal2 with 8 members per GPU for 200k env steps each; then the scaling table and the check that
# members 0-7 (same seeds in every run) match the 1-GPU run. Results go to $OUT/scaling.json.
#   usage: bash studies/launch/multi_gpu.sh [TOTAL_STEPS]
set -uo pipefail
STEPS=${1:-200000}
export NCCL_NVLS_ENABLE=0 PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest
NGPU=$(nvidia-smi --query-gpu=name --format=csv,noheader | wc -l)
nvidia-smi --query-gpu=name --format=csv,noheader | head -n 1
RUNS=()
for N in 1 2 4 8; do
  [ "$N" -le "$NGPU" ] || break
  D=runs/scale/g$N; rm -rf "$D"
  python3 train.py --algo opac2 --env PointGoal2 --num-seeds $((8 * N)) --devices "$N" --total-steps "$STEPS" \
    --num-envs 64 --checkpoint-every 0 --no-progress --out "$D" > "runs/scale/g$N.log" 2>&1
  echo "$N GPU(s): exit $?"; RUNS+=("$D")
done
python3 -m studies.trainer.scaling "${RUNS[@]}" --members 8 --out "${OUT:-.}/scaling.json"
