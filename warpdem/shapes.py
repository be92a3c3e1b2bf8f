"""Rigid multi-sphere particle templates (clumps) and their mass properties.

Seed 000 models soil as four particle shapes, single and dual spheres. A template is a set of
component spheres (offsets and radii, m); mass, centre of mass and inertia tensor are those of
the *union* of the spheres (overlaps counted once), integrated numerically (scrambled Sobol
points; a single sphere is exact).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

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


def contact_inverse_masses(props: MassProperties, radii: np.ndarray) -> tuple[float, float]:
    """The largest inverse effective masses (1/kg) that a contact on a rigid body's component
    spheres (``radii``, m; ``props`` the body's mass properties) meets: ``(normal, tangential)``.

    A force along a unit vector d at p (m, from the centre of mass) accelerates p along d by
    1/m + (p x d)^T I^-1 (p x d) per newton. A component's normal force acts along the contact
    normal n through the component's centre c, so its lever is c x n; its tangential force acts
    at the contact point p = c + R n along any t perpendicular to n. ``normal`` is the largest
    of 1/m + (c x n)^T I^-1 (c x n), ``tangential`` of 1/m + (p x t)^T I^-1 (p x t), over the
    components and every n and t, buried directions too (a bound). A lone sphere gives 1/m and
    1/m + R^2/I = 3.5/m; the lever arm of a component off the centre of mass reaches |c| + R.
    Both scale as 1/m at a fixed shape: the shape's factors are computed once (scaled to the
    largest radius, rounded to 12 digits) and cached."""
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    scale = float(r.max())
    unit_inverse_inertia = props.mass * scale * scale / np.asarray(props.principal_moments, dtype=np.float64)
    key = (tuple(np.round(np.asarray(props.principal_offsets, dtype=np.float64) / scale, 12).ravel()),
           tuple(np.round(r / scale, 12)), tuple(np.round(unit_inverse_inertia, 12)))
    normal, tangential = _unit_contact_inverse_masses(*key)
    return normal / props.mass, tangential / props.mass


def _skew(p: np.ndarray) -> np.ndarray:
    """The cross-product matrices [p]x (p x t = [p]x t) of vectors p (..., 3)."""
    z = np.zeros(p.shape[:-1])
    return np.stack([np.stack([z, -p[..., 2], p[..., 1]], -1), np.stack([p[..., 2], z, -p[..., 0]], -1),
                     np.stack([-p[..., 1], p[..., 0], z], -1)], -2)


def _tangential_lever_factor(centre: np.ndarray, radius: float, inverse_inertia: np.ndarray,
                             normal: np.ndarray) -> np.ndarray:
    """The largest, over unit t perpendicular to n, of (p x t)^T diag(inverse_inertia) (p x t),
    p = centre + radius n, for unit normals n (..., 3): the form's larger eigenvalue on the
    tangent plane."""
    p = centre + radius * normal
    s = _skew(p)
    q = np.einsum("...ji,j,...jk->...ik", s, inverse_inertia, s)  # [p]x^T I^-1 [p]x
    helper = np.where(np.abs(normal[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(normal, e1)
    a = np.einsum("...i,...ij,...j->...", e1, q, e1)
    b = np.einsum("...i,...ij,...j->...", e1, q, e2)
    c = np.einsum("...i,...ij,...j->...", e2, q, e2)
    return 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)


@lru_cache(maxsize=256)
def _unit_contact_inverse_masses(offsets: tuple, radii: tuple, inverse_inertia: tuple) -> tuple[float, float]:
    """:func:`contact_inverse_masses` times the mass, for offsets and radii in units of the
    largest radius and inverse principal moments in units of 1/(m R_max^2): the normal factor
    from the largest eigenvalue of [c]x^T I^-1 [c]x, the tangential one by a search over the
    normals (a Fibonacci sphere of 4096, then the best three refined by Nelder-Mead)."""
    from scipy.optimize import minimize

    c_all = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(inverse_inertia, dtype=np.float64)
    k = np.arange(4096) + 0.5
    polar, azimuth = np.arccos(1.0 - 2.0 * k / len(k)), math.pi * (1.0 + math.sqrt(5.0)) * k

    def unit(polar, azimuth):
        return np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], -1)

    normal = tangential = 0.0
    for c, rad in zip(c_all, radii):
        s = _skew(c)
        normal = max(normal, float(np.linalg.eigvalsh(s.T @ np.diag(d) @ s).max()))
        values = _tangential_lever_factor(c, rad, d, unit(polar, azimuth))
        tangential = max(tangential, float(values.max()))
        for i in np.argsort(values)[-3:]:
            res = minimize(lambda x, c=c, rad=rad: -float(_tangential_lever_factor(c, rad, d, unit(x[0], x[1]))),
                           [polar[i], azimuth[i]], method="Nelder-Mead",
                           options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 2000})
            tangential = max(tangential, -float(res.fun))
    return 1.0 + normal, 1.0 + tangential


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(m).as_quat()


@dataclass(frozen=True)
class DualSphereTemplate(MultiSphereTemplate):
    """Two equal spheres on the template's x axis, centres at -/+ ``distance/2``: the dual sphere
    of seed 000's soil. Its mass properties are the closed form of the union (two spheres less
    their lens), exact: :func:`dual_sphere_mass_properties`. Made by :func:`dual_sphere`."""

    def __post_init__(self) -> None:
        super().__post_init__()
        off, r = self.offsets, self.radii
        if len(r) != 2 or r[0] != r[1] or np.any(off[:, 1:] != 0.0) or off[0, 0] != -off[1, 0] or off[1, 0] <= 0.0:
            raise ConfigError(f"dual-sphere template '{self.name}': needs two equal spheres at (-h, 0, 0) and "
                              f"(h, 0, 0), h > 0 (make it with dual_sphere())")
        if 2.0 * off[1, 0] > 2.0 * r[0]:
            raise ConfigError(f"dual-sphere template '{self.name}': centre distance {2.0 * off[1, 0]:g} m exceeds "
                              f"the diameter {2.0 * r[0]:g} m (the spheres must touch or overlap)")

    def mass_properties(self, density: float) -> MassProperties:
        """The closed form of :func:`dual_sphere_mass_properties` at ``density`` (kg/m^3)."""
        return dual_sphere_mass_properties(float(self.radii[0]), float(2.0 * self.offsets[1, 0]), density)


def dual_sphere(diameter_m: float, center_distance_ratio: float, name: str = "dual_sphere") -> DualSphereTemplate:
    """Two spheres of ``diameter_m`` (m) whose centres lie ``center_distance_ratio`` x the
    diameter apart (in (0, 1]: 1 = touching) along the template's x axis, about their centre."""
    check_positive(f"dual sphere '{name}': diameter", diameter_m, "m")
    if not 0.0 < center_distance_ratio <= 1.0:
        raise ConfigError(f"dual sphere '{name}': center_distance_ratio = {center_distance_ratio!r}: must be in (0, 1]")
    h = 0.5 * center_distance_ratio * diameter_m
    return DualSphereTemplate(name, [(-h, 0.0, 0.0), (h, 0.0, 0.0)], [0.5 * diameter_m] * 2)


def dual_sphere_mass_properties(radius: float, distance: float, density: float) -> MassProperties:
    """Exact mass properties of the union of two spheres of ``radius`` (m) centred at
    (-/+ ``distance``/2, 0, 0) (m), ``distance`` <= 2 ``radius``, at ``density`` (kg/m^3).

    By symmetry each half x >= 0 is the sphere about (h, 0, 0), h = distance/2, cut at x = 0:
    with u = x - h running over [-h, r] and the cross-section radius^2 s(u) = r^2 - u^2,
    volume = pi int s du, axial moment = rho pi/2 int s^2 du, transverse moment about the
    centre = rho pi int (s^2/4 + (u + h)^2 s) du -- polynomials in u, integrated exactly."""
    r, h = float(radius), 0.5 * float(distance)

    def between(f) -> float:
        return f(r) - f(-h)

    vol = 2.0 * math.pi * between(lambda u: r * r * u - u**3 / 3.0)
    s2 = between(lambda u: r**4 * u - 2.0 * r * r * u**3 / 3.0 + u**5 / 5.0)  # int s^2 du
    # int (u + h)^2 s du, expanded
    x2s = between(lambda u: r * r * u**3 / 3.0 - u**5 / 5.0 + h * r * r * u * u - 0.5 * h * u**4
                  + h * h * r * r * u - h * h * u**3 / 3.0)
    axial = 2.0 * density * 0.5 * math.pi * s2
    transverse = 2.0 * density * math.pi * (0.25 * s2 + x2s)
    moments = np.array([axial, transverse, transverse])
    offsets = np.array([(-h, 0.0, 0.0), (h, 0.0, 0.0)])
    return MassProperties(vol, density * vol, np.zeros(3), np.diag(moments), moments, np.eye(3), offsets)
