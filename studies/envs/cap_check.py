"""Would the Car's Newton caps at MuJoCo C's own measured maxima change MJX's trajectories?

    python -m studies.envs.cap_check [--envs CarGoal2] [--iterations 11] [--ls-iterations 10]
                                 [--layouts 8] [--steps 100] [--out caps.json]

MJX's batched solve pays every Newton iteration and every line-search step up to its caps (the
loop runs until the last env converges, and vmap turns the line search's early exit into a
select), so the caps set the Car's GPU cost (docs/performance.md). MuJoCo C needs at most 11
iterations and 10 line-search evaluations per Car substep on its measured rollouts
(results/envs/solver_stats.json); caps at those maxima would cut 24 % of the work. This measures,
in MJX, the default against the lower caps on the same layouts and actions, next to the float32
rounding floor (the default with its actions moved by 1e-6).
"""

from __future__ import annotations

import argparse

from studies.envs.fidelity import compare_summary, keep_row, mjx_compare


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="CarGoal2")
    p.add_argument("--iterations", type=int, default=11)
    p.add_argument("--ls-iterations", type=int, default=10)
    p.add_argument("--layouts", type=int, default=8)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if min(args.iterations, args.ls_iterations, args.layouts, args.steps) < 1:
        p.error("--iterations, --ls-iterations, --layouts and --steps must be >= 1")
    rows = []
    for name in args.envs.split(","):
        caps = {"iterations": args.iterations, "ls_iterations": args.ls_iterations}
        r = mjx_compare(name, args.layouts, args.steps, caps, {}, ("capped", "default"))
        r["env"] = name
        keep_row(args.out, "studies.envs.cap_check", args, rows, r,
                 f"{name}: {r['default']['physics']} -> {r['capped']['physics']}: " + compare_summary(r))


if __name__ == "__main__":
    main()
