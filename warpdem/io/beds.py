"""Particle beds in the files of other DEM codes: readers for a bed loaded into a soil bin
(``[bin] initial_particles``) and writers for ``warpdem export``.

Formats (``BED_FORMATS``; a file's format is taken from its extension, :data:`EXTENSIONS`,
unless stated):

``csv``
    warpdem's particle CSV, SI units. A header row names the columns, in any order:
    ``x_m, y_m, z_m, radius_m`` (required), ``vx_m_per_s, vy_m_per_s, vz_m_per_s`` and
    ``wx_rad_per_s, wy_rad_per_s, wz_rad_per_s`` (optional, all three of a kind or none),
    ``tag`` (integer layer tag), ``material`` (a material name of the scene) and ``id``
    (unique integers; optional). Lines starting with ``#`` are comments. :func:`write_csv`
    writes every float as ``%.17g`` of its float64 value, so that a bed read back is the same
    bit for bit.
``liggghts``
    a LIGGGHTS/LAMMPS text dump (``dump ... custom``): ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF
    ATOMS``, ``ITEM: BOX BOUNDS``, ``ITEM: ATOMS <columns>``. The columns are read from that
    header: ``x y z`` (or unwrapped ``xu yu zu``, or scaled ``xs ys zs``) and ``radius`` (or
    ``diameter``) are required; ``id``, ``type``, ``vx vy vz`` and ``omegax omegay omegaz``
    are read where present, any other column is ignored. A file of several snapshots gives the
    one ``frame`` names (default the last). Lengths are in the scene's
    ``bin.initial_particles_units``; angular velocities in rad/s.
``edem-csv``
    a particle CSV exported from EDEM (one time step). The header row is the first row that
    names a position column; rows above it (``TIME:`` lines and the like) are skipped. A
    column name is matched without case, spaces, underscores and punctuation, after any
    ``Q01 :``-style prefix (the part after the last ``:``) and a trailing unit in parentheses
    are taken off: ``ID`` / ``Particle ID``; ``Position X`` / ``Pos X`` / ``X`` (and Y, Z);
    ``Radius`` / ``Particle Radius`` or ``Diameter`` / ``Particle Diameter``; ``Velocity X``
    / ``Vel X`` / ``VX``; ``Angular Velocity X`` / ``Ang Vel X`` / ``WX`` / ``Omega X``;
    ``Type`` / ``Particle Type`` / ``Prototype`` / ``Particle Name`` / ``Name`` (text, e.g.
    ``New Particle 1``). A unit in parentheses -- ``(m)``, ``(mm)``, ``(m/s)``, ``(mm/s)``,
    ``(rad/s)`` -- converts its column; columns without one are in the scene's units.
``results-h5``
    one frame of an earlier warpdem ``results.h5`` (:mod:`warpdem.io.hdf5`): positions,
    velocities, angular velocities, radii, tags and material names; ``frame`` counts the
    file's frames (default the last).

Every error is a :class:`BedFileError` (a :class:`~warpdem.errors.ConfigError`) that names
the file and, for text files, the line: a missing column, a value that is not a number, a
duplicate id, particles outside the file's own box.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, read_text

__all__ = ["BED_FORMATS", "CSV_COLUMNS", "EXPORT_FORMATS", "EXTENSIONS", "BedFileError", "BedParticles",
           "ParticleFile", "bed_format", "file_sha256", "read_bed_file", "read_exportable", "type_table",
           "type_table_toml", "write_bed", "write_csv", "write_edem_csv", "write_liggghts_data"]

BED_FORMATS = ("csv", "liggghts", "edem-csv", "results-h5")
"""The formats a bed can be loaded from (``bin.initial_particles_format``)."""

EXPORT_FORMATS = ("liggghts", "csv", "edem-csv")
"""The formats ``warpdem export`` writes a bed in (:func:`write_bed`)."""

EXTENSIONS = {".csv": "csv", ".dump": "liggghts", ".lammpstrj": "liggghts", ".liggghts": "liggghts",
              ".h5": "results-h5", ".hdf5": "results-h5"}
"""The format a file's extension stands for when ``bin.initial_particles_format`` is unset (an
EDEM CSV ends in ``.csv`` too: state ``"edem-csv"`` for it)."""

CSV_COLUMNS = ("id", "x_m", "y_m", "z_m", "radius_m", "vx_m_per_s", "vy_m_per_s", "vz_m_per_s",
               "wx_rad_per_s", "wy_rad_per_s", "wz_rad_per_s", "tag", "material")
"""The columns of warpdem's particle CSV, in the order :func:`write_csv` writes them."""

_LENGTH = {"m": 1.0, "mm": 1e-3}


class BedFileError(ConfigError):
    """A bed file that cannot be read as a bed: the message names the file and line."""


@dataclass
class ParticleFile:
    """The particles of a bed file, SI units, in the file's order: centres (m, (n, 3)
    float64), radii (m), velocities (m/s) and angular velocities (rad/s) where the file gives
    them, each particle's ``type`` (text: a LIGGGHTS type number, an EDEM type name), ``tag``
    and ``material`` name where the file gives them, ``ids`` where it gives them, and the line
    of each particle (1-based; None for a results file)."""

    path: Path
    format: str
    positions: np.ndarray
    radii: np.ndarray
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None
    types: list[str] | None = None
    tags: np.ndarray | None = None
    materials: list[str] | None = None
    ids: np.ndarray | None = None
    lines: np.ndarray | None = None

    @property
    def count(self) -> int:
        """Particles in the file."""
        return int(len(self.radii))

    def where(self, k: int) -> str:
        """``"<file>, line <n>"`` of particle ``k`` (``"<file>, particle <k>"`` without lines)."""
        if self.lines is None:
            return f"{self.path}, particle {k}"
        return f"{self.path}, line {int(self.lines[k])}"


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of the file's bytes (a loaded bed's cache key holds it)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def bed_format(path: str | os.PathLike, fmt: str | None = None) -> str:
    """``fmt`` when given (one of :data:`BED_FORMATS`), else the format of the file's extension
    (:data:`EXTENSIONS`); :class:`BedFileError` when neither says."""
    if fmt is not None:
        if fmt not in BED_FORMATS:
            raise BedFileError(f"{path}: format {fmt!r}: must be one of {', '.join(BED_FORMATS)}")
        return fmt
    ext = Path(path).suffix.lower()
    if ext not in EXTENSIONS:
        raise BedFileError(f"{path}: the extension {ext or '(none)'!r} names no bed format (known: "
                           f"{', '.join(sorted(EXTENSIONS))}); set bin.initial_particles_format to one of "
                           f"{', '.join(BED_FORMATS)}")
    return EXTENSIONS[ext]


def read_bed_file(path: str | os.PathLike, fmt: str | None = None, *, units: str = "m",
                  frame: int = -1) -> ParticleFile:
    """The particles of the bed file ``path`` in format ``fmt`` (default: by its extension),
    SI units. ``units`` ("m" or "mm") are the lengths of a LIGGGHTS dump and of EDEM columns
    that state none (csv and results files are SI by their own column names and layout);
    ``frame`` picks a snapshot of a dump or a frame of a results file (negative: from the end)."""
    path = Path(path)
    fmt = bed_format(path, fmt)
    if units not in _LENGTH:
        raise BedFileError(f"{path}: units {units!r}: must be one of {', '.join(_LENGTH)}")
    if fmt in ("csv", "results-h5") and units != "m":
        raise BedFileError(f"{path}: units = {units!r}: a {fmt} bed is in metres (SI) by its own layout; "
                           f"leave bin.initial_particles_units at 'm'")
    if not path.is_file():
        raise BedFileError(f"{path}: bed file not found")
    if fmt == "results-h5":
        return _read_results_frame(path, frame)
    text = read_text(path, BedFileError)
    if fmt == "csv":
        return _read_csv(path, text)
    if fmt == "liggghts":
        return _read_dump(path, text, _LENGTH[units], frame)
    return _read_edem(path, text, _LENGTH[units])


# --------------------------------------------------------------------------------------------
# parsing helpers
# --------------------------------------------------------------------------------------------


def _numbers(path: Path, rows: list[list[str]], lines: Sequence[int], names: Sequence[str]) -> np.ndarray:
    """The text ``rows`` (one per particle, the values of ``names``) as float64, else a
    :class:`BedFileError` naming the line and column of the first value that is no finite number."""
    try:
        out = np.array(rows, dtype=np.float64)
    except ValueError:
        out = None
    if out is not None and np.all(np.isfinite(out)):
        return out.reshape(len(rows), len(names))
    for row, line in zip(rows, lines):
        for v, name in zip(row, names):
            try:
                x = float(v)
            except ValueError:
                raise BedFileError(f"{path}, line {line}: column {name!r} = {v!r}: not a number") from None
            if not math.isfinite(x):
                raise BedFileError(f"{path}, line {line}: column {name!r} = {v!r}: must be finite")
    raise AssertionError("unreachable: a row failed to convert but every value converts")


def _check_ids(path: Path, ids: np.ndarray, lines: np.ndarray) -> None:
    """Refuse an id given twice, naming both lines."""
    order = np.argsort(ids, kind="stable")
    s = ids[order]
    dup = np.flatnonzero(s[1:] == s[:-1])
    if len(dup):
        second = order[dup + 1]
        k = int(second[np.argmin(lines[second])])  # the first repeat in the file
        first = int(lines[order[np.searchsorted(s, ids[k])]])
        raise BedFileError(f"{path}, line {int(lines[k])}: id {int(ids[k])} given again (first on line {first}); "
                           f"{len(dup)} duplicate id(s) in the file: each particle needs its own id")


def _integers(path: Path, values: np.ndarray, lines: np.ndarray, name: str) -> np.ndarray:
    bad = np.flatnonzero(values != np.round(values))
    if len(bad):
        k = int(bad[0])
        raise BedFileError(f"{path}, line {int(lines[k])}: column {name!r} = {float(values[k])!r}: must be a whole "
                           f"number")
    return values.astype(np.int64)


def _check_radii(path: Path, radii: np.ndarray, lines: np.ndarray, name: str) -> None:
    bad = np.flatnonzero(~(radii > 0.0))
    if len(bad):
        k = int(bad[0])
        raise BedFileError(f"{path}, line {int(lines[k])}: column {name!r} = {float(radii[k])!r}: must be > 0 "
                           f"({len(bad)} particle(s) without a positive size)")


# --------------------------------------------------------------------------------------------
# warpdem CSV
# --------------------------------------------------------------------------------------------


def _csv_rows(text: str) -> list[tuple[int, list[str]]]:
    """(line, cells) of each row that is not blank or a ``#`` comment."""
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        out.append((n, [c.strip() for c in next(csv.reader([line]))]))
    return out


def _read_csv(path: Path, text: str) -> ParticleFile:
    rows = _csv_rows(text)
    if not rows:
        raise BedFileError(f"{path}: empty: a header row of columns ({', '.join(CSV_COLUMNS)}) is needed")
    head_line, head = rows[0]
    col = {name: i for i, name in enumerate(head)}
    unknown = [h for h in head if h not in CSV_COLUMNS]
    if unknown:
        raise BedFileError(f"{path}, line {head_line}: unknown column(s) {', '.join(map(repr, unknown))}; a warpdem "
                           f"particle CSV has the columns {', '.join(CSV_COLUMNS)} (an EDEM export: set "
                           f"bin.initial_particles_format = \"edem-csv\")")
    for h in head:
        if head.count(h) > 1:
            raise BedFileError(f"{path}, line {head_line}: column {h!r} named twice")
    missing = [c for c in ("x_m", "y_m", "z_m", "radius_m") if c not in col]
    if missing:
        raise BedFileError(f"{path}, line {head_line}: missing column(s) {', '.join(map(repr, missing))} "
                           f"(required: x_m, y_m, z_m, radius_m; the header names {', '.join(head)})")
    groups = {"velocity": ("vx_m_per_s", "vy_m_per_s", "vz_m_per_s"),
              "angular velocity": ("wx_rad_per_s", "wy_rad_per_s", "wz_rad_per_s")}
    for what, names in groups.items():
        have = [c for c in names if c in col]
        if have and len(have) < 3:
            raise BedFileError(f"{path}, line {head_line}: missing column(s) "
                               f"{', '.join(repr(c) for c in names if c not in col)}: the {what} needs all of "
                               f"{', '.join(names)} or none")
    data = rows[1:]
    for line, cells in data:
        if len(cells) != len(head):
            raise BedFileError(f"{path}, line {line}: {len(cells)} values, the header (line {head_line}) names "
                               f"{len(head)} columns")
    lines = np.array([line for line, _ in data], dtype=np.int64)
    numeric = [c for c in head if c != "material"]
    values = _numbers(path, [[cells[col[c]] for c in numeric] for _, cells in data], lines, numeric)
    v = {c: values[:, i] for i, c in enumerate(numeric)}
    out = ParticleFile(path=path, format="csv", positions=np.stack([v["x_m"], v["y_m"], v["z_m"]], axis=1),
                       radii=v["radius_m"], lines=lines)
    _check_radii(path, out.radii, lines, "radius_m")
    if "vx_m_per_s" in v:
        out.velocities = np.stack([v[c] for c in groups["velocity"]], axis=1)
    if "wx_rad_per_s" in v:
        out.angular_velocities = np.stack([v[c] for c in groups["angular velocity"]], axis=1)
    if "tag" in v:
        out.tags = _integers(path, v["tag"], lines, "tag")
    if "material" in col:
        out.materials = [cells[col["material"]] for _, cells in data]
    if "id" in v:
        out.ids = _integers(path, v["id"], lines, "id")
        _check_ids(path, out.ids, lines)
    return out


# --------------------------------------------------------------------------------------------
# LIGGGHTS / LAMMPS dump
# --------------------------------------------------------------------------------------------

_DUMP_POSITION = (("x", "y", "z"), ("xu", "yu", "zu"), ("xs", "ys", "zs"))


def _read_dump(path: Path, text: str, length: float, frame: int) -> ParticleFile:
    lines = text.splitlines()
    starts = [i for i, s in enumerate(lines) if s.strip().startswith("ITEM: TIMESTEP")]
    if not starts:
        raise BedFileError(f"{path}, line 1: not a LIGGGHTS/LAMMPS dump: no 'ITEM: TIMESTEP' line")
    if not -len(starts) <= frame < len(starts):
        raise BedFileError(f"{path}: snapshot {frame} requested (bin.initial_particles_frame), the file holds "
                           f"{len(starts)}")
    i = starts[frame]
    end = len(lines) if starts[frame] == starts[-1] else starts[starts.index(i) + 1]

    def item(k: int, name: str) -> str:
        if k >= end or not lines[k].strip().startswith(f"ITEM: {name}"):
            got = repr(lines[k].strip()) if k < len(lines) else "the end of the file"
            raise BedFileError(f"{path}, line {k + 1}: expected 'ITEM: {name}', found {got}")
        return lines[k].strip()[len(f"ITEM: {name}"):].strip()

    def value_line(k: int, what: str, count: int) -> list[str]:
        if k >= end:
            raise BedFileError(f"{path}, line {k + 1}: {what} expected, found the end of the snapshot")
        cells = lines[k].split()
        if len(cells) < count:
            raise BedFileError(f"{path}, line {k + 1}: {what}: {count} values expected, found {len(cells)}")
        for c in cells[:count]:
            try:
                float(c)
            except ValueError:
                raise BedFileError(f"{path}, line {k + 1}: {what} = {c!r}: not a number") from None
        return cells

    item(i, "TIMESTEP")
    value_line(i + 1, "the time step", 1)
    item(i + 2, "NUMBER OF ATOMS")
    count_text = value_line(i + 3, "the number of atoms", 1)[0]
    if not count_text.isdigit():
        raise BedFileError(f"{path}, line {i + 4}: the number of atoms = {count_text!r}: must be a whole number")
    n = int(count_text)
    item(i + 4, "BOX BOUNDS")
    box_line = i + 5
    box = np.array([[float(c) for c in value_line(box_line + a, "box bounds lo hi", 2)[:2]] for a in range(3)])
    header = item(i + 8, "ATOMS").split()
    head_line = i + 9
    col = {name: k for k, name in enumerate(header)}
    pos = next((names for names in _DUMP_POSITION if all(c in col for c in names)), None)
    size = "radius" if "radius" in col else "diameter" if "diameter" in col else None
    missing = ([] if pos else ["x", "y", "z"]) + ([] if size else ["radius"])
    if missing:
        raise BedFileError(f"{path}, line {head_line}: ITEM: ATOMS lacks column(s) {', '.join(missing)} "
                           f"(needed: x y z or xu yu zu or xs ys zs, and radius or diameter; the header names "
                           f"{' '.join(header) or 'none'})")
    first = head_line  # 0-based index of the first atom line
    if first + n > end:
        raise BedFileError(f"{path}, line {min(end, len(lines)) + 1}: ITEM: NUMBER OF ATOMS (line {i + 4}) says {n}, "
                           f"the snapshot holds {max(end - first, 0)} atom lines")
    atom_lines = np.arange(first + 1, first + n + 1, dtype=np.int64)
    rows = [lines[k].split() for k in range(first, first + n)]
    for k, cells in enumerate(rows):
        if len(cells) != len(header):
            raise BedFileError(f"{path}, line {int(atom_lines[k])}: {len(cells)} values, ITEM: ATOMS (line "
                               f"{head_line}) names {len(header)} columns")
    wanted = [c for c in (*pos, size, "id", "vx", "vy", "vz", "omegax", "omegay", "omegaz") if c in col]
    values = _numbers(path, [[cells[col[c]] for c in wanted] for cells in rows], atom_lines, wanted)
    v = {c: values[:, k] for k, c in enumerate(wanted)}
    q = np.stack([v[c] for c in pos], axis=1)
    if pos[0] == "xs":
        q = box[:, 0] + q * (box[:, 1] - box[:, 0])
    outside = np.flatnonzero(np.any((q < box[:, 0]) | (q > box[:, 1]), axis=1)) if pos[0] != "xu" else []
    if len(outside):
        k = int(outside[0])
        raise BedFileError(f"{path}, line {int(atom_lines[k])}: {len(outside)} particle(s) outside the box of "
                           f"ITEM: BOX BOUNDS (lines {box_line + 1}-{box_line + 3}: x {box[0, 0]:g}..{box[0, 1]:g}, "
                           f"y {box[1, 0]:g}..{box[1, 1]:g}, z {box[2, 0]:g}..{box[2, 1]:g}), the first at "
                           f"({q[k, 0]:g}, {q[k, 1]:g}, {q[k, 2]:g})")
    r = v[size] * (0.5 if size == "diameter" else 1.0)
    _check_radii(path, r, atom_lines, size)
    out = ParticleFile(path=path, format="liggghts", positions=q * length, radii=r * length, lines=atom_lines)
    if all(c in v for c in ("vx", "vy", "vz")):
        out.velocities = np.stack([v["vx"], v["vy"], v["vz"]], axis=1) * length
    if all(c in v for c in ("omegax", "omegay", "omegaz")):
        out.angular_velocities = np.stack([v["omegax"], v["omegay"], v["omegaz"]], axis=1)
    if "type" in col:
        out.types = [cells[col["type"]] for cells in rows]
    if "id" in v:
        out.ids = _integers(path, v["id"], atom_lines, "id")
        _check_ids(path, out.ids, atom_lines)
    return out


# --------------------------------------------------------------------------------------------
# EDEM CSV
# --------------------------------------------------------------------------------------------

_EDEM_NAMES = {
    "id": ("id", "particleid"),
    "x": ("positionx", "posx", "x"), "y": ("positiony", "posy", "y"), "z": ("positionz", "posz", "z"),
    "radius": ("radius", "particleradius"), "diameter": ("diameter", "particlediameter"),
    "vx": ("velocityx", "velx", "vx"), "vy": ("velocityy", "vely", "vy"), "vz": ("velocityz", "velz", "vz"),
    "wx": ("angularvelocityx", "angvelx", "wx", "omegax"), "wy": ("angularvelocityy", "angvely", "wy", "omegay"),
    "wz": ("angularvelocityz", "angvelz", "wz", "omegaz"),
    "type": ("type", "particletype", "prototype", "particlename", "name"),
}
"""The column names of an EDEM particle CSV, normalised (:func:`_edem_key`), by what they hold."""

_EDEM_UNITS = {"m": 1.0, "mm": 1e-3, "m/s": 1.0, "mm/s": 1e-3, "rad/s": 1.0}


def _edem_key(name: str) -> tuple[str, str | None]:
    """A column name without prefix, unit, case and punctuation, and its unit (None: none)."""
    name = name.rsplit(":", 1)[-1]
    m = re.search(r"\(([^)]*)\)\s*$", name)
    unit = m.group(1).strip().lower() if m else None
    if m:
        name = name[: m.start()]
    return re.sub(r"[^a-z0-9]", "", name.lower()), unit


def _read_edem(path: Path, text: str, length: float) -> ParticleFile:
    rows = _csv_rows(text)
    head_at = None
    for k, (_, cells) in enumerate(rows):
        keys = {_edem_key(c)[0] for c in cells}
        if keys & set(_EDEM_NAMES["x"]) and len(cells) > 1:
            head_at = k
            break
    if head_at is None:
        raise BedFileError(f"{path}: no header row naming a position column (Position X, Pos X or X); see "
                           f"warpdem.io.beds for the EDEM column names accepted")
    head_line, head = rows[head_at]
    col: dict[str, int] = {}
    units: dict[str, str | None] = {}
    for k, name in enumerate(head):
        key, unit = _edem_key(name)
        for what, names in _EDEM_NAMES.items():
            if key in names and what not in col:
                col[what], units[what] = k, unit
    size = "radius" if "radius" in col else "diameter" if "diameter" in col else None
    missing = [c for c in ("x", "y", "z") if c not in col] + ([] if size else ["radius"])
    if missing:
        raise BedFileError(f"{path}, line {head_line}: missing column(s) {', '.join(missing)} (needed: Position X/Y/Z "
                           f"and Radius or Diameter; the header names {', '.join(head)})")
    for what, unit in units.items():
        if unit is not None and what != "type" and what != "id" and unit not in _EDEM_UNITS:
            raise BedFileError(f"{path}, line {head_line}: column {head[col[what]]!r}: unit {unit!r} not known "
                               f"(known: {', '.join(_EDEM_UNITS)})")
    data = rows[head_at + 1:]
    for line, cells in data:
        if len(cells) < len(head):
            raise BedFileError(f"{path}, line {line}: {len(cells)} values, the header (line {head_line}) names "
                               f"{len(head)} columns")
    lines = np.array([line for line, _ in data], dtype=np.int64)
    wanted = [c for c in ("x", "y", "z", size, "id", "vx", "vy", "vz", "wx", "wy", "wz") if c in col]
    values = _numbers(path, [[cells[col[c]] for c in wanted] for _, cells in data], lines,
                      [head[col[c]] for c in wanted])
    v = {}
    for k, c in enumerate(wanted):
        unit = units[c]
        v[c] = values[:, k] * (1.0 if c in ("id", "wx", "wy", "wz") and unit is None
                               else _EDEM_UNITS[unit] if unit is not None else length)
    r = v[size] * (0.5 if size == "diameter" else 1.0)
    _check_radii(path, r, lines, head[col[size]])
    out = ParticleFile(path=path, format="edem-csv", positions=np.stack([v["x"], v["y"], v["z"]], axis=1), radii=r,
                       lines=lines)
    if all(c in v for c in ("vx", "vy", "vz")):
        out.velocities = np.stack([v["vx"], v["vy"], v["vz"]], axis=1)
    if all(c in v for c in ("wx", "wy", "wz")):
        out.angular_velocities = np.stack([v["wx"], v["wy"], v["wz"]], axis=1)
    if "type" in col:
        out.types = [cells[col["type"]] for _, cells in data]
    if "id" in v:
        out.ids = _integers(path, v["id"], lines, head[col["id"]])
        _check_ids(path, out.ids, lines)
    return out


# --------------------------------------------------------------------------------------------
# a frame of results.h5
# --------------------------------------------------------------------------------------------


def _results_materials(h5: Any) -> list[str] | None:
    """The model's material names in index order (``model_json``), None when the file has none."""
    raw = h5.attrs.get("model_json")
    if raw is None:
        return None
    raw = raw.decode() if isinstance(raw, bytes) else str(raw)
    return [m["name"] for m in json.loads(raw).get("materials", [])]


def _read_results_frame(path: Path, frame: int) -> ParticleFile:
    from .hdf5 import _load_frame_filter, require_h5py

    h5py = require_h5py()
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise BedFileError(f"{path}: not a readable HDF5 results file ({exc})") from None
    with h5:
        if "frames/position" not in h5 or "particles/radius" not in h5:
            raise BedFileError(f"{path}: not a warpdem results file (no /frames/position or /particles/radius)")
        _load_frame_filter(h5, path)
        frames = h5["frames/position"].shape[0]
        if not -frames <= frame < frames:
            raise BedFileError(f"{path}: frame {frame} requested (bin.initial_particles_frame), the file holds "
                               f"{frames}")
        fr = h5["frames"]
        out = ParticleFile(path=path, format="results-h5", positions=np.asarray(fr["position"][frame], np.float64),
                           radii=np.asarray(h5["particles/radius"], np.float64),
                           velocities=np.asarray(fr["velocity"][frame], np.float64),
                           angular_velocities=np.asarray(fr["angular_velocity"][frame], np.float64),
                           tags=np.asarray(h5["particles/tag"], np.int64))
        names = _results_materials(h5)
        if names is not None and "particles/material" in h5:
            out.materials = [names[k] for k in np.asarray(h5["particles/material"])]
    return out


# --------------------------------------------------------------------------------------------
# writing (warpdem export)
# --------------------------------------------------------------------------------------------


@dataclass
class BedParticles:
    """The particles ``warpdem export`` writes: centres (m), radii (m), tags, material name and
    particle density (kg/m^3; None: not known) of each, velocities (m/s) and angular velocities
    (rad/s) where known, and the box (m, lower and upper corner) they lie in."""

    positions: np.ndarray
    radii: np.ndarray
    tags: np.ndarray
    materials: list[str]
    densities: np.ndarray | None
    box: tuple[np.ndarray, np.ndarray]
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None
    source: str = ""

    @property
    def count(self) -> int:
        """Particles."""
        return int(len(self.radii))


def type_table(tags: np.ndarray, materials: Sequence[str]) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """Each particle's type (1, 2, ...: one per distinct (tag, material), in sorted order) and
    the (tag, material) of each type."""
    pairs = sorted({(int(t), str(m)) for t, m in zip(tags, materials)})
    index = {p: k + 1 for k, p in enumerate(pairs)}
    return np.array([index[(int(t), str(m))] for t, m in zip(tags, materials)], dtype=np.int64), pairs


def type_table_toml(pairs: Sequence[tuple[int, str]]) -> str:
    """The ``[bin.initial_particles_types]`` table that maps the types of :func:`type_table`
    back to their tags and materials, for a scene file that loads the exported bed."""
    lines = ["[bin.initial_particles_types]"]
    lines += [f'"{k + 1}" = {{ tag = {t}, material = "{m}" }}' for k, (t, m) in enumerate(pairs)]
    return "\n".join(lines) + "\n"


def _g(x: Any) -> str:
    return f"{float(x):.17g}"


def _rows(*columns: np.ndarray) -> list[list[str]]:
    cols = [np.asarray(c, dtype=np.float64).reshape(len(c), -1) for c in columns]
    block = np.concatenate(cols, axis=1)
    return [[_g(x) for x in row] for row in block.tolist()]


def write_csv(path: str | os.PathLike, bed: BedParticles) -> Path:
    """Write warpdem's particle CSV (:data:`CSV_COLUMNS`; velocity columns only where known), every
    float as ``%.17g``: read back, the particles are the same bit for bit."""
    path = Path(path)
    vel = bed.velocities is not None and bed.angular_velocities is not None
    head = ["id", "x_m", "y_m", "z_m", "radius_m"] + (list(CSV_COLUMNS[5:11]) if vel else []) + ["tag", "material"]
    cols = [bed.positions, bed.radii] + ([bed.velocities, bed.angular_velocities] if vel else [])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for k, (row, tag, mat) in enumerate(zip(_rows(*cols), bed.tags, bed.materials)):
        w.writerow([k + 1, *row, int(tag), mat])
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def write_edem_csv(path: str | os.PathLike, bed: BedParticles) -> Path:
    """An EDEM-style particle CSV: ``ID, Position X (m), Position Y (m), Position Z (m),
    Velocity X (m/s), ..., Angular Velocity X (rad/s), ..., Radius (m), Type``, the type being
    the number of :func:`type_table` (the export prints the table that maps it back)."""
    path = Path(path)
    types, _ = type_table(bed.tags, bed.materials)
    vel = bed.velocities is not None and bed.angular_velocities is not None
    head = ["ID", "Position X (m)", "Position Y (m)", "Position Z (m)"]
    if vel:
        head += [f"Velocity {a} (m/s)" for a in "XYZ"] + [f"Angular Velocity {a} (rad/s)" for a in "XYZ"]
    head += ["Radius (m)", "Type"]
    cols = [bed.positions] + ([bed.velocities, bed.angular_velocities] if vel else []) + [bed.radii]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for k, (row, t) in enumerate(zip(_rows(*cols), types)):
        w.writerow([k + 1, *row, int(t)])
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def write_liggghts_data(path: str | os.PathLike, bed: BedParticles) -> Path:
    """A LIGGGHTS ``read_data`` file for ``atom_style sphere``: the header (atoms, atom types,
    box), ``Atoms # sphere`` lines ``id type diameter density x y z`` and, where velocities are
    known, ``Velocities`` lines ``id vx vy vz wx wy wz`` (SI units: ``units si``). The types
    are those of :func:`type_table`, named in the header's comments."""
    path = Path(path)
    if bed.densities is None:
        raise ConfigError(f"{bed.source or path}: the particles' densities are not known here (a bed file holds "
                          f"material names only): give --density KG_PER_M3, or export the scene file or a run "
                          f"folder instead")
    types, pairs = type_table(bed.tags, bed.materials)
    lo, hi = bed.box
    out = [f"LIGGGHTS data file written by warpdem from {bed.source or 'a bed'} (atom_style sphere, units si)", ""]
    out += [f"{bed.count} atoms", f"{len(pairs)} atom types", ""]
    out += [f"{_g(lo[a])} {_g(hi[a])} {ax}lo {ax}hi" for a, ax in enumerate("xyz")]
    out += [""] + [f"# type {k + 1}: warpdem tag {t}, material {m}" for k, (t, m) in enumerate(pairs)]
    out += ["", "Atoms # sphere", ""]
    for k, row in enumerate(_rows(2.0 * np.asarray(bed.radii, np.float64), bed.densities, bed.positions)):
        out.append(f"{k + 1} {int(types[k])} " + " ".join(row))
    if bed.velocities is not None and bed.angular_velocities is not None:
        out += ["", "Velocities", ""]
        for k, row in enumerate(_rows(bed.velocities, bed.angular_velocities)):
            out.append(f"{k + 1} " + " ".join(row))
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


_WRITERS = {"liggghts": write_liggghts_data, "csv": write_csv, "edem-csv": write_edem_csv}
SUFFIXES = {"liggghts": ".data", "csv": ".csv", "edem-csv": "-edem.csv"}
"""The file name ending :func:`write_bed` gives each format by default."""


def write_bed(path: str | os.PathLike, bed: BedParticles, to: str) -> Path:
    """Write ``bed`` at ``path`` in the format ``to`` (one of :data:`EXPORT_FORMATS`)."""
    if to not in _WRITERS:
        raise ConfigError(f"--to {to!r}: must be one of {', '.join(EXPORT_FORMATS)}")
    return _WRITERS[to](path, bed)


def _bin_box(config: dict, top: float) -> tuple[np.ndarray, np.ndarray]:
    """The box of a scene's bin (m, at its ``scale``), reaching at least to ``top`` (m)."""
    b, s = config["bin"], float(config.get("scale", 1.0))
    return (np.zeros(3), np.array([b["length_m"] * s, b["width_m"] * s, max(b["height_m"], top)]))


def read_exportable(source: str | os.PathLike, frame: int = 0, density: float | None = None,
                    cache_dir: str | os.PathLike | None = None) -> BedParticles:
    """The particles of ``source``: a settled bed's ``.npz`` (the bed cache), a run folder or its
    ``results.h5`` (frame ``frame``, default 0: the bed the pass started from; negative: from
    the end), or a scene file (its bed, from the cache or settled now). ``density`` (kg/m^3)
    gives every particle that density where the source holds none (a bed file)."""
    from ..scenes.soil_bin import SettledBed  # the scenes import this module

    src = Path(source)
    if src.is_dir():
        src = src / "results.h5"
    if not src.exists():
        raise ConfigError(f"{source}: not found (a bed .npz, a run folder, its results.h5 or a scene .toml)")
    if src.suffix == ".npz":
        bed = SettledBed.load(src)
        q, r = bed.positions, bed.radii
        mats = [bed.material_names[k] for k in bed.material_index]
        dens = None if density is None else np.full(bed.count, float(density))
        top = float(np.max(q[:, 2] + r)) if bed.count else 0.0
        lo = np.minimum(np.min(q - r[:, None], axis=0), 0.0) if bed.count else np.zeros(3)
        hi = np.max(q + r[:, None], axis=0) if bed.count else np.zeros(3)
        hi[2] = max(hi[2], top)
        return BedParticles(q, r, bed.tags, mats, dens, (lo, hi), source=str(src))
    if src.suffix in (".h5", ".hdf5"):
        f = _read_results_frame(src, frame)
        from .hdf5 import require_h5py

        with require_h5py().File(src, "r") as h5:
            config = json.loads(_text(h5.attrs["config_json"])) if "config_json" in h5.attrs else None
            model = json.loads(_text(h5.attrs["model_json"])) if "model_json" in h5.attrs else {}
            mat_index = np.asarray(h5["particles/material"]) if "particles/material" in h5 else None
        dens = None
        if mat_index is not None and model.get("materials"):
            dens = np.array([model["materials"][k]["density_kg_per_m3"] for k in mat_index], dtype=np.float64)
        elif density is not None:
            dens = np.full(f.count, float(density))
        top = float(np.max(f.positions[:, 2] + f.radii)) if f.count else 0.0
        box = _bin_box(config, top) if config and "bin" in config else (
            np.min(f.positions - f.radii[:, None], axis=0), np.max(f.positions + f.radii[:, None], axis=0))
        mats = f.materials or ["soil"] * f.count
        return BedParticles(f.positions.astype(np.float32), f.radii.astype(np.float32), f.tags, mats, dens, box,
                            f.velocities.astype(np.float32), f.angular_velocities.astype(np.float32),
                            source=f"{src} frame {frame}")
    if src.suffix == ".toml":
        from ..scenes.experiment import load_scene

        exp = load_scene(src)
        bed = exp.soil_bin.generate("cpu", cache_dir=cache_dir, log=lambda m: print(m, flush=True))
        mats = [bed.material_names[k] for k in bed.material_index]
        dens = np.array([exp.soil_bin.materials[m].density for m in mats], dtype=np.float64)
        top = float(np.max(bed.positions[:, 2] + bed.radii)) if bed.count else 0.0
        return BedParticles(bed.positions, bed.radii, bed.tags, mats, dens, _bin_box(exp.config, top),
                            getattr(bed, "velocities", None), getattr(bed, "angular_velocities", None),
                            source=str(src))
    raise ConfigError(f"{source}: not a bed .npz, a run folder, a results.h5 or a scene .toml")


def _text(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)
