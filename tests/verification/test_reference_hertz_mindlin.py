"""The straightforward Hertz-Mindlin step (benchmarks/reference_hertz_mindlin.py), the yardstick
the performance issue names, computes warpdem's Hertz-Mindlin physics: an independent check of
both, since the two are written separately (fixed slots, full list, sorted particles there; half
list, sliced rows, atomics here)."""
import sys
from pathlib import Path

import numpy as np
import pytest

import warpdem as wd

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from reference_hertz_mindlin import HertzMindlinReference, run_reference_hertz_mindlin  # noqa: E402

SOIL = dict(density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6)


def _cluster(seed: int, spacing: float):
    """64 spheres (radius 2.5 mm x U(0.9, 1.1)) on a jittered lattice, moving and spinning at random."""
    rng = np.random.default_rng(seed)
    radius = 0.0025
    g = np.stack(np.meshgrid(*(np.arange(4),) * 3, indexing="ij"), -1).reshape(-1, 3)
    q = g * spacing * radius + rng.uniform(-0.05, 0.05, g.shape) * radius
    r = radius * rng.uniform(0.9, 1.1, len(q))
    return q, r, rng.normal(0.0, 0.05, q.shape), rng.normal(0.0, 20.0, q.shape)


@pytest.mark.parametrize("friction", [0.6, 0.05])  # mostly sticking; mostly sliding
def test_the_reference_step_moves_a_free_cluster_as_warpdem_does(friction, device):
    """A free cluster (no gravity, no walls) for 60 steps, six rebuilds of the reference's list,
    each re-sorting the particles: the velocity and spin changes agree with warpdem's to float32
    rounding (measured: 1.5-4e-7 relative, the displacements 6e-7 to 1e-6), so the two agree on
    Hertz-Mindlin's normal and damping forces, Mindlin's spring carried from step to step and
    across list rebuilds, turned onto the tangent plane, and reset at the Coulomb limit."""
    q, r, v, w = _cluster(3, 1.96)
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(wd.Material("soil", **SOIL))
    b.set_interaction("soil", "soil", wd.Interaction(0.6, friction, 0.0))
    b.add_particles(q, r, "soil")
    model = b.finalize(device)
    state = model.state()
    state.particle_qd.assign(v.astype(np.float32))
    state.particle_omega.assign(w.astype(np.float32))
    solver = wd.Solver(model)
    dt = 0.2 * model.rayleigh_time_step
    ref = HertzMindlinReference(q, r, device, dt, solver.skin, **SOIL, static_friction=friction, gravity=(0, 0, 0),
                                damping_ratio=float(model.pair_params.numpy()[0]["damping_ratio"]),
                                velocities=v, angular_velocities=w)
    for _ in range(60):
        solver.step(state, dt)
        ref.step()
    out = ref.state()
    assert int(ref.overflow.numpy()[0]) == 0
    dv, dv_ref = state.particle_qd.numpy() - v, out["v"] - v
    dw, dw_ref = state.particle_omega.numpy() - w, out["w"] - w
    assert np.linalg.norm(dv) > 0.1 * np.linalg.norm(v)  # the contacts did act
    assert np.linalg.norm(dv_ref - dv) < 1e-5 * np.linalg.norm(dv)
    assert np.linalg.norm(dw_ref - dw) < 1e-5 * np.linalg.norm(dw)
    dx, dx_ref = state.particle_q.numpy() - q, out["x"] - q
    assert np.linalg.norm(dx_ref - dx) < 1e-5 * np.linalg.norm(dx)


def test_the_reference_run_reports_its_list_and_keeps_a_resting_heap_finite():
    """The timing run on a small box of spheres: whole rebuild periods, every listed pair kept
    (no slot overflow), a finite state, and the figures the benchmark quotes."""
    q, r, _, _ = _cluster(5, 2.05)
    q = q - q.min(axis=0) + r.max()
    res = run_reference_hertz_mindlin(q, r, "cpu", 25, 2e-5, 0.0005, False, warmup=5, **SOIL, damping_ratio=0.16,
                                      static_friction=0.6, box_lower=(0, 0, 0), box_upper=tuple(q.max(axis=0) + 0.003))
    assert res["steps"] % res["rebuild_every_steps"] == 0 and res["steps"] >= 20
    assert res["partners_dropped"] == 0 and res["listed_partners_max"] <= res["slots_per_particle"]
    assert res["finite"] and res["listed_partners_per_particle"] > 1.0
    assert res["particle_steps_per_s"] > 0.0 and res["device_bytes_per_particle"] > 0.0
    assert res["rebuild_ms"] > 0.0 and res["forces_and_integration_ms_per_step"] > 0.0


def test_the_reference_sizes_its_fixed_slots_by_the_longest_row():
    """A skin of 1.6 radii lists the 18 face and edge neighbours of a lattice of spheres apart
    (spacing 2.35 radii), more than the 16 default slots: the run starts again with slots for
    the longest row, and drops none."""
    q, r, _, _ = _cluster(5, 2.35)
    res = run_reference_hertz_mindlin(q, r, "cpu", 10, 2e-5, 0.004, False, warmup=1, **SOIL, damping_ratio=0.16,
                                      static_friction=0.6, gravity=(0, 0, 0))
    assert res["listed_partners_max"] == 18 and res["max_speed_m_per_s"] == 0.0
    assert res["slots_per_particle"] == res["listed_partners_max"] + 2 and res["partners_dropped"] == 0
