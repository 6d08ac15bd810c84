"""Sweep specifications: a TOML file → validated axes → one :class:`Flight` per combination.

A spec (``configs/sweeps/*.toml``)::

    [sweep]
    name = "tau-delay"
    controllers = ["dob"]                      # bench controller names
    scenarios = ["steady-5", "thesis-sines"]   # configs/bench names or files (or winds = [...])
    seeds = 5                                  # a count from seed_base, or a list [1, 4, 9]
    duration_s = 60.0                          # optional: recorded flight (default: the scenario's)
    # takeoff_s, warmup_s, controller_config, vehicle_config, plant_config, shadow, metric

    [grid.controller]                          # any ControllerConfig key: a list of values
    q_tau_s = [0.05, 0.07, 0.1]
    [grid.plant.attitude]                      # any sitl PlantConfig key (sim, vehicle, aero,
    attitude_delay_s = [0.05, 0.1, 0.15]       # attitude, sensors): a list of values
    [grid.vehicle]                             # the controller's own airframe model
    mass_kg = [3.99]

    [random]                                   # a seeded random sample instead of (or on
    samples = 50                               # top of) the grid: every sample meets every
    seed = 1                                   # grid cell
    [random.controller]
    q_tau_s = { low = 0.05, high = 0.3, log = true }
    [random.plant.vehicle]
    mass_kg = { low = 3.5, high = 5.0 }        # uniform; a plain list is a uniform choice

Every flight is the product of one value of every axis, one controller, one scenario and
one seed. Its parameters (the resolved configs, the scenario and its wind file's content,
the controller name, the seed, the engine options) fully determine it; their canonical
JSON hashed (:func:`flight_key`) is the flight's key in the results file, so a sweep
resumes by skipping the keys already stored, and any scheduler gives the same results.

Errors name the key path (``grid.plant.attitude.attitude_delay_s[2]: ...``); unknown keys
are refused with the keys allowed there.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.bench.runs import check_controllers
from hexdob_gcs.bench.scenarios import Scenario, load_scenario
from hexdob_gcs.config import (
    ControllerConfig,
    VehicleConfig,
    load_controller_config,
    load_vehicle_config,
)
from hexdob_gcs.schema import ConfigError, from_dict, spec, to_dict
from sitl import wind as wind_mod
from sitl.plant_config import PlantConfig, load_plant_config

FORMAT_VERSION = 2
"""Part of every flight key (with :func:`code_fingerprint`)."""

# whole folders: a module added to one of them (a period, a clock, the fused physics) is
# part of the fingerprint without anyone remembering to list it
_CODE_ROOTS = ("hexdob_gcs/control", "hexdob_gcs/flight", "hexdob_gcs/bench", "sitl")
_CODE_FILES = ("hexdob_gcs/named_controllers.py", "hexdob_gcs/config.py", "hexdob_gcs/frames.py",
               "hexdob_gcs/types.py", "hexdob_gcs/schema.py")


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A hash of the source that decides a flight's numbers (the plant, the controller, the
    bench's flight plan, the engine): part of every flight key, so results stored by other
    code are never taken for this code's, and recorded by every worker, so a worker that
    runs another version is noticed."""
    root = Path(__file__).resolve().parents[2]
    files = sorted({*(p for d in _CODE_ROOTS for p in (root / d).rglob("*.py")),
                    *(root / f for f in _CODE_FILES if (root / f).exists())})
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]

NAMESPACES = ("controller", "vehicle", "plant")
"""Axis namespaces: ControllerConfig, VehicleConfig (the controller's airframe model),
and the SITL's PlantConfig."""

METRICS = ("rms_xy_m", "max_xy_m", "track_mean_3d_m", "dhat_rms_err_m_s2", "settle_s")
"""Metrics a summary, a plot or ``tune`` can rank by (``auto``: the bench's headline one)."""


@dataclass(frozen=True)
class SweepSection:
    """The ``[sweep]`` table."""

    name: str = "sweep"
    description: str = ""
    controllers: tuple[str, ...] = ("dob",)
    scenarios: tuple[str, ...] = ()
    winds: tuple[str, ...] = ()
    seeds: int | tuple[int, ...] = 1
    seed_base: int = field(default=0, metadata=spec(0, 2**31 - 1, "first seed when seeds is a count"))
    duration_s: float | None = field(default=None, metadata=spec(1.0, 7200.0, "recorded flight (s)"))
    takeoff_s: float | None = field(default=None, metadata=spec(2.0, 120.0, "climb before recording (s)"))
    warmup_s: float | None = field(default=None, metadata=spec(0.0, 600.0, "excluded from the metrics (s)"))
    controller_config: str | None = None
    vehicle_config: str | None = None
    plant_config: str | None = None
    shadow: bool = False
    metric: str = field(default="auto", metadata=spec(doc="headline metric",
                                                      choices=("auto", *METRICS)))


@dataclass(frozen=True)
class Axis:
    """One swept parameter: a dotted path (``controller.q_tau_s``) and its values."""

    path: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Flight:
    """One flight, fully resolved (picklable: what a worker gets)."""

    key: str
    params: dict[str, Any]
    scenario: Any  # hexdob_gcs.bench.scenarios.Scenario
    controller: str
    seed: int
    plant_cfg: Any
    vehicle_cfg: Any
    ctrl_cfg: Any
    wind_data: dict[str, Any]
    shadow: bool = False

    @property
    def cell(self) -> dict[str, Any]:
        """The parameters without the seed: flights of one cell differ by seed only."""
        return {k: v for k, v in self.params.items() if k != "seed"}


@dataclass
class SweepSpec:
    """A validated spec (see the module docstring). ``flights()`` expands it."""

    section: SweepSection
    grid: list[Axis]
    random_axes: dict[str, Any]
    random_samples: int
    random_seed: int
    base_ctrl: dict[str, Any]
    base_vehicle: dict[str, Any]
    base_plant: dict[str, Any]
    scenarios: list[Any]
    seeds: list[int]
    source: str = ""
    tune: dict[str, Any] = field(default_factory=dict)
    extra_axes: list[Axis] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.section.name

    @property
    def axes(self) -> list[str]:
        """Every swept parameter path, grid then random, then controller/scenario."""
        return [a.path for a in self.grid + self.extra_axes] + sorted(self.random_axes) + ["controller", "scenario"]

    def count(self) -> int:
        """How many flights the spec expands to."""
        n = max(1, self.random_samples) if self.random_axes else 1
        for a in self.grid + self.extra_axes:
            n *= len(a.values)
        return n * len(self.section.controllers) * len(self.scenarios) * len(self.seeds)

    def points(self) -> list[dict[str, Any]]:
        """The parameter points (grid × random sample), without controller/scenario/seed."""
        grid = self.grid + self.extra_axes
        combos = [dict(zip([a.path for a in grid], vals, strict=True))
                  for vals in itertools.product(*[a.values for a in grid])] or [{}]
        samples: list[dict[str, Any]] = [{}]
        if self.random_axes:
            rng = np.random.default_rng(self.random_seed)
            samples = []
            names = sorted(self.random_axes)
            for _ in range(self.random_samples):
                samples.append({n: _draw(self.random_axes[n], rng) for n in names})
        return [{**c, **s} for c in combos for s in samples]

    def flights(self) -> list[Flight]:
        """Every flight, in a stable order (points, then scenario, controller, seed)."""
        out: list[Flight] = []
        winds = {id(s): wind_data_of(s) for s in self.scenarios}
        for point in self.points():
            ctrl_d = dict(self.base_ctrl)
            veh_d = dict(self.base_vehicle)
            plant_d = _deep(self.base_plant)
            for path, value in point.items():
                ns, _, rest = path.partition(".")
                target = {"controller": ctrl_d, "vehicle": veh_d, "plant": plant_d}[ns]
                _set_path(target, rest, value)
            # sweeps explore the stability bound: a tau below it is flown, not refused
            ctrl_d["q_tau_override"] = True
            ctrl = _build(ControllerConfig, ctrl_d, "controller", point)
            veh = _build(VehicleConfig, veh_d, "vehicle", point)
            plant = _build(PlantConfig, plant_d, "plant", point)
            for scn in self.scenarios:
                for ctl in self.section.controllers:
                    for seed in self.seeds:
                        params = {**{k: _jsonable(v) for k, v in point.items()},
                                  "scenario": scn.name, "controller": ctl, "seed": seed}
                        key = flight_key(scn, winds[id(scn)], ctl, seed, ctrl, veh, plant, self.section.shadow)
                        out.append(Flight(key, params, scn, ctl, seed, plant, veh, ctrl,
                                          winds[id(scn)], self.section.shadow))
        return out


def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _deep(d: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep(v) if isinstance(v, Mapping) else v for k, v in d.items()}


def _set_path(d: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split(".")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    d[parts[-1]] = value


def _build(cls: type, data: Mapping[str, Any], ns: str, point: Mapping[str, Any]) -> Any:
    try:
        return from_dict(cls, data, ns)
    except ConfigError as exc:
        where = ", ".join(f"{k} = {v!r}" for k, v in point.items())
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1] + (f" (at {where})" if where else "")) from None


def _draw(dist: Any, rng: np.random.Generator) -> Any:
    if isinstance(dist, tuple):  # a choice
        return dist[int(rng.integers(0, len(dist)))]
    lo, hi, log = dist["low"], dist["high"], dist["log"]
    if log:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


def _canon(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _canon(to_dict(obj))
    if isinstance(obj, Mapping):
        return {str(k): _canon(v) for k, v in sorted(obj.items())}
    if isinstance(obj, list | tuple):
        return [_canon(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    return obj


def flight_key(scenario: Any, wind_data: Mapping[str, Any], controller: str, seed: int,
               ctrl_cfg: Any, vehicle_cfg: Any, plant_cfg: Any, shadow: bool) -> str:
    """A stable hash of everything that determines a flight (hex, 20 characters).

    The scenario enters without its ``source`` (a path on this machine), the wind by its
    file's content, the configs by their values, plus :func:`code_fingerprint`: the same
    flight of the same code has the same key on any machine and in any order.
    """
    scn = {k: v for k, v in to_dict(scenario).items() if k != "source"}
    doc = {"format": FORMAT_VERSION, "code": code_fingerprint(), "scenario": scn, "wind": wind_data, "controller": controller,
           "seed": int(seed), "controller_config": ctrl_cfg, "vehicle_config": vehicle_cfg,
           "plant_config": plant_cfg, "engine": {"shadow": bool(shadow)}}
    text = json.dumps(_canon(doc), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def wind_data_of(scenario: Any) -> dict[str, Any]:
    """The parsed wind file of a scenario (validated), as ``SimCore`` takes it."""
    arg = scenario.wind_arg()
    p = Path(arg)
    if not p.suffix and not p.exists():
        p = wind_mod.WIND_DIR / f"{arg}.toml"
    if not p.exists():
        raise ConfigError("scenario.wind", f"no wind {arg!r} (scenario {scenario.name!r}); bundled: "
                          f"{', '.join(wind_mod.wind_names())}")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"not valid TOML: {exc}", str(p)) from None
    data.setdefault("name", p.stem)
    try:
        wind_mod.wind_from_dict(data, name=p.stem)
    except ConfigError as exc:
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], str(p)) from None
    return data


# ------------------------------------------------------------------------------ parsing
TOP_KEYS = ("sweep", "grid", "random", "tune")


def _fields_of(ns: str) -> type:
    return {"controller": ControllerConfig, "vehicle": VehicleConfig, "plant": PlantConfig}[ns]


def _leaves(cls: type, table: Mapping[str, Any], path: str) -> list[tuple[str, Any]]:
    """(dotted key below the namespace, value) of every leaf, checking the keys exist."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    out: list[tuple[str, Any]] = []
    for key, value in table.items():
        if key not in fields:
            raise ConfigError(f"{path}.{key}", f"unknown key; allowed keys here are: {', '.join(sorted(fields))}")
        sub_cls = _resolve_type(cls, key)
        if dataclasses.is_dataclass(sub_cls) and isinstance(sub_cls, type):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{path}.{key}", f"expected a table of {sub_cls.__name__} keys, got {value!r}")
            out += [(f"{key}.{k}", v) for k, v in _leaves(sub_cls, value, f"{path}.{key}")]
        else:
            out.append((key, value))
    return out


def _resolve_type(cls: type, name: str) -> Any:
    import typing

    return typing.get_type_hints(cls)[name]


def _check_value(ns: str, rel: str, value: Any, path: str, base: Mapping[str, Any]) -> Any:
    """Validate one axis value by building the namespace's config with it; return it converted."""
    cls = _fields_of(ns)
    d = _deep(base)
    _set_path(d, rel, value)
    if ns == "controller":
        d["q_tau_override"] = True
    try:
        obj: Any = from_dict(cls, d, ns)
    except ConfigError as exc:
        raise ConfigError(path, str(exc).split(": ", 1)[-1] + f" ({exc.key_path})") from None
    for part in rel.split("."):
        obj = getattr(obj, part)
    return obj


def _axes_from(table: Any, path: str, bases: Mapping[str, Mapping[str, Any]], random: bool
               ) -> list[tuple[str, Any]]:
    if not isinstance(table, Mapping):
        raise ConfigError(path, f"expected a table, got {table!r}")
    out: list[tuple[str, Any]] = []
    for ns, sub in table.items():
        if random and ns in ("samples", "seed"):
            continue
        if ns not in NAMESPACES:
            allowed = ", ".join((("samples", "seed") if random else ()) + NAMESPACES)
            raise ConfigError(f"{path}.{ns}", f"unknown key; allowed keys here are: {allowed}")
        if not isinstance(sub, Mapping):
            raise ConfigError(f"{path}.{ns}", f"expected a table of {ns} keys, got {sub!r}")
        for rel, value in _leaves(_fields_of(ns), sub, f"{path}.{ns}"):
            full = f"{path}.{ns}.{rel}"
            if not random or isinstance(value, list):
                out.append((f"{ns}.{rel}", _axis_values(ns, rel, value, full, bases[ns])))
            else:
                out.append((f"{ns}.{rel}", _axis_range(ns, rel, value, full, bases[ns])))
    return out


def _axis_values(ns: str, rel: str, value: Any, full: str, base: Mapping[str, Any]) -> tuple[Any, ...]:
    """A grid axis (or a random choice): its values, each checked."""
    if not isinstance(value, list) or not value:
        raise ConfigError(full, f"expected a non-empty array of values, got {value!r}")
    vals = tuple(_check_value(ns, rel, v, f"{full}[{i}]", base) for i, v in enumerate(value))
    if len(set(map(repr, vals))) != len(vals):
        raise ConfigError(full, f"repeated values in {list(value)!r}")
    return vals


def _axis_range(ns: str, rel: str, value: Any, full: str, base: Mapping[str, Any]) -> dict[str, Any]:
    """A random axis drawn from ``{low, high, log}``, checked."""
    if not isinstance(value, Mapping):
        raise ConfigError(full, "expected an array (a choice) or a table {low, high, log}")
    unknown = sorted(set(value) - {"low", "high", "log"})
    if unknown:
        raise ConfigError(f"{full}.{unknown[0]}", "unknown key; allowed keys here are: high, log, low")
    if "low" not in value or "high" not in value:
        raise ConfigError(full, "needs low and high")
    lo = _check_value(ns, rel, value["low"], f"{full}.low", base)
    hi = _check_value(ns, rel, value["high"], f"{full}.high", base)
    if not isinstance(lo, float) or not isinstance(hi, float):
        raise ConfigError(full, "low/high need a number-valued key (use an array of choices)")
    if not hi > lo:
        raise ConfigError(f"{full}.high", f"{hi} must be above low = {lo}")
    log = value.get("log", False)
    if not isinstance(log, bool):
        raise ConfigError(f"{full}.log", f"expected true or false, got {log!r}")
    if log and lo <= 0:
        raise ConfigError(f"{full}.low", "log = true needs low > 0")
    return {"low": lo, "high": hi, "log": log}


def _resolve_path(value: str, base_dir: Path) -> str:
    p = Path(value)
    return str(p if p.is_absolute() else (base_dir / p))


def load_spec(path: str | Path, *, base_dir: Path | None = None) -> SweepSpec:
    """Read and validate a sweep spec file (see the module docstring).

    Raises :class:`ConfigError` naming the file and the key path.
    """
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("", f"no such file {str(p)!r}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"not valid TOML: {exc}", str(p)) from None
    try:
        return spec_from_dict(raw, base_dir=base_dir or p.resolve().parent, source=str(p))
    except ConfigError as exc:
        if exc.source:
            raise
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], str(p)) from None


def _cwd_or(base_dir: Path, value: str) -> str:
    """A config path: as given if it exists from here, else relative to the spec's folder."""
    return value if Path(value).exists() else _resolve_path(value, base_dir)


def spec_from_dict(raw: Mapping[str, Any], *, base_dir: Path | None = None, source: str = "") -> SweepSpec:
    """Validate a parsed spec (see :func:`load_spec`)."""
    base_dir = base_dir or Path.cwd()
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(unknown[0], f"unknown table; allowed: {', '.join(TOP_KEYS)}")
    sec = from_dict(SweepSection, raw.get("sweep", {}), "sweep")
    if not sec.controllers:
        raise ConfigError("sweep.controllers", "needs at least one controller")
    check_controllers(sec.controllers, "sweep.controllers")
    scenarios = _scenarios(sec, base_dir)
    seeds = _seeds(sec)

    def _cfg(key: str, value: str | None, load: Any) -> dict[str, Any]:
        try:
            obj = load(_cwd_or(base_dir, value)) if value else load(None)
        except ConfigError as exc:
            raise ConfigError(f"sweep.{key}", str(exc)) from None
        return to_dict(obj)

    base_ctrl = _cfg("controller_config", sec.controller_config, load_controller_config)
    base_vehicle = _cfg("vehicle_config", sec.vehicle_config, load_vehicle_config)
    base_plant = _cfg("plant_config", sec.plant_config, load_plant_config)
    bases = {"controller": base_ctrl, "vehicle": base_vehicle, "plant": base_plant}
    grid = [Axis(a, v) for a, v in _axes_from(raw.get("grid", {}), "grid", bases, random=False)]
    rnd, samples, rseed = _random_section(raw.get("random", {}), bases, grid)
    tune = raw.get("tune", {})
    if not isinstance(tune, Mapping):
        raise ConfigError("tune", "expected a table")
    return SweepSpec(sec, grid, rnd, samples, rseed, base_ctrl, base_vehicle, base_plant,
                     scenarios, seeds, source, dict(tune))


def _scenarios(sec: SweepSection, base_dir: Path) -> list[Scenario]:
    """The spec's scenarios (or hovers in its winds), with its duration, take-off and warm-up."""
    if sec.scenarios and sec.winds:
        raise ConfigError("sweep.winds", "give scenarios or winds, not both")
    scenarios: list[Scenario] = []
    for i, name in enumerate(sec.scenarios or (() if sec.winds else ("thesis-sines",))):
        arg = _cwd_or(base_dir, name) if name.endswith(".toml") else name
        try:
            scenarios.append(load_scenario(arg))
        except ConfigError as exc:
            raise ConfigError(f"sweep.scenarios[{i}]", str(exc).split(": ", 1)[-1]) from None
    for i, w in enumerate(sec.winds):
        arg = _cwd_or(base_dir, w) if w.endswith(".toml") else w
        scn = Scenario(name=Path(w).stem if w.endswith(".toml") else w, wind=arg,
                       description=f"hover in {w}")
        try:
            wind_data_of(scn)
        except ConfigError as exc:
            raise ConfigError(f"sweep.winds[{i}]", str(exc).split(": ", 1)[-1]) from None
        scenarios.append(scn)
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise ConfigError("sweep.scenarios", f"repeated scenario names in {names}")
    fixed = []
    for s in scenarios:
        s = s.with_duration(sec.duration_s)
        if sec.takeoff_s is not None:
            s = dataclasses.replace(s, takeoff_s=sec.takeoff_s)
        if sec.warmup_s is not None:
            if sec.warmup_s >= s.duration_s:
                raise ConfigError("sweep.warmup_s", f"{sec.warmup_s} must be shorter than the duration {s.duration_s}")
            s = dataclasses.replace(s, warmup_s=sec.warmup_s)
        fixed.append(s)
    return fixed


def _seeds(sec: SweepSection) -> list[int]:
    if isinstance(sec.seeds, int):
        if sec.seeds < 1:
            raise ConfigError("sweep.seeds", f"must be at least 1, got {sec.seeds}")
        return list(range(sec.seed_base, sec.seed_base + sec.seeds))
    seeds = [int(s) for s in sec.seeds]
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ConfigError("sweep.seeds", f"needs distinct seeds >= 0, got {list(sec.seeds)}")
    return seeds


def _random_section(rnd_raw: Any, bases: Mapping[str, Mapping[str, Any]], grid: list[Axis]
                    ) -> tuple[dict[str, Any], int, int]:
    """The ``[random]`` table: its axes, its number of samples and its seed."""
    rnd = dict(_axes_from(rnd_raw, "random", bases, random=True)) if rnd_raw else {}
    rnd = {k: (tuple(v) if isinstance(v, tuple) else v) for k, v in rnd.items()}
    samples = rnd_raw.get("samples", 1 if not rnd else None) if rnd_raw else 0
    if rnd:
        if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
            raise ConfigError("random.samples", f"needs a number of samples >= 1, got {samples!r}")
        dup = sorted(set(rnd) & {a.path for a in grid})
        if dup:
            raise ConfigError(f"random.{dup[0]}", "is also a grid axis")
    rseed = rnd_raw.get("seed", 0) if rnd_raw else 0
    if not isinstance(rseed, int) or isinstance(rseed, bool) or rseed < 0:
        raise ConfigError("random.seed", f"needs an integer >= 0, got {rseed!r}")
    return rnd, int(samples or 0), int(rseed)


def describe(spec: SweepSpec) -> str:
    """A few lines saying what a spec flies (printed before a sweep starts)."""
    lines = [f"sweep {spec.name!r}: {spec.count()} flights"]
    for a in spec.grid + spec.extra_axes:
        vals = ", ".join(f"{v:g}" if isinstance(v, float) else repr(v) for v in a.values)
        lines.append(f"  grid   {a.path} ({len(a.values)}): {vals}")
    for k, d in sorted(spec.random_axes.items()):
        what = (f"choice of {len(d)}" if isinstance(d, tuple)
                else f"{'log-' if d['log'] else ''}uniform [{d['low']:g}, {d['high']:g}]")
        lines.append(f"  random {k}: {what}")
    if spec.random_axes:
        lines.append(f"  random samples: {spec.random_samples} (seed {spec.random_seed})")
    lines.append(f"  controllers ({len(spec.section.controllers)}): {', '.join(spec.section.controllers)}")
    lines.append(f"  scenarios ({len(spec.scenarios)}): " + ", ".join(
        f"{s.name} ({s.takeoff_s:g} + {s.duration_s:g} s)" for s in spec.scenarios))
    lines.append(f"  seeds ({len(spec.seeds)}): {', '.join(map(str, spec.seeds))}")
    return "\n".join(lines)


def metric_of(tracking: bool, metric: str = "auto") -> str:
    """The metric name to rank a record by (``auto``: tracking error for figure-8 paths)."""
    if metric == "auto":
        return "track_mean_3d_m" if tracking else "rms_xy_m"
    return metric
