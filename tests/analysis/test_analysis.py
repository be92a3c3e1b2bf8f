"""Soil-disturbance metrics (warpdem.analysis) against hand-computed answers.

Test beds are simple-cubic lattices of spheres, radius R = 2.5 mm (spacing
S = 2R = 5 mm), 0.1 m (x) x 0.2 m (y) x 0.06 m (z) = 9600 particles, top of
the top row at z = 0 (the undisturbed surface). Furrows, ridges, backfill,
loosened zones and layer swaps are cut from / placed on the same lattice, so
every hand answer is a multiple of S.

Tolerances (see each assert):

- TOL_H heights/depths = 0.05 R: lattice rows are exact and the bin-averaged
  sphere envelope is identical before/after for undisturbed rows, so heights
  are exact up to round-off; the margin only absorbs envelope sampling.
- TOL_W widths = one profile bin B (1.25 mm): edges are located inside the
  boundary bin, exact for vertical steps and within 2/3 of a bin for slopes.
  Staircase (sloped) walls get TOL_W + S/2: centroid removal can leave the
  wall up to half a particle off the nominal line on each side.
- TOL_A areas = 2 * depth * B: one bin width along each furrow wall.
- Loosened area: exact (0.5 cell) when the voidage grid aligns with the
  lattice, as here; rupture distance: one lattice spacing S; critical depth:
  one depth bin (= S).

Profile bin edges sit at (k + 1/2) B so that no bin edge or envelope sample
point falls exactly on a sphere footprint edge (multiples of S): an exactly
tangent sphere would otherwise be in or out of a bin by round-off.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from warpdem.analysis import (
    SeedZone,
    broken_bond_fraction,
    compute_all,
    cross_section_area,
    disturbance_rate,
    disturbance_rate_rho,
    furrow_metrics,
    furrow_profile,
    layer_mixing,
    loosened_area,
    mean_velocity_by_layer,
    soil_failure,
    surface_profile,
    tool_force_statistics,
)
from warpdem.errors import ConfigError

R = 0.0025
S = 2 * R
LX, LY, H = 0.1, 0.2, 0.06
B = 0.00125
Y_EDGES = (np.arange(-80, 80) + 0.5) * B
X_RANGE = (0.02, 0.08)
TOL_H = 0.05 * R
TOL_W = B
TOL_W_STAIR = B + S / 2


def lattice(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> np.ndarray:
    """Simple-cubic sphere centres filling the box [x0,x1] x [y0,y1] x [z0,z1] (spacing S)."""
    axes = [lo + (np.arange(round((hi - lo) / S)) + 0.5) * S for lo, hi in (x, y, z)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([a.ravel() for a in g])


def bed() -> np.ndarray:
    """Undisturbed bed, top surface at z = 0."""
    return lattice((0.0, LX), (-LY / 2, LY / 2), (-H, 0.0))


def in_box(p: np.ndarray, y_abs: tuple[float, float], depth: tuple[float, float]) -> np.ndarray:
    """Centres with y_abs[0] < |y| < y_abs[1] and depth[0] < -z < depth[1]."""
    ay, d = np.abs(p[:, 1]), -p[:, 2]
    return (ay > y_abs[0]) & (ay < y_abs[1]) & (d > depth[0]) & (d < depth[1])


def metrics_of(before: np.ndarray, after: np.ndarray, **kw):
    fp = furrow_profile(before, R, after, R, Y_EDGES, X_RANGE)
    return fp, furrow_metrics(fp, **kw)


def ridge_backfill_case() -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Rectangular cut 40 mm wide x 30 mm deep; the top 10 mm of cut soil is
    returned to the furrow bottom (backfill 10 mm), the rest heaped into two
    block ridges 40 mm wide x 10 mm high beside the furrow. Same particles,
    same order, so loose soil is identified by displacement."""
    w, depth, back, wr, hr = 0.04, 0.03, 0.01, 0.04, 0.01
    before = bed()
    cut = np.flatnonzero(in_box(before, (0.0, w / 2), (0.0, depth)))
    back_sites = lattice((0.0, LX), (-w / 2, w / 2), (-depth, -depth + back))
    ridge_sites = np.concatenate(
        [lattice((0.0, LX), ys, (0.0, hr)) for ys in ((w / 2, w / 2 + wr), (-w / 2 - wr, -w / 2))]
    )
    assert cut.size == back_sites.shape[0] + ridge_sites.shape[0]  # volume conserved
    # Shallowest cut particles fall to the bottom, the deeper ones are heaped:
    # every particle moves >= 12.5 mm, far above the 5 mm disturbance threshold.
    order = cut[np.argsort(-before[cut, 2], kind="stable")]
    after = before.copy()
    after[order] = np.concatenate([back_sites, ridge_sites])
    expect = dict(
        ridge_height_m=hr,
        soil_dumping_width_m=w + 2 * wr,
        lateral_throw_m=w / 2 + wr,
        soil_cutting_width_m=w,
        operating_depth_m=depth - back,
        cut_width_m=w,
        cut_depth_m=depth,
        ridge_area_m2=2 * wr * hr,
        dip_area_m2=w * (depth - back),
        backfill_area_m2=w * back,
        furrow_area_m2=w * depth,
        disturbance_rate_rho_frac=1.0,  # rectangle fills its bounding box
        soil_return_depth_m=back,
    )
    return before, after, expect


# --------------------------------------------------------------------- profiles


def test_flat_bed_profile_is_mean_sphere_envelope():
    prof = surface_profile(bed(), R, Y_EDGES, X_RANGE)
    # Mean height of a row of touching spheres: centre -R plus the mean of a
    # semicircle of radius R over its diameter, pi R / 4.
    expected = -R + np.pi * R / 4
    assert prof.height.shape == (Y_EDGES.size - 1,)
    assert np.all(prof.height <= 1e-12) and np.all(prof.height >= -R)
    # 0.02 R: the envelope is sampled every R/4 (midpoint rule), which
    # under-samples the steep cap edges by ~0.01 R.
    assert np.mean(prof.height) == pytest.approx(expected, abs=0.02 * R)


def test_median_over_slices_ignores_a_thrown_particle():
    before = bed()
    after = np.vstack([before, [[0.03, 0.05, 0.05]]])  # one particle 50 mm up, one slice
    r_after = np.full(after.shape[0], R)
    mean = furrow_metrics(furrow_profile(before, R, after, r_after, Y_EDGES, X_RANGE))
    median = furrow_metrics(
        furrow_profile(before, R, after, r_after, Y_EDGES, X_RANGE, slice_statistic="median")
    )
    assert mean.ridge_height_m > R  # the mean over 6 slices sees it ...
    assert median.ridge_height_m == 0.0  # ... the median does not
    assert median.soil_dumping_width_m == 0.0


def test_rectangular_furrow():
    w, depth = 0.04, 0.03
    before = bed()
    after = before[~in_box(before, (0.0, w / 2), (0.0, depth))]
    fp, m = metrics_of(before, after, opener_width=0.016, row_spacing=0.2)
    assert not fp.has_bottom  # particles deleted: no loose soil to identify
    assert m.soil_cutting_width_m == pytest.approx(w, abs=TOL_W)
    assert m.cut_width_m == pytest.approx(w, abs=TOL_W)
    assert m.operating_depth_m == pytest.approx(depth, abs=TOL_H)
    assert m.cut_depth_m == pytest.approx(depth, abs=TOL_H)
    assert m.dip_area_m2 == pytest.approx(w * depth, abs=2 * depth * B)
    assert m.backfill_area_m2 == 0.0 and m.soil_return_depth_m == 0.0
    assert m.ridge_height_m == 0.0 and m.ridge_area_m2 == 0.0
    assert m.soil_dumping_width_m == 0.0
    assert m.furrow_centre_y_m == pytest.approx(0.0, abs=TOL_W)
    # rho = (A1 + A2) / (d h) = 1 for a rectangle; error from W and A tolerances.
    assert m.disturbance_rate_rho_frac == pytest.approx(1.0, abs=2 * TOL_W / w + 2 * B / w)
    # 001 Eq. 1 and 2 with the measured W_fs and t.
    assert m.cross_section_area_m2 == pytest.approx(
        (0.016 + m.soil_cutting_width_m) / 2 * m.operating_depth_m, rel=1e-12
    )
    assert m.cross_section_area_m2 == pytest.approx((0.016 + w) / 2 * depth, rel=0.05)
    assert m.disturbance_rate_D_frac == pytest.approx(w / 0.2, abs=TOL_W / 0.2)


def test_trapezoidal_furrow():
    w_top, w_bot, depth = 0.06, 0.02, 0.03
    before = bed()
    d = -before[:, 2]
    half = (w_bot + (w_top - w_bot) * (1 - d / depth)) / 2
    after = before[~((np.abs(before[:, 1]) < half) & (d < depth))]
    _, m = metrics_of(before, after)
    area = (w_top + w_bot) / 2 * depth
    slant = np.hypot(depth, (w_top - w_bot) / 2)
    assert m.soil_cutting_width_m == pytest.approx(w_top, abs=TOL_W_STAIR)
    assert m.operating_depth_m == pytest.approx(depth, abs=TOL_H)
    # Staircase walls: one bin plus half a particle along each slanted wall.
    assert m.dip_area_m2 == pytest.approx(area, abs=2 * slant * (B + S / 2))
    rho = (w_top + w_bot) / (2 * w_top)  # = 2/3: trapezoid in its bounding box
    assert m.disturbance_rate_rho_frac == pytest.approx(rho, rel=0.1)


def test_ridges_backfill_and_return_depth():
    before, after, expect = ridge_backfill_case()
    fp, m = metrics_of(before, after, opener_width=0.016, row_spacing=0.2)
    assert fp.has_bottom
    got = m.as_dict()
    for key, value in expect.items():
        if key.endswith("_m2"):
            tol = 2 * 0.03 * B
        elif key.endswith("_frac"):
            tol = 4 * TOL_W / 0.04
        elif "width" in key or "throw" in key:
            tol = TOL_W
        else:
            tol = TOL_H
        assert got[key] == pytest.approx(value, abs=tol), key
    assert m.cross_section_area_m2 == pytest.approx((0.016 + 0.04) / 2 * 0.02, rel=0.05)
    assert m.disturbance_rate_D_frac == pytest.approx(0.04 / 0.2, abs=TOL_W / 0.2)


def test_table4_values_of_paper_001():
    # 001 Table 4 simulation values (cm): W_fs, t, S, D; W = 4 cm, d = 40 cm.
    for w_fs, t, s_cm2, d_pct in ((11.17, 3.42, 25.94, 27.93), (13.13, 4.64, 39.74, 32.83)):
        s = cross_section_area(0.04, w_fs / 100, t / 100)
        assert s * 1e4 == pytest.approx(s_cm2, abs=0.01)  # table rounding
        assert disturbance_rate(w_fs / 100, 0.40) * 100 == pytest.approx(d_pct, abs=0.01)


# --------------------------------------------------------------- loosened area


def test_loosened_area_by_voidage_grid():
    w, depth = 0.04, 0.02
    idx = np.rint(bed() / S - 0.5).astype(int)  # lattice indices (z negative)
    before = bed()
    odd = idx.sum(axis=1) % 2 == 1
    # Loosen a 40 x 20 mm block by removing every other particle (checkerboard).
    after = before[~(in_box(before, (0.0, w / 2), (0.0, depth)) & odd)]
    # Loose ridges (checkerboard, half density) 20 < |y| < 40 mm, 0 < z < 10 mm.
    ridge = np.concatenate([lattice((0.0, LX), (a, b), (0.0, 0.01)) for a, b in
                            ((0.02, 0.04), (-0.04, -0.02))])
    ridge_idx = np.rint(ridge / S - 0.5).astype(int)
    after = np.vstack([after, ridge[ridge_idx.sum(axis=1) % 2 == 0]])
    la = loosened_area(before, R, after, R, 0.01, X_RANGE, 0.0)
    assert la.undisturbed_voidage == pytest.approx(1 - np.pi / 6, abs=1e-9)  # simple cubic
    # 8 cells in the block + 2 x 2 ridge cells, 1e-4 m^2 each; grid aligned: exact.
    assert la.area_m2 == pytest.approx(w * depth + 2 * 0.02 * 0.01, abs=0.5e-4)
    assert la.loosened.shape == (la.y_edges.size - 1, la.z_edges.size - 1)


def test_loosened_area_with_volumes_counts_those_volumes():
    """Solid volumes given per particle replace the spheres': at the same positions, halving every
    volume halves the solids fraction, 1 - e, of the undisturbed bed; volumes that are not one per
    particle, or not positive, are refused naming the key."""
    before = bed()
    n = before.shape[0]
    sphere = 4.0 / 3.0 * np.pi * R**3
    la = loosened_area(before, R, before, R, 0.01, X_RANGE, 0.0, volumes=np.full(n, 0.5 * sphere))
    assert 1.0 - la.undisturbed_voidage == pytest.approx(0.5 * np.pi / 6, abs=1e-9)
    assert la.area_m2 == 0.0
    with pytest.raises(ConfigError, match="volumes: 3 values"):
        loosened_area(before, R, before, R, 0.01, X_RANGE, 0.0, volumes=np.ones(3))
    bad = np.full(n, sphere)
    bad[7] = 0.0
    with pytest.raises(ConfigError, match=r"volumes\[7\] = 0.0 m\^3: must be a positive finite volume"):
        loosened_area(before, R, before, R, 0.01, X_RANGE, 0.0, volumes=bad)


# ------------------------------------------------------ particle-level metrics


def test_layer_mixing_after_swap():
    before = bed()
    depth = -before[:, 2]
    tags = (depth // 0.02).astype(int)  # layers 0, 1, 2 of 20 mm
    top = np.flatnonzero(in_box(before, (0.0, 0.01), (0.0, 0.01)))  # layer 0
    deep = np.flatnonzero(in_box(before, (0.0, 0.01), (0.04, 0.05)))  # layer 2
    after = before.copy()
    after[top] = before[top] - [0.0, 0.0, 0.04]  # swap the two boxes
    after[deep] = before[deep] + [0.0, 0.0, 0.04]
    zone = SeedZone(y_min=-0.01, y_max=0.01, z_min=-0.05, z_max=-0.03)
    mix = layer_mixing(tags, after, zone)
    # Zone = swapped box (160 layer-0 tracers) + 30-40 mm of layer 1 (160).
    assert mix.total == 320
    assert dict(zip(mix.layers.tolist(), mix.proportions.tolist())) == {0: 0.5, 1: 0.5, 2: 0.0}
    edges = [0.0, 0.02, 0.04, 0.06]
    by_depth = layer_mixing(depth, after, (-0.01, 0.01, -0.05, -0.03), depth_edges=edges)
    np.testing.assert_array_equal(by_depth.counts, mix.counts)


def test_mean_velocity_by_layer_state_and_series():
    p = bed()
    tags = (-p[:, 2] // 0.02).astype(int)
    vx = np.array([0.014, 0.008, 0.003])[tags]  # 001 Fig. 14-like magnitudes
    vy = np.array([0.0013, 0.0010, 0.0009])[tags] * np.sign(p[:, 1])
    vz = np.array([0.0043, 0.0021, 0.0008])[tags]
    v = np.column_stack([vx, vy, vz])
    speed = mean_velocity_by_layer(v, tags)
    np.testing.assert_allclose(speed.mean[:, 0], [0.014, 0.008, 0.003], rtol=1e-12)
    np.testing.assert_allclose(speed.mean[:, 1], [0.0013, 0.0010, 0.0009], rtol=1e-12)
    np.testing.assert_allclose(speed.mean[:, 2], [0.0043, 0.0021, 0.0008], rtol=1e-12)
    signed = mean_velocity_by_layer(v, tags, signed=True)
    np.testing.assert_allclose(signed.mean[:, 1], 0.0, atol=1e-15)  # symmetric lateral flow
    series = mean_velocity_by_layer(np.stack([v * k for k in range(4)]), tags)
    assert series.mean.shape == (4, 3, 3)
    np.testing.assert_allclose(series.mean[3], 3 * speed.mean, rtol=1e-12)
    np.testing.assert_array_equal(series.counts[0], [3200, 3200, 3200])


def test_critical_depth_and_forward_rupture():
    p0 = bed()
    x_tip, d, d_c, f = 0.03, 0.04, 0.02, 0.045
    depth, x = -p0[:, 2], p0[:, 0]
    u = np.zeros_like(p0)
    front = (x >= x_tip) & (x < x_tip + f) & (np.abs(p0[:, 1]) < 0.03)
    crescent = front & (depth < d_c)
    lateral = front & (depth >= d_c) & (depth < d)
    u[crescent] = [0.003, 0.0, 0.003]  # forward and up
    u[lateral, 0] = 0.003  # forward and sideways only
    u[lateral, 1] = 0.001 * np.sign(p0[lateral, 1])
    u[x < x_tip] = [0.0, 0.0, 0.02]  # spoil behind the tip, all depths: ignored
    sf = soil_failure(p0, p0 + u, R, tool_tip_x=x_tip, tool_depth=d, surface_z=0.0,
                      displacement_threshold=0.001, vertical_threshold=0.001)
    assert sf.critical_depth_m == pytest.approx(d_c, abs=S)
    assert sf.forward_rupture_distance_m == pytest.approx(f, abs=S)
    assert sf.rupture_distance_ratio == pytest.approx(f / d, abs=S / d)


def test_tool_force_statistics_steady_window():
    t = np.linspace(0.0, 2.0, 2001)
    ramp = np.clip(t / 0.5, 0.0, 1.0)  # transient before the window
    osc = np.sin(2 * np.pi * 5 * t)
    force = np.column_stack([-(100 + 10 * osc) * ramp, 2 * osc * ramp, (-30 + 5 * osc) * ramp])
    st = tool_force_statistics(t, force, (1.0, 2.0))
    # 1001 samples over 5 whole periods (+1 duplicated phase): O(1/n) errors.
    assert st["draught_mean_N"] == pytest.approx(100.0, rel=1e-3)
    assert st["draught_std_N"] == pytest.approx(10 / np.sqrt(2), rel=5e-3)
    assert st["vertical_force_mean_N"] == pytest.approx(-30.0, rel=1e-3)
    assert st["vertical_force_std_N"] == pytest.approx(5 / np.sqrt(2), rel=5e-3)
    assert st["lateral_force_mean_N"] == pytest.approx(0.0, abs=1e-2)
    assert st["lateral_force_std_N"] == pytest.approx(2 / np.sqrt(2), rel=5e-3)
    assert st["force_window_samples"] == 1001


def test_broken_bond_fraction():
    assert broken_bond_fraction(25, 100) == 0.25
    assert broken_bond_fraction(np.arange(8) < 2, 8) == 0.25


# --------------------------------------------------------------- compute_all


def test_compute_all_ridge_case_json_and_units():
    before, after, expect = ridge_backfill_case()
    tags = (-before[:, 2] // 0.02).astype(int)
    out = compute_all(
        before, R, after, R, y_edges=Y_EDGES, x_range=X_RANGE, surface_z=0.0,
        opener_width=0.016, row_spacing=0.2, cell_width=0.01,
        original_layers=tags, seed_zone=(-0.02, 0.02, -0.03, -0.02),
        velocities=np.zeros_like(before), broken_bonds=3, total_bonds=12,
    )
    json.dumps(out)  # plain floats only
    assert all(isinstance(v, float) for v in out.values())
    _, m = metrics_of(before, after, opener_width=0.016, row_spacing=0.2)
    for key, value in m.as_dict().items():
        assert out[key] == value
    assert out["ridge_height_m"] == pytest.approx(expect["ridge_height_m"], abs=TOL_H)
    # The 20-30 mm seed zone now holds the backfill, i.e. the original top soil.
    assert out["layer_mixing_P_layer0_frac"] == 1.0
    assert out["broken_bond_fraction"] == 0.25
    assert "loosened_area_m2" in out and "mean_speed_x_layer0_m_per_s" in out


def test_undisturbed_bed_gives_zero_metrics():
    p = bed()
    t = np.linspace(0, 1, 11)
    out = compute_all(
        p, R, p, R, y_edges=Y_EDGES, x_range=X_RANGE, surface_z=0.0,
        opener_width=0.016, row_spacing=0.2, cell_width=0.01,
        pass_positions=p, tool_tip_x=0.05, tool_depth=0.04,
        time=t, force=np.zeros((11, 3)), force_window=(0.2, 0.8),
    )
    skip = {"furrow_centre_y_m", "undisturbed_voidage", "force_window_samples"}
    for key, value in out.items():
        if key not in skip:
            assert value == pytest.approx(0.0, abs=1e-12), key


def test_inputs_are_not_modified():
    before, after, _ = ridge_backfill_case()
    radii = np.full(before.shape[0], R)
    arrays = [before, after, radii]
    copies = [a.copy() for a in arrays]
    for a in arrays:
        a.flags.writeable = False  # any in-place write would raise
    compute_all(before, radii, after, radii, y_edges=Y_EDGES, x_range=X_RANGE, surface_z=0.0,
                cell_width=0.01, pass_positions=after, tool_tip_x=0.05, tool_depth=0.03)
    for a, c in zip(arrays, copies):
        np.testing.assert_array_equal(a, c)


# --------------------------------------------------------------- bad input

P3 = bed()[:10]
T5 = np.linspace(0.0, 1.0, 5)
EMPTY = np.zeros((0, 3))


def _fail(**kw):
    return soil_failure(P3, kw.pop("current", P3), R, tool_tip_x=0.0, surface_z=0.0, **kw)


@pytest.mark.parametrize(
    "call, pattern",
    [
        (lambda: surface_profile(P3, np.full(9, R), Y_EDGES, X_RANGE), r"radii.*10"),
        (lambda: surface_profile(EMPTY, R, Y_EDGES, X_RANGE), r"positions is empty"),
        (lambda: surface_profile(P3, R, Y_EDGES[::-1], X_RANGE), r"y_edges"),
        (lambda: surface_profile(P3, R, Y_EDGES, (0.08, 0.02)), r"x_range.*0\.08"),
        (lambda: surface_profile(P3, -R, Y_EDGES, X_RANGE), r"^radii = -0\.0025 m: must be in \(0, inf\)$"),
        (lambda: furrow_profile(P3, R, EMPTY, R, Y_EDGES, X_RANGE), r"after_positions is empty"),
        (lambda: loosened_area(P3, R, P3, R, 0.0, X_RANGE, 0.0), r"^cell_width = 0\.0 m: must be in \(0, inf\)$"),
        (lambda: loosened_area(P3, R, P3, R, -0.01, X_RANGE, 0.0), r"cell_width.*-0\.01"),
        (lambda: tool_force_statistics(T5, np.zeros((5, 3)), (0.5, 2.0)),
         r"^window = \(0\.5, 2\.0\) s: must be within the time series \[0\.0, 1\.0\]$"),
        (lambda: tool_force_statistics(T5, np.zeros((4, 3)), (0.0, 1.0)), r"time has 5.*force has 4"),
        (lambda: layer_mixing(np.zeros(9, int), P3, (-1, 1, -1, 1)),
         r"original_layers has 9.*final_positions has 10"),
        (lambda: layer_mixing(np.zeros(10, int), P3, (1, -1, -1, 1)), r"seed_zone"),
        (lambda: mean_velocity_by_layer(np.zeros((10, 3)), np.zeros(9, int)), r"layer_tags.*\(9,\)"),
        (lambda: mean_velocity_by_layer(EMPTY, np.zeros(0, int)), r"velocities is empty"),
        (lambda: _fail(current=P3[:9], tool_depth=0.04), r"current_positions has 9"),
        (lambda: _fail(tool_depth=0.0), r"^tool_depth = 0\.0 m: must be in \(0, inf\)$"),
        (lambda: broken_bond_fraction(5, 0), r"total.*0"),
        (lambda: broken_bond_fraction(5, 4), r"^broken = 5: must be in \[0, 4\]$"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(call, pattern):
    with pytest.raises(ConfigError, match=pattern) as err:
        call()
    assert isinstance(err.value, ValueError)  # callers catching ValueError still catch it


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: cross_section_area(0.04, -0.01, 0.03), "cutting_width = -0.01 m: must be in [0, inf)"),
        (lambda: disturbance_rate(0.1, 0.0), "row_spacing = 0.0 m: must be in (0, inf)"),
        (lambda: disturbance_rate_rho(1e-4, -1e-4, 0.1, 0.05), "dip_area = -0.0001 m^2: must be in [0, inf)"),
        (lambda: loosened_area(P3, R, P3, R, 0.01, X_RANGE, 0.0, voidage_ratio_threshold=0.0),
         "voidage_ratio_threshold = 0.0: must be in (0, inf)"),
        (lambda: surface_profile(P3, R, Y_EDGES, X_RANGE, slice_statistic="max"),
         "slice_statistic = 'max': must be one of 'mean', 'median'"),
        (lambda: _fail(tool_depth=0.04, min_rising_fraction=-0.5), "min_rising_fraction = -0.5: must be in (0, inf)"),
    ],
)
def test_bad_value_names_key_value_and_range(call, message):
    """A value out of range: the one message of warpdem.errors.bad_value, naming the argument."""
    with pytest.raises(ConfigError) as err:
        call()
    assert str(err.value) == message
