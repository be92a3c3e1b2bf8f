"""The contact list holds exactly the partners within the skin: checked against all pairs
(brute force) for a polydisperse cloud that spans more cells than the grid's table (so buckets
wrap), sits partly at negative coordinates and touches planes and a tool mesh."""
import numpy as np
import pytest
from helpers import box_mesh, soft_material
from test_advance import _bed_builder

import warpdem as wd
from warpdem.contacts import lists_pair


def listed_pairs(within: np.ndarray, half: bool) -> set:
    """The particle entries a list must hold for the pairs ``within`` (a symmetric boolean
    matrix): both directions of each pair in a full list, in a half list only (i, j) where i
    lists the pair (:func:`warpdem.contacts.lists_pair`)."""
    if half:
        i, j = np.indices(within.shape)
        within = within & lists_pair(i, j)
    return set(zip(*np.nonzero(within)))


@pytest.mark.parametrize("gather", [True, False], ids=["full-list", "half-list"])
@pytest.mark.parametrize("seed", [0, 1])
def test_list_holds_exactly_the_partners_within_the_skin(seed, gather):
    rng = np.random.default_rng(seed)
    n = 600
    r_mean = 0.003
    radii = r_mean * rng.uniform(0.5, 1.5, n)
    # a long thin cloud: ~45 cells along x against a table of 16 per axis
    q = np.column_stack([rng.uniform(-0.15, 0.25, n), rng.uniform(-0.01, 0.02, n), rng.uniform(0.0, 0.03, n)])
    b = wd.ModelBuilder()
    b.add_material(soft_material())
    # built as a cloud ten times smaller, so the grid's table is sized for that: the real cloud
    # (set below) spans more cells than the table has along x, and buckets wrap
    b.add_particles(0.1 * q, radii, "soil")
    b.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "soil")
    b.add_plane((0.0, 0.02, 0.0), (0.0, -1.0, 0.0), "soil")
    v, f = box_mesh((-0.02, -0.005, 0.005), (0.02, 0.005, 0.02))
    b.add_mesh(v, f, "soil", position=(0.05, 0.0, 0.0), name="tool")
    model = b.finalize("cpu")
    state = model.state()
    state.particle_q.assign(q.astype(np.float32))
    solver = wd.Solver(model, skin=0.002, gather_pairs=gather)
    # the cloud is longer than the table: buckets wrap
    assert solver.search.grid.dims[0] * solver.search.grid_cell < 0.4
    solver.rebuild_neighbor_list(state)
    i, partner, _active, _history = state.contact_list.entries()
    assert len(set(zip(i.tolist(), partner.tolist()))) == len(i)  # nobody listed twice

    # particle pairs: every pair within R_i + R_j + skin (both directions, or by the particle that lists it
    # in a half list), nothing else
    d = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=-1)
    within = d < radii[:, None] + radii[None, :] + solver.skin
    np.fill_diagonal(within, False)
    expected = listed_pairs(within, not gather)
    got = {(a, p) for a, p in zip(i.tolist(), partner.tolist()) if p < n}
    # pairs within float32 rounding of the cutoff may go either way
    margin = np.abs(d - (radii[:, None] + radii[None, :] + solver.skin)) < 1e-6
    disagree = {pq for pq in expected ^ got if not margin[pq]}
    assert not disagree and len(expected) > n

    # planes: every particle closer than R + skin to the plane
    for w, (point, normal) in enumerate([((0, 0, 0), (0, 0, 1)), ((0, 0.02, 0), (0, -1, 0))]):
        gap = (q - np.array(point)) @ np.array(normal, dtype=float)
        exp_w = set(np.nonzero(gap < radii + solver.skin)[0].tolist())
        got_w = {a for a, p in zip(i.tolist(), partner.tolist()) if p == n + w}
        assert got_w == exp_w and exp_w

    # the box-shaped tool: every particle whose centre is within R + 1.5 skins of its surface
    assert got_mesh_partners(state, n, n + 2) == box_partners(q, radii, (0.03, -0.005, 0.005),
                                                               (0.07, 0.005, 0.02), 1.5 * solver.skin)


def box_partners(q, radii, lo, hi, skin):
    """The particles whose centres lie within R + skin (m) of the surface of the box lo-hi."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0), axis=1)
    inside_depth = np.minimum(q - lo, hi - q).min(axis=1)
    dist = np.where(outside > 0, outside, inside_depth)
    found = set(np.nonzero(dist < radii + skin)[0].tolist())
    assert found
    return found


def got_mesh_partners(state, n, partner_id):
    i, partner, _active, _history = state.contact_list.entries()
    return {a for a, p in zip(i.tolist(), partner.tolist()) if p == partner_id}


def test_a_moving_tool_is_relisted_alone_and_no_contact_is_missed():
    """A tool that moves over resting particles: only the mesh entries are relisted (no full
    rebuild), at every moment each particle within R + skin of the tool is listed with it (the
    Verlet guarantee), and the particle entries stay as they were."""
    rng = np.random.default_rng(3)
    spacing = 0.0068  # gaps of 0.2-1.4 mm: neighbours listed, none touching, nothing moves
    g = np.stack(np.meshgrid(np.arange(30), np.arange(3), np.arange(4), indexing="ij"), -1).reshape(-1, 3)
    q = g * spacing + np.array([-0.05, -0.0068, 0.0])
    n = len(q)
    radii = 0.003 * rng.uniform(0.9, 1.1, n)
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(soft_material())
    b.add_particles(q, radii, "soil")
    top = q[:, 2].max() + 0.0033 + 0.001  # the tool passes 1 mm above the highest particle
    v, f = box_mesh((-0.01, -0.005, top), (0.01, 0.005, top + 0.01))
    speed = 0.5
    b.add_mesh(v, f, "soil", name="tool", motion=[wd.MotionSegment(0.0, linear_velocity=(speed, 0.0, 0.0))])
    model = b.finalize("cpu")
    state = model.state()
    solver = wd.Solver(model, skin=0.002)
    dt = 1e-4  # the tool moves 0.05 mm per step: a relist every 20 steps
    solver.advance(state, dt, 1)
    pairs0 = {(a, p) for a, p in zip(*state.contact_list.entries()[:2]) if p < n}
    assert len(pairs0) > 2 * n
    for _ in range(8):
        solver.advance(state, dt, 37)
        x = speed * state.time
        within = box_partners(q, radii, (x - 0.01, -0.005, top), (x + 0.01, 0.005, top + 0.01), solver.skin)
        assert within <= got_mesh_partners(state, n, n)
    assert solver.rebuild_count == 1 and solver.mesh_relist_count >= 12
    assert np.array_equal(state.particle_q.numpy(), q.astype(np.float32))  # nothing moved or touched
    assert {(a, p) for a, p in zip(*state.contact_list.entries()[:2]) if p < n} == pairs0


def test_a_full_rebuild_is_not_followed_by_a_mesh_relist():
    """A step whose particles ask for a full rebuild while its tool asks for a relist runs the
    rebuild alone (which lists the tool too): with a tool that moves more than half the skin
    every step and particles that drift, each step after the first runs exactly one list update."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(soft_material())
    q = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.1, 0.0, 0.0], [0.15, 0.0, 0.0]])
    b.add_particles(q, 0.003, "soil", velocities=np.tile([0.5, 0.0, 0.0], (len(q), 1)))
    v, f = box_mesh((-0.01, -0.005, 0.0), (0.01, 0.005, 0.01))
    b.add_mesh(v, f, "soil", position=(0.0, 0.5, 0.0), name="tool",
               motion=[wd.MotionSegment(0.0, linear_velocity=(20.0, 0.0, 0.0))])
    model = b.finalize("cpu")
    state = model.state()
    solver = wd.Solver(model, skin=0.002, local_rebuild=False)
    steps = 100  # the particles move 0.05 mm a step (a rebuild every 20 steps), the tool 2 mm
    solver.advance(state, 1e-4, steps)
    in_step_rebuilds = solver.rebuild_count - 1  # the first is the host's, before step 0
    assert in_step_rebuilds >= 4 and solver.full_rebuild_count == solver.rebuild_count
    assert in_step_rebuilds + solver.mesh_relist_count == steps - 1  # the tool has not moved at step 0


def test_table_dims_cover_the_built_extent_within_the_budget():
    from warpdem.grid import table_dims

    cell = 0.007
    # a 1.33 x 0.66 x 0.13 m bin of 1 M particles: every cell its own bucket, z fastest
    box = np.array([[0.0, 0.0, 0.0], [1.33, 0.66, 0.133]])
    dims = table_dims(box, cell, 1_000_000)
    assert dims == (256, 128, 32)
    assert all(d >= e / cell + 3 for d, e in zip(dims, box[1]))
    # few particles: the budget (2 per particle) shrinks the longest axis first, never below 4
    dims = table_dims(box, cell, 1000)
    assert np.prod(dims) <= 2000 and min(dims) >= 4
    assert table_dims(np.zeros((1, 3)), cell, 1) == (4, 4, 4)
    # a heap built in a small column that will spread: still a bucket per particle at least
    dims = table_dims(np.array([[0.0, 0.0, 0.0], [0.02, 0.02, 0.2]]), cell, 100_000)
    assert 100_000 <= np.prod(dims) <= 200_000


@pytest.mark.parametrize("gather", [False, True], ids=["pairs-once", "gather"])
def test_rebuild_keeps_contacts_and_lists_each_pair_once(gather):
    """A rebuild in a bed full of touching particles (a moving tool, gravity), after either
    pair evaluation (each pair once: the CPU's; gathered by both particles: the GPU's, run here
    on the CPU): the list is again exactly the partners within the skin, nobody twice, and
    every contact kept."""
    model = _bed_builder()[0].finalize("cpu")
    state, solver = model.state(), wd.Solver(model, gather_pairs=gather)
    dt = 0.3 * model.rayleigh_time_step
    solver.advance(state, dt, 300)
    assert state.contact_list.half_list == (not gather)  # pairs evaluated once are listed once
    n = model.particle_count
    i0, p0, active0, _ = state.contact_list.entries()
    before = {(a, p) for a, p, act in zip(i0.tolist(), p0.tolist(), active0.tolist()) if act}
    solver.rebuild_neighbor_list(state)
    i, partner, _active, _history = state.contact_list.entries()
    pairs = list(zip(i.tolist(), partner.tolist()))
    assert len(set(pairs)) == len(pairs)
    assert before <= set(pairs) and len(before) > n // 2  # every contact kept (and there are many)
    q = state.particle_q.numpy().astype(np.float64)
    r = model.particle_radius.numpy().astype(np.float64)
    d = np.linalg.norm(q[:, None] - q[None, :], axis=-1)
    cut = r[:, None] + r[None, :] + solver.skin
    within = d < cut
    np.fill_diagonal(within, False)
    margin = np.abs(d - cut) < 1e-6
    expected = listed_pairs(within, not gather)
    got = {(a, p) for a, p in pairs if p < n}
    assert not {pq for pq in expected ^ got if not margin[pq]}


@pytest.mark.parametrize("gather", [True, False], ids=["full-list", "half-list"])
def test_local_rebuilds_keep_both_lists_of_every_pair_that_may_touch(gather):
    """A tool driven through a bed, rebuilding only the movers' lists: at every check, each pair
    closer than R_i + R_j + skin - d_i - d_j (d: how far each has moved from its own reference)
    is in both lists (a half list: in the list of the particle that lists it) -- the bound that keeps every touching
    pair listed -- nobody is listed twice, and the partner of every contact of a full list lists
    it too."""
    model = _bed_builder(tool_speed=1.0)[0].finalize("cpu")
    state, solver = model.state(), wd.Solver(model, gather_pairs=gather)
    dt = 0.3 * model.rayleigh_time_step
    n = model.particle_count
    radii = model.particle_radius.numpy().astype(float)
    s = solver.skin
    for _ in range(16):
        solver.advance(state, dt, 20)
        q = state.particle_q.numpy().astype(float)
        d = np.linalg.norm(q - state.contact_list.reference_q.numpy(), axis=1)
        i, partner, active, _history = state.contact_list.entries()
        pairs = [(a, p) for a, p in zip(i.tolist(), partner.tolist()) if p < n]
        assert len(set(pairs)) == len(pairs)
        listed = set(pairs)
        dist = np.linalg.norm(q[:, None] - q[None, :], axis=-1)
        bound = radii[:, None] + radii[None, :] + s - d[:, None] - d[None, :]
        must = (dist < bound - 1e-7) & ~np.eye(n, dtype=bool)
        assert not {pq for pq in listed_pairs(must, not gather) if pq not in listed}
        touching = {(a, p) for a, p, on in zip(i.tolist(), partner.tolist(), active.tolist()) if on and p < n}
        assert touching
        if gather:
            assert {(p, a) for a, p in touching} <= listed
        else:
            a, p = np.array(sorted(listed)).T
            assert lists_pair(a, p).all()  # each pair by the particle that lists it, never the other
    # local rebuilds, and full ones where lingering partners overflowed the slots
    assert solver.rebuild_count > 2 * solver.full_rebuild_count > 0


def test_local_and_full_rebuilds_give_the_same_run():
    """Rebuilding the movers only or every list changes which non-touching partners are listed
    and in what order, so the forces are summed in another order: the runs agree to rounding."""
    runs = []
    for local in (True, False):
        model = _bed_builder(tool_speed=1.0)[0].finalize("cpu")
        state, solver = model.state(), wd.Solver(model, local_rebuild=local)
        dt = 0.3 * model.rayleigh_time_step
        solver.advance(state, dt, 150)
        runs.append((state.particle_q.numpy().copy(), state.mesh_force(model).copy(), solver.full_rebuild_count,
                     solver.rebuild_count))
    (q_local, f_local, full_local, all_local), (q_full, f_full, full_full, all_full) = runs
    assert full_local == 1 and full_full == all_full > 3
    np.testing.assert_allclose(q_local, q_full, atol=1e-7)


@pytest.mark.parametrize("gather", [True, False], ids=["full-list", "half-list"])
def test_a_mover_lists_a_resting_partner_within_the_skin_plus_its_displacement(gather):
    """Resting j has moved delta away from its reference; mover i stops just beyond the cutoff
    of j's present position but within cutoff + delta. Should j move back, the pair would be
    inside the cutoff with neither particle asking for a rebuild: i must list it already."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(soft_material())
    r = 0.001
    # j = 0 and i = 2 (0 + 2 even: in a half list the pair is resting j's to list); 1 rests far off
    b.add_particles(np.array([[0.0, 0.0, 0.0], [0.0, 0.05, 0.0], [0.01, 0.0, 0.0]]), np.array([r, r, r]), "soil")
    model = b.finalize("cpu")
    state = model.state()
    solver = wd.Solver(model, skin=0.0005, gather_pairs=gather)
    solver.rebuild_neighbor_list(state)  # both references set, nothing listed
    assert len(state.contact_list.entries()[0]) == 0
    cutoff = 2 * r + solver.skin
    delta = 0.05e-3  # below the mover threshold (a quarter of half the skin, 62.5 um)
    q_j = np.array([-delta, 0.0, 0.0])
    q_i = q_j + np.array([cutoff + 0.5 * delta, 0.0, 0.0])
    state.particle_q.assign(np.array([q_j, [0.0, 0.05, 0.0], q_i], dtype=np.float32))
    state.contact_list.need_rebuild.fill_(1)  # a local rebuild at the next step: i is a mover, j rests
    solver.advance(state, 1e-7, 1)
    assert solver.full_rebuild_count == 1 and solver.rebuild_count == 2
    i, partner, _active, _history = state.contact_list.entries()
    # mover 2 lists resting 0 and writes itself into 0's list; a half list keeps the latter only
    assert set(zip(i.tolist(), partner.tolist())) == ({(0, 2), (2, 0)} if gather else {(0, 2)})
