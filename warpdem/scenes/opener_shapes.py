"""Opener shapes as scene files give them: the ``shape`` table of each opener type read into its
opener (:func:`resolve_opener`), and the opener's mesh (:func:`opener_mesh`).

A parametric opener's ``shape`` keys are its fields (:mod:`warpdem.scenes.openers`, each with
its unit in its name, declared with :func:`~warpdem.params.setting`), so :func:`from_dict`
checks a table and names a bad key by its dotted key itself; a ``mesh`` opener's keys are those
of :class:`MeshShapeSpec`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ConfigError
from ..params import DIMENSIONLESS
from .schema import REQUIRED, from_dict, join, setting

if TYPE_CHECKING:
    from .openers import Opener


@dataclass(frozen=True, kw_only=True)
class MeshShapeSpec:
    """An opener from a mesh file: coordinates x ``unit_scale`` (0.001 for mm), rotated by
    ``rotation_deg`` (about fixed x, y, z), translated by ``translation_m``; the tip must then be
    at the origin, travel +x, z up. A relative ``path`` is relative to the scene file."""

    path: str = setting(REQUIRED, doc="STL, OBJ or PLY file of the opener")
    unit_scale: float = setting(1.0, unit=DIMENSIONLESS, low=0.0, low_open=True,
                                doc="metres per unit of the file's coordinates (0.001 for mm)")
    rotation_deg: list[float] = setting([0.0, 0.0, 0.0], unit="deg", low=-360.0, high=360.0, length=3,
                                        doc="rotations about the fixed x, y and z axes, in that order")
    translation_m: list[float] = setting([0.0, 0.0, 0.0], unit="m", low=-100.0, high=100.0, length=3,
                                         doc="translation after the rotation")


OPENER_TYPES = ("hoe", "tine", "core_ploughshare", "sliding_cut", "mesh")
"""The opener types of a scene file: the parametric openers' names, then ``mesh`` (a mesh file),
named here without importing the opener classes (which import trimesh)."""


def _opener_classes() -> dict[str, type]:
    from . import openers as op

    classes = (op.HoeOpener, op.TineOpener, op.CorePloughshareOpener, op.SlidingCutOpener)
    return dict(zip(OPENER_TYPES[:-1], classes, strict=True))


def shape_classes() -> dict[str, type]:
    """Opener type -> the class its ``shape`` table is read into (``mesh``: :class:`MeshShapeSpec`)."""
    return {**_opener_classes(), "mesh": MeshShapeSpec}


def resolve_opener(kind: str, shape: dict, key: str, base_dir: Path | None) -> Opener | MeshShapeSpec:
    """The opener of type ``kind`` from its ``shape`` table (``key``: the table's dotted key),
    checked, defaults filled; a ``mesh`` file's path made absolute (relative to ``base_dir``)."""
    if kind != "mesh":
        return from_dict(_opener_classes()[kind], shape, key)
    spec = from_dict(MeshShapeSpec, shape, key)
    p = Path(spec.path).expanduser()
    if not p.is_absolute():
        p = (base_dir or Path.cwd()) / p
    if not p.is_file():
        raise ConfigError(f"{join(key, 'path')} = {spec.path!r}: file not found ({p})")
    return dataclasses.replace(spec, path=str(p.resolve()))


def opener_mesh(opener: Opener | MeshShapeSpec) -> tuple[np.ndarray, np.ndarray]:
    """Mesh-frame vertices (m, float32) and flat triangle indices of an opener from
    :func:`resolve_opener`."""
    from . import openers as op

    if isinstance(opener, MeshShapeSpec):
        mesh = op.load_opener_mesh(opener.path, scale=opener.unit_scale, translation=opener.translation_m,
                                   rotation_deg=opener.rotation_deg)
    else:
        mesh = opener.mesh()
    return op.mesh_arrays(mesh)


def opener_keys_markdown() -> list[str]:
    """Lines of ``scenes/README.md`` listing the ``shape`` keys and defaults of each opener type."""
    lines = ["Opener `shape` keys and defaults (`warpdem/scenes/openers.py`; lengths m, angles deg):", ""]
    for kind, cls in _opener_classes().items():
        lines.append(f"- `{kind}`: " + ", ".join(f"`{f.name}` ({f.default!r})" for f in dataclasses.fields(cls)))
    mesh = []
    for f in dataclasses.fields(MeshShapeSpec):
        d = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else "required")
        mesh.append(f"`{f.name}` ({d})")
    lines.append("- `mesh`: " + ", ".join(mesh))
    return lines
