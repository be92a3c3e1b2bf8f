"""Measured data: the CSV files of soil-bin measurements a simulation is compared with.

One row per source, table, opener, condition and metric; the columns, in this order
(:data:`COLUMNS`)::

    source, table, experiment, scene, overrides, metric, kind, value, unit, uncertainty,
    replicates, paper_dem_value, note

* ``scene``: a scene file, resolved relative to the CSV file's own folder first, then to the
  repository's ``scenes/`` folder (a user ships their scene files beside their data);
* ``overrides``: ``;``-separated ``dotted.key=value`` (TOML values) that define the condition,
  as ``warpdem run --set`` takes them; empty for the scene file's own values;
* ``metric``: a key of ``metrics.json`` (:mod:`warpdem.analysis.metric_names`; a scene with
  several openers also ``<opener name>_<metric>``) or a calibration metric
  (``repose_angle_deg``);
* ``kind`` (:data:`KINDS`): ``value`` -- the metric itself; ``ratio`` -- metric(this condition) /
  metric(the condition named in ``note`` as ``relative_to=<overrides>``); ``sign_change_at`` --
  the value of the swept key (``note``: ``swept=<dotted.key>``) where the metric changes sign;
  ``trend`` -- +1 or -1, the sign of d metric / d swept key (``swept=<dotted.key>``). The swept
  key's levels are those of the reference condition (``relative_to=<overrides>``) and this one,
  or ``values=[...]`` in the note, else the scene file's ``[sweep]`` levels of that key. Note
  fields end at a blank (``swept=opener.depth_m; relative_to=opener.depth_m=0.1; text``); a
  reference of several overrides joins them by ``;`` without blanks, or is quoted;
* ``unit``: the unit of ``value``, ``uncertainty``, ``replicates`` and ``paper_dem_value`` as the
  paper writes it (:data:`UNITS`: ``cm``, ``cm2``, ``mm``, ``N``, ``%``, ``deg``, ...); the loader
  converts them to the SI unit of the metric key's suffix (``_m``, ``_m2``, ``_N``, ``_frac``,
  ``_deg``; a ratio or a trend is dimensionless, a sign change is in the swept key's unit);
* ``uncertainty``: one standard deviation (or empty); ``replicates``: ``;``-separated (or
  empty); ``paper_dem_value``: the paper's own EDEM result (or empty); ``note``: free text
  (with the kind's fields above).

The file is UTF-8 text (a byte-order mark is dropped), CSV as a spreadsheet writes it: lines
ended by LF, CRLF or CR, cells separated by ``,``, blanks around a cell dropped; a cell that
starts with ``"`` is quoted up to its closing ``"`` (a quote inside written ``""``), which only
blanks may follow; a cell holds no line break. Lines that are empty or whose first cell starts
with ``#`` are comments (a quote in a comment opens no cell). A number is written in decimal
digits, with a point and an exponent where wanted (``-2.5``, ``.5``, ``1e-3``; not ``2,5`` or
``1_000``), and is finite in SI too.
:func:`load_measured` checks every row -- columns, metric, unit, kind, numbers, scene file and
overrides (validated by the scene schema without building particles), the note's fields (each
once; levels numbers, each once) -- and a malformed row raises
:class:`~warpdem.errors.ConfigError` naming the file, the line and the column; so does a row
that repeats another or gives the same measurement (source, table, experiment, metric, kind,
conditions) with other numbers.
"""
from __future__ import annotations

import codecs
import copy
import hashlib
import io
import json
import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from ..analysis.metric_names import METRIC_UNITS, metric_unit, unit_of_key
from ..errors import ConfigError, read_text
from ..params import suggest
from ..scenes.config import apply_preset_and_overrides, read_scene_file, scene_spec
from ..scenes.schema import parse_override, tomllib

__all__ = [
    "COLUMNS",
    "KINDS",
    "UNITS",
    "Condition",
    "MeasuredData",
    "MeasuredRow",
    "condition_key",
    "convert_unit",
    "load_measured",
    "parse_overrides",
    "repository_scenes_dir",
    "toml_value",
    "with_level",
]

COLUMNS = ("source", "table", "experiment", "scene", "overrides", "metric", "kind", "value", "unit",
           "uncertainty", "replicates", "paper_dem_value", "note")
"""The columns of a measured-data CSV file, in their order."""

KINDS = ("value", "ratio", "sign_change_at", "trend")
"""What a row's value is: the metric, a ratio of two conditions, where the metric changes sign
over a swept key, or the sign of its slope over the swept key."""

UNITS: dict[str, tuple[str, float]] = {
    "m": ("m", 1.0), "cm": ("m", 1e-2), "mm": ("m", 1e-3),
    "m2": ("m2", 1.0), "cm2": ("m2", 1e-4), "mm2": ("m2", 1e-6),
    "N": ("N", 1.0), "kN": ("N", 1e3),
    "1": ("1", 1.0), "-": ("1", 1.0), "frac": ("1", 1.0), "%": ("1", 1e-2), "": ("1", 1.0),
    "deg": ("deg", 1.0), "rad": ("deg", 180.0 / math.pi),
    "m/s": ("m/s", 1.0), "cm/s": ("m/s", 1e-2), "mm/s": ("m/s", 1e-3), "km/h": ("m/s", 1.0 / 3.6),
    "kg/m3": ("kg/m3", 1.0), "g/cm3": ("kg/m3", 1e3),
    "s": ("s", 1.0), "ms": ("s", 1e-3),
    "Pa": ("Pa", 1.0), "kPa": ("Pa", 1e3), "MPa": ("Pa", 1e6),
    "J/m2": ("J/m2", 1.0),
}
"""A unit as a paper writes it -> (the SI unit of the metric suffix, factor to it). ``1``,
``-``, ``frac`` and an empty unit are dimensionless; ``%`` is a hundredth."""


def convert_unit(unit: str, si_unit: str) -> float:
    """The factor that takes a value in ``unit`` to ``si_unit``; :class:`ConfigError` when the
    unit is unknown or measures something else."""
    u = unit.strip()
    if u not in UNITS:
        same_letters = [k for k in UNITS if k and k.lower() == u.lower()]  # CM, KN: the case is all that is wrong
        hint = f" (did you mean '{same_letters[0]}'?)" if same_letters else suggest(u, [k for k in UNITS if k])
        raise ConfigError(f"unit {u!r}: unknown{hint}; known units are {', '.join(repr(k) for k in UNITS if k)}")
    to, factor = UNITS[u]
    if to != si_unit:
        fits = [k for k, (s, _) in UNITS.items() if s == si_unit and k]
        raise ConfigError(f"unit {u!r}: not convertible to {si_unit!r} (the unit here); use one of "
                          f"{', '.join(repr(k) for k in fits) or 'a dimensionless unit'}")
    return factor


def parse_overrides(text: str) -> tuple[str, ...]:
    """``"a.b=1; c=2"`` -> ``("a.b=1", "c=2")``: ``;``-separated ``dotted.key=value``, each
    stripped, empty parts dropped; :class:`ConfigError` for a part that is not ``key=value`` or
    a key set twice (which value was meant?)."""
    out, keys = [], []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        key, _ = parse_override(part)
        if key in keys:
            raise ConfigError(f"{key}: set twice ({out[keys.index(key)]}; {part}); set each key once")
        keys.append(key)
        out.append(f"{key}={part.split('=', 1)[1].strip()}")
    return tuple(out)


def _canonical(value: Any) -> Any:
    """Numbers as floats (``60`` and ``60.0`` set the same level), recursively."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, list):
        return [_canonical(v) for v in value]
    if isinstance(value, dict):
        return {k: _canonical(v) for k, v in sorted(value.items())}
    return value


def condition_key(scene_path: str | os.PathLike, overrides: Sequence[str], table: dict | None = None) -> str:
    """What identifies a condition: a hash of the scene file's table with the overrides applied
    (no preset), numbers taken as floats -- so ``opener.depth_m=0.05``, ``opener.depth_m = 5e-2``
    and an override that sets the file's own value are one condition, and an edited scene file
    (or preset, or a file it ``extends``) is another. ``table``: the file's table when already read."""
    path = Path(scene_path).resolve()
    table = read_scene_file(path) if table is None else table
    data = apply_preset_and_overrides(table, str(path), list(overrides))
    # the presets too: the scene sets apply them
    text = json.dumps([str(path), _canonical(data), _canonical(table.get("presets"))], sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


class Condition(NamedTuple):
    """One condition to run: a scene file and the overrides that define it."""

    scene_path: Path
    overrides: tuple[str, ...]


def toml_value(value: Any) -> str:
    """``value`` written as a TOML value for an override (``60.0``, ``true``, ``"soil"``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise ConfigError(f"value {value!r}: cannot be written as a TOML override")


def with_level(overrides: Sequence[str], key: str, level: Any) -> tuple[str, ...]:
    """``overrides`` with ``key`` set to ``level`` (an earlier setting of ``key`` removed)."""
    kept = tuple(o for o in overrides if parse_override(o)[0] != key)
    return (*kept, f"{key}={toml_value(level)}")


@dataclass(frozen=True)
class MeasuredRow:
    """One row of a measured-data file, parsed. ``value``, ``uncertainty``, ``replicates`` and
    ``paper_dem_value`` are in ``si_unit`` (converted from ``unit``, the unit as written);
    ``relative_to`` (ratio) and ``swept``/``swept_values`` (sign_change_at, trend; the levels in
    the swept key's unit) come from the note. ``file`` and ``line`` say where the row is."""

    source: str
    table: str
    experiment: str
    scene: str
    overrides: tuple[str, ...]
    metric: str
    kind: str
    value: float
    unit: str
    si_unit: str
    uncertainty: float | None
    replicates: tuple[float, ...]
    paper_dem_value: float | None
    note: str
    scene_path: Path
    file: Path
    line: int
    relative_to: tuple[str, ...] | None = None
    swept: str | None = None
    swept_values: tuple[Any, ...] = ()

    @property
    def where(self) -> str:
        """``file:line`` of the row."""
        return f"{self.file}:{self.line}"

    @property
    def condition(self) -> Condition:
        """The row's own condition (scene file and overrides)."""
        return Condition(self.scene_path, self.overrides)

    def conditions(self) -> list[Condition]:
        """The conditions the row's value is computed from: its own (``value``); its own and the
        reference (``ratio``); one per level of the swept key (``sign_change_at``, ``trend``:
        the reference and its own when the note names ``relative_to=``), in the order of
        ``swept_values``."""
        if self.kind == "value":
            return [self.condition]
        if self.kind == "ratio":
            return [self.condition, Condition(self.scene_path, self.relative_to or ())]
        if self.relative_to is not None:
            return [Condition(self.scene_path, self.relative_to), self.condition]
        return [Condition(self.scene_path, with_level(self.overrides, self.swept or "", v)) for v in self.swept_values]

    @property
    def label(self) -> str:
        """A short name of the row for reports: source, table, metric, kind, overrides."""
        cond = "; ".join(self.overrides) or "base"
        kind = "" if self.kind == "value" else f" [{self.kind}]"
        return f"{self.source} {self.table}: {self.metric}{kind} ({cond})".replace("  ", " ")


@dataclass
class MeasuredData:
    """The rows of one or more measured-data files (:func:`load_measured`)."""

    rows: list[MeasuredRow] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    _checker: _Checker = field(default_factory=lambda: _Checker(), repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.rows)

    def conditions(self) -> list[Condition]:
        """The distinct (scene_path, overrides) conditions the rows need, in the order of the
        rows; two spellings of the same values are one condition (:func:`condition_key`)."""
        seen: dict[str, Condition] = {}
        for row in self.rows:
            for c in row.conditions():
                seen.setdefault(self.key(c), c)
        return list(seen.values())

    def key(self, condition: Condition) -> str:
        """The :func:`condition_key` of ``condition`` (each scene file read once)."""
        return self._checker.key(*condition)

    def value_of(self, condition: Condition, key: str) -> Any:
        """The value of the dotted ``key`` in ``condition``'s scene with its overrides (the
        file's, else the schema's or the opener type's default; each scene file read once);
        :class:`ConfigError` when it has none."""
        return self._checker.value_of(condition.scene_path, condition.overrides, key)


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------

_NOTE_FIELD = r"(?:^|[\s,;(])%s=(\"[^\"]*\"|\[[^\]]*\]|\S*)"


def _note_field(note: str, name: str) -> str | None:
    """The ``name=...`` field of a note (a quoted text, a ``[...]`` list or the text up to the
    next blank), or None; :class:`ConfigError` for a field given twice or a quote not closed
    (the text up to the next blank is no reference condition either)."""
    found = list(re.finditer(_NOTE_FIELD % re.escape(name), note))
    if not found:
        return None
    if len(found) > 1:
        raise ConfigError(f"{name}= given {len(found)} times; give it once")
    v = found[0].group(1)
    if v.startswith('"'):
        if len(v) < 2 or not v.endswith('"'):
            raise ConfigError(f"{name}={v}: the quote is not closed")
        return v[1:-1]
    return v.rstrip(",;")


def repository_scenes_dir() -> Path:
    """The repository's ``scenes/`` folder (the second place a ``scene`` is looked for)."""
    from ..scenes import SCENES_DIR

    return SCENES_DIR


def _calibration_spec(data: dict, path: Path) -> Any:
    """The validated spec of a calibration scene table, or None for a soil-bin scene."""
    from ..scenes.calibration import CalibrationSpec, is_calibration
    from ..scenes.schema import from_dict

    if not is_calibration(data):
        return None
    try:
        return from_dict(CalibrationSpec, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


class _Checker:
    """Row checks that read scene files: each file read once, each condition validated once."""

    def __init__(self) -> None:
        self.tables: dict[Path, dict] = {}
        self.checked: dict[tuple, list[str]] = {}
        self.keys: dict[tuple, str] = {}

    def table(self, path: Path) -> dict:
        if path not in self.tables:
            self.tables[path] = read_scene_file(path)
        return self.tables[path]

    def valid(self, path: Path) -> bool:
        """Whether the scene file is a valid scene as it is (no overrides)."""
        try:
            self.check(path, ())
        except ConfigError:
            return False
        return True

    def key(self, path: Path, overrides: Sequence[str]) -> str:
        """:func:`condition_key` of the condition (the file read once, each key made once)."""
        memo = (path, tuple(overrides))
        if memo not in self.keys:
            self.keys[memo] = condition_key(path, overrides, self.table(path))
        return self.keys[memo]

    def check(self, path: Path, overrides: Sequence[str]) -> list[str]:
        """Validate the scene with ``overrides`` (schema only, no particles); returns the opener
        names. A refused override raises :class:`ConfigError`."""
        key = (path, tuple(overrides))
        if key not in self.checked:
            data = apply_preset_and_overrides(self.table(path), str(path), list(overrides))
            calibration = _calibration_spec(data, path)
            if calibration is not None:  # no openers: its metrics are its own (repose_angle_deg)
                self.checked[key] = []
            else:
                spec = scene_spec(data, str(path))
                self._check_shapes(spec, path)
                self.checked[key] = [u.name for u in spec.openers] or [spec.opener.type]
        return self.checked[key]

    @staticmethod
    def _check_shapes(spec: Any, path: Path) -> None:
        """The opener ``shape`` tables against their opener type (the schema leaves them to the
        opener classes; checking a table builds no mesh)."""
        from ..scenes.opener_shapes import resolve_opener

        tables = [("opener.shape", spec.opener.type, spec.opener.shape)]
        for i, u in enumerate(spec.openers):
            if u.shape or u.type:
                kind = u.type or spec.opener.type
                merged = {**(spec.opener.shape if kind == spec.opener.type else {}), **u.shape}
                tables.append((f"openers.{i}.shape", kind, merged))
        for key, kind, shape in tables:
            try:
                resolve_opener(kind, shape, key, path.parent)
            except ConfigError as exc:
                raise ConfigError(f"{path}: {exc}") from None

    def value_of(self, path: Path, overrides: Sequence[str], key: str) -> Any:
        """The value of the dotted ``key`` in the scene with ``overrides`` (the file's, else the
        schema's or the opener type's default); :class:`ConfigError` when it has none."""
        from ..scenes.opener_shapes import resolve_opener
        from ..scenes.schema import to_dict

        data = apply_preset_and_overrides(self.table(path), str(path), list(overrides))
        found = _get_dotted(data, key)
        if found is _MISSING:
            calibration = _calibration_spec(data, path)
            if calibration is not None:
                full = to_dict(calibration)
            else:
                spec = scene_spec(data, str(path))
                full = to_dict(spec)
                full["opener"]["shape"] = to_dict(resolve_opener(spec.opener.type, spec.opener.shape, "opener.shape",
                                                                 path.parent))
            found = _get_dotted(full, key)
        if found is _MISSING:
            raise ConfigError(f"{key}: not a key of the scene {path.name}")
        return found

    def sweep_levels(self, path: Path, key: str) -> list[Any] | None:
        sweep = self.table(path).get("sweep")
        if isinstance(sweep, dict) and isinstance(sweep.get("values"), dict):
            levels = sweep["values"].get(key)
            if isinstance(levels, list):
                return copy.deepcopy(levels)
        return None


_MISSING = object()


def _get_dotted(data: Any, key: str) -> Any:
    node = data
    for part in key.split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return _MISSING
    return node


def _resolve_scene(name: str, csv_file: Path) -> Path:
    try:
        p = Path(name).expanduser()
    except RuntimeError:  # ~user of no such user
        p = Path(name)
    candidates = [p] if p.is_absolute() else [csv_file.parent / p, repository_scenes_dir() / p]
    for c in candidates:
        try:
            if c.is_file():
                return c.resolve()
        except (OSError, ValueError):  # a name too long for the file system, a NUL byte
            continue
    raise ConfigError(f"scene file {name!r} not found (looked for {', '.join(str(c) for c in candidates)})")


_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
"""A number as a CSV cell may write it: decimal digits, a point, an exponent (``-2.5``,
``.5``, ``3.``, ``1e-3``, ``+2E4``); not ``1_000``, ``2,5``, ``0x10`` or digits of other scripts,
which :func:`float` would read otherwise than meant or a spreadsheet would not."""


def _number(text: str, what: str, *, optional: bool, factor: float = 1.0) -> float | None:
    """The number in ``text`` times ``factor`` (the unit's), or None for an empty optional cell;
    :class:`ConfigError` naming ``what`` for text that is no decimal number (:data:`_DECIMAL`)
    or a number that is not finite, also after the conversion."""
    t = text.strip()
    if not t:
        if optional:
            return None
        raise ConfigError(f"{what}: empty; must be a number")
    if t.lower().lstrip("+-") in ("nan", "inf", "infinity"):
        raise ConfigError(f"{what} = {t!r}: must be finite")
    if not _DECIMAL.fullmatch(t):
        raise ConfigError(f"{what} = {t!r}: not a number (decimal digits, a point, an exponent: -2.5, 1e-3)")
    v = float(t)
    if not math.isfinite(v):
        raise ConfigError(f"{what} = {t!r}: must be finite")
    if not math.isfinite(v * factor):
        raise ConfigError(f"{what} = {t!r}: beyond the floating-point range in SI ({v!r} x {factor!r})")
    return v * factor


class _RowError(Exception):
    def __init__(self, column: str, message: str) -> None:
        super().__init__(message)
        self.column = column


def _parse_row(cells: dict[str, str], csv_file: Path, line: int, checker: _Checker) -> MeasuredRow:
    def fail(column: str, message: str) -> _RowError:
        return _RowError(column, message)

    for col in ("source", "scene", "metric", "kind", "value"):
        if not cells[col].strip():
            raise fail(col, "empty; required")
    kind = cells["kind"].strip()
    if kind not in KINDS:
        raise fail("kind", f"{kind!r}: unknown kind{suggest(kind, KINDS)}; must be one of {', '.join(KINDS)}")
    try:
        scene_path = _resolve_scene(cells["scene"].strip(), csv_file)
        checker.table(scene_path)
    except ConfigError as exc:
        raise fail("scene", str(exc)) from None
    try:
        overrides = parse_overrides(cells["overrides"])
    except ConfigError as exc:
        raise fail("overrides", str(exc)) from None
    try:
        openers = checker.check(scene_path, overrides)
    except ConfigError as exc:
        # a scene file that is no valid scene by itself is the scene's fault, not the overrides'
        raise fail("overrides" if overrides and checker.valid(scene_path) else "scene", str(exc)) from None
    metric = cells["metric"].strip()
    unit = metric_unit(metric, openers)
    if unit is None:
        named = [*METRIC_UNITS, *(f"{o}_{k}" for o in openers for k in METRIC_UNITS)]
        raise fail("metric", f"{metric!r}: unknown metric{suggest(metric, named)}; known are the metrics.json keys "
                             f"({', '.join(sorted(METRIC_UNITS))}, the per-layer keys"
                             + (f", each prefixed by an opener name: {', '.join(openers)}" if openers else "") + ")")
    note = cells["note"]
    relative_to = swept = None
    levels: tuple[Any, ...] = ()
    try:  # a value's note is free text
        ref, swept, given = ((None, None, None) if kind == "value" else
                             tuple(_note_field(note, f) for f in ("relative_to", "swept", "values")))
    except ConfigError as exc:
        raise fail("note", str(exc)) from None
    if ref is not None:
        try:
            relative_to = parse_overrides(ref)
            checker.check(scene_path, relative_to)
        except ConfigError as exc:
            raise fail("note", f"relative_to={ref}: {exc}") from None
    if kind == "ratio" and relative_to is None:
        raise fail("note", "kind 'ratio' needs relative_to=<overrides> (the reference condition) in the note")
    if kind in ("sign_change_at", "trend"):
        if not swept:
            raise fail("note", f"kind {kind!r} needs swept=<dotted.key> (the key swept) in the note")
        if relative_to is not None:  # two conditions: the reference and this one
            if given is not None:
                raise fail("note", "give the swept levels by relative_to= (the reference condition) or by "
                                   "values=[...], not both")
            try:
                found = [checker.value_of(scene_path, c, swept) for c in (relative_to, overrides)]
            except ConfigError as exc:
                raise fail("note", f"swept={swept}: {exc}") from None
        elif given is not None:
            try:
                found = tomllib.loads(f"v = {given}")["v"]
            except tomllib.TOMLDecodeError:
                found = None
            if not isinstance(found, list) or not found:
                raise fail("note", f"values={given}: must be a TOML list of the swept key's levels")
        else:
            found = checker.sweep_levels(scene_path, swept)
            if not found:
                raise fail("note", f"swept={swept}: no levels: give relative_to=<overrides> (the reference "
                                   f"condition) or values=[...] in the note, or list the key in the scene file's "
                                   f"[sweep] values")
        if len(found) < 2:
            raise fail("note", f"swept={swept}: needs at least two levels, got {found!r}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in found):
            raise fail("note", f"swept={swept}: levels {found!r}: must be numbers")
        if relative_to is not None and found[0] == found[1]:
            raise fail("note", f"swept={swept}: the reference condition (relative_to={ref}) and this one both set it "
                               f"to {found[0]!r}")
        twice = sorted({v for v in found if found.count(v) > 1})
        if twice:
            raise fail("note", f"swept={swept}: levels {found!r}: {', '.join(map(repr, twice))} given twice; each "
                               f"level once")
        levels = tuple(found)
        if relative_to is None:
            try:
                for v in levels:
                    checker.check(scene_path, with_level(overrides, swept, v))
            except ConfigError as exc:
                raise fail("note", f"swept={swept}: {exc}") from None
    si = {"value": unit, "ratio": "1", "trend": "1", "sign_change_at": unit_of_key(swept or "")}[kind]
    try:
        factor = convert_unit(cells["unit"], si)
    except ConfigError as exc:
        raise fail("unit", str(exc) + (f" (kind {kind!r})" if kind != "value" else f" (metric {metric!r})")) from None
    num = {}
    for col in ("value", "uncertainty", "paper_dem_value"):
        try:
            num[col] = _number(cells[col], col, optional=col != "value", factor=factor)
        except ConfigError as exc:
            raise fail(col, str(exc)) from None
    if num["uncertainty"] is not None and num["uncertainty"] < 0:
        raise fail("uncertainty", f"{cells['uncertainty'].strip()!r}: must be >= 0 (one standard deviation)")
    reps = []
    for part in cells["replicates"].split(";"):
        if part.strip():
            try:
                reps.append(_number(part, "replicate", optional=False, factor=factor))
            except ConfigError as exc:
                raise fail("replicates", str(exc)) from None
    if kind == "trend" and num["value"] not in (1.0, -1.0):
        raise fail("value", f"{cells['value'].strip()!r}: a trend is +1 or -1 (the sign of the slope)")
    return MeasuredRow(
        source=cells["source"].strip(), table=cells["table"].strip(), experiment=cells["experiment"].strip(),
        scene=cells["scene"].strip(), overrides=overrides, metric=metric, kind=kind, value=num["value"],
        unit=cells["unit"].strip(), si_unit=si, uncertainty=num["uncertainty"], replicates=tuple(reps),
        paper_dem_value=num["paper_dem_value"], note=note.strip(), scene_path=scene_path, file=csv_file, line=line,
        relative_to=relative_to, swept=swept, swept_values=levels,
    )


_WIDE_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"), (codecs.BOM_UTF16_LE, "UTF-16"),
              (codecs.BOM_UTF16_BE, "UTF-16"))


def _text(path: Path) -> str:
    """The UTF-8 text of a measured-data file (a byte-order mark dropped); :class:`ConfigError`
    naming the file and line for a byte that is not UTF-8, for UTF-16 or UTF-32 text (a
    spreadsheet's "Unicode text") and for a NUL character (binary, or UTF-16 without a byte-order
    mark, whose bytes can pass for UTF-8)."""
    try:
        raw = path.read_bytes()
    except OSError:
        return read_text(path)  # names the file and the error
    for bom, name in _WIDE_BOMS:
        if raw.startswith(bom):
            raise ConfigError(f"{path}: {name} text; save it as UTF-8 (CSV UTF-8)")

    def line_of(at: int) -> int:
        return raw.count(b"\n", 0, at) + raw.count(b"\r", 0, at) - raw.count(b"\r\n", 0, at) + 1

    bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    try:
        text = raw[bom:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = bom + exc.start  # in the file, the mark counted
        raise ConfigError(f"{path}:{line_of(at)}: not a text file: byte {at} ({raw[at]:#04x}) is not UTF-8; save "
                          f"it as UTF-8 (CSV UTF-8)") from None
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError(f"{path}:{line_of(nul)}: a NUL character: not a text file, or UTF-16 text "
                          f"without a byte-order mark; save it as UTF-8 (CSV UTF-8)")
    return text


class _CellError(Exception):
    def __init__(self, index: int, message: str) -> None:
        super().__init__(message)
        self.index = index


_BLANKS = " \t"


def _split_line(line: str) -> list[str]:
    """The cells of one line of CSV (its line end dropped): ``,``-separated; a cell whose first
    non-blank is ``"`` is quoted up to the next lone ``"`` (``""`` is one quote inside), and only
    blanks may follow before the next ``,``. :class:`_CellError` (the cell's index) for a quote
    not closed on the line and for text after a closing quote -- a stray quote of a typo, which
    would otherwise run cells together or shift them into the next columns."""
    cells: list[str] = []
    i, n = 0, len(line)
    while True:
        j = i
        while j < n and line[j] in _BLANKS:
            j += 1
        if j < n and line[j] == '"':
            parts, k = [], j + 1
            while True:
                q = line.find('"', k)
                if q < 0:
                    raise _CellError(len(cells), "the quote that opens the cell is not closed on its line; a cell "
                                                 "holds no line break")
                parts.append(line[k:q])
                if line.startswith('"', q + 1):  # "" inside a quoted cell: one quote
                    parts.append('"')
                    k = q + 2
                    continue
                break
            end = line.find(",", q + 1)
            end = n if end < 0 else end
            if line[q + 1:end].strip(_BLANKS):
                quoted = '"' + "".join(parts) + '"'
                raise _CellError(len(cells), f"text {line[q + 1:end]!r} after the quote that closes the cell {quoted}; "
                                             'a quote inside a quoted cell is written twice ("")')
            cells.append("".join(parts))
        else:
            end = line.find(",", i)
            end = n if end < 0 else end
            cells.append(line[i:end])
        if end >= n:
            return cells
        i = end + 1


def _read_file(path: Path, checker: _Checker) -> list[MeasuredRow]:
    header: list[str] | None = None
    rows: list[MeasuredRow] = []
    # the line ends of CSV: \n, \r\n, \r (not the others str.splitlines knows, text in a cell here)
    for line, text in enumerate(io.StringIO(_text(path), newline=""), start=1):
        text = text[:-2] if text.endswith("\r\n") else text.rstrip("\r\n") if text[-1:] in "\r\n" else text
        if text.lstrip().startswith("#"):
            continue  # a comment whatever it holds: a quote in it opens no cell
        try:
            cells = _split_line(text)
        except _CellError as exc:
            name = f" {header[exc.index]!r}" if header is not None and exc.index < len(header) else ""
            raise ConfigError(f"{path}:{line}: column {exc.index + 1}{name}: {exc}") from None
        if all(not c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in cells]
            for i, name in enumerate(header):
                if name not in COLUMNS:
                    raise ConfigError(f"{path}:{line}: column {i + 1} {name!r}: unknown column"
                                      f"{suggest(name, COLUMNS)}; the columns are {', '.join(COLUMNS)}")
                if header.index(name) != i:
                    raise ConfigError(f"{path}:{line}: column {i + 1} {name!r}: given twice")
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                raise ConfigError(f"{path}:{line}: missing column(s) {', '.join(missing)}; the columns are "
                                  f"{', '.join(COLUMNS)}")
            continue
        if len(cells) != len(header):
            raise ConfigError(f"{path}:{line}: {len(cells)} cells, the header has {len(header)} columns")
        named = dict(zip(header, cells))
        try:
            rows.append(_parse_row(named, path, line, checker))
        except _RowError as exc:
            raise ConfigError(f"{path}:{line}: column {header.index(exc.column) + 1} {exc.column!r}: {exc}") from None
    if header is None:
        raise ConfigError(f"{path}: no header line (the columns are {', '.join(COLUMNS)})")
    return rows


def _same_measurement(data: MeasuredData) -> None:
    """:class:`ConfigError` naming both rows where two rows give the same measurement (source,
    table, experiment, metric, kind and conditions; two spellings of the same values are one
    condition) with other numbers -- they contradict each other -- or as the same text, a row
    given twice (fitted twice, it would count twice)."""
    first: dict[tuple, MeasuredRow] = {}
    for row in data.rows:
        ident = (row.source, row.table, row.experiment, row.metric, row.kind,
                 tuple(data.key(c) for c in row.conditions()))
        other = first.setdefault(ident, row)
        if other is row:
            continue
        numbers = [(r.value, r.uncertainty, r.replicates, r.paper_dem_value) for r in (row, other)]
        if numbers[0] != numbers[1]:
            raise ConfigError(f"{row.where}: the same measurement as {other.where} ({row.label}, experiment "
                              f"{row.experiment!r}) with other numbers; give it once (repeats go into the "
                              f"replicates column)")
        if (row.scene, row.overrides, row.unit, row.note) == (other.scene, other.overrides, other.unit, other.note):
            raise ConfigError(f"{row.where}: the row of {other.where} again ({row.label}, experiment "
                              f"{row.experiment!r}); give it once")


def load_measured(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> MeasuredData:
    """Read and check measured-data CSV files (the module docstring gives the format); any
    file, in the repository or not. Raises :class:`ConfigError` naming file, line and column of
    the first malformed row, or the two rows that give the same measurement."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    data = MeasuredData()
    checker = data._checker
    for p in paths:
        path = Path(p).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"measured data file {str(p)!r}: not found")
        data.rows.extend(_read_file(path, checker))
        data.files.append(path)
    _same_measurement(data)
    return data
