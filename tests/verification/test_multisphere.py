"""Rigid multi-sphere particles: mass properties of overlapping spheres, free tumbling,
resting on a plane."""
import math

import numpy as np
import pytest
from helpers import soft_material
from scipy.integrate import quad

import warpdem as wd
from warpdem.materials import effective_youngs_modulus
from warpdem.shapes import MultiSphereTemplate

R = 0.002
RHO = 2500.0


def _axisymmetric_union(centres, radii):
    """Volume, centre and inertia (axial, transverse about the centre) of a union of spheres on
    the x axis, by 1-D quadrature of the cross-sections: an independent computation."""
    lo, hi = min(c - r for c, r in zip(centres, radii)), max(c + r for c, r in zip(centres, radii))

    def r2(s):
        return max([r * r - (s - c) ** 2 for c, r in zip(centres, radii)] + [0.0])

    brk = sorted({c + d for c, r in zip(centres, radii) for d in (-r, r)} | set(centres))
    pts = [p for p in brk if lo < p < hi]
    vol = quad(lambda s: math.pi * r2(s), lo, hi, points=pts, limit=200)[0]
    xc = quad(lambda s: s * math.pi * r2(s), lo, hi, points=pts, limit=200)[0] / vol
    axial = quad(lambda s: 0.5 * math.pi * r2(s) ** 2, lo, hi, points=pts, limit=200)[0]
    trans = quad(lambda s: 0.25 * math.pi * r2(s) ** 2 + (s - xc) ** 2 * math.pi * r2(s), lo, hi, points=pts,
                 limit=200)[0]
    return vol, xc, axial, trans


@pytest.mark.parametrize("centres, radii", [((-0.0012, 0.0012), (R, R)), ((0.0, 0.0025), (R, 0.7 * R))])
def test_mass_properties_of_overlapping_spheres(centres, radii):
    t = MultiSphereTemplate("dual", [(c, 0.0, 0.0) for c in centres], radii)
    props = t.mass_properties(RHO)
    vol, xc, axial, trans = _axisymmetric_union(centres, radii)
    assert props.volume == pytest.approx(vol, rel=2e-3)
    assert props.volume < sum(4 / 3 * math.pi * r**3 for r in radii)  # the overlap counts once
    assert props.center_of_mass[0] == pytest.approx(xc, abs=2e-3 * R)
    np.testing.assert_allclose(props.center_of_mass[1:], 0.0, atol=2e-3 * R)
    moments = np.sort(props.principal_moments)
    assert moments[0] == pytest.approx(RHO * axial, rel=5e-3)
    assert moments[1] == pytest.approx(RHO * trans, rel=5e-3)
    assert moments[2] == pytest.approx(RHO * trans, rel=5e-3)
    assert abs(props.principal_axes[0, np.argmin(props.principal_moments)]) == pytest.approx(1.0, abs=1e-3)


def test_single_sphere_template_is_exact():
    props = MultiSphereTemplate("one", [(0, 0, 0)], [R]).mass_properties(RHO)
    m = RHO * 4 / 3 * math.pi * R**3
    assert props.mass == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(props.principal_moments, 0.4 * m * R * R, rtol=1e-12)


def _triple():
    return MultiSphereTemplate("triple", [(0, 0, 0), (0.0025, 0, 0), (0.0, 0.0018, 0.0008)], [R, 0.8 * R, 0.6 * R])


def test_free_tumbling_conserves_angular_momentum_and_energy(device):
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(density=RHO))
    b.add_bodies(_triple(), [(0, 0, 0)], "soil", angular_velocities=[(3.0, 30.0, -5.0)],
                 velocities=[(0.01, 0, 0)])
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    moments = model.body_inertia.numpy()[0].astype(float)

    def invariants():
        L = state.body_angular_momentum.numpy()[0].astype(float)
        w = state.body_omega.numpy()[0].astype(float)
        return L, 0.5 * L @ w

    solver.step(state, 1e-5)
    L0, e0 = invariants()
    dt = 0.2 * model.rayleigh_time_step
    omegas = []
    for _ in range(3000):  # about four turns
        solver.step(state, dt)
        omegas.append(state.body_omega.numpy()[0].copy())
    L1, e1 = invariants()
    np.testing.assert_allclose(L1, L0, rtol=1e-5, atol=1e-6 * np.linalg.norm(L0))
    assert e1 == pytest.approx(e0, rel=2e-3)
    assert np.ptp(np.array(omegas), axis=0).max() > 1.0  # it really tumbles (w changes direction)
    assert moments.min() < moments.max() * 0.9  # an asymmetric body
    # components stay rigidly attached
    x = state.particle_q.numpy().astype(float)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    off = _triple().offsets
    np.testing.assert_allclose(d, np.linalg.norm(off[:, None] - off[None], axis=-1), atol=1e-7)


def test_components_of_one_body_never_touch(device):
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(density=RHO))
    b.add_bodies(_triple(), [(0, 0, 0)], "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    for _ in range(50):
        solver.step(state, 0.2 * model.rayleigh_time_step)
    assert state.contact_list.count.numpy().sum() == 0
    np.testing.assert_array_equal(state.body_qd.numpy(), 0.0)


def test_dual_sphere_comes_to_rest_on_both_spheres(device):
    dual = MultiSphereTemplate("dual", [(-0.0015, 0, 0), (0.0015, 0, 0)], [R, R])
    b = wd.ModelBuilder()
    mat = soft_material(density=RHO, restitution=0.3, friction=0.5, rolling=0.05, shear=1e7)
    b.add_material(mat)
    tilt = [0.0, math.sin(0.15), 0.0, math.cos(0.15)]  # 17 degrees about y
    b.add_bodies(dual, [(0, 0, 0.006)], "soil", rotations=[tilt])
    b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    for _ in range(int(0.4 / dt)):
        solver.step(state, dt)
    mass = model.body_mass.numpy()[0]
    z = state.particle_q.numpy()[:, 2].astype(float)
    e_eff = effective_youngs_modulus(mat, mat)
    rest = R - (0.5 * mass * 9.81 / (4 / 3 * e_eff * math.sqrt(R))) ** (2 / 3)  # half the weight each
    np.testing.assert_allclose(z, rest, atol=0.02 * R)
    assert np.abs(state.body_qd.numpy()).max() < 1e-3
    assert state.boundary_force.numpy()[0, 2] == pytest.approx(-mass * 9.81, rel=0.01)


def test_bad_templates():
    with pytest.raises(wd.ConfigError, match="has no spheres"):
        MultiSphereTemplate("empty", np.zeros((0, 3)), [])
    with pytest.raises(wd.ConfigError, match=r"radius = -0.001 m: must be > 0"):
        MultiSphereTemplate("bad", [(0, 0, 0), (1, 0, 0)], [0.002, -0.001])


def test_bodies_in_many_worlds_move_as_each_alone():
    """add_builder carries multi-sphere bodies over (body indices shifted): two worlds of a
    tilted dual sphere falling on a plane, each exactly as the world alone."""
    dual = MultiSphereTemplate("dual", [(-0.0015, 0, 0), (0.0015, 0, 0)], [R, R])

    def world():
        b = wd.ModelBuilder()
        b.add_material(soft_material(density=RHO, restitution=0.3, friction=0.5, rolling=0.05, shear=1e7))
        b.add_bodies(dual, [(0, 0, 0.006)], "soil", rotations=[[0.0, math.sin(0.15), 0.0, math.cos(0.15)]])
        b.add_plane((0, 0, 0), (0, 0, 1), "soil")
        return b

    runs = []
    for builder in (world(), None):
        if builder is None:
            builder = wd.ModelBuilder()
            builder.add_builder(world())
            builder.add_builder(world())
        model = builder.finalize("cpu")
        state, solver = model.state(), wd.Solver(model)
        dt = 0.3 * model.rayleigh_time_step
        solver.advance(state, dt, int(0.1 / dt))
        runs.append((model, state.body_q.numpy().copy(), state.particle_q.numpy().copy()))
    (m1, b1, q1), (m2, b2, q2) = runs
    assert m2.body_count == 2 and m2.world_count == 2
    np.testing.assert_array_equal(b2[0], b1[0])
    np.testing.assert_array_equal(b2[1], b1[0])
    np.testing.assert_array_equal(q2[:2], q1)
    np.testing.assert_array_equal(q2[2:], q1)
    assert b1[0][2] < 0.006 - 0.002  # it fell
