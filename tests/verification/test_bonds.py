"""Bonded-particle model: breakage at the critical stress, and a bonded beam that bends as the
discrete beam of its bonds predicts."""
import math

import numpy as np
import pytest
from helpers import BOND, BOND_R, bonded_cluster, soft_material

import warpdem as wd

R = BOND_R


def _pulled_pair(device, velocity, steps, gather=False):
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params=BOND))
    b.add_particle((0, 0, 0), R, "soil", fixed=True)
    b.add_particle((2 * R, 0, 0), R, "soil", fixed=True, velocity=velocity)
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, gather_pairs=gather)
    assert solver.form_bonds(state) == 1
    dt = 0.2 * model.rayleigh_time_step
    force, broken = [], []
    for _ in range(steps):
        solver.step(state, dt)
        force.append(state.particle_f.numpy()[1].copy())
        broken.append(state.bonds_broken)
    return np.array(force), np.array(broken)


@pytest.mark.parametrize("gather", [False, True], ids=["held once", "held by both"])
def test_bond_breaks_in_tension_at_the_critical_force(device, gather):
    area = math.pi * BOND["bond_radius"] ** 2
    critical = BOND["bond_critical_normal_stress"] * area
    force, broken = _pulled_pair(device, (2e-4, 0, 0), 800, gather)
    assert broken[-1] == 1
    k = int(np.argmax(broken))  # the step in which it broke
    peak = -force[:k, 0].min()  # tension pulls particle 1 back (-x)
    assert peak == pytest.approx(critical, rel=0.02)
    assert np.all(-force[:k, 0] < critical)  # never above before breaking
    assert np.all(force[k:] == 0.0)  # and gone for good


def test_bond_breaks_in_shear_at_the_critical_force(device):
    area = math.pi * BOND["bond_radius"] ** 2
    critical = BOND["bond_critical_shear_stress"] * area
    force, broken = _pulled_pair(device, (0, 2e-4, 0), 800)
    assert broken[-1] == 1
    k = int(np.argmax(broken))
    peak = np.linalg.norm(force[:k, :2], axis=1).max()
    assert peak == pytest.approx(critical, rel=0.02)
    assert np.all(force[k:] == 0.0)


def discrete_cantilever(loads, spacing, k_bend, k_shear):
    """Static tip deflection of a chain of particles joined by bonds acting as rotational springs
    k_bend (N m/rad) and shear springs k_shear (N/m) at the bond centres; particle 0 clamped;
    loads[m] (N) transverse on particle m. Small deflections."""
    n = len(loads)
    x = spacing * np.arange(n)
    w, theta = np.zeros(n), np.zeros(n)
    for k in range(n - 1):
        xc = x[k] + 0.5 * spacing
        shear = loads[k + 1 :].sum()
        moment = (loads[k + 1 :] * (x[k + 1 :] - xc)).sum()
        theta[k + 1] = theta[k] + moment / k_bend
        w[k + 1] = w[k] + 0.5 * spacing * (theta[k] + theta[k + 1]) + shear / k_shear
    return w


def test_bonded_cantilever_deflects_like_its_discrete_beam(device):
    """A chain of 8 bonded particles, clamped at one end, under its own weight with a heavy tip
    particle (an end load): the tip deflection averaged over whole periods (the bonds have no
    damping, so the beam vibrates about its static shape) matches the discrete-beam solution
    within 1 %."""
    n, g = 8, 9.81
    stiff = dict(BOND, bond_normal_stiffness=1.0e12, bond_shear_stiffness=5.0e11,
                 bond_critical_normal_stress=1e12, bond_critical_shear_stress=1e12)
    b = wd.ModelBuilder(gravity=(0, 0, -g))
    b.add_material(soft_material("soil"))
    b.add_material(soft_material("tip", density=20 * 2500.0))
    for a in ("soil", "tip"):
        for c in ("soil", "tip"):
            b.set_interaction(a, c, wd.Interaction(0.5, 0.5, params=stiff))
    gap = 1e-6  # the particles do not touch: the bonds alone carry the load
    spacing = 2 * R + gap
    b.add_particle((0, 0, 0), R, "soil", fixed=True)
    b.add_particles([(k * spacing, 0, 0) for k in range(1, n - 1)], R, "soil")
    b.add_particle(((n - 1) * spacing, 0, 0), R, "tip")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, max_rayleigh_fraction=1.0)
    assert solver.form_bonds(state, gap=2 * gap) == n - 1
    rb = stiff["bond_radius"]
    k_bend = stiff["bond_normal_stiffness"] * math.pi * rb**4 / 4
    k_shear = stiff["bond_shear_stiffness"] * math.pi * rb**2
    loads = model.particle_mass.astype(float) * g
    loads[0] = 0.0
    expected = discrete_cantilever(loads, spacing, k_bend, k_shear)[-1]
    assert expected < 0.002 * (n - 1) * spacing  # small deflection: 0.2 % of the span
    dt = solver.max_time_step  # a quarter of the critical step of the stiffest bond mode
    duration = 17000 * 0.3 * math.sqrt(model.particle_mass[1] / (stiff["bond_normal_stiffness"] * math.pi * rb**2))
    tip = []
    for _ in range(int(duration / dt)):  # two fundamental periods and a bit
        solver.step(state, dt)
        tip.append(-state.particle_q.numpy()[-1, 2])
    tip = np.array(tip)
    assert state.bonds_broken == 0
    # released from rest, the tip swings about its static deflection and comes back to rest
    # once every fundamental period; averaging over whole periods gives the static value
    rest = np.where(tip < 0.03 * tip.max())[0]
    returns = [int(r.mean()) for r in np.split(rest, np.where(np.diff(rest) > 1)[0] + 1)]
    assert len(returns) >= 3  # start, and two full periods
    mean = tip[: returns[-1]].mean()
    assert tip.max() == pytest.approx(2 * expected, rel=0.05)  # a step load overshoots to twice
    assert mean == pytest.approx(expected, rel=0.01)


def test_bad_bond_parameters():
    b = wd.ModelBuilder()
    b.add_material(soft_material())
    with pytest.raises(wd.ConfigError, match=r"bond_critical_normal_stress = 0.0 Pa: must be in \(0, inf\)"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params={**BOND, "bond_critical_normal_stress": 0.0}))
    with pytest.raises(wd.ConfigError, match="bond_radius = -0.001 m"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params={**BOND, "bond_radius": -0.001}))
    with pytest.raises(wd.ConfigError, match="bonding needs all of"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params={"bond_radius": 0.001}))


def test_bonds_held_once_are_those_held_by_both():
    """Pairs evaluated once (a half list): each bond is held once, by the particle that lists the
    pair (warpdem.contacts.lists_pair); gathering (a full list): by both particles. The same bonds."""
    bonds = []
    for gather in (True, False):
        state, solver, _dt = bonded_cluster(gather, jitter=0.05)
        total = solver.form_bonds(state, gap=0.05 * R)
        assert state.bonds_once == (not gather)
        i, j, intact, _ = state.bond_list()
        assert intact.all() and len(i) == (total if state.bonds_once else 2 * total)
        ends = set(zip(i.tolist(), j.tolist()))
        if gather:
            assert all((b, a) in ends for a, b in ends)  # both ends
        else:
            assert np.all(wd.contacts.lists_pair(i, j))  # the lister holds it, once
        bonds.append({(min(a, b), max(a, b)) for a, b in ends})
    assert bonds[0] == bonds[1] and len(bonds[1]) == total > 0


def test_bonds_held_once_move_the_block_as_bonds_held_by_both():
    """The bonded block in random motion, which breaks about half its bonds in 200 steps: bonds
    held once (the partner's share added by the holder) give the same forces, motion and
    breakages as bonds held by both particles, to float32 rounding (the sums are taken in
    another order): positions to 2e-6 of a radius (two float32 steps at these coordinates),
    forces to 1e-5 of the largest."""
    runs = []
    for gather in (True, False):
        state, solver, dt = bonded_cluster(gather, speed=0.05)
        total = solver.form_bonds(state, gap=0.05 * R)
        solver.advance(state, dt, 200)
        runs.append((state.particle_q.numpy().copy(), state.particle_f.numpy().copy(), state.bonds_broken))
    (q0, f0, broken0), (q1, f1, broken1) = runs
    assert 0.2 * total < broken0 == broken1 < 0.8 * total
    assert np.abs(q1 - q0).max() < 2e-6 * R
    assert np.abs(f1 - f0).max() < 1e-5 * np.abs(f0).max()


@pytest.mark.parametrize("gather", [False, True], ids=["held once", "held by both"])
def test_a_bond_beyond_the_lists_reach_pulls_as_its_spring_says(device, gather):
    """Two kinematic particles pulled apart at 5 cm/s with a bond that does not break: its
    tension is S_n A times the elongation, step by step, also once the pair has left the contact
    list of the particle that moves (stretched beyond the skin): bonds do not depend on the list.
    ``State.bond_list`` reports that tension as the bond's state."""
    strong = dict(BOND, bond_critical_normal_stress=1e12, bond_critical_shear_stress=1e12)
    speed, skin = 0.05, 0.2 * R
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params=strong))
    b.add_particle((0, 0, 0), R, "soil", fixed=True)
    b.add_particle((2 * R, 0, 0), R, "soil", fixed=True, velocity=(speed, 0, 0))
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, gather_pairs=gather, skin=skin)
    assert solver.form_bonds(state) == 1
    dt = 0.2 * model.rayleigh_time_step
    steps = int(3 * skin / (speed * dt))
    stiffness = strong["bond_normal_stiffness"] * math.pi * strong["bond_radius"] ** 2  # N/m
    pulled, listed = [], []
    for k in range(1, steps + 1):
        solver.step(state, dt)
        pulled.append(-state.particle_f.numpy()[1, 0] / (stiffness * speed * dt * k))
        _i, partner, _active, _history = state.contact_list.entries()
        listed.append(np.count_nonzero(partner < model.particle_count))  # the pair's entries
    assert listed[0] == (2 if gather else 1) and listed[-1] < listed[0]  # it left a list (the mover's) on the way
    assert state.bonds_broken == 0
    np.testing.assert_allclose(pulled, 1.0, rtol=1e-4)
    # the host's view of the bond: at each end that holds it, the tension that pulls, and no shear,
    # twist or bending (the pull is along the axis)
    _i, _partner, intact, held = state.bond_list()
    assert intact.all() and len(held) == (2 if gather else 1)
    np.testing.assert_allclose(held["normal_force"], -state.particle_f.numpy()[1, 0], rtol=1e-6)
    for part in ("tangential_force", "twisting_moment", "bending_moment"):
        assert np.abs(held[part]).max() < 1e-6 * held["normal_force"].max(), part


def _changed_scheme(first_gather: bool, steps: int = 100):
    """The bonded block in random motion: ``steps`` steps with one pair scheme, then ``steps``
    more with a solver of the other one on the same state, and 2 ``steps`` with the first
    throughout: (positions, forces, bonds broken, ``State.bonds_once``) of both."""
    runs = []
    for switch in (True, False):
        state, solver, dt = bonded_cluster(first_gather, speed=0.05)
        solver.form_bonds(state, gap=0.05 * R)
        solver.advance(state, dt, steps)
        if switch:
            solver = wd.Solver(solver.model, gather_pairs=not first_gather, max_rayleigh_fraction=1.0)
        solver.advance(state, dt, steps)
        runs.append((state.particle_q.numpy().copy(), state.particle_f.numpy().copy(), state.bonds_broken,
                     state.bonds_once))
    return runs


@pytest.mark.parametrize("first_gather", [False, True], ids=["held once, then gathered", "held by both, then once"])
def test_bonds_carry_on_when_the_pair_scheme_changes(first_gather):
    """A state's bonds continued by a solver of the other pair scheme move the block as the
    first solver would have, to float32 rounding (the tolerances of
    test_bonds_held_once_move_the_block_as_bonds_held_by_both): bonds keep how they are held
    (``State.bonds_once``), and the bond kernel adds the partner's share of a bond held once
    whichever way the pairs are evaluated."""
    (q0, f0, broken0, once0), (q1, f1, broken1, once1) = _changed_scheme(first_gather)
    assert once0 == once1 == (not first_gather)
    assert broken0 == broken1 > 0
    assert np.abs(q1 - q0).max() < 2e-6 * R
    assert np.abs(f1 - f0).max() < 1e-5 * np.abs(f1).max()


def test_a_particle_with_many_bonds():
    """A particle of radius 4 R bonded to 70 of radius R around it, in random motion, its bonds
    held once (35 of them by the large particle) and held by both. The two give the same forces
    and breakages, and with each bond held by both particles the pair forces cancel: the forces
    sum to zero within float32 rounding."""
    n = 70
    k = np.arange(n) + 0.5
    polar, azimuth = np.arccos(1 - 2 * k / n), math.pi * (1 + 5**0.5) * k
    around = 5.0 * R * 1.002 * np.column_stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth),
                                                np.cos(polar)])
    velocities = np.random.default_rng(5).uniform(-0.05, 0.05, around.shape)
    runs = []
    for gather in (True, False):
        b = wd.ModelBuilder(gravity=(0, 0, 0))
        b.add_material(soft_material())
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params=BOND))
        b.add_particle((0, 0, 0), 4 * R, "soil")
        b.add_particles(around, R, "soil", velocities=velocities)
        model = b.finalize("cpu")
        state, solver = model.state(), wd.Solver(model, gather_pairs=gather, max_rayleigh_fraction=1.0)
        total = solver.form_bonds(state, gap=0.01 * R)  # the small ones touch some neighbours too
        i, j, _intact, _state = state.bond_list()
        assert len({int(b) for a, b in zip(i, j) if a == 0} | {int(a) for a, b in zip(i, j) if b == 0}) == n
        assert np.count_nonzero(i == 0) >= (70 if gather else 32)
        axial = BOND["bond_normal_stiffness"] * math.pi * BOND["bond_radius"] ** 2  # N/m
        dt = 0.1 * math.sqrt(model.particle_mass[1] / axial)
        solver.advance(state, dt, 100)
        runs.append((state.particle_f.numpy().copy(), state.bonds_broken))
    (f_both, broken_both), (f_once, broken_once) = runs
    assert 0 < broken_both == broken_once < total
    scale = np.abs(f_both).max()
    assert np.abs(f_both.sum(0)).max() < 1e-5 * scale
    assert np.abs(f_once - f_both).max() < 1e-5 * scale


def test_graphs_give_the_plain_launch_results_with_bonds(device):
    """A bonded block of 27 particles thrown on the floor at 4 m/s (the impact breaks 9 of its 54
    bonds, the bounce rebuilds the lists often): advance() replaying captured graphs, the bond
    kernel captured in every step, gives the plain launches' run -- the same particle
    states and the same bonds broken. Pairs gathered, so that a GPU run repeats bit for bit."""
    runs = []
    for use_graph in (True, False):
        b = wd.ModelBuilder()
        b.add_material(soft_material())
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params=BOND))
        g = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
        b.add_particles(g * 2 * R + (0.0, 0.0, 1.1 * R), R, "soil", velocities=np.tile((0.0, 0.0, -4.0), (27, 1)))
        b.add_plane((0, 0, 0), (0, 0, 1), "soil")
        model = b.finalize(device)
        state, solver = model.state(), wd.Solver(model, use_graph=use_graph, gather_pairs=True)
        assert solver.form_bonds(state, gap=1e-6) == 54  # the lattice's edges
        solver.advance(state, solver.max_time_step, 1000)
        assert bool(solver._graphs) == use_graph
        runs.append((state.particle_q.numpy().copy(), state.bonds_broken))
    (qa, broken_a), (qb, broken_b) = runs
    assert 0 < broken_a == broken_b < 54
    np.testing.assert_array_equal(qa, qb)
