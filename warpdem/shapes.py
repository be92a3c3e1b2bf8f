"""Rigid multi-sphere particle templates (clumps) and their mass properties.

Seed 000 models soil as four particle shapes, single and dual spheres. A template is a set of
component spheres (offsets and radii, m); mass, centre of mass and inertia tensor are those of
the *union* of the spheres (overlaps counted once), integrated numerically (scrambled Sobol
points; a single sphere is exact).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, check_positive


@dataclass(frozen=True)
class MassProperties:
    """Of a template at a density: mass (kg), centre of mass (m, template frame), principal
    moments of inertia (kg m^2, ascending), principal axes (columns, template frame, right-handed)
    and the component offsets in the principal frame about the centre of mass (m)."""

    volume: float
    mass: float
    center_of_mass: np.ndarray
    inertia_tensor: np.ndarray
    principal_moments: np.ndarray
    principal_axes: np.ndarray
    principal_offsets: np.ndarray


@dataclass(frozen=True)
class MultiSphereTemplate:
    """Component spheres of a rigid particle: ``offsets`` (k, 3) in m, ``radii`` (k,) in m."""

    name: str
    offsets: np.ndarray
    radii: np.ndarray
    samples: int = field(default=2**20, repr=False)

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        key = f"multi-sphere template '{self.name}'"
        if len(r) == 0:
            raise ConfigError(f"{key}: has no spheres: give at least one offset and radius")
        if len(r) != len(off):
            raise ConfigError(f"{key}: {len(off)} offsets but {len(r)} radii")
        check_positive(f"{key}: radius", r, "m")
        if not np.all(np.isfinite(off)):
            raise ConfigError(f"{key}: offsets must be finite")
        object.__setattr__(self, "offsets", off)
        object.__setattr__(self, "radii", r)

    def mass_properties(self, density: float) -> MassProperties:
        """Mass properties of the union of the spheres at ``density`` (kg/m^3)."""
        off, r = self.offsets, self.radii
        if len(r) == 1:
            vol = 4.0 / 3.0 * math.pi * r[0] ** 3
            com = off[0].copy()
            tensor = np.eye(3) * 0.4 * density * vol * r[0] ** 2
        else:
            from scipy.stats import qmc

            lo, hi = (off - r[:, None]).min(0), (off + r[:, None]).max(0)
            pts = lo + (hi - lo) * qmc.Sobol(3, scramble=True, seed=12345).random(self.samples)
            inside = np.zeros(len(pts), dtype=bool)
            for c, rad in zip(off, r):
                inside |= ((pts - c) ** 2).sum(1) <= rad * rad
            box = float(np.prod(hi - lo))
            p = pts[inside]
            vol = box * inside.mean()
            com = p.mean(0)
            d = p - com
            cov = d.T @ d / len(pts) * box  # integral of d d^T over the union
            tensor = density * (np.trace(cov) * np.eye(3) - cov)
        mass = density * vol
        moments, axes = np.linalg.eigh(tensor)
        if np.linalg.det(axes) < 0:
            axes[:, 2] *= -1.0
        return MassProperties(vol, mass, com, tensor, moments, axes, (off - com) @ axes)


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(m).as_quat()
