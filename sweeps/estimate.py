"""Device time of sweep runs, each with the basis of its number: a measured training rate, a
model built from the update and env benchmarks, or nothing.

A run is priced for one card and one physics engine. *measured*: a training rate measured at the
run's shape (algo, env, engine, card, num_envs, members, utd, matmul precision, variant), from the
training runs under results/ first and the rate table (`--throughput`) second. *derived*: per
iteration, num_envs x utd updates of all members plus one env step of members x num_envs envs,
times the loop factor that the training runs under results/ measure over that sum; evaluations
scale with the env's step time at the evaluator's batch; compile time is the runs' median.
*n/a*: no figure to price it from.

A program (one train.py: a run alone, or runs packed as its tasks) is priced by the throughput
model of the section "programs": its member-env-steps times a whole-wall cost per member-env-step
that depends only on its member count, built from three measured figures cited at their constants
(docs/performance.md, "Programs: the throughput model").
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import statistics
from typing import Any, Iterable, Mapping, Sequence

from opac2_jax.run.flags import TrainConfig
from opac2_jax.training.precision import PRECISIONS

ENGINES = ("warp", "jax")
EPISODE_STEPS = 1000  # a Safety Gym episode; the evaluator steps whole episodes
MEASURED, DERIVED, UNPRICED = "measured", "derived", "n/a"


@dataclasses.dataclass(frozen=True)
class Shape:
    """What sets a run's cost per env step; None in a rate-table entry matches any value."""

    algo: str | None
    env: str | None
    engine: str | None = None
    device: str | None = None
    num_envs: int | None = None
    members: int | None = None
    utd: int | None = None
    precision: str | None = None
    variant: str | None = None  # algo variant, entropy and num_q: they change the update
    physics: str | None = None  # physics overrides other than the engine, "" for none

    def matches(self, other: "Shape") -> bool:
        """True where every field this shape sets equals `other`'s."""
        return all(v is None or v == getattr(other, f.name)
                   for f in dataclasses.fields(self) for v in [getattr(self, f.name)])


@dataclasses.dataclass(frozen=True)
class Rate:
    """A measured training rate (env-steps/s per member); eval and compile seconds where measured too."""

    shape: Shape
    env_steps_per_s: float
    source: str
    eval_s: float | None = None  # per evaluation
    compile_s: float | None = None


@dataclasses.dataclass(frozen=True)
class TrainingRun:
    """A finished training run under results/: what calibrates the loop factor and the evaluation."""

    shape: Shape
    iteration_s: float
    eval_s: float | None  # per evaluation
    eval_batch: int
    compile_s: float
    source: str


@dataclasses.dataclass
class Data:
    """Every figure the estimates use, keyed for lookup."""

    rates: list[Rate]  # results-tree rates first, then the table's
    runs: list[TrainingRun]
    update_us: dict[tuple[str, str, str], list[tuple[int, float]]]  # (algo, device, precision) -> (members, µs)
    sim_s: dict[tuple[str, str, str], list[tuple[int, float]]]  # (env, engine, device) -> (envs, s per step)

    def cards(self) -> dict[str, int]:
        """Figures per card, for the default card to price for."""
        keys = [r.shape.device for r in self.rates]
        keys += [k[1] for k, v in self.update_us.items() for _ in v] + [k[2] for k, v in self.sim_s.items() for _ in v]
        return {k: keys.count(k) for k in set(keys) if k}


@dataclasses.dataclass(frozen=True)
class Estimate:
    seconds: float | None
    basis: str
    why: str = ""  # for n/a the missing figure; for a loose derived figure, why it is an upper bound


# ------------------------------------------------------------------------------ reading the data
def card(text: str | None) -> str | None:
    """'NVIDIA H100 80GB HBM3' -> 'H100', 'cpu:0' -> 'CPU'; None when the text names no card."""
    if not text:
        return None
    m = re.search(r"\b([A-Z]\d{2,4})\b", text)
    if m:
        return m.group(1)
    return "CPU" if text.lower().startswith("cpu") else None


def physics_parts(overrides: Iterable[tuple[str, Any]]) -> tuple[str | None, str]:
    """(engine named by impl= or None, the other overrides as one canonical string)."""
    impl, rest = None, []
    for k, v in overrides:
        if k == "impl":
            impl = str(v) if str(v) in ENGINES else None
        else:
            rest.append(f"{k}={v}")
    return impl, ",".join(sorted(rest))


def _settings_physics(text: str) -> list[tuple[str, str]]:
    """A sweep's physics string, 'impl=jax,substeps=5', as (key, value) pairs."""
    pairs = [item.split("=", 1) for item in text.split(",") if "=" in item]
    return [(k.strip(), v.strip()) for k, v in pairs]


def run_engine(config: Mapping[str, Any], device: str | None) -> str:
    """The engine a recorded run stepped: its impl= override, else what 'auto' resolved to then.

    The Warp engine arrived with mujoco-mjx 4.2, so an older run (and any CPU run) used the JAX engine;
    a newer GPU run under 'auto' is taken to have had warp-lang, as the README's install gives."""
    if config.get("engine"):  # recorded by the run itself
        return config["engine"]
    impl, _ = physics_parts(config.get("physics", {}).items())
    if impl:
        return impl
    mjx = [int(x) for x in re.findall(r"\d+", config.get("versions", {}).get("mujoco-mjx", "0"))[:2]]
    return "warp" if device not in (None, "CPU") and mjx >= [4, 2] else "jax"


def jax_precision(name: str | None) -> str | None:
    """One key per precision whether a file names it as the flag does (tf32) or as JAX (TF32_TF32_F32)."""
    return PRECISIONS.get(name, name) if name is not None else None


def variant_of(variant: str, entropy: str, num_q: int | None) -> str:
    """The switches that change the update, as one key: 'default/bonus/None'."""
    return f"{variant}/{entropy}/{num_q}"


def _count_lines(path: pathlib.Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip()) if path.exists() else 0


def read_training_run(run_dir: pathlib.Path) -> TrainingRun | None:
    """A results-tree run with timing.json, config.json and a named card; None if any is missing or
    the run was a task of a packed program (its timing is the whole program's)."""
    try:
        timing = json.loads((run_dir / "timing.json").read_text())
        config = json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    card_file = run_dir / "card.txt"
    device = card(card_file.read_text().strip() if card_file.exists() else config.get("device"))
    tc = config.get("train_config", {})
    if device is None or not timing.get("train_s") or not timing.get("steps") or "program" in config:
        return None
    _, physics = physics_parts(config.get("physics", {}).items())
    members = len(config.get("members", [])) or tc.get("num_seeds", 1)
    shape = Shape(algo=config["algo"], env=config["env"], engine=run_engine(config, device), device=device,
                  num_envs=tc["num_envs"], members=members, utd=tc.get("utd", 1),
                  precision=jax_precision(config.get("matmul_precision", tc.get("matmul_precision"))),
                  variant=variant_of(tc.get("variant", "default"), tc.get("entropy", "bonus"), tc.get("num_q")),
                  physics=physics)
    evals = _count_lines(run_dir / "members" / "0" / "eval.jsonl")
    return TrainingRun(shape=shape, iteration_s=timing["train_s"] / (timing["steps"] / tc["num_envs"]),
                       eval_s=timing.get("eval_s", 0.0) / evals if evals else None,
                       eval_batch=members * 2 * tc.get("eval_episodes", 4), compile_s=timing.get("compile_s", 0.0),
                       source=str(run_dir))


def read_rate_table(path: pathlib.Path) -> list[Rate]:
    """The rate table: {"rates": [{algo, env, engine?, device?, ..., env_steps_per_s, source}]}, or the
    older {algo: {env: env-steps/s per member}}, whose entries match any engine and card."""
    if not path.exists():
        return []
    doc = json.loads(path.read_text())
    if isinstance(doc.get("rates"), list):
        fields = {f.name for f in dataclasses.fields(Shape)}
        return [Rate(shape=Shape(**{k: v for k, v in e.items() if k in fields}),
                     env_steps_per_s=float(e["env_steps_per_s"]), source=e.get("source", str(path)),
                     eval_s=e.get("eval_s"), compile_s=e.get("compile_s")) for e in doc["rates"]]
    return [Rate(shape=Shape(algo=algo, env=env), env_steps_per_s=float(sps), source=str(path))
            for algo, table in doc.items() if isinstance(table, dict) for env, sps in table.items() if sps]


def _add(table: dict, key: tuple, size: int, value: float) -> None:
    table.setdefault(key, {}).setdefault(size, []).append(value)


def read_updates(files: Iterable[pathlib.Path]) -> dict[tuple[str, str, str], list[tuple[int, float]]]:
    """µs per update of all members, the median of every measurement of one (algo, card, precision, members).

    Update-profile rows count where they ran the code as it is (label 'main*', no XLA flags); the
    loop benchmark's update rows ran at full fp32."""
    table: dict = {}
    for path in files:
        doc = json.loads(path.read_text())
        device = card(doc.get("device_kind"))
        rows = [r for cfg in doc.get("configs", []) if not cfg.get("xla_flags") for r in cfg["rows"]]
        for r in rows:
            if r.get("label", "").startswith("main"):
                _add(table, (r["algo"], device, jax_precision(r["precision"])), r["members"], r["us_per_update"])
        for r in doc.get("updates", []):
            _add(table, (r["algo"], device, "highest"), r["members"], r["us_per_update"])
    return {k: sorted((m, statistics.median(v)) for m, v in sizes.items()) for k, sizes in table.items()}


def _sim_rows(doc: Mapping[str, Any]) -> Iterable[tuple[str, str, int, float, str]]:
    """(env, engine, num_envs, agent-steps/s, date) of the default scene, from an engines or a benchmark file."""
    date = str(doc.get("date", ""))
    for r in doc.get("rows", []):
        if r.get("preset") == "default" and r.get("impl") in ENGINES and r.get("finite", True):
            yield r["env"], r["impl"], r["num_envs"], r["agent_steps_per_s"], str(r.get("date", date))
    for run in doc.get("runs", []):
        if run.get("preset") == "default":
            engine = run.get("physics_fields", {}).get("impl", "jax")  # files from before the engine option
            for m in run.get("mjx", []):
                if m.get("finite", True):
                    yield run["env"], engine, m["num_envs"], m["agent_steps_per_s"], date


def read_sims(files: Iterable[pathlib.Path]) -> dict[tuple[str, str, str], list[tuple[int, float]]]:
    """Seconds per agent step of num_envs envs; where files disagree on a size, the newest figure."""
    newest: dict[tuple[str, str, str, int], tuple[str, float]] = {}
    for path in files:
        doc = json.loads(path.read_text())
        device = card(doc.get("device_kind"))
        for env, engine, n, sps, date in _sim_rows(doc):
            key = (env, engine, device, n)
            if key not in newest or date >= newest[key][0]:
                newest[key] = (date, n / sps)
    out: dict = {}
    for (env, engine, device, n), (_, secs) in newest.items():
        out.setdefault((env, engine, device), []).append((n, secs))
    return {k: sorted(v) for k, v in out.items()}


def load(results: pathlib.Path, table: pathlib.Path | None) -> Data:
    """Everything under `results` (training runs, trainer/ and envs/ benchmarks) and the rate table."""
    runs = [r for d in sorted(results.glob("*/*/")) if (r := read_training_run(d)) is not None]
    rates = [Rate(shape=r.shape, env_steps_per_s=r.shape.num_envs / r.iteration_s, source=r.source,  # type: ignore[operator]
                  eval_s=r.eval_s, compile_s=r.compile_s) for r in runs]
    return Data(rates=rates + (read_rate_table(table) if table else []), runs=runs,
                update_us=read_updates(sorted((results / "trainer").glob("update*.json"))),
                sim_s=read_sims(sorted((results / "envs").glob("engines_gpu*.json"))
                                + sorted((results / "envs").glob("bench_gpu_*.json"))))


# ------------------------------------------------------------------------------ the model
def interpolate(points: Sequence[tuple[int, float]], size: float) -> float | None:
    """Seconds at `size` from (size, seconds) points: log-log between two, and outside them the
    nearest point's seconds below the smallest (latency) and its rate above the largest (throughput),
    both upper bounds since time grows with size and rate does not fall."""
    if not points:
        return None
    lo, hi = points[0], points[-1]
    if size <= lo[0]:
        return lo[1]
    if size >= hi[0]:
        return hi[1] * size / hi[0]
    for (n0, t0), (n1, t1) in zip(points, points[1:]):
        if n0 <= size <= n1:
            w = math.log(size / n0) / math.log(n1 / n0)
            return math.exp(math.log(t0) + w * math.log(t1 / t0))
    return None


def sim_s(data: Data, env: str, engine: str, device: str, num_envs: int) -> float | None:
    """Seconds per agent step of `num_envs` envs; None without a figure for (env, engine, device)."""
    return interpolate(data.sim_s.get((env, engine, device), []), num_envs)


def update_s(data: Data, algo: str, device: str, precision: str, members: int) -> float | None:
    """Seconds per update of all `members`; None without a figure for (algo, device, precision)."""
    us = interpolate(data.update_us.get((algo, device, precision), []), members)
    return None if us is None else us * 1e-6


def model_iteration_s(data: Data, s: Shape) -> float | None:
    """num_envs x utd updates of all members plus one env step of members x num_envs envs."""
    upd = update_s(data, s.algo, s.device, s.precision, s.members)  # type: ignore[arg-type]
    sim = sim_s(data, s.env, s.engine, s.device, s.members * s.num_envs)  # type: ignore[arg-type,operator]
    return None if upd is None or sim is None else s.num_envs * s.utd * upd + sim  # type: ignore[operator]


def far_outside(points: Sequence[tuple[int, float]], size: float) -> bool:
    """True where `size` lies more than 2x outside the measured sizes, so `interpolate` gives a loose bound."""
    return bool(points) and not points[0][0] / 2 <= size <= 2 * points[-1][0]


def calibration(data: Data) -> list[tuple[TrainingRun, float]]:
    """The results-tree runs the model can price, with the model's seconds per iteration for each."""
    return [(r, m) for r in data.runs if (m := model_iteration_s(data, r.shape))]


def loop_factor(data: Data) -> float | None:
    """Measured seconds per iteration over the model's, the median over the calibration runs."""
    ratios = [r.iteration_s / m for r, m in calibration(data)]
    return statistics.median(ratios) if ratios else None


def eval_factor(data: Data) -> float | None:
    """Measured seconds per evaluation over its episode of env steps at the evaluator's batch (median)."""
    ratios = [r.eval_s / (EPISODE_STEPS * t) for r, _ in calibration(data) if r.eval_s
              if (t := sim_s(data, r.shape.env, r.shape.engine, r.shape.device, r.eval_batch))]  # type: ignore[arg-type]
    return statistics.median(ratios) if ratios else None


def compile_s(data: Data) -> float | None:
    """The calibration runs' median compile seconds (chunk and evaluation programs)."""
    runs = calibration(data)
    return statistics.median(r.compile_s for r, _ in runs) if runs else None


# ------------------------------------------------------------------------------ pricing a run
@dataclasses.dataclass(frozen=True)
class Plan:
    """What a run does: its shape, env steps per member and evaluations."""

    shape: Shape
    end_step: int
    evaluations: int
    eval_batch: int


def plan(settings: Mapping[str, Any], device: str, engine: str) -> Plan:
    """The run of `settings` on `device` with `engine` unless its --physics names one."""
    cfg = TrainConfig(**settings)
    impl, physics = physics_parts(_settings_physics(cfg.physics))
    members = len(cfg.members_per_seed()) * cfg.num_seeds
    shape = Shape(algo=cfg.algo, env=cfg.env, engine=impl or engine, device=device, num_envs=cfg.num_envs,
                  members=members, utd=cfg.utd, precision=jax_precision(cfg.matmul_precision),
                  variant=variant_of(cfg.variant, cfg.entropy, cfg.num_q), physics=physics)
    end_step = cfg.end_step  # as the runner rounds it
    evaluations = math.ceil(end_step / cfg.eval_every) if cfg.eval_every else 0
    return Plan(shape, end_step, evaluations, members * 2 * cfg.eval_episodes)


@dataclasses.dataclass(frozen=True)
class Model:
    """The data and the factors fitted on it, computed once per dry run."""

    data: Data
    loop: float | None
    evaluation: float | None
    compile: float | None

    @classmethod
    def fit(cls, data: Data) -> "Model":
        return cls(data, loop_factor(data), eval_factor(data), compile_s(data))

    def eval_seconds(self, p: Plan) -> float | None:
        """Seconds of all the run's evaluations from the env's step time at the evaluator's batch."""
        if not p.evaluations:
            return 0.0
        s = p.shape
        t = sim_s(self.data, s.env, s.engine, s.device, p.eval_batch)  # type: ignore[arg-type]
        if t is None or self.evaluation is None:
            return None
        return p.evaluations * self.evaluation * EPISODE_STEPS * t

    def measured(self, p: Plan) -> Estimate | None:
        rate = next((r for r in self.data.rates if r.shape.matches(p.shape)), None)
        if rate is None:
            return None
        evals = p.evaluations * rate.eval_s if rate.eval_s is not None else self.eval_seconds(p)
        comp = rate.compile_s if rate.compile_s is not None else self.compile
        if evals is None or comp is None:
            return Estimate(None, UNPRICED, "no figure for its evaluations or compile")
        return Estimate(p.end_step / rate.env_steps_per_s + evals + comp, MEASURED)

    def derived(self, p: Plan) -> Estimate:
        s = p.shape
        if s.physics:
            return Estimate(None, UNPRICED, f"no figures for physics {s.physics}")
        if self.data.update_us.get((s.algo, s.device, s.precision)) is None:  # type: ignore[arg-type]
            return Estimate(None, UNPRICED, f"no update figure for {s.algo} on {s.device} at {s.precision}")
        if not self.data.sim_s.get((s.env, s.engine, s.device)):  # type: ignore[arg-type]
            return Estimate(None, UNPRICED, f"no {s.engine} sim figure for {s.env} on {s.device}")
        it, evals = model_iteration_s(self.data, s), self.eval_seconds(p)
        if self.loop is None or self.compile is None or it is None or evals is None:
            return Estimate(None, UNPRICED, "no training run to fit the loop factor on")
        points = self.data.sim_s[(s.env, s.engine, s.device)]  # type: ignore[index]
        loose = any(far_outside(points, n) for n in (s.members * s.num_envs, p.eval_batch))  # type: ignore[operator]
        note = f"upper bound: {s.env} {s.engine} sim measured at {', '.join(str(n) for n, _ in points)} envs"
        return Estimate(p.end_step / s.num_envs * self.loop * it + evals + self.compile, DERIVED,
                        note if loose else "")

    def price(self, p: Plan) -> Estimate:
        """A measured rate where one matches the run's shape, else the model, else n/a."""
        return self.measured(p) or self.derived(p)


# ------------------------------------------------------------------------------ programs: the throughput model
# A train.py program's whole wall-clock (compile, training, evaluations) per member-env-step, by its
# member count: the one model of a packed program's cost. Every constant is a measured figure.
WALL_RATE_5 = 6_600.0  # member-env-steps/s over the whole wall of a 1M-step run of 5 members on one H200 (JAX
#   engine, 256 envs per member, utd 1): PointPush2, OPAC² 5 x 1,000,192 steps in 763 s (6,554/s) and SAC in
#   756 s (6,615/s) at 8bd6b49; results/PointPush2/{opac2,sac}/train.log ("exit 0 wall_s"), results/README.md
#   (TD3's later run, 698 s or 7,165/s, is left out: the slower pair prices every algorithm)
UPDATE_5_US = 292.1  # µs per OPAC² update of 5 members at fp32 on an H200: the update's share of that wall;
#   results/trainer/update_profile_h200.json, docs/performance.md ("One update")
UPDATE_US_H100 = {5: 304.36, 20: 660.68}  # µs per OPAC² update of 5 and of 20 members at fp32 on an H100:
#   results/trainer/update_members_h100.jsonl (20 cost 2.2x 5)
MODEL_CARD = "H200"


def update_exponent() -> float:
    """k in update(M) ~ M^k, through the H100's 5- and 20-member updates: 2.2x the time for 4x the members."""
    return math.log(UPDATE_US_H100[20] / UPDATE_US_H100[5]) / math.log(20 / 5)


def member_step_s(members: int, utd: int = 1) -> float:
    """Wall seconds per member-env-step of a program of `members`: the 5-member figure with its update
    share (utd updates of all members per env step) scaled as update(M) / M; the rest (sim, buffers,
    evaluations, compile) costs each member what it does at 5."""
    update_5 = UPDATE_5_US * 1e-6 / 5  # per member-env-step of the measured runs (utd 1)
    return 1.0 / WALL_RATE_5 - update_5 + utd * update_5 * (members / 5) ** (update_exponent() - 1)


def throughput_model() -> list[str]:
    """The model in words, with its figures, for the dry run to say what it priced programs by."""
    share = UPDATE_5_US * 1e-6 / 5 * WALL_RATE_5
    k = update_exponent()
    return [f"throughput model (sweeps/estimate.py), for one {MODEL_CARD}: {WALL_RATE_5:,.0f} member-env-steps/s over "
            f"the whole wall of a 1M-step run of 5 members (PointPush2);",
            f"  a program of M members costs per member-env-step 1/{WALL_RATE_5:,.0f} s x ({1 - share:.2f} + "
            f"{share:.2f} x (M/5)^{k - 1:.2f}): the update ({UPDATE_5_US:g} µs for 5 members, {share:.0%} of that wall)",
            f"  grows as M^{k:.2f} (20 members cost {UPDATE_US_H100[20] / UPDATE_US_H100[5]:.1f}x 5 on an H100), "
            f"the rest per member stays; algorithm, env, num_envs and engine are not in it"]


@dataclasses.dataclass(frozen=True)
class ProgramCost:
    """A program's members, member-env-steps and wall seconds by the throughput model."""

    members: int
    member_steps: int
    seconds: float


def program_cost(tasks: Sequence[Plan]) -> ProgramCost:
    """One train.py process training `tasks` (a run alone, or a packed program's tasks)."""
    members = sum(t.shape.members for t in tasks)  # type: ignore[misc]
    member_steps = sum(t.shape.members * t.end_step for t in tasks)  # type: ignore[operator]
    return ProgramCost(members, member_steps, member_steps * member_step_s(members, tasks[0].shape.utd))  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ the dry-run report
def report(title: str, rows: Sequence[tuple[str, str, Estimate]], device: str, engine: str) -> list[str]:
    """The dry-run lines: one per run (hours, basis, status, name), then the total and its basis."""
    out = [title, f"  {'hours':>7}  {'basis':8s} {'status':8s} run"]
    for name, status, e in rows:
        hours = f"{e.seconds / 3600:7.2f}" if e.seconds is not None else f"{'n/a':>7}"
        out.append(f"  {hours}  {e.basis:8s} {status:8s} {name}" + (f"  ({e.why})" if e.why else ""))
    counts = {b: sum(e.basis == b for _, _, e in rows) for b in (MEASURED, DERIVED, UNPRICED)}
    total = sum(e.seconds for _, _, e in rows if e.seconds is not None)
    bounds = sum(e.basis == DERIVED and bool(e.why) for _, _, e in rows)
    left_out = f"; {counts[UNPRICED]} not priced, left out of the total" if counts[UNPRICED] else ""
    out.append(f"{len(rows)} runs, estimated device time {total / 3600:.1f} h on one {device}, {engine} engine: "
               f"{counts[MEASURED]} measured, {counts[DERIVED]} derived"
               + (f" ({bounds} of them upper bounds)" if bounds else "") + left_out)
    return out


def _total(costs: Sequence[ProgramCost]) -> str:
    return (f"{len(costs)} programs, {sum(c.member_steps for c in costs):,} member-env-steps, "
            f"{sum(c.seconds for c in costs) / 3600:.1f} GPU-hours")


def program_report(rows: Sequence[tuple[str, str, ProgramCost]], unpacked: Sequence[ProgramCost],
                   packed: Sequence[ProgramCost]) -> list[str]:
    """The dry run's programs: one line each (member-env-steps, members, hours, status, name), the
    model they are priced by, and the whole sweep's price with every run alone and packed."""
    out = ["programs (one train.py each), priced by the throughput model:",
           f"  {'member-env-steps':>16}  {'members':>7}  {'GPU-hours':>9}  {'status':8s} program"]
    for name, status, c in rows:
        out.append(f"  {c.member_steps:>16,}  {c.members:>7}  {c.seconds / 3600:9.2f}  {status:8s} {name}")
    un, pk = sum(c.seconds for c in unpacked), sum(c.seconds for c in packed)
    out += throughput_model()
    out.append(f"unpacked: {_total(unpacked)}; packed: {_total(packed)} ({pk / un if un else 1:.2f}x); "
               f"on one {MODEL_CARD}")
    return out


def default_device(data: Data) -> str:
    """The card with the most figures."""
    cards = {k: v for k, v in data.cards().items() if k != "CPU"}
    return max(sorted(cards), key=cards.get) if cards else "H200"  # type: ignore[arg-type]
