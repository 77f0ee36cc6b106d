#!/usr/bin/env bash
# The GPU measurements of issues 3 and 8, in parts run in the order given, each capped so a slow one
# cannot take the others' time. JSONs and logs go to $OUT (copy them into the repo after).
#   usage: bash results/bench_gpu.sh [part...]   parts: trainer goal2 rest stability-car stability-doggo fidelity
#   (default: goal2 rest, which fit one call). A device call runs at most 600 s: give it parts that fit.
set -u
export PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader
PARTS=${*:-goal2 rest}
STAB="python3 -m envs_mjx.fidelity_robots --stability --batch 64 --stab-steps 10000 --chunk 500 --budget-s 170"
for part in $PARTS; do
  case $part in
    trainer)  # issue 8: the sharded path on one device vs the plain one (64 envs x 5 members)
      timeout 330 python3 -m opac2_jax.benchmark --gpu --update-members 1 --updates 100 --num-envs 64 \
        --members 5 --iterations 50 --sharding-overhead --out "$OUT/trainer_gpu_sharding.json" > "$OUT/trainer.log" 2>&1
      echo "trainer rc $?"; tail -n 12 "$OUT/trainer.log" ;;
    goal2)  # issue 3: the Car and Doggo throughput targets
      timeout 300 python3 -m envs_mjx.benchmark --envs CarGoal2,DoggoGoal2 --sizes 80,8192 --steps 20 \
        --repeats 2 --c-steps 200 --out "$OUT/bench_gpu_car_doggo.json" > "$OUT/goal2.log" 2>&1
      echo "goal2 rc $?"; tail -n 10 "$OUT/goal2.log" ;;
    rest)  # issue 3: the other six envs at the 80-env latency point
      timeout 300 python3 -m envs_mjx.benchmark --envs PointButton2,PointPush2,CarButton2,CarPush2,DoggoButton2,DoggoPush2 \
        --sizes 80 --steps 20 --repeats 2 --c-steps 200 --out "$OUT/bench_gpu_rest.json" > "$OUT/rest.log" 2>&1
      echo "rest rc $?"; tail -n 10 "$OUT/rest.log" ;;
    stability-car|stability-doggo)  # issue 3: 64 envs x 10,000 random-action steps, 3 envs per part
      robot=${part#stability-}; robot=${robot^}
      timeout 560 $STAB --envs ${robot}Goal2 ${robot}Button2 ${robot}Push2 --out "$OUT/$part.json" > "$OUT/$part.log" 2>&1
      echo "$part rc $?"; tail -n 6 "$OUT/$part.log" ;;
    fidelity)  # issue 3: the MJX rows of the substitution table (C rows are in FIDELITY.md already)
      timeout 560 python3 -m envs_mjx.fidelity_robots --layouts 3 --steps 1000 --out "$OUT/fidelity_gpu.json" \
        > "$OUT/fidelity.log" 2>&1
      echo "fidelity rc $?"; tail -n 10 "$OUT/fidelity.log" ;;
    *) echo "unknown part $part (parts: trainer goal2 rest stability-car stability-doggo fidelity)" >&2; exit 2 ;;
  esac
done
