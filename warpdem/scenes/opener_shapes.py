"""Opener shapes as scene files give them: the ``shape`` table of each opener type, validated
and completed (:func:`resolve_shape`), and the opener's mesh (:func:`opener_mesh`).

The opener classes live in :mod:`warpdem.scenes.openers`, which imports trimesh; this module
imports it only when a mesh is built, so that reading a scene file needs no trimesh.
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .schema import REQUIRED, convert, from_dict, join, setting, to_dict


@dataclass(frozen=True, kw_only=True)
class MeshShapeSpec:
    """An opener from a mesh file: coordinates x ``unit_scale`` (0.001 for mm), rotated by
    ``rotation_deg`` (about fixed x, y, z), translated by ``translation_m``; the tip must then be
    at the origin, travel +x, z up. A relative ``path`` is relative to the scene file."""

    path: str = setting(REQUIRED)
    unit_scale: float = setting(1.0, low=0.0, low_open=True)
    rotation_deg: list[float] = setting([0.0, 0.0, 0.0], unit="deg", length=3)
    translation_m: list[float] = setting([0.0, 0.0, 0.0], unit="m", length=3)


def _opener_classes() -> dict[str, type]:
    from . import openers as op

    return {"hoe": op.HoeOpener, "tine": op.TineOpener, "core_ploughshare": op.CorePloughshareOpener,
            "sliding_cut": op.SlidingCutOpener}


def _shape_keys(cls: type) -> dict[str, tuple[str, type]]:
    """Config key -> (class field, type): float lengths get ``_m``, ``*_deg`` stay."""
    out = {}
    for f in dataclasses.fields(cls):
        tp = {"float": float, "bool": bool, "int": int}[str(f.type)]
        name = f.name + "_m" if tp is float and not f.name.endswith("_deg") else f.name
        out[name] = (f.name, tp)
    return out


def resolve_shape(kind: str, shape: dict, key: str, base_dir: Path | None) -> dict:
    """Validated, complete shape table of opener ``kind`` (defaults filled, mesh path absolute)."""
    if kind == "mesh":
        spec = from_dict(MeshShapeSpec, shape, key)
        p = Path(spec.path).expanduser()
        if not p.is_absolute():
            p = (base_dir or Path.cwd()) / p
        if not p.is_file():
            raise ConfigError(f"{join(key, 'path')} = {spec.path!r}: file not found ({p})")
        return {**to_dict(spec), "path": str(p.resolve())}
    cls = _opener_classes()[kind]
    keys = _shape_keys(cls)
    for k in shape:
        if k not in keys:
            raise ConfigError(f"{join(key, k)}: unknown key for a {kind} opener; allowed: {', '.join(keys)}")
    out = {}
    for k, (fname, tp) in keys.items():
        default = next(f.default for f in dataclasses.fields(cls) if f.name == fname)
        out[k] = convert(shape[k], tp, join(key, k), "m" if k.endswith("_m") else "") if k in shape else default
    try:
        cls(**{keys[k][0]: v for k, v in out.items()})
    except ConfigError as exc:  # "<opener>: <field> = <value> <unit>, must be ..." -> name the dotted key
        m = re.match(r"^[^:]+: (\w+) = (.*)$", str(exc))
        names = {fname: k for k, (fname, _) in keys.items()}
        if m and m.group(1) in names:
            raise ConfigError(f"{join(key, names[m.group(1)])} = {m.group(2)}") from None
        raise ConfigError(f"{key}: {exc}") from None
    return out


def opener_mesh(kind: str, shape: dict) -> tuple[np.ndarray, np.ndarray]:
    """Mesh-frame vertices (m, float32) and flat triangle indices of a resolved shape."""
    from . import openers as op

    if kind == "mesh":
        mesh = op.load_opener_mesh(shape["path"], scale=shape["unit_scale"], translation=shape["translation_m"],
                                   rotation_deg=shape["rotation_deg"])
    else:
        cls = _opener_classes()[kind]
        keys = _shape_keys(cls)
        mesh = cls(**{keys[k][0]: v for k, v in shape.items()}).mesh()
    return op.mesh_arrays(mesh)


def opener_keys_markdown() -> list[str]:
    """Lines of ``scenes/README.md`` listing the ``shape`` keys and defaults of each opener type."""
    lines = ["Opener `shape` keys and defaults (`warpdem/scenes/openers.py`; lengths m, angles deg):", ""]
    for kind, cls in _opener_classes().items():
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        lines.append(f"- `{kind}`: " + ", ".join(f"`{k}` ({defaults[f]!r})" for k, (f, _) in _shape_keys(cls).items()))
    mesh = []
    for f in dataclasses.fields(MeshShapeSpec):
        d = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else "required")
        mesh.append(f"`{f.name}` ({d})")
    lines.append("- `mesh`: " + ", ".join(mesh))
    return lines
