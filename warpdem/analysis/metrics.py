"""Particle-level soil-disturbance metrics and the one-call summary :func:`compute_all`.

- :func:`layer_mixing` -- 003 soil layer mixing P_ti = n_i / N.
- :func:`mean_velocity_by_layer` -- 001 Fig. 14 mean velocity per layer and direction.
- :func:`soil_failure` -- 003 critical depth d_c and forward rupture distance ratio m = f / d.
- :func:`tool_force_statistics` -- steady-state draught, vertical and lateral force.
- :func:`broken_bond_fraction` -- fraction of cohesive bonds broken.
- :func:`compute_all` -- every metric as a JSON-ready ``{name_with_unit: float}``.

All functions only read their inputs (SI units, travel +x, lateral y, z up).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, bad_value, check_range
from ..params import DIMENSIONLESS
from ._checks import (
    as_edges,
    as_positions,
    as_radii,
    as_range,
    finite,
    positive,
    same_length,
)
from .furrow import furrow_metrics
from .profile import SliceStatistic, furrow_profile
from .voidage import loosened_area

__all__ = [
    "SeedZone",
    "LayerMixing",
    "LayerVelocity",
    "SoilFailure",
    "layer_mixing",
    "mean_velocity_by_layer",
    "soil_failure",
    "tool_force_statistics",
    "broken_bond_fraction",
    "compute_all",
]


@dataclass(frozen=True)
class SeedZone:
    """Axis-aligned seed zone [m] (003: the zone around the seed/fertiliser
    position in the furrow where tracers are counted). x bounds default to all x."""

    y_min: float
    y_max: float
    z_min: float
    z_max: float
    x_min: float = -np.inf
    x_max: float = np.inf

    def contains(self, positions: np.ndarray) -> np.ndarray:
        """Boolean mask of the centres inside the zone (bounds inclusive)."""
        p = positions
        return (
            (p[:, 0] >= self.x_min) & (p[:, 0] <= self.x_max)
            & (p[:, 1] >= self.y_min) & (p[:, 1] <= self.y_max)
            & (p[:, 2] >= self.z_min) & (p[:, 2] <= self.z_max)
        )


def _seed_zone(value: SeedZone | Sequence[float]) -> SeedZone:
    if isinstance(value, SeedZone):
        zone = value
    else:
        vals = tuple(float(v) for v in value)
        if len(vals) not in (4, 6):
            raise bad_value("seed_zone", value, "a SeedZone or (y_min, y_max, z_min, z_max[, x_min, x_max])", "m")
        zone = SeedZone(*vals)
    if not (zone.y_max > zone.y_min and zone.z_max > zone.z_min and zone.x_max > zone.x_min):
        raise bad_value("seed_zone", zone, "max > min on every axis")
    return zone


@dataclass(frozen=True)
class LayerMixing:
    """003 layer mixing in a seed zone.

    Attributes:
        layers: original layer tags [-], shape (L,).
        counts: n_i, tracers from each layer found in the zone, shape (L,).
        total: N, all tracers in the zone.
        proportions: P_ti = n_i / N [fraction], shape (L,); zeros when N = 0.
    """

    layers: np.ndarray
    counts: np.ndarray
    total: int
    proportions: np.ndarray


def _layer_tags(
    name: str, values: object, n: int, n_name: str, depth_edges: object | None
) -> np.ndarray:
    """Integer layer tags from tags, or from depths [m, positive down] binned by ``depth_edges``."""
    v = np.asarray(values)
    if v.ndim != 1:
        raise ConfigError(f"{name} must be 1-D, got shape {v.shape}")
    same_length(name, v.shape[0], n_name, n)
    if depth_edges is not None:
        edges = as_edges("depth_edges", depth_edges)
        d = v.astype(float)
        tags = np.searchsorted(edges, d, side="right") - 1
        # Depths outside the edges go to the nearest end layer.
        return np.clip(tags, 0, edges.size - 2)
    if not np.issubdtype(v.dtype, np.integer):
        raise ConfigError(
            f"{name} must hold integer layer tags (dtype {v.dtype}); pass depth_edges to bin depths"
        )
    return v.astype(np.int64)


def layer_mixing(
    original_layers: np.ndarray,
    final_positions: np.ndarray,
    seed_zone: SeedZone | Sequence[float],
    *,
    depth_edges: Sequence[float] | None = None,
    layers: Sequence[int] | None = None,
) -> LayerMixing:
    """Soil layer mixing in the seed zone, 003: P_ti = n_i / N.

    Every particle is a tracer labelled with the depth layer i it started in.
    N is the number of tracers whose final centre lies in the seed zone and n_i
    those among them from layer i.

    Args:
        original_layers: integer layer tag per particle (N,), or original depths
            [m, positive downward] when ``depth_edges`` is given (depths beyond
            the edges go to the nearest end layer).
        final_positions: particle centres after the pass [m], (N, 3), same order.
        seed_zone: :class:`SeedZone` or (y_min, y_max, z_min, z_max[, x_min, x_max]) [m].
        depth_edges: layer boundaries in depth [m] (tag i = [edges[i], edges[i+1])).
        layers: tags to report (default: all tags present in ``original_layers``).

    Raises:
        ConfigError (a ValueError): on malformed input (argument named in the message).
    """
    pos = as_positions("final_positions", final_positions)
    tags = _layer_tags(
        "original_layers", original_layers, pos.shape[0], "final_positions", depth_edges
    )
    zone = _seed_zone(seed_zone)
    lay = np.unique(tags) if layers is None else np.asarray(layers, dtype=np.int64)
    inside = tags[zone.contains(pos)]
    counts = np.array([np.count_nonzero(inside == k) for k in lay], dtype=np.int64)
    total = int(inside.size)
    props = counts / total if total else np.zeros(lay.size)
    return LayerMixing(layers=lay, counts=counts, total=total, proportions=props)


@dataclass(frozen=True)
class LayerVelocity:
    """Mean velocity per layer and direction (001 Fig. 14).

    Attributes:
        layers: layer tags, shape (L,).
        mean: mean velocity [m/s], shape (L, 3) or (T, L, 3) for a time series;
            columns x (travel), y (lateral), z (vertical); NaN for an empty layer.
        counts: particles per layer, shape (L,) or (T, L).
        signed: False when ``mean`` is the mean of |v_i| (component speeds).
    """

    layers: np.ndarray
    mean: np.ndarray
    counts: np.ndarray
    signed: bool


def mean_velocity_by_layer(
    velocities: np.ndarray,
    layer_tags: np.ndarray,
    *,
    layers: Sequence[int] | None = None,
    mask: np.ndarray | None = None,
    signed: bool = False,
) -> LayerVelocity:
    """Average velocity of each soil layer in x, y and z [m/s], 001 Fig. 14.

    001 reports positive average lateral velocities although lateral motion is
    symmetric about the furrow, i.e. averages of component *speeds*; the
    default ``signed=False`` therefore averages |v_x|, |v_y|, |v_z| over all
    particles of the layer (moving or not). ``signed=True`` gives the plain
    mean vector.

    Args:
        velocities: (N, 3) for one state or (T, N, 3) for a time series [m/s].
        layer_tags: integer layer tag per particle, (N,) (fixed) or (T, N).
        layers: tags to report (default: all present).
        mask: optional (N,) or (T, N) boolean selection (e.g. a region near the tool).
        signed: see above.

    Raises:
        ConfigError (a ValueError): on malformed input (argument named in the message).
    """
    v = np.asarray(velocities, dtype=float)
    if v.ndim not in (2, 3) or v.shape[-1] != 3:
        raise ConfigError(f"velocities must have shape (N, 3) or (T, N, 3), got shape {v.shape}")
    if v.shape[-2] == 0 or (v.ndim == 3 and v.shape[0] == 0):
        raise ConfigError(f"velocities is empty (shape {v.shape})")
    if not np.all(np.isfinite(v)):
        raise ConfigError("velocities contains non-finite values")
    series = v.ndim == 3
    v3 = v if series else v[None]
    n_t, n = v3.shape[0], v3.shape[1]
    tags = np.asarray(layer_tags)
    if not np.issubdtype(tags.dtype, np.integer):
        raise ConfigError(f"layer_tags must be integers, got dtype {tags.dtype}")
    if tags.shape not in ((n,), (n_t, n)):
        raise ConfigError(
            f"layer_tags must have shape ({n},) or ({n_t}, {n}) to match velocities, "
            f"got shape {tags.shape}"
        )
    tags2 = np.broadcast_to(tags, (n_t, n))
    sel = np.ones((n_t, n), dtype=bool)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape not in ((n,), (n_t, n)):
            raise ConfigError(f"mask must have shape ({n},) or ({n_t}, {n}), got shape {m.shape}")
        sel = np.broadcast_to(m, (n_t, n))
    lay = np.unique(tags2) if layers is None else np.asarray(layers, dtype=np.int64)
    vals = v3 if signed else np.abs(v3)
    mean = np.full((n_t, lay.size, 3), np.nan)
    counts = np.zeros((n_t, lay.size), dtype=np.int64)
    for k, tag in enumerate(lay):
        m = sel & (tags2 == tag)
        counts[:, k] = m.sum(axis=1)
        s = np.einsum("tn,tnc->tc", m.astype(float), vals)
        has = counts[:, k] > 0
        mean[has, k] = s[has] / counts[has, k, None]
    if not series:
        mean, counts = mean[0], counts[0]
    return LayerVelocity(layers=lay, mean=mean, counts=counts, signed=signed)


@dataclass(frozen=True)
class SoilFailure:
    """003 soil failure descriptors.

    Attributes:
        critical_depth_m: d_c [m].
        forward_rupture_distance_m: f [m].
        rupture_distance_ratio: m = f / d [-], d the tool working depth.
    """

    critical_depth_m: float
    forward_rupture_distance_m: float
    rupture_distance_ratio: float


def soil_failure(
    initial_positions: np.ndarray,
    current_positions: np.ndarray,
    radii: np.ndarray | float,
    *,
    tool_tip_x: float,
    tool_depth: float,
    surface_z: float,
    displacement_threshold: float | None = None,
    vertical_threshold: float | None = None,
    depth_bin: float | None = None,
    surface_thickness: float | None = None,
    min_rising_fraction: float = 0.5,
    y_range: tuple[float, float] | None = None,
) -> SoilFailure:
    """Critical depth d_c and forward rupture distance ratio m = f / d (003).

    Evaluated on a snapshot taken mid-pass with the tool in steady state,
    using only soil initially *ahead of the tool tip* (x_initial >= tool_tip_x,
    optionally within ``y_range``), i.e. the failure zone being formed rather
    than the spoil already thrown behind. A particle is disturbed when its
    displacement |u| exceeds ``displacement_threshold`` (default one median
    particle radius). Depths are those of the initial centres below ``surface_z``.

    - Forward rupture distance f [m]: the furthest initial x ahead of the tip,
      x - tool_tip_x, of a disturbed *surface* particle (initial depth <=
      ``surface_thickness``, default one median diameter); 0 if none.
      m = f / d with d = ``tool_depth`` (Godwin & Spoor 1977, as used by 003).
    - Critical depth d_c [m] (Godwin & Spoor 1977): soil above d_c fails in a
      crescent moving forward, sideways *and upward*; below it moves only
      forward/sideways. The depth range [0, tool_depth] is cut into layers of
      ``depth_bin`` (default one median diameter); going down from the surface,
      a layer counts as crescent failure while at least ``min_rising_fraction``
      of its disturbed particles rose by more than ``vertical_threshold``
      (default one median radius). d_c is the bottom of the last such layer,
      capped at ``tool_depth``; 0 when the top layer does not rise.

    Raises:
        ConfigError (a ValueError): on malformed input (argument named in the message).
    """
    p0 = as_positions("initial_positions", initial_positions)
    p1 = as_positions("current_positions", current_positions)
    same_length("initial_positions", p0.shape[0], "current_positions", p1.shape[0])
    r = as_radii("radii", radii, p0.shape[0], "initial_positions")
    r_med = float(np.median(r))
    x_tip = finite("tool_tip_x", tool_tip_x, "m")
    d = positive("tool_depth", tool_depth, "m")
    zs = finite("surface_z", surface_z, "m")

    def opt(name: str, value: float | None, default: float) -> float:
        return positive(name, default if value is None else value, "m")

    thr = opt("displacement_threshold", displacement_threshold, r_med)
    vthr = opt("vertical_threshold", vertical_threshold, r_med)
    dz = opt("depth_bin", depth_bin, 2.0 * r_med)
    t_s = opt("surface_thickness", surface_thickness, 2.0 * r_med)
    frac = positive("min_rising_fraction", min_rising_fraction, DIMENSIONLESS)

    u = p1 - p0
    depth = zs - p0[:, 2]
    ahead = p0[:, 0] >= x_tip
    if y_range is not None:
        y0, y1 = as_range("y_range", y_range)
        ahead &= (p0[:, 1] >= y0) & (p0[:, 1] <= y1)
    moved = ahead & (np.linalg.norm(u, axis=1) > thr)

    surf = moved & (depth <= t_s)
    f = float(np.max(p0[surf, 0] - x_tip)) if np.any(surf) else 0.0

    d_c = 0.0
    rising = u[:, 2] > vthr
    for k in range(int(np.ceil(d / dz))):
        # The top layer also takes centres sitting slightly above surface_z.
        in_layer = moved & (depth < (k + 1) * dz) & ((depth >= k * dz) | (k == 0))
        n = np.count_nonzero(in_layer)
        if n == 0 or np.count_nonzero(rising & in_layer) < frac * n:
            break
        d_c = min((k + 1) * dz, d)
    return SoilFailure(
        critical_depth_m=d_c, forward_rupture_distance_m=f, rupture_distance_ratio=f / d
    )


def tool_force_statistics(
    time: np.ndarray,
    force: np.ndarray,
    window: tuple[float, float],
) -> dict[str, float]:
    """Steady-state mean and standard deviation of the tool forces [N].

    ``force`` is the force of the soil on the tool in the global frame, one
    row (F_x, F_y, F_z) per sample. Draught is reported as -F_x, so the usual
    resistance to +x travel is positive (003 draught; 001/002 working
    resistance); vertical force is F_z (positive = soil pushes the tool up,
    003's "vertical force transition" is its sign change) and lateral F_y.
    Statistics are over the samples with t in the closed ``window`` (sample
    mean; population standard deviation, ddof = 0).

    Args:
        time: sample times [s], (T,), strictly increasing.
        force: (T, 3) [N].
        window: (t_start, t_end) [s] inside [time[0], time[-1]].

    Returns:
        ``{"draught_mean_N", "draught_std_N", "vertical_force_mean_N",
        "vertical_force_std_N", "lateral_force_mean_N", "lateral_force_std_N",
        "force_window_samples"}``.

    Raises:
        ConfigError (a ValueError): on malformed input or a window outside the time series.
    """
    t = np.asarray(time, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ConfigError(f"time must be a non-empty 1-D array, got shape {t.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ConfigError(f"force must have shape (T, 3), got shape {f.shape}")
    same_length("time", t.size, "force", f.shape[0])
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
        raise ConfigError("time and force must be finite")
    if np.any(np.diff(t) <= 0):
        raise ConfigError("time must be strictly increasing")
    t0, t1 = as_range("window", window)
    if t0 < t[0] or t1 > t[-1]:
        raise bad_value("window", window, f"within the time series [{float(t[0])!r}, {float(t[-1])!r}]", "s")
    sel = (t >= t0) & (t <= t1)
    if not np.any(sel):
        raise bad_value("window", window, "wide enough to hold a force sample", "s")
    w = f[sel]
    comps = {"draught": -w[:, 0], "vertical_force": w[:, 2], "lateral_force": w[:, 1]}
    out: dict[str, float] = {}
    for name, series in comps.items():
        out[f"{name}_mean_N"] = float(np.mean(series))
        out[f"{name}_std_N"] = float(np.std(series))
    out["force_window_samples"] = float(np.count_nonzero(sel))
    return out


def broken_bond_fraction(broken: int | np.ndarray, total: int) -> float:
    """Fraction of cohesive bonds broken [fraction] = broken / total.

    Args:
        broken: number of broken bonds, or a boolean array (True = broken) whose
            True count is used.
        total: number of bonds initially present (> 0).

    Raises:
        ConfigError (a ValueError): if ``total`` <= 0, ``broken`` < 0 or ``broken`` > ``total``.
    """
    b = np.asarray(broken)
    n_broken = int(np.count_nonzero(b)) if b.dtype == bool else int(b)
    if isinstance(total, (bool, np.bool_)) or int(total) != total or total <= 0:
        raise bad_value("total", total, "a positive integer")
    check_range("broken", n_broken, 0, int(total))
    return n_broken / int(total)


def _widened(edges: np.ndarray, reached: tuple[bool, bool], bounds: tuple[float, float]) -> np.ndarray | None:
    """``edges`` (m) grown on each ``reached`` side by whole end-bin widths, a quarter of the bins
    at a time (at least one), as far as ``bounds`` (m) allow; None when no bin fits."""
    step = max(1, (edges.size - 1) // 4)
    lo_w, hi_w = edges[1] - edges[0], edges[-1] - edges[-2]
    slack = 1e-9 * (edges[-1] - edges[0])
    n_lo = min(step, int(np.floor((edges[0] - bounds[0] + slack) / lo_w))) if reached[0] else 0
    n_hi = min(step, int(np.floor((bounds[1] - edges[-1] + slack) / hi_w))) if reached[1] else 0
    n_lo, n_hi = max(n_lo, 0), max(n_hi, 0)
    if n_lo == 0 and n_hi == 0:
        return None
    return np.concatenate([edges[0] - lo_w * np.arange(n_lo, 0, -1), edges,
                           edges[-1] + hi_w * np.arange(1, n_hi + 1)])


def compute_all(
    before_positions: np.ndarray,
    before_radii: np.ndarray | float,
    after_positions: np.ndarray,
    after_radii: np.ndarray | float,
    *,
    y_edges: Sequence[float] | np.ndarray,
    x_range: tuple[float, float],
    surface_z: float,
    opener_width: float | None = None,
    row_spacing: float | None = None,
    height_tol: float | None = None,
    displacement_threshold: float | None = None,
    slice_length: float | None = None,
    slice_statistic: SliceStatistic = "mean",
    y_center: float = 0.0,
    y_bounds: tuple[float, float] | None = None,
    cell_width: float | None = None,
    voidage_ratio_threshold: float = 1.10,
    original_layers: np.ndarray | None = None,
    seed_zone: SeedZone | Sequence[float] | None = None,
    velocities: np.ndarray | None = None,
    pass_positions: np.ndarray | None = None,
    tool_tip_x: float | None = None,
    tool_depth: float | None = None,
    time: np.ndarray | None = None,
    force: np.ndarray | None = None,
    force_window: tuple[float, float] | None = None,
    broken_bonds: int | np.ndarray | None = None,
    total_bonds: int | None = None,
    volumes: np.ndarray | None = None,
) -> dict[str, float]:
    """Every available metric as a flat, JSON-serialisable ``{name_with_unit: float}``.

    Always: the furrow-profile metrics of :class:`~warpdem.analysis.furrow.FurrowMetrics`
    (S and D only with ``opener_width`` / ``row_spacing``) across the lateral window
    ``y_edges`` (m). Where a ridge or furrow reaches an edge of the window and
    ``y_bounds`` (m, the widest the window may grow: half-way to the neighbouring furrows,
    the walls) leaves room, the window grows on that side by whole bins (a quarter of its
    bins at a time) until the region ends inside it or the bound is reached. Every furrow
    metric comes with ``<metric>_clipped``: 1.0 where its region still reaches the window's
    edge -- its value is then the part inside the window, a lower bound for widths and
    areas, to be compared as such, not as a measurement -- and 0.0 where it was measured in
    full. Optional groups, computed when their inputs are given:

    - ``cell_width`` -> ``loosened_area_m2`` (cells in the final window only) and
      ``loosened_area_m2_clipped`` (1.0 when the loosened zone reaches the window's edge),
      ``undisturbed_voidage`` (``volumes``: each particle's solid volume, m^3, the same
      particles before and after; default the spheres' -- a multi-sphere body's components
      share its volume, :attr:`warpdem.model.Model.particle_volume`);
    - ``original_layers`` (per after particle) + ``seed_zone`` ->
      ``layer_mixing_P_layer{i}_frac`` and ``seed_zone_tracers``;
    - ``velocities`` (after state, (N, 3)) + ``original_layers`` ->
      ``mean_speed_{x,y,z}_layer{i}_m_per_s`` (001 Fig. 14, component speeds);
    - ``pass_positions`` (mid-pass snapshot, same particles as before) +
      ``tool_tip_x`` + ``tool_depth`` -> ``critical_depth_m``,
      ``forward_rupture_distance_m``, ``rupture_distance_ratio``;
    - ``time`` + ``force`` + ``force_window`` -> :func:`tool_force_statistics` keys;
    - ``broken_bonds`` + ``total_bonds`` -> ``broken_bond_fraction``.

    Fractions are fractions, not percent. See the individual functions for
    definitions and paper references.
    """
    edges = as_edges("y_edges", y_edges)
    bounds = None if y_bounds is None else as_range("y_bounds", y_bounds)
    while True:
        fp = furrow_profile(
            before_positions, before_radii, after_positions, after_radii, edges, x_range,
            displacement_threshold=displacement_threshold,
            slice_length=slice_length, slice_statistic=slice_statistic,
        )
        fm = furrow_metrics(
            fp, opener_width=opener_width, row_spacing=row_spacing,
            height_tol=height_tol, y_center=y_center,
        )
        wider = None if bounds is None else _widened(edges, fm.window_edges_reached, bounds)
        if wider is None:
            break
        edges = wider
    out: dict = fm.as_dict()
    zs = finite("surface_z", surface_z, "m")

    if cell_width is not None:
        la = loosened_area(
            before_positions, before_radii, after_positions, after_radii,
            cell_width, x_range, zs, y_center=y_center,
            voidage_ratio_threshold=voidage_ratio_threshold, y_range=(float(edges[0]), float(edges[-1])),
            volumes=volumes,
        )
        out["loosened_area_m2"] = la.area_m2
        out["loosened_area_m2_clipped"] = float(la.clipped)
        out["undisturbed_voidage"] = la.undisturbed_voidage

    if original_layers is not None and seed_zone is not None:
        mix = layer_mixing(original_layers, after_positions, seed_zone)
        out["seed_zone_tracers"] = float(mix.total)
        for tag, p in zip(mix.layers, mix.proportions):
            out[f"layer_mixing_P_layer{int(tag)}_frac"] = float(p)

    if velocities is not None and original_layers is not None:
        lv = mean_velocity_by_layer(velocities, np.asarray(original_layers))
        if lv.mean.ndim != 2:
            raise ConfigError("velocities for compute_all must be one state of shape (N, 3)")
        for tag, row in zip(lv.layers, lv.mean):
            for axis, val in zip("xyz", row):
                out[f"mean_speed_{axis}_layer{int(tag)}_m_per_s"] = float(val)

    if pass_positions is not None and tool_tip_x is not None and tool_depth is not None:
        sf = soil_failure(
            before_positions, pass_positions, before_radii,
            tool_tip_x=tool_tip_x, tool_depth=tool_depth, surface_z=zs,
        )
        out["critical_depth_m"] = sf.critical_depth_m
        out["forward_rupture_distance_m"] = sf.forward_rupture_distance_m
        out["rupture_distance_ratio"] = sf.rupture_distance_ratio

    if time is not None and force is not None and force_window is not None:
        out.update(tool_force_statistics(time, force, force_window))

    if broken_bonds is not None and total_bonds is not None:
        out["broken_bond_fraction"] = broken_bond_fraction(broken_bonds, total_bonds)
    return out
