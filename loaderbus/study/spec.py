"""A study file: what to vary, how to sample it, what to report; and its variants.

A study file is TOML (the README has the whole format with examples)::

    [study]
    name = "lift-and-receiver"        # default: the file's stem
    scenario = "base.toml"            # optional: a scenario file, relative to this file
    set = ["style.mode=rough"]        # optional: --set items on top of it
    cycles = 1                        # loading cycles per variant
    max_time = 90.0                   # simulated seconds per variant (default 30 + 60 per cycle)
    design = "grid"                   # grid (full factorial) | lhs | sobol
    samples = 16                      # lhs / sobol: points (sobol: a power of 2)
    seed = 1                          # lhs / sobol scrambling, replicate draws
    replicates = 1                    # repetitions, each with its own [replicate] draws
    metrics = ["productivity_tph", "efficiency_tpl", "control_effort"]
    colour = "lift_control.scale"     # the parameter colouring the t/h-t/L scatter
    overlay = [0, 1]                  # variants whose logs the overlay figures draw

    [workplace.layout]                # the base scenario inline, as in a scenario file
    a = 10.0

    [vary]
    "layout.b" = [8.0, 10.0, 12.0]                              # a list of values
    "lift_control.scale" = { range = [0.5, 1.0], num = 3 }      # a range (or step = 0.25)
    engine_torque = { keys = ["engine.torque_curve_nm"], scale = true, values = [0.8, 1.0] }

    [[variant]]                       # explicit variants, each crossed with the design
    name = "smooth"
    set = ["style.mode=smooth"]

    [replicate]                       # drawn per replicate from the seed
    "style.reaction_time" = { uniform = [0.15, 0.3] }

A parameter's keys are routed as ``--set`` items are (:func:`loaderbus.scenario.route`:
``plant.``/``operator.``/``workplace.`` or a section only one side has); with
``scale = true`` each value multiplies the key's base value (a number or an array).
Each variant's configuration is the defaults, the base scenario, its ``set`` items, the
explicit variant's, then the parameters and draws, through
:func:`loaderbus.scenario.apply_sets`; its key is a hash of that whole configuration
with the cycles and the time limit (:func:`config_key`).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import qmc

from dbc import parameters
from dbc.errors import BadInput
from loaderbus import scenario
from loaderbus.study import metrics as metrics_mod

DESIGNS = ("grid", "lhs", "sobol")
STUDY_KEYS = frozenset(
    {
        "name",
        "description",
        "scenario",
        "set",
        "cycles",
        "max_time",
        "design",
        "samples",
        "seed",
        "replicates",
        "metrics",
        "colour",
        "overlay",
    }
)
TOP_KEYS = frozenset({"study", "vary", "variant", "replicate", *scenario.SIDES})
PARAM_KEYS = frozenset({"key", "keys", "values", "range", "num", "step", "scale"})
DRAW_KINDS = ("uniform", "normal", "choice")


class StudyError(BadInput):
    """A study file or value that cannot be used (exit 2)."""


def default_max_time(cycles: int) -> float:
    """Simulated seconds a variant may take: 30 s plus 60 s per cycle."""
    return 30.0 + 60.0 * cycles


@dataclass(frozen=True)
class Parameter:
    """One varied parameter: its column name, the keys it sets, its levels or interval."""

    name: str
    keys: tuple[str, ...]
    values: tuple[Any, ...] = ()  # explicit levels (or the grid's points of a range)
    interval: tuple[float, float] | None = None  # lhs / sobol: a continuous interval
    scale: bool = False  # values multiply the base value of each key

    def levels(self) -> tuple[Any, ...]:
        return self.values


@dataclass(frozen=True)
class Draw:
    """A replicate draw: ``uniform = [lo, hi]``, ``normal = [mu, sigma]`` or ``choice``."""

    key: str
    kind: str
    args: tuple[Any, ...]
    bounds: tuple[float, float] = (-math.inf, math.inf)

    def sample(self, rng: np.random.Generator) -> Any:
        if self.kind == "uniform":
            return _clean(float(rng.uniform(self.args[0], self.args[1])))
        if self.kind == "normal":
            v = float(rng.normal(self.args[0], self.args[1]))
            return _clean(min(max(v, self.bounds[0]), self.bounds[1]))
        return self.args[int(rng.integers(len(self.args)))]


@dataclass(frozen=True)
class Explicit:
    """An explicit ``[[variant]]``: a name and its ``--set`` items."""

    name: str = ""
    sets: tuple[str, ...] = ()


@dataclass
class Variant:
    """One session of the study: what it sets and the hash of its configuration."""

    index: int
    name: str
    replicate: int
    params: dict[str, Any]  # parameter column -> value (the factor for scale = true)
    draws: dict[str, Any]  # replicate draw key -> value
    sets: list[str]  # every --set item applied on top of the base
    config: dict[str, Any]  # the effective configuration (plant, operator, workplace)
    key: str  # config_key(...)

    def describe(self) -> dict[str, Any]:
        return {
            "variant": self.index,
            "name": self.name,
            "replicate": self.replicate,
            "key": self.key,
            "params": self.params,
            "draws": self.draws,
            "sets": self.sets,
        }


@dataclass
class Study:
    """A parsed study file."""

    name: str
    description: str = ""
    base_doc: dict[str, Any] = field(default_factory=dict)  # [plant.*] ... inline tables
    scenario_file: Path | None = None
    sets: tuple[str, ...] = ()
    cycles: int = 1
    max_time: float = default_max_time(1)
    design: str = "grid"
    samples: int = 0
    seed: int = 0
    replicates: int = 1
    metrics: tuple[str, ...] = metrics_mod.DEFAULT
    colour: str | None = None
    overlay: tuple[int, ...] = ()
    parameters: tuple[Parameter, ...] = ()
    explicit: tuple[Explicit, ...] = ()
    draws: tuple[Draw, ...] = ()
    source: str = ""  # where it came from (a path or "built-in NAME")
    #: Fault injection for testing executors (never from a file): variant -> "exit" | "raise".
    faults: dict[int, str] = field(default_factory=dict)

    @property
    def param_names(self) -> list[str]:
        return [p.name for p in self.parameters]

    @property
    def draw_names(self) -> list[str]:
        return [d.key for d in self.draws]

    def base_config(self, extra_sets: Sequence[str] = ()) -> scenario.EffectiveConfig:
        """Defaults, the scenario file, the inline tables, then the study's set items."""
        cfg = scenario.defaults()
        if self.scenario_file is not None:
            label = str(self.scenario_file)
            cfg = scenario.apply_scenario(cfg, parameters.read_toml(self.scenario_file), label)
        if self.base_doc:
            cfg = scenario.apply_scenario(cfg, self.base_doc, f"{self.source} (base tables)")
        return scenario.apply_sets(cfg, [*self.sets, *extra_sets])

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "scenario": None if self.scenario_file is None else str(self.scenario_file),
            "base": self.base_doc,
            "set": list(self.sets),
            "cycles": self.cycles,
            "max_time": self.max_time,
            "design": self.design,
            "samples": self.samples,
            "seed": self.seed,
            "replicates": self.replicates,
            "metrics": list(self.metrics),
            "colour": self.colour,
            "overlay": list(self.overlay),
            "parameters": [
                {
                    "name": p.name,
                    "keys": list(p.keys),
                    "values": list(p.values),
                    "interval": None if p.interval is None else list(p.interval),
                    "scale": p.scale,
                }
                for p in self.parameters
            ],
            "variants": [{"name": e.name, "set": list(e.sets)} for e in self.explicit],
            "replicate": [{"key": d.key, "kind": d.kind, "args": list(d.args)} for d in self.draws],
        }


# --- parsing ---------------------------------------------------------------------------------


def load(path: str | Path) -> Study:
    """Read and check a study file."""
    p = Path(path)
    if not p.is_file():
        raise StudyError(f"{p}: no such study file")
    return parse(parameters.read_toml(p), source=str(p), base_dir=p.parent, default_name=p.stem)


def parse(
    doc: Mapping[str, Any],
    *,
    source: str,
    base_dir: Path | None = None,
    default_name: str = "study",
) -> Study:
    """Check a study document (the parsed TOML) and build the :class:`Study`."""
    unknown = sorted(set(doc) - TOP_KEYS)
    if unknown:
        raise StudyError(
            f"{source}: unknown table(s) or key(s) {unknown}; a study file has [study], "
            "[vary], [[variant]], [replicate] and the scenario's [plant.*], [operator.*], "
            "[workplace.*]"
        )
    head = _table(doc.get("study", {}), f"{source} [study]")
    bad = sorted(set(head) - STUDY_KEYS)
    if bad:
        raise StudyError(f"{source} [study]: unknown key(s) {bad}; known: {sorted(STUDY_KEYS)}")
    cycles = _int(head.get("cycles", 1), f"{source} [study] cycles", lo=1)
    study = Study(
        name=str(head.get("name", default_name)),
        description=str(head.get("description", "")),
        base_doc={k: copy.deepcopy(doc[k]) for k in scenario.SIDES if k in doc},
        sets=tuple(_strings(head.get("set", []), f"{source} [study] set")),
        cycles=cycles,
        max_time=_number(
            head.get("max_time", default_max_time(cycles)), f"{source} [study] max_time", lo=1e-9
        ),
        design=str(head.get("design", "grid")),
        samples=_int(head.get("samples", 0), f"{source} [study] samples", lo=0),
        seed=_int(head.get("seed", 0), f"{source} [study] seed", lo=0),
        replicates=_int(head.get("replicates", 1), f"{source} [study] replicates", lo=1),
        source=source,
    )
    if "scenario" in head:
        scen = Path(str(head["scenario"]))
        study.scenario_file = scen if scen.is_absolute() or base_dir is None else base_dir / scen
    if study.design not in DESIGNS:
        raise StudyError(f"{source} [study] design: {study.design!r}; use one of {DESIGNS}")
    if "metrics" in head:
        study.metrics = tuple(_strings(head["metrics"], f"{source} [study] metrics"))
        metrics_mod.check(study.metrics, f"{source} [study] metrics")
    study.parameters = tuple(_parameters(doc.get("vary", {}), study, source))
    study.explicit = tuple(_explicit(doc.get("variant", []), source))
    study.draws = tuple(_draws(doc.get("replicate", {}), source))
    _check(study, head, source)
    return study


def _check(study: Study, head: Mapping[str, Any], source: str) -> None:
    names = study.param_names
    if len(set(names)) != len(names):
        raise StudyError(f"{source} [vary]: a parameter is named twice")
    clash = sorted(set(names) & set(study.draw_names))
    if clash:
        raise StudyError(f"{source}: {clash} both varied and drawn per replicate")
    if study.design != "grid":
        if study.samples < 1:
            raise StudyError(f"{source} [study]: design {study.design!r} needs samples >= 1")
        if study.design == "sobol" and study.samples & (study.samples - 1):
            raise StudyError(
                f"{source} [study] samples: {study.samples}; Sobol' points are balanced at "
                "powers of 2 (e.g. 16, 32, 64)"
            )
        if not study.parameters:
            raise StudyError(f"{source}: design {study.design!r} needs parameters in [vary]")
    if study.replicates > 1 and not study.draws:
        raise StudyError(
            f"{source} [study] replicates = {study.replicates}: the operator model is "
            "deterministic, so replicates need [replicate] draws (e.g. "
            '"style.reaction_time" = { uniform = [0.15, 0.3] })'
        )
    if "colour" in head:
        colour = str(head["colour"])
        if colour not in names and colour not in study.draw_names:
            raise StudyError(f"{source} [study] colour: {colour!r} is not a varied parameter")
        study.colour = colour
    elif names:
        study.colour = names[0]
    if "overlay" in head:
        study.overlay = tuple(
            _int(v, f"{source} [study] overlay", lo=0) for v in _list(head["overlay"], source)
        )


def _table(node: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(node, Mapping):
        raise StudyError(f"{where}: expected a table")
    return node


def _list(node: Any, where: str) -> list[Any]:
    if not isinstance(node, list):
        raise StudyError(f"{where}: expected an array, got {node!r}")
    return node


def _strings(node: Any, where: str) -> list[str]:
    items = _list(node, where)
    if not all(isinstance(s, str) for s in items):
        raise StudyError(f"{where}: expected an array of strings, got {node!r}")
    return list(items)


def _number(v: Any, where: str, lo: float = -math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise StudyError(f"{where}: expected a number, got {v!r}")
    if v < lo:
        raise StudyError(f"{where}: {v!r} is too small")
    return float(v)


def _int(v: Any, where: str, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise StudyError(f"{where}: expected an integer, got {v!r}")
    if v < lo:
        raise StudyError(f"{where}: must be at least {lo}, got {v}")
    return v


def _clean(v: float) -> float:
    """A sampled or stepped float without float noise (12 significant digits)."""
    return float(f"{v:.12g}")


def _range_points(spec: Mapping[str, Any], where: str) -> tuple[float, ...]:
    lo, hi = (_number(x, f"{where} range") for x in _pair(spec["range"], f"{where} range"))
    if "num" in spec and "step" in spec:
        raise StudyError(f"{where}: give num or step, not both")
    if "num" in spec:
        n = _int(spec["num"], f"{where} num", lo=1)
        return tuple(_clean(float(v)) for v in np.linspace(lo, hi, n))
    if "step" in spec:
        step = _number(spec["step"], f"{where} step", lo=1e-12)
        n = math.floor((hi - lo) / step + 1e-9) + 1
        return tuple(_clean(lo + k * step) for k in range(max(n, 0)))
    raise StudyError(f"{where}: a range in a grid needs num = N or step = S")


def _pair(v: Any, where: str) -> tuple[Any, Any]:
    items = _list(v, where)
    if len(items) != 2:
        raise StudyError(f"{where}: expected [low, high], got {v!r}")
    return items[0], items[1]


def _parameter(name: str, spec: Any, design: str, where: str) -> Parameter:
    if not isinstance(spec, Mapping):
        spec = {"values": spec}
    bad = sorted(set(spec) - PARAM_KEYS)
    if bad:
        raise StudyError(f"{where}: unknown key(s) {bad}; known: {sorted(PARAM_KEYS)}")
    keys = (
        _strings(spec["keys"], f"{where} keys") if "keys" in spec else [str(spec.get("key", name))]
    )
    if not keys:
        raise StudyError(f"{where}: no keys")
    scale = spec.get("scale", False)
    if not isinstance(scale, bool):
        raise StudyError(f"{where} scale: expected true or false")
    if ("values" in spec) == ("range" in spec):
        raise StudyError(f"{where}: give values = [...] or range = [low, high]")
    if "values" in spec:
        values = tuple(_list(spec["values"], f"{where} values"))
        if not values:
            raise StudyError(f"{where} values: empty")
        return Parameter(name, tuple(keys), values, None, scale)
    if design == "grid":
        return Parameter(name, tuple(keys), _range_points(spec, where), None, scale)
    lo, hi = (_number(x, f"{where} range") for x in _pair(spec["range"], f"{where} range"))
    if hi < lo:
        raise StudyError(f"{where} range: high {hi} below low {lo}")
    return Parameter(name, tuple(keys), (), (lo, hi), scale)


def _parameters(node: Any, study: Study, source: str) -> list[Parameter]:
    vary = _table(node, f"{source} [vary]")
    return [
        _parameter(str(name), spec, study.design, f"{source} [vary] {name}")
        for name, spec in vary.items()
    ]


def _explicit(node: Any, source: str) -> list[Explicit]:
    out = []
    for i, item in enumerate(_list(node, f"{source} [[variant]]")):
        t = _table(item, f"{source} [[variant]] {i + 1}")
        bad = sorted(set(t) - {"name", "set"})
        if bad:
            raise StudyError(f"{source} [[variant]] {i + 1}: unknown key(s) {bad}; use name, set")
        sets = _strings(t.get("set", []), f"{source} [[variant]] {i + 1} set")
        out.append(Explicit(str(t.get("name", f"v{i}")), tuple(sets)))
    return out


def _draws(node: Any, source: str) -> list[Draw]:
    out = []
    for key, spec in _table(node, f"{source} [replicate]").items():
        where = f"{source} [replicate] {key}"
        t = _table(spec, where)
        kinds = [k for k in DRAW_KINDS if k in t]
        bad = sorted(set(t) - {*DRAW_KINDS, "min", "max"})
        if len(kinds) != 1 or bad:
            raise StudyError(
                f"{where}: give one of uniform = [lo, hi], normal = [mu, sigma], "
                "choice = [...] (normal may add min, max)"
            )
        kind = kinds[0]
        args = tuple(_list(t[kind], where))
        if kind in ("uniform", "normal"):
            args = tuple(_number(a, where) for a in _pair(list(args), where))
        if not args:
            raise StudyError(f"{where}: nothing to choose from")
        bounds = (
            _number(t.get("min", -math.inf), f"{where} min") if "min" in t else -math.inf,
            _number(t.get("max", math.inf), f"{where} max") if "max" in t else math.inf,
        )
        out.append(Draw(str(key), kind, args, bounds))
    return out


# --- the variants ----------------------------------------------------------------------------


def literal(v: Any) -> str:
    """A value as the TOML literal a ``--set`` item carries."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(literal(x) for x in v) + "]"
    raise StudyError(f"cannot set {v!r}: not a number, string, boolean or array")


def _base_value(cfg: scenario.EffectiveConfig, key: str) -> Any:
    side, rest = scenario.route(f"{key}=0", cfg)
    node: Any = cfg.side(side)
    path = rest.partition("=")[0].split(".")
    for part in path:
        if not isinstance(node, Mapping) or part not in node:
            raise StudyError(f"no parameter {key!r}")
        node = node[part]
    return node


def _scaled(base: Any, factor: Any, key: str) -> Any:
    if isinstance(factor, bool) or not isinstance(factor, int | float):
        raise StudyError(f"{key}: a scale factor must be a number, got {factor!r}")
    if isinstance(base, list):
        return [_clean(float(x) * factor) for x in base]
    if isinstance(base, bool) or not isinstance(base, int | float):
        raise StudyError(f"{key}: scale = true needs a number or an array, not {base!r}")
    return _clean(float(base) * factor)


def _typed(base: Any, v: Any) -> Any:
    """A sampled value in its parameter's type (an integer parameter gets an integer)."""
    if isinstance(base, int) and not isinstance(base, bool) and isinstance(v, float):
        return round(v)
    return v


def design_points(study: Study) -> list[dict[str, Any]]:
    """The design's points: parameter name -> value, in the study's order."""
    params = study.parameters
    if not params:
        return [{}]
    if study.design == "grid":
        return [
            dict(zip(study.param_names, combo, strict=True))
            for combo in itertools.product(*(p.levels() for p in params))
        ]
    d = len(params)
    sampler: qmc.QMCEngine = (
        qmc.LatinHypercube(d, rng=study.seed)
        if study.design == "lhs"
        else qmc.Sobol(d, scramble=True, rng=study.seed)
    )
    if study.design == "sobol":
        u = sampler.random_base2(int(math.log2(study.samples)))
    else:
        u = sampler.random(study.samples)
    points = []
    for row in u:
        point = {}
        for p, x in zip(params, row, strict=True):
            if p.interval is not None:
                lo, hi = p.interval
                point[p.name] = _clean(lo + float(x) * (hi - lo))
            else:
                point[p.name] = p.values[min(int(x * len(p.values)), len(p.values) - 1)]
        points.append(point)
    return points


def _sets_of(point: Mapping[str, Any], study: Study, cfg: scenario.EffectiveConfig) -> list[str]:
    sets = []
    for p in study.parameters:
        for key in p.keys:
            base = _base_value(cfg, key)
            v = _scaled(base, point[p.name], key) if p.scale else _typed(base, point[p.name])
            sets.append(f"{key}={literal(v)}")
    return sets


def config_key(config: Mapping[str, Any], cycles: int, max_time: float) -> str:
    """The hash that names a variant: its whole configuration, cycles and time limit."""
    blob = json.dumps(
        {"config": config, "cycles": cycles, "max_time": max_time},
        sort_keys=True,
        separators=(",", ":"),
        allow_nan=True,
    )
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()[:16]


def variants(study: Study, extra_sets: Sequence[str] = ()) -> list[Variant]:
    """Every variant of the study: explicit variants x design points x replicates."""
    base = study.base_config(extra_sets)
    out: list[Variant] = []
    points = design_points(study)
    for explicit in study.explicit or (Explicit(),):
        ecfg = scenario.apply_sets(base, explicit.sets)
        for point in points:
            psets = _sets_of(point, study, ecfg)
            for rep in range(study.replicates):
                rng = np.random.default_rng([study.seed, rep])
                draws = {
                    d.key: _typed(_base_value(ecfg, d.key), d.sample(rng)) for d in study.draws
                }
                dsets = [f"{k}={literal(v)}" for k, v in draws.items()]
                try:
                    cfg = scenario.apply_sets(ecfg, [*psets, *dsets])
                except parameters.ConfigError as e:
                    raise StudyError(f"{study.source}: variant {len(out)}: {e}") from e
                whole = cfg.to_dict()
                out.append(
                    Variant(
                        index=len(out),
                        name=explicit.name,
                        replicate=rep,
                        params=dict(point),
                        draws=draws,
                        sets=[*study.sets, *extra_sets, *explicit.sets, *psets, *dsets],
                        config=whole,
                        key=config_key(whole, study.cycles, study.max_time),
                    )
                )
    return out
