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
