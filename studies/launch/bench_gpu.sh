#!/usr/bin/env bash
# The GPU measurements of the env and trainer studies, in parts run in the order given, each capped
# so a slow one cannot take the others' time. JSONs and logs go to $OUT (copy them under results/).
#   usage: OUT=DIR bash studies/launch/bench_gpu.sh [part...]
#   parts: smoke engines trainer updates update-flags loop goal2 rest stability-episodes fidelity throughput (default: goal2;
#   goal2 takes up to 540 s at the default GOAL2_CAP and rest up to 300 s).
#   smoke: first on every GPU host (studies/trainer/gpu_smoke.py): the README's command, a packed
#   two-task program, a --matmul-precision tf32 run and a kill-and-resume, SMOKE_STEPS (20000) env
#   steps per member each, with the host's defaults, inside SMOKE_DEADLINE (420) s; one row each in
#   $OUT/gpu_smoke.json; exits 1 if a row failed, else records the pass for this commit
#   ($SMOKE_MARKER, runs/gpu_smoke_passed.json), which `run_gpu.sh start` and the throughput part
#   require (SKIP_SMOKE=1 starts them anyway). Then, whatever the rows gave, what the env's
#   refused-step check costs under the host's engine (studies/envs/exception_cost.py, PointGoal2 and
#   CarGoal2 at EXC_ENVS (1280) envs, inside EXC_CAP (100) s, each env's row written as it ends):
#   $OUT/exception_cost_gpu.json.
#   updates: the update alone, OPAC², SAC and TD3 at 5 and UPDATE_BIG (80) members, fp32 and TF32,
#   each traced once for its kernels (studies/trainer/update_profile.py), beside the anchor update
#   (ANCHOR=path of anchor_update.py) in the same job: $OUT/update_profile.json, inside UPDATE_CAP (480) s.
#   update-flags: OPAC²'s update alone at 5 and UPDATE_BIG (80) members, fp32 and TF32, under XLA's
#   defaults (UPDATE_FLAGS_BASE= leaves them out) and under each setting of UPDATE_XLA_FLAGS (a
#   |-separated list of XLA_FLAGS values: how XLA picks and tiles its GEMMs), one process each inside
#   FLAGS_CAP (140) s: $OUT/update_flags_<K>.json, K counting the settings from 0 in that order.
#   The arithmetic is the same, compiled otherwise: under each setting
#   tests/algos/test_update_reference.py runs on the card inside REF_CAP (50) s
#   ($OUT/update_flags_<K>_reference.log). The defaults and two settings fit one 10-minute job.
#   loop: train.py's loop profiled (studies/trainer/loop_profile.py) on LOOP_ENV (PointPush2) with
#   LOOP_ALGOS (opac2) at LOOP_ENVS (256) envs x 5 members; with BASE=DIR, a folder holding another
#   version's opac2_jax and envs_mjx, the same study runs against that version first.
#   stability-episodes runs the 64 x 10,000-step stability run as what it is, 640 whole 1000-step
#   episodes per env, in blocks of STAB_BLOCK envs (default 192): it reads
#   results/envs/stability_gpu.json for what is done, runs the next blocks of STAB_ENVS in order
#   until STAB_BUDGET s (default 500) and writes each finished block to $OUT/stability_blocks.jsonl.
#   File them into the record with
#   `python -m studies.envs.stability_collect --blocks $OUT/stability_blocks.jsonl` before the next run.
#   engines: train.py's loop under each engine, one process after another on one card: OPAC²,
#   5 seeds x ENGINE_ENVS (256) envs, ENGINE_CHUNKS (3) chunks of 39 iterations (29,952 env steps per
#   member, whole chunks, so the programs of ENGINE_PHASE=warm are those of the timed runs), the
#   host's eval mode, one evaluation at the end. ENGINE_RUNS (PointButton2:jax PointButton2:warp
#   CarGoal2:warp DoggoGoal2:warp) lists env:impl pairs. ENGINE_PHASE=warm runs one chunk of each
#   side by side from an empty cache (their cold compiles, and the cache the timed runs load);
#   ENGINE_PHASE=time (the default) runs them in turn. The cache is OPAC2_JAX_CACHE_DIR (default
#   /tmp/opac2_xla_engines). Writes $OUT/engines_<phase>.json (studies.trainer.engine_loop) and
#   $OUT/engines_<phase>.tgz.
#   throughput: what a GPU-minute buys. (1) The update alone (OPAC²) at UPDATE_MEMBERS (5,10,20,40,80,160;
#   empty: skip) members at UPDATE_PRECISIONS (highest,tf32,bf16), the precisions of one size compiled
#   side by side, no new size past UPDATE_BUDGET s (120). (2) OPAC² on THROUGHPUT_ENVS (PointGoal2
#   PointButton2 PointPush2) for THROUGHPUT_STEPS (50000; 1M does not fit one job) env steps per member,
#   results/PointGoal2's flags otherwise, in the arms of THROUGHPUT_ARMS (packed_tf32 serial_tf32
#   packed_highest serial_highest): serial = one train.py process per task after another (5 members
#   each), packed = one process of all three (15 members). A process starts only while ARM_MIN_S (75)
#   of the job's THROUGHPUT_DEADLINE (570 s) are left and is stopped at the deadline; then a restart
#   of the first finished process (one iteration, the same compilation cache) gives the cached
#   compile. The cache is OPAC2_JAX_CACHE_DIR (default /tmp/opac2_xla_throughput), emptied first
#   unless THROUGHPUT_WARM=1. A cold compile took 76-138 s in the 1M runs of results/, so one job runs
#   about four processes: THROUGHPUT_ARMS and UPDATE_MEMBERS= split the rest into a second job.
#   Writes $OUT/update_members.json, $OUT/throughput_runs.json (studies.trainer.throughput_summary)
#   and $OUT/throughput_runs.tgz. THROUGHPUT_DRY=1 prints the commands instead (no GPU needed).
# Every part runs on the default physics engine (impl=auto: Warp on a CUDA GPU where warp-lang
# imports); the first lines say which card and engine that is here.
set -u
export PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest
CARD=$(nvidia-smi --query-gpu=name,driver_version --format=csv,noheader 2>/dev/null | head -n 1)
echo "${CARD:-no NVIDIA card (nvidia-smi gave nothing)}"
. "$(dirname "$0")/engine.sh"; say_engine
PARTS=${*:-goal2}
STAB_ENVS=${STAB_ENVS:-DoggoGoal2 DoggoButton2 DoggoPush2 CarGoal2 CarButton2 CarPush2}
for part in $PARTS; do
  case $part in
    smoke)  # the GPU's defaults on the runs a user starts, before any long run (usage above)
      timeout $(( ${SMOKE_DEADLINE:-420} + 60 )) python3 -m studies.trainer.gpu_smoke --out "$OUT/gpu_smoke.json" \
        --steps ${SMOKE_STEPS:-20000} --deadline ${SMOKE_DEADLINE:-420} --passed-marker "$SMOKE_MARKER" \
        2>&1 | tee "$OUT/gpu_smoke.log" | grep -v "^\$ \|import warp\|Module \|^Warp "
      rc=${PIPESTATUS[0]}; echo "smoke rc $rc"
      tar czf "$OUT/gpu_smoke_runs.tgz" --exclude=checkpoints -C runs gpu_smoke 2>/dev/null
      timeout ${EXC_CAP:-100} python3 -m studies.envs.exception_cost --impl auto --envs PointGoal2,CarGoal2 \
        --num-envs ${EXC_ENVS:-1280} --steps 20 --repeats 7 --out "$OUT/exception_cost_gpu.json" \
        > "$OUT/exception_cost.log" 2>&1
      echo "exception cost rc $?"; grep "ms/step" "$OUT/exception_cost.log"
      [ $rc = 0 ] || exit 1 ;;
    trainer)  # the sharded path on one device vs the plain one (64 envs x 5 members)
      timeout 330 python3 -m studies.trainer.benchmark --gpu --update-members 1 --updates 100 --num-envs 64 \
        --members 5 --iterations 50 --sharding-overhead --out "$OUT/trainer_gpu_sharding.json" > "$OUT/trainer.log" 2>&1
      echo "trainer rc $?"; tail -n 12 "$OUT/trainer.log" ;;
    updates)  # the update alone at 5 and UPDATE_BIG members, fp32 and TF32, traced, one job
      for prec in highest default; do
        [ -n "${ANCHOR:-}" ] && JAX_DEFAULT_MATMUL_PRECISION=$prec timeout 60 python3 "$ANCHOR" 1 5 > "$OUT/anchor_$prec.jsonl"
        cat "$OUT/anchor_$prec.jsonl" 2>/dev/null
      done
      timeout ${UPDATE_CAP:-480} python3 -m studies.trainer.update_profile --algos opac2,sac,td3 \
        --members 5,${UPDATE_BIG:-80} --updates 300 --precision highest,tf32 \
        --budget-s ${UPDATE_BUDGET:-360} --trace /tmp/update_trace --label "5 and ${UPDATE_BIG:-80} members" \
        --out "$OUT/update_profile.json" > "$OUT/update_profile.log" 2>&1
      echo "updates rc $?"; tail -n 14 "$OUT/update_profile.log" ;;
    update-flags)  # the same update compiled under other XLA GEMM settings (usage above)
      IFS='|' read -r -a settings <<< "${UPDATE_FLAGS_BASE-|}${UPDATE_XLA_FLAGS:---xla_gpu_enable_triton_gemm=false|--xla_gpu_enable_cublaslt=true}"
      backend=$(python3 -c 'import jax; print(jax.default_backend())' 2>/dev/null)
      for k in "${!settings[@]}"; do
        flags=${settings[$k]}
        XLA_FLAGS="$flags" timeout ${FLAGS_CAP:-140} python3 -m studies.trainer.update_profile --algos opac2 \
          --members 5,${UPDATE_BIG:-80} --updates 300 --precision highest,tf32 --label "XLA_FLAGS=${flags}" \
          --out "$OUT/update_flags_$k.json" > "$OUT/update_flags_$k.log" 2>&1
        echo "update-flags $k rc $? (XLA_FLAGS=${flags:-})"
        # The fp32 updates under the same setting against the fixture of tests/algos/test_update_reference.py.
        XLA_FLAGS="$flags" JAX_PLATFORMS=$backend timeout ${REF_CAP:-50} python3 -m pytest -q -n 0 -p no:cacheprovider \
          tests/algos/test_update_reference.py > "$OUT/update_flags_${k}_reference.log" 2>&1
        echo "  fp32 updates against the reference fixture: rc $? ($(tail -n 1 "$OUT/update_flags_${k}_reference.log"))"
        python3 -m studies.trainer.update_tables "$OUT/update_flags_$k.json" | tail -n +3
      done ;;
    loop)  # where an iteration of the real loop goes, this version and (BASE) another one
      args="--env ${LOOP_ENV:-PointPush2} --algos ${LOOP_ALGOS:-opac2} --members 5 --num-envs ${LOOP_ENVS:-256}"
      if [ -n "${BASE:-}" ]; then
        (cd "$BASE" && PYTHONPATH="$OLDPWD${PYTHONPATH:+:$PYTHONPATH}" timeout ${LOOP_CAP:-300} python3 -m \
          studies.trainer.loop_profile $args --label base --out "$OUT/loop_profile_base.json") > "$OUT/loop_base.log" 2>&1
        echo "loop base rc $?"; tail -n 3 "$OUT/loop_base.log"
      fi
      timeout ${LOOP_CAP:-300} python3 -m studies.trainer.loop_profile $args --trace /tmp/loop_trace --label current \
        --out "$OUT/loop_profile.json" > "$OUT/loop.log" 2>&1
      echo "loop rc $?"; tail -n 3 "$OUT/loop.log" ;;
    goal2)  # Car and Doggo throughput at 80 / 1280 / 8192 envs, one capped process per env (JSON after
      # every size), then the three Point envs, PointGoal2 being the same-run GPU baseline.
      # GOAL2_CAP: seconds per Car/Doggo env; POINT_CAP: seconds for the Point process.
      for e in CarGoal2 DoggoGoal2 PointGoal2,PointButton2,PointPush2; do
        cap=${GOAL2_CAP:-210}; sizes=80,1280,8192
        [ $e != ${e#Point} ] && cap=${POINT_CAP:-120} && sizes=80,8192
        tag=${e%%,*}  # PointGoal2 names the Point process's files
        timeout $cap python3 -m studies.envs.benchmark --envs $e --sizes $sizes --steps 10 \
          --repeats 2 --c-steps 200 --out "$OUT/bench_gpu_$tag.json" > "$OUT/goal2_$tag.log" 2>&1
        echo "goal2 $e rc $?"; grep "MuJoCo C one\|num_envs=" "$OUT/goal2_$tag.log"
      done ;;
    rest)  # the other six envs at the 80-env latency point (REST_ENVS, comma-separated;
      # REST_CAP seconds: the six took more than 300 s on an H100, DoggoPush2 being cut off)
      timeout ${REST_CAP:-300} python3 -m studies.envs.benchmark --envs ${REST_ENVS:-PointButton2,PointPush2,CarButton2,CarPush2,DoggoButton2,DoggoPush2} \
        --sizes 80 --steps 20 --repeats 2 --c-steps 200 --out "$OUT/bench_gpu_rest.json" > "$OUT/rest.log" 2>&1
      echo "rest rc $?"; tail -n 10 "$OUT/rest.log" ;;
    stability-episodes)  # blocks of whole episodes towards 640 per env (studies/envs/stability_episodes.py)
      # The compiled programs travel between machines: a .gpu_cache/jax_cache_gpu.tgz (the last
      # run's $OUT file, copied here) spares a machine of the same card the ~60-85 s compile per env,
      # and this run's cache is written back the same way (skipped when over 16 MB).
      [ -f .gpu_cache/jax_cache_gpu.tgz ] && tar xzf .gpu_cache/jax_cache_gpu.tgz && \
        echo "compile cache carried in: $(ls .jax_cache_gpu | wc -l) programs"
      JAX_COMPILATION_CACHE_DIR=.jax_cache_gpu JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1 \
        timeout $(( ${STAB_BUDGET:-500} + 80 )) python3 -m studies.envs.stability_episodes \
        --record results/envs/stability_gpu.json --envs $STAB_ENVS --block ${STAB_BLOCK:-192} \
        --budget-s ${STAB_BUDGET:-500} --out "$OUT/stability_blocks.jsonl" > "$OUT/stability_episodes.log" 2>&1
      echo "stability-episodes rc $?"; grep -v "import warp\|import mujoco_warp" "$OUT/stability_episodes.log" | tail -n 20
      if [ -d .jax_cache_gpu ]; then
        tar czf "$OUT/jax_cache_gpu.tgz" .jax_cache_gpu
        if [ "$(stat -c %s "$OUT/jax_cache_gpu.tgz")" -gt 16000000 ]; then
          rm "$OUT/jax_cache_gpu.tgz"; echo "compile cache over 16 MB: not sent back"
        else echo "compile cache sent back: $(ls .jax_cache_gpu | wc -l) programs"; fi
      fi ;;
    fidelity)  # the MJX rows of the substitution table in docs/fidelity.md
      timeout 560 python3 -m studies.envs.fidelity_robots --layouts 3 --steps 1000 --out "$OUT/fidelity_gpu.json" \
        > "$OUT/fidelity.log" 2>&1
      echo "fidelity rc $?"; tail -n 10 "$OUT/fidelity.log" ;;
    engines)  # the loop's speed under each engine (usage above)
      require_smoke || exit 3
      export OPAC2_JAX_CACHE_DIR=${OPAC2_JAX_CACHE_DIR:-/tmp/opac2_xla_engines}
      phase=${ENGINE_PHASE:-time}
      timeout ${ENGINE_CAP:-560} python3 -m studies.trainer.engine_loop --phase $phase --runs "${ENGINE_RUNS:-PointButton2:jax PointButton2:warp CarGoal2:warp DoggoGoal2:warp}" \
        --num-envs ${ENGINE_ENVS:-256} --chunks ${ENGINE_CHUNKS:-3} --root runs/engines --deadline ${ENGINE_DEADLINE:-540} \
        --out "$OUT/engines_$phase.json" 2>&1 | tee "$OUT/engines_$phase.log" | grep -v "^Module \|^Warp "
      echo "engines $phase rc ${PIPESTATUS[0]}"
      tar czf "$OUT/engines_$phase.tgz" --exclude=checkpoints -C runs engines ;;
    throughput)  # the update alone by members and precision, then the Point tasks serial and packed (usage above)
      [ "${THROUGHPUT_DRY:-0}" = 1 ] || require_smoke || exit 3
      t_end=$(( $(date +%s) + ${THROUGHPUT_DEADLINE:-570} )); dry=${THROUGHPUT_DRY:-0}
      members=${UPDATE_MEMBERS-5,10,20,40,80,160}
      if [ -n "$members" ]; then
        cmd="python3 -m studies.trainer.update_profile --algos opac2 --members $members --precision ${UPDATE_PRECISIONS:-highest,tf32,bf16} --updates 300 --budget-s ${UPDATE_BUDGET:-120} --label main --out $OUT/update_members.json"
        if [ "$dry" = 1 ]; then echo "would run: $cmd"; else
          timeout $(( ${UPDATE_BUDGET:-120} + 100 )) $cmd > "$OUT/update_members.log" 2>&1
          echo "update members rc $?"; grep -v '^{' "$OUT/update_members.log" | tail -n 3
        fi
      fi
      R=runs/throughput
      export OPAC2_JAX_CACHE_DIR=${OPAC2_JAX_CACHE_DIR:-/tmp/opac2_xla_throughput}
      if [ "$dry" != 1 ]; then
        rm -rf "$R"; mkdir -p "$R"; echo "$CARD" > "$R/card.txt"
        [ "${THROUGHPUT_WARM:-0}" = 1 ] || rm -rf "$OPAC2_JAX_CACHE_DIR"
      fi
      first=""; TASKS=${THROUGHPUT_ENVS:-PointGoal2 PointButton2 PointPush2}
      one() {  # ARM LABEL STEPS MIN_S: one train.py process; its wall and exit code go to LABEL.run.json
        local arm=$1 label=$2 steps=$3 envs=$2 prec=${1#*_} left=$(( t_end - $(date +%s) ))
        [ "$label" = packed ] && envs=$(echo $TASKS | tr ' ' ,)
        local cmd="python3 train.py --algo opac2 --env $envs --num-seeds 5 --total-steps $steps --num-envs 256 --checkpoint-every 0 --no-progress --eval-every 100000 --matmul-precision $prec --out $R/$arm/$label"
        if [ "$dry" = 1 ]; then echo "would run: $cmd"; [ -z "$first" ] && first="$prec $label"; return; fi
        if [ $left -lt $4 ]; then
          echo "{\"arm\": \"$arm\", \"label\": \"$label\", \"left_s\": $left}" >> "$R/skipped.jsonl"
          echo "$arm $label: skipped, $left s of the job left"; return
        fi
        mkdir -p "$R/$arm"
        local n; n=$(ls "$OPAC2_JAX_CACHE_DIR" 2>/dev/null | grep -c -- '-cache$')
        # --preserve-status: a run the deadline stops exits 0 after its chunk, with its timing.json
        local s; s=$(date +%s%N); timeout --preserve-status -k 20 $left $cmd > "$R/$arm/$label.log" 2>&1; local rc=$?
        local ms=$(( ($(date +%s%N) - s) / 1000000 ))
        printf '{"arm": "%s", "label": "%s", "rc": %d, "wall_ms": %d, "cache_entries_before": %d, "command": "%s"}\n' \
          "$arm" "$label" $rc $ms $n "$cmd" > "$R/$arm/$label.run.json"
        echo "$arm $label: rc $rc, wall $(( ms / 1000 )) s, engine $(recorded_engine "$R/$arm/$label")"
        grep "compiled in" "$R/$arm/$label.log"
        [ $rc = 0 ] && [ -z "$first" ] && first="$prec $label"
      }
      for arm in ${THROUGHPUT_ARMS:-packed_tf32 serial_tf32 packed_highest serial_highest}; do
        case $arm in packed_*) labels=packed ;; *) labels=$TASKS ;; esac
        for label in $labels; do one "$arm" "$label" ${THROUGHPUT_STEPS:-50000} ${ARM_MIN_S:-75}; done
      done
      # the first finished process again, for one iteration: its start-up and compile from the cache
      [ -n "$first" ] && one "restart_${first% *}" "${first#* }" 256 45
      [ "$dry" = 1 ] && continue
      python3 -m studies.trainer.throughput_summary collect "$R" --updates "$OUT/update_members.json" \
        --out "$OUT/throughput_runs.json"
      echo "throughput summary rc $?"
      tar czf "$OUT/throughput_runs.tgz" --exclude=checkpoints -C runs throughput ;;
    *) echo "unknown part $part (parts: smoke engines trainer updates update-flags loop goal2 rest stability-episodes fidelity throughput)" >&2; exit 2 ;;
  esac
done
