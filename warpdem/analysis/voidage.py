"""Loosened soil area by voidage grid binning (003, Sec. "voidage grid binning").

The y-z cross-section of the steady section ``x_range`` is cut into square
cells of width W (= height) and length L = x_max - x_min along travel (003
nomenclature: W, L, V_P). Each particle is assigned to the cell holding its
centroid; the cell voidage is e = 1 - V_P / (W^2 L), V_P the total volume of
the particles whose centroids lie in the cell. A cell is *loosened* when it
holds soil after the pass and its voidage ratio Delta = e_after / e_ref
exceeds ``voidage_ratio_threshold`` (the voidage "rose above the undisturbed
value", 003). The loosened area is (number of loosened cells) * W^2 [m^2],
counted over the cells whose centre lies in the opener's lateral window
``y_range`` (the whole bin without one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, bad_value
from ..params import DIMENSIONLESS
from ._checks import as_before_after, as_range, finite, positive

__all__ = ["LoosenedArea", "loosened_area", "voidage_grid"]


@dataclass(frozen=True)
class LoosenedArea:
    """Result of :func:`loosened_area`.

    Attributes:
        area_m2: loosened cross-section area [m^2].
        y_edges, z_edges: cell edges [m] (z anchored on ``surface_z``, y on ``y_center``).
        voidage_before, voidage_after: cell voidage [-], shape (n_y, n_z); 1 for empty cells.
        undisturbed_voidage: bulk voidage e_0 of the undisturbed bed [-].
        voidage_ratio: Delta = e_after / e_ref per cell [-].
        loosened: boolean mask of loosened cells, shape (n_y, n_z) (over the whole grid;
            ``area_m2`` counts those in ``counted`` only).
        counted: boolean mask of the cell columns whose centre lies in ``y_range``, shape (n_y,).
        clipped: True when a loosened cell lies in the first or last counted column: the
            loosened zone reaches the window's edge, so ``area_m2`` is only the part inside it.
    """

    area_m2: float
    y_edges: np.ndarray
    z_edges: np.ndarray
    voidage_before: np.ndarray
    voidage_after: np.ndarray
    undisturbed_voidage: float
    voidage_ratio: np.ndarray
    loosened: np.ndarray
    counted: np.ndarray
    clipped: bool


def _cell_index(v: np.ndarray, origin: float, width: float) -> np.ndarray:
    """Integer cell index of coordinate ``v`` on a grid with an edge at ``origin``."""
    # Small relative nudge so a centroid sitting exactly on an edge (lattice
    # test beds) lands in the cell above it in every state, consistently.
    return np.floor((v - origin) / width + 1e-9).astype(np.int64)


def voidage_grid(
    positions: np.ndarray,
    radii: np.ndarray,
    iy_range: tuple[int, int],
    iz_range: tuple[int, int],
    y_center: float,
    surface_z: float,
    cell_width: float,
    x_range: tuple[float, float],
    volumes: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Voidage e = 1 - V_P / (W^2 L) [-] and particle volume V_P [m^3] per cell.

    Cells are indexed ``iy`` in ``iy_range`` and ``iz`` in ``iz_range``
    (inclusive), edges at ``y_center + iy W`` and ``surface_z + iz W``.
    Particles are assigned by centroid (003); those outside the grid or
    ``x_range`` are ignored. ``volumes``: each particle's solid volume (m^3),
    default the sphere's of its radius (a multi-sphere body's components share
    its volume: :attr:`warpdem.model.Model.particle_volume`).
    """
    x0, x1 = x_range
    (iy0, iy1), (iz0, iz1) = iy_range, iz_range
    ny, nz = iy1 - iy0 + 1, iz1 - iz0 + 1
    iy = _cell_index(positions[:, 1], y_center, cell_width) - iy0
    iz = _cell_index(positions[:, 2], surface_z, cell_width) - iz0
    ok = (
        (positions[:, 0] >= x0) & (positions[:, 0] < x1)
        & (iy >= 0) & (iy < ny) & (iz >= 0) & (iz < nz)
    )
    vol = (4.0 / 3.0) * np.pi * radii[ok] ** 3 if volumes is None else np.asarray(volumes, dtype=np.float64)[ok]
    vp = np.bincount(iy[ok] * nz + iz[ok], weights=vol, minlength=ny * nz).reshape(ny, nz)
    return 1.0 - vp / (cell_width * cell_width * (x1 - x0)), vp


def loosened_area(
    before_positions: np.ndarray,
    before_radii: np.ndarray | float,
    after_positions: np.ndarray,
    after_radii: np.ndarray | float,
    cell_width: float,
    x_range: tuple[float, float],
    surface_z: float,
    *,
    y_center: float = 0.0,
    voidage_ratio_threshold: float = 1.10,
    undisturbed_voidage: float | None = None,
    y_range: tuple[float, float] | None = None,
    volumes: np.ndarray | None = None,
) -> LoosenedArea:
    """Loosened cross-section area [m^2] by voidage grid binning (003).

    Reference voidage e_ref per cell: the cell's own voidage before the pass
    when it held soil then (so packing heterogeneity, walls and the rough
    original surface cancel exactly for undisturbed soil), else -- cells above
    the original surface, e.g. a ridge -- the bulk undisturbed voidage e_0.
    e_0 (unless given) is the median before-pass voidage of the non-empty cells
    lying wholly below ``surface_z``, leaving out the outermost y columns and
    the bottom row, which straddle the bed boundary. A cell is loosened when it
    holds soil after the pass and e_after > threshold * e_ref; empty cells
    (open furrow, air) are not soil and never count. 003's excerpt gives no
    threshold value; the default 1.10 (voidage up 10 %) sits above the
    per-cell noise of centroid assignment when undisturbed particles shuffle
    by a fraction of a radius across cell edges, and well below the rise of
    tilled soil. Choose ``cell_width`` of several particle diameters (003's
    W); the area is exact when cells align with the loosened zone and
    otherwise errs by up to one cell along its boundary. The grid is anchored
    with a cell edge at ``surface_z`` and at ``y_center``.

    Args:
        before_positions: particle centres before the pass (m), shape (N, 3).
        before_radii: their radii (m), shape (N,) or a scalar.
        after_positions: particle centres after the pass (m), shape (M, 3).
        after_radii: their radii (m), shape (M,) or a scalar.
        cell_width: square cell width W = height (m), > 0.
        x_range: (x_min, x_max) section along travel (m); L = x_max - x_min.
        surface_z: undisturbed surface height (m).
        y_center: tool centreline (m), the grid's anchor.
        voidage_ratio_threshold: Delta above which a cell is loosened, > 0.
        undisturbed_voidage: override for e_0 (dimensionless).
        y_range: (y_min, y_max) lateral window (m): only cells whose centre lies in it are
            counted (an opener's own furrow, not its neighbours'); default every cell.
        volumes: each particle's solid volume (m^3), shape (N,), for the same particles
            before and after the pass (N = M); default each sphere's of its radius. A
            multi-sphere body's components share its union volume
            (:attr:`warpdem.model.Model.particle_volume`): their spheres' volumes would count
            the overlap twice.

    Raises:
        ConfigError (a ValueError): on malformed input (argument named in the message).
    """
    b_pos, b_r, a_pos, a_r = as_before_after(before_positions, before_radii, after_positions, after_radii)
    w = positive("cell_width", cell_width, "m")
    xr = as_range("x_range", x_range)
    zs = finite("surface_z", surface_z, "m")
    yc = finite("y_center", y_center, "m")
    thr = positive("voidage_ratio_threshold", voidage_ratio_threshold, DIMENSIONLESS)

    in_x = [p[(p[:, 0] >= xr[0]) & (p[:, 0] < xr[1])] for p in (b_pos, a_pos)]
    if in_x[0].shape[0] == 0:
        raise bad_value("x_range", x_range, "a range holding a before_positions particle", "m")
    both = np.concatenate(in_x)
    iy_all = _cell_index(both[:, 1], yc, w)
    iz_all = _cell_index(both[:, 2], zs, w)
    iy_rng = (int(iy_all.min()), int(iy_all.max()))
    iz_rng = (int(min(iz_all.min(), -1)), int(max(iz_all.max(), 0)))
    vols = None
    if volumes is not None:
        vols = np.asarray(volumes, dtype=np.float64).reshape(-1)
        if not (vols.shape[0] == b_pos.shape[0] == a_pos.shape[0]):
            raise ConfigError(f"volumes: {vols.shape[0]} values; must be one per particle (m^3), the same "
                              f"particles before ({b_pos.shape[0]}) and after ({a_pos.shape[0]}) the pass")
        bad = np.flatnonzero(~(np.isfinite(vols) & (vols > 0.0)))
        if bad.size:
            raise bad_value(f"volumes[{int(bad[0])}]", float(vols[bad[0]]), "a positive finite volume", "m^3")
    args = (iy_rng, iz_rng, yc, zs, w, xr, vols)
    e_b, vp_b = voidage_grid(b_pos, b_r, *args)
    e_a, vp_a = voidage_grid(a_pos, a_r, *args)

    iz_top = np.arange(iz_rng[0], iz_rng[1] + 1)  # cell iz spans [zs + iz W, zs + (iz+1) W]
    if undisturbed_voidage is None:
        iy_b = _cell_index(in_x[0][:, 1], yc, w) - iy_rng[0]
        iz_b = _cell_index(in_x[0][:, 2], zs, w) - iz_rng[0]
        interior = (vp_b > 0) & (iz_top[None, :] + 1 <= 0)
        interior[[iy_b.min(), iy_b.max()], :] = False
        interior[:, iz_b.min()] = False
        if not np.any(interior):
            interior = (vp_b > 0) & (iz_top[None, :] + 1 <= 0)
        if not np.any(interior):
            raise ConfigError(
                f"no before-pass soil below surface_z={surface_z!r}; cannot set the "
                "undisturbed voidage"
            )
        e0 = float(np.median(e_b[interior]))
    else:
        e0 = finite("undisturbed_voidage", undisturbed_voidage, DIMENSIONLESS)
    positive("undisturbed_voidage", e0, DIMENSIONLESS)

    e_ref = np.where((vp_b > 0) & (e_b > 0.0), e_b, e0)
    ratio = e_a / e_ref
    loose = (vp_a > 0) & (ratio > thr)
    y_edges = yc + w * np.arange(iy_rng[0], iy_rng[1] + 2)
    counted = np.ones(loose.shape[0], dtype=bool)
    clipped = False
    if y_range is not None:
        y0, y1 = as_range("y_range", y_range)
        mid = 0.5 * (y_edges[:-1] + y_edges[1:])
        counted = (mid >= y0) & (mid <= y1)
        cols = np.flatnonzero(counted)
        clipped = bool(cols.size and (np.any(loose[cols[0]]) or np.any(loose[cols[-1]])))
    return LoosenedArea(
        area_m2=float(np.count_nonzero(loose[counted])) * w * w,
        y_edges=y_edges,
        z_edges=zs + w * np.arange(iz_rng[0], iz_rng[1] + 2),
        voidage_before=e_b,
        voidage_after=e_a,
        undisturbed_voidage=e0,
        voidage_ratio=ratio,
        loosened=loose,
        counted=counted,
        clipped=clipped,
    )
