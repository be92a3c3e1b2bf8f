"""Sphere insertion on a jittered lattice: non-overlapping centres at a cost linear in the count.

The box is cut into a simple cubic lattice of cells, each at least one largest diameter wide
(stretched per axis so the cells tile the box's x-y extent exactly). Each sphere gets its own
cell, drawn at random, and its centre is jittered uniformly inside the cell by up to
``(cell - d)/2`` per axis, so the sphere stays inside its cell: two spheres in different cells
cannot overlap, by construction, and no pair test is needed. Cells that an obstacle sphere
reaches into are skipped. The cells are as large as the box allows while there are enough of
them, so the spheres fill the box at the solids fraction it was sized for (the column of
:meth:`~warpdem.scenes.soil_bin.SoilBin._fill` at ``settle.insertion_packing``); when the box has
fewer free cells than spheres, it grows in +z by whole layers of cells.

Cost: a few passes of vectorised numpy over the spheres, plus one over the obstacles that reach
above the box's floor (``benchmarks/bench_insertion.py`` measures it against the random
sequential insertion of :func:`~warpdem.scenes.soil_bin.insert_spheres`).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import ConfigError, check_range

__all__ = ["insert_spheres_on_lattice"]

_GAP = 1e-6
"""Relative clearance (of the cell size) kept between a sphere and its cell's faces, so that
rounding never lets two spheres of neighbouring cells touch."""


def _cells_per_axis(extent: np.ndarray, size: float) -> np.ndarray:
    return np.floor(extent / size).astype(np.int64)


def _cell_size(extent: np.ndarray, n: int, smallest: float) -> float:
    """The largest cell size (m), at least ``smallest``, for which the box of ``extent`` (m)
    holds at least ``n`` whole cells; ``smallest`` when even those are too few."""
    if int(np.prod(_cells_per_axis(extent, smallest))) < n:
        return smallest
    lo, hi = smallest, float(extent.min())
    if int(np.prod(_cells_per_axis(extent, hi))) >= n:
        return hi
    for _ in range(60):  # bisection on a monotone step function; 60 halvings reach rounding
        mid = 0.5 * (lo + hi)
        if int(np.prod(_cells_per_axis(extent, mid))) >= n:
            lo = mid
        else:
            hi = mid
    return lo


def _blocked_cells(centres: np.ndarray, radii: np.ndarray, lo: np.ndarray, cell: np.ndarray, nx: int,
                   ny: int) -> np.ndarray:
    """Flat indices ``(iz * ny + iy) * nx + ix`` of the cells (size ``cell`` m, grid from ``lo``
    m, ``iz >= 0``) that spheres at ``centres`` (m) of ``radii`` (m) reach into."""
    if len(radii) == 0:
        return np.zeros(0, dtype=np.int64)
    first = np.floor((centres - radii[:, None] - lo) / cell).astype(np.int64)
    last = np.floor((centres + radii[:, None] - lo) / cell).astype(np.int64)
    top = np.array([nx - 1, ny - 1, np.iinfo(np.int32).max])
    first = np.clip(first, 0, top)
    last = np.clip(last, -1, top)
    span = np.maximum(last - first + 1, 0)  # cells per axis each obstacle covers
    count = span.prod(axis=1)
    owner = np.repeat(np.arange(len(radii)), count)
    local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    sx, sy = span[owner, 0], span[owner, 1]
    idx = first[owner] + np.stack([local % sx, (local // sx) % sy, local // (sx * sy)], axis=1)
    # exact sphere-box test: distance from the obstacle's centre to the cell
    c = lo + (idx + 0.5) * cell
    gap = np.maximum(np.abs(centres[owner] - c) - 0.5 * cell, 0.0)
    hit = np.einsum("ij,ij->i", gap, gap) < radii[owner] ** 2
    idx = idx[hit]
    return np.unique((idx[:, 2] * ny + idx[:, 1]) * nx + idx[:, 0])


def insert_spheres_on_lattice(
    radii: np.ndarray,
    lower: Sequence[float],
    upper: Sequence[float],
    rng: np.random.Generator,
    obstacles: tuple[np.ndarray, np.ndarray] | None = None,
    max_rounds: int = 300,
    grow_z: bool = True,
) -> np.ndarray:
    """Non-overlapping centres (m), shape ``(n, 3)``, for spheres of ``radii`` (m) in the box
    [``lower``, ``upper``] (m): each sphere wholly inside it in x and y and above ``lower`` in z,
    clear of the ``obstacles`` (centres (m), radii (m)), one sphere per cell of a jittered
    simple cubic lattice (see the module docs). When the box has fewer free cells than spheres,
    it grows in +z by whole layers of cells (``grow_z``; else :class:`ConfigError`).
    ``max_rounds`` is accepted for the signature of
    :func:`~warpdem.scenes.soil_bin.insert_spheres` and unused: the lattice places every sphere
    in one pass. Deterministic for a given ``rng`` state."""
    del max_rounds
    radii = np.asarray(radii, dtype=np.float64).ravel()
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    for name, v in (("lower", lo), ("upper", hi)):
        if v.shape != (3,):
            raise ConfigError(f"insertion box {name} = {v.tolist()!r} m: must be 3 coordinates (x, y, z)")
        for a in range(3):
            check_range(f"insertion box {name}[{a}]", v[a], unit="m")
    n = radii.size
    if n == 0:
        return np.zeros((0, 3))
    bad = ~(np.isfinite(radii) & (radii > 0.0))
    if bad.any():
        i = int(np.argmax(bad))
        check_range(f"radii[{i}]", radii[i], low=0.0, low_inclusive=False, unit="m")
    d_max = 2.0 * float(radii.max())
    extent = hi - lo
    for a, axis in enumerate("xyz"):
        check_range(f"insertion box {axis} extent (upper - lower), largest diameter {d_max:g} m", extent[a],
                    low=d_max, unit="m")

    size = _cell_size(extent, n, d_max * (1.0 + 4.0 * _GAP))
    nx, ny, nz = (max(1, int(k)) for k in _cells_per_axis(extent, size))
    cell = extent / np.array([nx, ny, nz])  # the cells tile the box exactly
    per_layer = nx * ny

    blocked = np.zeros(0, dtype=np.int64)
    if obstacles is not None and len(obstacles[0]):
        oq = np.asarray(obstacles[0], dtype=np.float64).reshape(-1, 3)
        orad = np.asarray(obstacles[1], dtype=np.float64).ravel()
        near = oq[:, 2] + orad > lo[2]  # only those reaching above the floor can touch a cell
        blocked = _blocked_cells(oq[near], orad[near], lo, cell, nx, ny)
    # layers needed: the first whose cells, less the blocked ones, hold every sphere
    blocked_per_layer = np.bincount(blocked // per_layer) if blocked.size else np.zeros(0, dtype=np.int64)
    layers = nz
    short = n - (layers * per_layer - int(blocked_per_layer[:layers].sum()))
    if short > 0:
        if not grow_z:
            raise ConfigError(f"could not insert {short} of {n} particles without overlap in the insertion box "
                              f"{extent.tolist()} m (a lattice of {nx} x {ny} x {nz} cells of {size:g} m); "
                              f"lower settle.insertion_packing")
        free_per_layer = per_layer - np.pad(blocked_per_layer, (0, max(0, nz - blocked_per_layer.size)))
        free_cum = np.cumsum(free_per_layer)
        if free_cum[-1] >= n:
            layers = int(np.searchsorted(free_cum, n)) + 1
        else:  # every layer above the obstacles is free
            layers = free_per_layer.size + -(-(n - int(free_cum[-1])) // per_layer)
    free = np.ones(layers * per_layer, dtype=bool)
    free[blocked[blocked < free.size]] = False
    sites = np.flatnonzero(free)
    # a random cell for each sphere (the spare cells, spread at random, are left empty)
    sites = sites[rng.permutation(sites.size)[:n]]
    ijk = np.stack([sites % nx, (sites // nx) % ny, sites // per_layer], axis=1)
    half = np.maximum(0.5 * (cell[None, :] - 2.0 * radii[:, None]) - _GAP * cell[None, :], 0.0)
    return lo + (ijk + 0.5) * cell + (2.0 * rng.random((n, 3)) - 1.0) * half
