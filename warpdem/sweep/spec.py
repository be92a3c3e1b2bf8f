"""The sweep file: a base scene and what to vary, expanded into points.

A sweep file (TOML) names a base scene (a path relative to the sweep file) and exactly one of
``[grid]``, ``[[list]]`` or ``[design]``::

    scene = "../scenes/hoe_rake_sweep_seed003.toml"
    name = "rake"                 # default: the sweep file's name without .toml
    set = ["preset=cpu"]          # overrides applied to every point before its own
    seeds = [0, 1]                # optional: every point once per particle-factory seed
    retries = 1                   # tries after a first failure (default 1)

    [grid]                        # every combination of the levels
    "opener.shape.rake_angle_deg" = [35.0, 45.0, 60.0, 75.0, 90.0]

    # or: an explicit list of override sets
    [[list]]
    "opener.shape.rake_angle_deg" = 35.0
    "opener.speed_m_per_s" = 1.5

    # or: a design of experiments over key ranges (low, high)
    [design]
    method = "central_composite"  # pyDOE3 ccdesign; or "latin_hypercube" (scipy.stats.qmc)
    center = [1, 1]               # central composite: centre points of the factorial and axial blocks
    alpha = "rotatable"           # central composite: "rotatable" or "orthogonal"
    face = "circumscribed"        # central composite: "circumscribed", "inscribed" or "faced"
    points = 20                   # latin hypercube: number of points
    seed = 0                      # latin hypercube: random seed
    [design.ranges]
    "opener.shape.width_m" = [0.02, 0.06]
    "opener.shape.terminal_slip_angle_deg" = [25.0, 65.0]

    [run]                         # options of every run (warpdem.run.run_experiment's)
    frame_stride = 100
    usd = false                   # default false in a sweep
    cache_dir = "cache"           # settled beds, relative to the sweep file

Keys may also be written as nested tables (``[grid.opener.shape]``); either way they are the
dotted keys of ``warpdem run --set``. A central composite design's ranges are its extreme
levels (the axial points of a circumscribed design): with ``alpha = "rotatable"`` two factors
on [20, 60] give the levels 20, 25.9, 40, 54.1, 60 -- seed 002's five-level design.

A scene file with its own ``[sweep]`` table (:func:`warpdem.scenes.config.sweep_cases`:
``one_at_a_time`` or ``grid``) is a sweep too: :func:`load_sweep` of it gives those cases.

Every point is resolved here, in the driver, to the full configuration of its experiment (the
``config`` of :mod:`warpdem.scenes`, every default filled in); its folder is named by a hash of
that configuration (less the record-only ``name``, ``case`` and ``description``) and of the
engine (warpdem's version, Warp's version and the engine's source hash): a point whose folder
holds a complete run is not run again, and a changed scene or engine gives new folders.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..scenes.schema import tomllib

__all__ = ["DESIGN_METHODS", "RECORD_ONLY_KEYS", "RUN_OPTIONS", "Point", "Sweep", "config_hash", "load_sweep",
           "sweep_from_dict"]

DESIGN_METHODS = ("central_composite", "latin_hypercube")
"""The designs of ``[design] method``."""

RECORD_ONLY_KEYS = ("name", "case", "description")
"""Keys of a scene configuration that change no result: left out of a point's hash."""

RUN_OPTIONS = {"frame_stride": int, "checkpoint_every": int, "checkpoint_interval_s": float, "force_average": int,
               "usd": bool, "usd_color": str, "frame_compression": str, "keep_checkpoints": int, "cache_dir": str,
               "plots": bool}
"""The ``[run]`` options of a sweep file (:func:`warpdem.run.run_experiment`'s keywords) and their types."""

_TOP_KEYS = ("scene", "name", "set", "seeds", "retries", "grid", "list", "design", "run")
_CCD_FACES = {"circumscribed": "ccc", "inscribed": "cci", "faced": "ccf"}


@dataclass(frozen=True)
class Point:
    """One point of a sweep: its index, a label, the values of the varied keys (``values``,
    dotted key -> value; with ``seeds``, ``seed`` too), the overrides it applies over the
    sweep's ``set`` and the resolved experiment configuration (``config``, rebuilt on a worker
    by the registered builder ``builder``)."""

    index: int
    label: str
    values: dict[str, Any]
    overrides: tuple[str, ...]
    config: dict
    builder: str
    key: str = ""

    @property
    def folder_name(self) -> str:
        """The name of the point's folder: the scene's name and the hash of its configuration."""
        stem = re.sub(r"[^A-Za-z0-9_.+=-]+", "_", str(self.config.get("name", "point")).split("__")[0])[:80]
        return f"{stem}-{self.key}"


@dataclass
class Sweep:
    """A sweep: where it came from, its name, the base scene, the points, the run options and
    how many times a failed point is tried again (``retries``)."""

    source: Path | None
    name: str
    scene: Path
    points: list[Point]
    run_options: dict[str, Any] = field(default_factory=dict)
    retries: int = 1
    keys: list[str] = field(default_factory=list)

    def describe(self) -> dict:
        """JSON-able record of the sweep (written as ``sweep.json``)."""
        return {"source": None if self.source is None else str(self.source), "name": self.name,
                "scene": str(self.scene), "keys": self.keys, "retries": self.retries,
                "run_options": self.run_options,
                "points": [{"index": p.index, "label": p.label, "values": p.values, "overrides": list(p.overrides),
                            "folder": p.folder_name} for p in self.points]}


def engine_record() -> dict[str, str]:
    """What of the engine is part of every point's hash: warpdem's and Warp's versions and the
    engine's source hash (:func:`warpdem.scenes.soil_bin.engine_source_hash`)."""
    import warp as wp

    from .. import __version__
    from ..scenes.soil_bin import engine_source_hash

    return {"warpdem": __version__, "warp": str(wp.config.version), "engine_source_sha256": engine_source_hash()}


def config_hash(config: Mapping[str, Any], engine: Mapping[str, str] | None = None) -> str:
    """16 hex digits of SHA-256 over ``config`` (less :data:`RECORD_ONLY_KEYS`) and the engine
    record (default :func:`engine_record`)."""
    from ..io.run_folder import json_ready

    body = {k: v for k, v in config.items() if k not in RECORD_ONLY_KEYS}
    text = json.dumps({"config": json_ready(body), "engine": dict(engine or engine_record())}, sort_keys=True,
                      allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def _flat(table: Any, key: str) -> dict[str, Any]:
    """A table of dotted keys (nested tables flattened), else ConfigError naming ``key``."""
    from ..scenes.schema import flatten

    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{key}: must be a table of dotted keys (e.g. \"opener.speed_m_per_s\" = ...)")
    return dict(flatten(table))


def _toml_value(v: Any) -> str:
    """``v`` as a TOML value for an override (``key=value``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(f"value {v!r}: must be finite")
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def _label(values: Mapping[str, Any]) -> str:
    text = "__".join(f"{k.rsplit('.', 1)[-1]}_{_short(v)}" for k, v in values.items()) or "base"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def _short(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _grid(table: Any) -> list[dict[str, Any]]:
    levels = _flat(table, "grid")
    for k, v in levels.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(f"grid.{k}: must list at least one value")
    keys = list(levels)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(levels[k] for k in keys))]


def _list(items: Any) -> list[dict[str, Any]]:
    if not isinstance(items, list) or not items:
        raise ConfigError("list: must be an array of tables of dotted keys ([[list]])")
    return [_flat(it, f"list.{i}") for i, it in enumerate(items)]


def _design(table: Any) -> list[dict[str, Any]]:
    if not isinstance(table, dict):
        raise ConfigError("design: must be a table ([design])")
    unknown = sorted(set(table) - {"method", "ranges", "center", "alpha", "face", "points", "seed"})
    if unknown:
        raise ConfigError(f"design: unknown key(s) {', '.join(unknown)}")
    method = table.get("method")
    if method not in DESIGN_METHODS:
        raise ConfigError(f"design.method = {method!r}: must be one of {', '.join(DESIGN_METHODS)}")
    ranges = _flat(table.get("ranges"), "design.ranges")
    for k, r in ranges.items():
        if (not isinstance(r, list) or len(r) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                              for x in r) or not r[0] < r[1]):
            raise ConfigError(f"design.ranges.{k} = {r!r}: must be [low, high] numbers with low < high")
    keys = list(ranges)
    import numpy as np

    if method == "central_composite":
        try:
            from pyDOE3 import ccdesign
        except ImportError:
            raise ConfigError("design.method = \"central_composite\" needs pyDOE3 (pip install pyDOE3, or "
                              "pip install warpdem[sweep])") from None
        if len(keys) < 2:
            raise ConfigError("design.ranges: a central composite design needs at least two keys")
        center = table.get("center", [1, 1])
        if (not isinstance(center, list) or len(center) != 2
                or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in center)):
            raise ConfigError(f"design.center = {center!r}: must be [factorial, axial] whole numbers >= 0")
        alpha = table.get("alpha", "rotatable")
        if alpha not in ("rotatable", "orthogonal"):
            raise ConfigError(f"design.alpha = {alpha!r}: must be \"rotatable\" or \"orthogonal\"")
        face = table.get("face", "circumscribed")
        if face not in _CCD_FACES:
            raise ConfigError(f"design.face = {face!r}: must be one of {', '.join(_CCD_FACES)}")
        coded = np.asarray(ccdesign(len(keys), center=tuple(center), alpha=alpha[0], face=_CCD_FACES[face]),
                           dtype=float)
        # the ranges are the design's extreme levels: every point stays inside them
        unit = coded / np.max(np.abs(coded), axis=0)
    else:
        from scipy.stats import qmc

        n = table.get("points")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ConfigError(f"design.points = {n!r}: a latin hypercube needs points = a whole number >= 1")
        seed = table.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool):
            raise ConfigError(f"design.seed = {seed!r}: must be a whole number")
        unit = 2.0 * qmc.LatinHypercube(d=len(keys), seed=seed).random(n) - 1.0
    lo = np.array([ranges[k][0] for k in keys], dtype=float)
    hi = np.array([ranges[k][1] for k in keys], dtype=float)
    real = 0.5 * (lo + hi) + 0.5 * (hi - lo) * unit
    return [{k: float(v) for k, v in zip(keys, row)} for row in real]


def _run_options(table: Any, base: Path) -> dict[str, Any]:
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ConfigError("run: must be a table of run options ([run])")
    out: dict[str, Any] = {"usd": False}
    for k, v in table.items():
        tp = RUN_OPTIONS.get(k)
        if tp is None:
            raise ConfigError(f"run.{k}: not a run option; known are {', '.join(RUN_OPTIONS)}")
        if tp is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, tp) or (tp is int and isinstance(v, bool)):
            raise ConfigError(f"run.{k} = {v!r}: must be a {tp.__name__}")
        out[k] = str((base / v).resolve()) if k == "cache_dir" else v
    return out


def _resolve_points(scene: Path, base_set: Sequence[str], combos: Sequence[Mapping[str, Any]],
                    seeds: Sequence[int] | None) -> tuple[list[Point], list[str]]:
    """Every point of ``combos`` (x ``seeds``) resolved to its experiment's configuration."""
    from ..run import EXPERIMENT_BUILDERS
    from ..scenes.calibration import load_any_scene

    engine = engine_record()
    points: list[Point] = []
    keys = list(dict.fromkeys(k for c in combos for k in c))
    if seeds:
        keys.append("seed")
    for values in combos:
        for seed in (seeds or [None]):
            vals = dict(values)
            if seed is not None:
                vals["seed"] = int(seed)
            overrides = tuple(f"{k}={_toml_value(v)}" for k, v in vals.items())
            try:
                exp = load_any_scene(scene, [*base_set, *overrides])
            except ConfigError as exc:
                raise ConfigError(f"point {len(points)} ({'; '.join(overrides) or 'base'}): {exc}") from None
            builder = getattr(exp, "builder_name", None)
            if builder not in EXPERIMENT_BUILDERS:
                raise ConfigError(f"{scene}: its experiment has no registered builder ({builder!r})")
            config = copy.deepcopy(exp.config)
            config["sweep"] = None  # the point is one run: its scene's own [sweep] is not part of it
            points.append(Point(len(points), _label(vals), vals, overrides, config, builder,
                                config_hash(config, engine)))
    return points, keys


def sweep_from_dict(data: Mapping[str, Any], base_dir: str | os.PathLike = ".", source: Path | None = None,
                    name: str | None = None, overrides: Sequence[str] = ()) -> Sweep:
    """The :class:`Sweep` of a parsed sweep file ``data`` (paths relative to ``base_dir``);
    ``overrides`` (``"dotted.key=value"``) apply to every point after the file's ``set``."""
    base = Path(base_dir)
    where = str(source) if source is not None else "<sweep>"
    try:
        unknown = sorted(set(data) - set(_TOP_KEYS))
        if unknown:
            raise ConfigError(f"unknown key(s) {', '.join(unknown)}; a sweep file has {', '.join(_TOP_KEYS)}")
        scene = data.get("scene")
        if not isinstance(scene, str) or not scene:
            raise ConfigError("scene: must be the path of the base scene file (relative to the sweep file)")
        scene_path = (base / scene).resolve()
        if not scene_path.is_file():
            raise ConfigError(f"scene = {scene!r}: no such file {scene_path}")
        base_set = data.get("set", [])
        if not isinstance(base_set, list) or not all(isinstance(s, str) and "=" in s for s in base_set):
            raise ConfigError(f"set = {base_set!r}: must be a list of \"dotted.key=value\" overrides")
        base_set = [*base_set, *overrides]
        seeds = data.get("seeds")
        if seeds is not None and (not isinstance(seeds, list) or not seeds
                                  or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)):
            raise ConfigError(f"seeds = {seeds!r}: must be a list of whole numbers")
        retries = data.get("retries", 1)
        if not isinstance(retries, int) or isinstance(retries, bool) or retries < 0:
            raise ConfigError(f"retries = {retries!r}: must be a whole number >= 0")
        given = [k for k in ("grid", "list", "design") if k in data]
        if len(given) != 1:
            raise ConfigError("give exactly one of [grid], [[list]] and [design] "
                              f"({'none' if not given else ', '.join(given)} given)")
        kind = given[0]
        combos = {"grid": _grid, "list": _list, "design": _design}[kind](data[kind])
        run_options = _run_options(data.get("run"), base)
        points, keys = _resolve_points(scene_path, base_set, combos, seeds)
        title = data.get("name", name or (source.stem if source is not None else scene_path.stem))
        from ..io.run_folder import check_run_name

        check_run_name(title)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return Sweep(source, title, scene_path, points, run_options, retries, keys)


def _scene_sweep(path: Path, overrides: Sequence[str] = ()) -> Sweep:
    """The cases of a scene file's own ``[sweep]`` table (after ``overrides``) as a :class:`Sweep`."""
    from ..run import EXPERIMENT_BUILDERS
    from ..scenes.calibration import load_any_scene
    from ..scenes.config import sweep_cases

    exp = load_any_scene(path, overrides)
    spec = getattr(getattr(exp, "spec", None), "sweep", None)
    if spec is None:
        raise ConfigError(f"{path}: a scene file without a [sweep] table (a sweep file names its scene with "
                          f"scene = \"...\")")
    engine = engine_record()
    keys = list(spec.values)
    points = []
    for label, cfg in sweep_cases(exp.config, spec):
        case = EXPERIMENT_BUILDERS[exp.builder_name](cfg)
        config = copy.deepcopy(case.config)
        config["sweep"] = None
        values = {k: _get(config, k) for k in keys}
        overrides = tuple(f"{k}={_toml_value(v)}" for k, v in values.items())
        points.append(Point(len(points), label, values, overrides, config, exp.builder_name,
                            config_hash(config, engine)))
    from ..io.run_folder import check_run_name

    return Sweep(path, check_run_name(exp.name), path, points, {"usd": False}, 1, keys)


def _get(config: Mapping[str, Any], key: str) -> Any:
    node: Any = config
    for part in key.split("."):
        if isinstance(node, list):
            node = node[int(part)]
        elif isinstance(node, dict):
            node = node.get(part)
        else:
            return None
    return node


def load_sweep(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Sweep:
    """The :class:`Sweep` of a sweep file, or of a scene file's own ``[sweep]`` table (a file
    without ``scene = ...`` that has one); ``overrides`` (``"dotted.key=value"``, e.g.
    ``preset=cpu``) apply to every point. Raises :class:`ConfigError`."""
    p = Path(path).resolve()
    if not p.is_file():
        raise ConfigError(f"sweep file {str(path)!r}: not found")
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot be read: {exc}") from None
    if "scene" not in data and not any(k in data for k in ("grid", "list", "design")):
        return _scene_sweep(p, overrides)  # a scene file: its own [sweep] table
    return sweep_from_dict(data, p.parent, p, overrides=overrides)
