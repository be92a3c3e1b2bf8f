"""Cross-section soil surface profiles across the furrow.

Conventions (whole :mod:`warpdem.analysis` package): SI units, travel
direction +x, lateral y, vertical z up. A *profile* is the soil surface height
z(y) [m] across the furrow, averaged over a steady section ``x_range`` of the
pass, as the papers measure it with a ruler / profile meter at several
positions along the furrow and average (001 "Measurements": three positions
averaged).

This module owns the single profile routine (:func:`surface_profile`); all
furrow metrics in :mod:`warpdem.analysis.furrow` are computed from the
profiles it returns, so every metric sees the same surface.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ConfigError, bad_value
from ._checks import (
    as_before_after,
    as_edges,
    as_positions,
    as_radii,
    as_range,
    positive,
    same_length,
)

__all__ = [
    "SurfaceProfile",
    "FurrowProfile",
    "surface_profile",
    "furrow_profile",
    "displaced_mask",
]

SliceStatistic = Literal["mean", "median"]


class _LateralBins:
    """The lateral bins of a profile (its ``y_edges`` [m])."""

    y_edges: np.ndarray

    @property
    def y(self) -> np.ndarray:
        """Bin centres [m]."""
        return 0.5 * (self.y_edges[:-1] + self.y_edges[1:])

    @property
    def bin_widths(self) -> np.ndarray:
        """Bin widths [m]."""
        return np.diff(self.y_edges)


@dataclass(frozen=True)
class SurfaceProfile(_LateralBins):
    """Soil surface height across the furrow.

    Attributes:
        y_edges: lateral bin edges [m], shape (B+1,).
        x_edges: edges of the slices along travel [m], shape (S+1,).
        slice_heights: surface height per slice and y-bin [m], shape (S, B);
            NaN where a slice has no particle over that bin.
        height: profile [m], shape (B,): mean (or median) of ``slice_heights``
            over slices; NaN where no slice has soil.
    """

    y_edges: np.ndarray
    x_edges: np.ndarray
    slice_heights: np.ndarray
    height: np.ndarray


@dataclass(frozen=True)
class FurrowProfile(_LateralBins):
    """Before/after profiles of one furrow cross-section (all heights in m).

    Attributes:
        y_edges: lateral bin edges [m].
        before: undisturbed surface z(y) before the pass [m].
        after: visible surface after the pass (outer contour) [m].
        bottom: top of the *undisturbed* soil after the pass [m] -- the furrow
            contour left once loose soil is brushed away (002 Sec. 2.2 soil bin
            procedure: gullies delineated again after the loose soil was
            removed; Solhjou et al. 2012 excavated profile). Equal to ``after``
            when ``has_bottom`` is False.
        has_bottom: True when particles could be matched before/after so loose
            (displaced) soil was told apart from undisturbed soil.
        particle_radius: median particle radius [m]; sets default tolerances.
        x_range: steady section along travel that was averaged [m].
    """

    y_edges: np.ndarray
    before: np.ndarray
    after: np.ndarray
    bottom: np.ndarray
    has_bottom: bool
    particle_radius: float
    x_range: tuple[float, float]

    @property
    def surface_z(self) -> float:
        """Mean undisturbed surface height [m] (mean of ``before``)."""
        return float(np.nanmean(self.before))


def _sample_points(y_edges: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced sample points inside each bin (sub-bin centres) and their bin index."""
    widths = np.diff(y_edges)
    n_sub = np.maximum(1, np.ceil(widths / spacing - 1e-9)).astype(np.int64)
    owner = np.repeat(np.arange(widths.size), n_sub)
    first = np.cumsum(n_sub) - n_sub
    m = np.arange(owner.size) - first[owner]
    pts = y_edges[owner] + (m + 0.5) * widths[owner] / n_sub[owner]
    return pts, owner


def _envelope(
    positions: np.ndarray,
    radii: np.ndarray,
    y_edges: np.ndarray,
    x_edges: np.ndarray,
    spacing: float,
) -> np.ndarray:
    """Bin-averaged upper envelope of the spheres per (x-slice, y-bin): (S, B), NaN if empty.

    The surface at lateral point y' of a slice is the top of the highest
    sphere above it, max over particles of z + sqrt(r^2 - (y' - y)^2) for
    |y' - y| < r (what a point profile meter reads). It is sampled every
    ``spacing`` and averaged over each bin, so the profile integrates to the
    true cross-section of the sphere surface: areas of cut or heaped lattice
    blocks come out exact and steps are not widened by the bin. Particles are
    assigned to x-slices by centroid.
    """
    n_s = x_edges.size - 1
    pts, owner = _sample_points(y_edges, spacing)
    grid = np.full((n_s, pts.size), -np.inf)
    x, y, z = positions[:, 0], positions[:, 1], positions[:, 2]
    inside = (x >= x_edges[0]) & (x < x_edges[-1])
    x, y, z, r = x[inside], y[inside], z[inside], radii[inside]
    s = np.clip(np.searchsorted(x_edges, x, side="right") - 1, 0, n_s - 1)
    # Sample points strictly inside the footprint (y - r, y + r).
    lo = np.searchsorted(pts, y - r, side="right")
    hi = np.searchsorted(pts, y + r, side="left")  # exclusive
    span = int(np.max(hi - lo, initial=0))
    for k in range(span):
        i = lo + k
        ok = i < hi
        if not np.any(ok):
            continue
        ii, dy = i[ok], pts[i[ok]] - y[ok]
        h = z[ok] + np.sqrt(np.maximum(r[ok] ** 2 - dy * dy, 0.0))
        np.maximum.at(grid, (s[ok], ii), h)
    hit = np.isfinite(grid)
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    total = np.add.reduceat(np.where(hit, grid, 0.0), starts, axis=1)
    count = np.add.reduceat(hit.astype(np.int64), starts, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def surface_profile(
    positions: np.ndarray,
    radii: np.ndarray | float,
    y_edges: Sequence[float] | np.ndarray,
    x_range: tuple[float, float],
    *,
    slice_length: float | None = None,
    slice_statistic: SliceStatistic = "mean",
    sample_spacing: float | None = None,
) -> SurfaceProfile:
    """Soil surface height z(y) [m] across the furrow, averaged along travel.

    The steady section ``x_range`` is cut into slices of length
    ``slice_length`` along x (particles assigned by centroid). In each slice
    the surface at a lateral point is the top of the highest particle above
    it (upper envelope of the spheres, max of z + sqrt(r^2 - dy^2); directly
    over a centre this is z + r), sampled every ``sample_spacing`` and
    averaged over each lateral bin. The profile is the mean over slices
    (``slice_statistic="median"`` is the robust choice when a few particles
    are thrown high), mirroring the papers' averaging of several measured
    cross-sections (001 Measurements: three positions averaged; 003 furrow
    profiles). Averaging the envelope (rather than taking its maximum) over a
    bin keeps areas unbiased: a bin half inside a vertical furrow wall reads
    half way down.

    Args:
        positions: particle centres [m], shape (N, 3).
        radii: particle radii [m], shape (N,) or scalar.
        y_edges: lateral bin edges [m], strictly increasing.
        x_range: (x_min, x_max) steady section along travel [m].
        slice_length: slice length along x [m]; default two median particle
            diameters (so each slice holds at least one particle row).
        slice_statistic: "mean" or "median" over slices.
        sample_spacing: lateral spacing of envelope samples [m]; default a
            quarter of the smallest particle radius.

    Returns:
        :class:`SurfaceProfile`; bins without any particle are NaN.

    Raises:
        ConfigError (a ValueError): on malformed input (argument named in the message).
    """
    pos = as_positions("positions", positions)
    r = as_radii("radii", radii, pos.shape[0], "positions")
    edges = as_edges("y_edges", y_edges)
    x0, x1 = as_range("x_range", x_range)
    if slice_length is None:
        slice_length = 4.0 * float(np.median(r))
    slice_length = positive("slice_length", slice_length, "m")
    if slice_statistic not in ("mean", "median"):
        raise bad_value("slice_statistic", slice_statistic, "one of 'mean', 'median'")
    if sample_spacing is None:
        sample_spacing = 0.25 * float(np.min(r))
    sample_spacing = positive("sample_spacing", sample_spacing, "m")
    n_slices = max(1, int(round((x1 - x0) / slice_length)))
    x_edges = np.linspace(x0, x1, n_slices + 1)
    grid = _envelope(pos, r, edges, x_edges, sample_spacing)
    has = np.any(np.isfinite(grid), axis=0)
    height = np.full(edges.size - 1, np.nan)
    if np.any(has):
        reduce = np.nanmean if slice_statistic == "mean" else np.nanmedian
        height[has] = reduce(grid[:, has], axis=0)
    return SurfaceProfile(y_edges=edges, x_edges=x_edges, slice_heights=grid, height=height)


def displaced_mask(
    before_positions: np.ndarray,
    after_positions: np.ndarray,
    threshold: float,
) -> np.ndarray:
    """Particles whose displacement |after - before| exceeds ``threshold`` [m].

    Both arrays must list the same particles in the same order (as a saved
    state does). Returns a new boolean array of shape (N,).
    """
    b = as_positions("before_positions", before_positions)
    a = as_positions("after_positions", after_positions)
    same_length("before_positions", b.shape[0], "after_positions", a.shape[0])
    thr = positive("displacement_threshold", threshold, "m")
    return np.linalg.norm(a - b, axis=1) > thr


def furrow_profile(
    before_positions: np.ndarray,
    before_radii: np.ndarray | float,
    after_positions: np.ndarray,
    after_radii: np.ndarray | float,
    y_edges: Sequence[float] | np.ndarray,
    x_range: tuple[float, float],
    *,
    displacement_threshold: float | None = None,
    disturbed: np.ndarray | None = None,
    slice_length: float | None = None,
    slice_statistic: SliceStatistic = "mean",
    sample_spacing: float | None = None,
) -> FurrowProfile:
    """Before, after and furrow-bottom profiles of one cross-section [m].

    ``before`` and ``after`` are :func:`surface_profile` of the two states.
    ``bottom`` is :func:`surface_profile` of the *undisturbed* particles after
    the pass, i.e. the furrow contour once loose soil is removed (002 Sec. 2.2;
    Solhjou et al. 2012). A particle is disturbed when ``disturbed`` says so,
    or else when it moved more than ``displacement_threshold`` (default: one
    median particle diameter) -- which needs ``before``/``after`` to hold the
    same particles in the same order. When the particle counts differ (e.g.
    particles were deleted) and no mask is given, loose soil cannot be told
    apart, ``bottom = after`` and ``has_bottom`` is False (backfill area and
    soil-return depth are then 0).

    Args:
        before_positions: particle centres before the pass (m), shape (N, 3).
        before_radii: their radii (m), shape (N,) or a scalar.
        after_positions: particle centres after the pass (m), shape (M, 3).
        after_radii: their radii (m), shape (M,) or a scalar.
        y_edges: lateral bin edges (m).
        x_range: steady section along travel (m).
        displacement_threshold: displacement marking loose soil (m).
        disturbed: optional boolean mask over the *after* particles, shape (M,).
        slice_length: slice length along x (m), as in :func:`surface_profile`; the same for all
            three profiles.
        slice_statistic: "mean" or "median" over slices, as in :func:`surface_profile`.
        sample_spacing: lateral spacing of envelope samples (m); default a quarter of the
            smallest particle radius of either state, the same for all three profiles.

    Raises:
        ConfigError (a ValueError): on malformed input (argument named in the message).
    """
    b_pos, b_r, a_pos, a_r = as_before_after(before_positions, before_radii, after_positions, after_radii)
    if sample_spacing is None:
        sample_spacing = 0.25 * float(min(np.min(b_r), np.min(a_r)))
    kw = dict(
        slice_length=slice_length, slice_statistic=slice_statistic, sample_spacing=sample_spacing
    )
    before = surface_profile(b_pos, b_r, y_edges, x_range, **kw)
    after = surface_profile(a_pos, a_r, y_edges, x_range, **kw)
    r_med = float(np.median(b_r))

    mask: np.ndarray | None = None
    if disturbed is not None:
        mask = np.asarray(disturbed, dtype=bool)
        if mask.shape != (a_pos.shape[0],):
            raise ConfigError(
                f"disturbed must have shape ({a_pos.shape[0]},) to match after_positions, "
                f"got shape {mask.shape}"
            )
    elif b_pos.shape[0] == a_pos.shape[0]:
        thr = 2.0 * r_med if displacement_threshold is None else displacement_threshold
        mask = displaced_mask(b_pos, a_pos, thr)

    if mask is None:
        bottom, has_bottom = after.height.copy(), False
    elif np.all(mask):
        # Everything moved: no undisturbed soil is left to define a bottom.
        bottom, has_bottom = np.full_like(after.height, np.nan), True
    else:
        keep = ~mask
        bottom = surface_profile(a_pos[keep], a_r[keep], y_edges, x_range, **kw).height
        has_bottom = True
    return FurrowProfile(
        y_edges=before.y_edges,
        before=before.height,
        after=after.height,
        bottom=bottom,
        has_bottom=has_bottom,
        particle_radius=r_med,
        x_range=as_range("x_range", x_range),
    )
