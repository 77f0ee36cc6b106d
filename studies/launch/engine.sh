# Sourced by the GPU launchers: which physics engine their train.py runs get. They pass no --physics
# impl= of their own, so the default applies: impl=auto, MuJoCo Warp on a CUDA GPU where warp-lang
# imports, else MJX's JAX engine (studies/launch/README.md says how to bring warp-lang to a GPU
# machine that cannot download it).

# say_engine: the engine impl=auto picks on this machine's default device, in one line.
say_engine() {
  XLA_PYTHON_CLIENT_PREALLOCATE=false python3 -c "
import jax
from envs_mjx.engine import resolve_impl
engine, kind = resolve_impl('auto'), jax.devices()[0].device_kind
hint = '' if engine == 'warp' or jax.default_backend() != 'gpu' else ' (warp-lang does not import here: studies/launch/README.md)'
print(f'physics engine (impl=auto): {engine} on {kind}{hint}')" 2>&1 | grep -v "^Failed to import"
}

# recorded_engine DIR: the engines the run folders under DIR recorded (config.json "engine"), or ? for none.
recorded_engine() {
  find "$1" -name config.json 2>/dev/null | xargs -r python3 -c \
    "import json, sys; print(','.join(sorted({str(json.load(open(p)).get('engine') or 'not recorded') for p in sys.argv[1:]})))" \
    | grep . || echo "?"
}

# The smoke job's record of a pass on this host (`bench_gpu.sh smoke` writes it).
SMOKE_MARKER=${SMOKE_MARKER:-runs/gpu_smoke_passed.json}

# this_commit: the commit of the tree here: the .commit file a copied tree carries (its .git, if any,
# may be another commit's), else git's HEAD.
this_commit() { cat .commit 2>/dev/null || git rev-parse HEAD 2>/dev/null || echo unknown; }

# require_smoke: return 0 where the smoke job passed on this host at this commit, else say why and
# return 1. SKIP_SMOKE=1 (for the brave) starts long runs without it.
require_smoke() {
  [ "${SKIP_SMOKE:-0}" = 1 ] && { echo "SKIP_SMOKE=1: starting without a smoke pass at this commit"; return 0; }
  local want; want=$(this_commit)
  if [ -f "$SMOKE_MARKER" ] && python3 -c "import json, sys; sys.exit(json.load(open('$SMOKE_MARKER'))['commit'] != '$want')"; then
    return 0
  fi
  echo "refusing to start long runs: the GPU smoke job has not passed on this host at commit ${want:0:7}." >&2
  echo "run it first: OUT=DIR bash studies/launch/bench_gpu.sh smoke   (or SKIP_SMOKE=1 to start anyway)" >&2
  return 1
}
