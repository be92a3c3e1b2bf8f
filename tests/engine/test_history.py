"""Contact history survives every rebuild of the neighbour list."""
import numpy as np
import pytest
import warp as wp
from helpers import soft_material

import warpdem as wd
from warpdem.contacts import lists_pair

R = 0.01


def _pairs(state):
    """{(i, j): tangential displacement} of every active listed contact."""
    i, partner, active, hist = state.contact_list.entries()
    return {(int(a), int(b)): np.array(h["tangential_displacement"])
            for a, b, on, h in zip(i, partner, active, hist) if on}


def _sheared_pile(device, skin=None):
    """A sphere resting across two fixed spheres, pushed sideways by tilted gravity."""
    b = wd.ModelBuilder(gravity=(1.5, 0.0, -9.81))
    b.add_material(soft_material(restitution=0.3, friction=0.8, rolling=0.5, shear=1e7))
    b.add_particle((-R, 0, 0), R, "soil", fixed=True)
    b.add_particle((R, 0, 0), R, "soil", fixed=True)
    b.add_particle((0, 0, R * np.sqrt(3) - 1e-5), R, "soil")
    b.add_particle((3 * R, 0, 0), R, "soil", fixed=True)  # a bystander that shifts list slots
    model = b.finalize(device)
    return model, model.state(), wd.Solver(model, skin=skin)


def test_rebuild_carries_history_pair_by_pair(device):
    model, state, solver = _sheared_pile(device)
    dt = 0.2 * model.rayleigh_time_step
    for _ in range(500):
        solver.step(state, dt)
    before = _pairs(state)
    assert before and max(np.linalg.norm(v) for v in before.values()) > 1e-7  # springs are loaded
    solver.rebuild_neighbor_list(state)
    after = _pairs(state)
    assert after.keys() == before.keys()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key])


def test_rebuild_every_step_equals_never_rebuilding(device):
    """A loaded frictional contact held by its tangential spring: rebuilding the list at every
    step (tiny skin) gives the same trajectory as never rebuilding (large skin). Dropping the
    history at a rebuild would let the upper sphere slide off."""
    runs = {}
    for name, skin in (("every_step", 1e-12), ("never", 0.5 * R)):
        model, state, solver = _sheared_pile(device, skin)
        dt = 0.2 * model.rayleigh_time_step
        traj = []
        for _ in range(1500):
            solver.step(state, dt)
            traj.append(state.particle_q.numpy()[2].copy())
        runs[name] = (np.array(traj), solver.rebuild_count)
    assert runs["every_step"][1] > 1000
    assert runs["never"][1] == 1
    np.testing.assert_allclose(runs["every_step"][0], runs["never"][0], atol=1e-9)
    drift = np.linalg.norm(runs["never"][0][-1] - runs["never"][0][0])
    assert drift < 0.01 * R  # held by friction


def test_neighbor_rows_grow_on_overflow(device):
    """More neighbours than a row's slots: the rows are laid out anew and no partner is lost;
    each slice of rows is then as wide as its longest count and the spare, and no wider."""
    from warpdem.contacts import ROW_SPARE
    from warpdem.kernels.broadphase import ROW_SLICE

    rng = np.random.default_rng(1)
    q = rng.uniform(0, 0.03, (300, 3))
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.add_particles(q, 0.004, "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, skin=0.004)
    slots = np.diff(state.contact_list.slice_start.numpy()).max() // ROW_SLICE
    solver.rebuild_neighbor_list(state)
    d = np.linalg.norm(q[:, None] - q[None], axis=-1)
    within = (d < 0.008 + 0.004) & (d > 0)
    if state.contact_list.half_list:  # each pair once, by the particle that lists it
        a, b = np.indices(within.shape)
        within = within & lists_pair(a, b)
    expected = within.sum(1)
    assert expected.max() > 2 * slots  # the initial rows overflowed
    np.testing.assert_array_equal(state.contact_list.count.numpy(), expected)
    padded = np.zeros(-(-len(q) // ROW_SLICE) * ROW_SLICE, int)
    padded[: len(q)] = expected
    width = padded.reshape(-1, ROW_SLICE).max(1) + ROW_SPARE
    np.testing.assert_array_equal(np.diff(state.contact_list.slice_start.numpy()), width * ROW_SLICE)
    i, partner, _active, _history = state.contact_list.entries()
    np.testing.assert_array_equal(np.bincount(i, minlength=len(q)), expected)
    listed = set(zip(i.tolist(), partner.tolist()))
    assert listed == {(a, b) for a, b in zip(*np.nonzero(within))}


def test_layout_keeps_every_entry_and_its_history(device):
    """A layout gives each slice of rows ``spare`` slots beyond its longest count; every entry
    and its history stay with their particle."""
    from warpdem.kernels.broadphase import ROW_SLICE

    rng = np.random.default_rng(2)
    n = 203  # a last slice of three particles
    q = rng.uniform(0, 0.03, (n, 3))
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.add_particles(q, 0.004, "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, skin=0.004)
    solver.rebuild_neighbor_list(state)
    before = state.contact_list.entries()
    state.contact_list.fit_rows(spare=2)
    count = np.zeros(-(-n // ROW_SLICE) * ROW_SLICE, int)
    count[:n] = state.contact_list.count.numpy()
    width = count.reshape(-1, ROW_SLICE).max(1) + 2
    np.testing.assert_array_equal(np.diff(state.contact_list.slice_start.numpy()), width * ROW_SLICE)
    after = state.contact_list.entries()
    for a, b_ in zip(before[:3], after[:3]):
        np.testing.assert_array_equal(a, b_)
    np.testing.assert_array_equal(before[3].tobytes(), after[3].tobytes())


@pytest.mark.parametrize("overflow_slots", [6, 10_000], ids=["chunks-fit", "free-slots-run-out"])
def test_spill_chunks_for_overflowed_rows_all_or_none(device, overflow_slots):
    """Rows that a listing overflowed get spill chunks of the columns they lack (and the spare)
    in the free slots behind the layout, their counts cut to what they store and every entry
    kept; if the free slots cannot hold every chunk, no slice gets one and no count changes,
    so that the host lays the rows out from the true counts whichever threads ran first."""
    from warpdem.contacts import SPILL_SPARE
    from warpdem.kernels.broadphase import ROW_SLICE

    rng = np.random.default_rng(3)
    n = 203
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.add_particles(rng.uniform(0, 0.03, (n, 3)), 0.004, "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, skin=0.004)
    solver.rebuild_neighbor_list(state)
    before = state.contact_list.entries()
    stored = state.contact_list.count.numpy().copy()  # on the CPU numpy() is a view
    width = np.diff(state.contact_list.slice_start.numpy()) // ROW_SLICE
    free = state.contact_list.entry.shape[0] - int(state.contact_list.spill_end.numpy()[0])
    assert free > 0
    # a listing that found more partners than slices 3 and 17 hold (in their fullest rows: a
    # row that overflows has filled its slots)
    overflowed = {3: 2, 17: overflow_slots}
    count = stored.copy()
    for s_, extra in overflowed.items():
        i = s_ * ROW_SLICE + int(np.argmax(stored[s_ * ROW_SLICE:(s_ + 1) * ROW_SLICE]))
        assert stored[i] == width[s_]
        count[i] = width[s_] + extra
    state.contact_list.count.assign(count)
    state.contact_list.overflow.fill_(1)
    redone = []
    state.contact_list.spill_and_relist(solver.search, lambda: redone.append(True))
    spill = state.contact_list.spill.numpy()
    columns = {s_: extra + SPILL_SPARE for s_, extra in overflowed.items()}
    assert (sum(columns.values()) * ROW_SLICE <= free) == (overflow_slots == 6)
    if overflow_slots == 6:
        assert redone and int(state.contact_list.overflow.numpy()[0]) == 0
        np.testing.assert_array_equal(np.nonzero(spill[:, 1])[0], sorted(columns))
        for s_, c in columns.items():
            assert spill[s_, 1] == c
        np.testing.assert_array_equal(state.contact_list.count.numpy(), stored)  # what the rows store
        after = state.contact_list.entries()
        for a, b_ in zip(before[:3], after[:3]):
            np.testing.assert_array_equal(a, b_)
        np.testing.assert_array_equal(before[3].tobytes(), after[3].tobytes())
        assert solver.row_spill_count == len(columns)
    else:
        assert not redone and int(state.contact_list.overflow.numpy()[0]) == 2
        assert not spill.any() and solver.row_spill_count == 0
        np.testing.assert_array_equal(state.contact_list.count.numpy(), count)  # the true counts


def test_a_slice_spilled_again_moves_its_chunk_with_every_entry(device):
    """A slice that overflows its spill chunk gets a wider one; the first chunk's entries (and
    their history) move there, the slice's own slots stay, and the rows' counts become what
    they store."""
    from warpdem.kernels.arrays import ContactListArrays
    from warpdem.kernels.broadphase import NO_ENTRY, ROW_SLICE, spill_rows
    from warpdem.kernels.contact_laws import ContactHistory

    slice_start = wp.array([0, 2 * ROW_SLICE], dtype=wp.int32, device=device)  # one slice, 2 columns
    entries = np.arange(40, dtype=np.int32) * 2 + 1
    contact = wp.array(entries, dtype=wp.int32, device=device)
    hist = np.zeros(40, dtype=ContactHistory.numpy_dtype())
    hist["max_overlap"] = np.arange(40) * 1e-6
    history = wp.array(hist, dtype=ContactHistory, device=device)
    spill = wp.array([[8, 2]], dtype=wp.vec2i, device=device)  # a chunk of 2 columns at slots 8-15
    count = wp.array([4, 6, 1, 3], dtype=wp.int32, device=device)  # lane 1 overflowed its 4 slots
    end = wp.array([16], dtype=wp.int32, device=device)
    spills = wp.zeros(1, dtype=wp.int32, device=device)
    rows = ContactListArrays()
    rows.slice_start, rows.spill, rows.count, rows.entry, rows.history = slice_start, spill, count, contact, history
    wp.launch(spill_rows, dim=1, device=device, inputs=[rows, 1, wp.zeros(1, dtype=wp.int32, device=device)],
              outputs=[end, spills])
    np.testing.assert_array_equal(spill.numpy(), [[16, 5]])  # 6 - 2 columns and the spare
    np.testing.assert_array_equal(count.numpy(), [4, 4, 1, 3])
    assert int(end.numpy()[0]) == 16 + 5 * ROW_SLICE and int(spills.numpy()[0]) == 1
    c, h = contact.numpy(), history.numpy()["max_overlap"]
    for lane, stored in enumerate([4, 4, 1, 3]):
        for k in range(stored):  # the slice's slots, then the chunk's
            old = lane + k * ROW_SLICE if k < 2 else 8 + lane + (k - 2) * ROW_SLICE
            new = lane + k * ROW_SLICE if k < 2 else 16 + lane + (k - 2) * ROW_SLICE
            assert c[new] == entries[old] and h[new] == hist["max_overlap"][old]
        for k in range(max(stored, 2), 7):
            assert c[16 + lane + (k - 2) * ROW_SLICE] == NO_ENTRY


def test_a_run_goes_on_with_the_other_pair_scheme_keeping_every_contact():
    """A state listed once per pair (pairs evaluated once) advanced by a solver that gathers
    pairs gets both entries of every contact, the partner's spring reversed, and the reverse
    switch lists each pair once again; the contacts and their histories stay what they were."""
    from test_advance import _bed_builder

    model = _bed_builder()[0].finalize("cpu")
    state = model.state()
    dt = 0.3 * model.rayleigh_time_step
    wd.Solver(model, gather_pairs=False).advance(state, dt, 200)
    for gather in (True, False):
        assert state.contact_list.half_list == gather  # listed the other way: by the scheme of the run so far
        before = {(a, p): h for a, p, h in zip(*state.contacts())}
        solver = wd.Solver(model, gather_pairs=gather)
        solver.rebuild_neighbor_list(state)
        assert state.contact_list.half_list == (not gather)
        after = {(a, p): h for a, p, h in zip(*state.contacts())}
        assert after.keys() == before.keys() and len(before) > model.particle_count // 2
        np.testing.assert_array_equal(np.array([after[c] for c in before]), np.array(list(before.values())))
        i, partner, active, hist = state.contact_list.entries()
        n = model.particle_count
        entries = {(a, p): h for a, p, on, h in zip(i, partner, active, hist) if on and p < n}
        if gather:  # both entries, the partner's spring reversed
            for (a, p), h in entries.items():
                np.testing.assert_array_equal(np.asarray(entries[(p, a)][0]), -np.asarray(h[0]))
        else:  # each pair by the particle that lists it
            a, p = np.array(list(entries)).T
            assert lists_pair(a, p).all()
        solver.advance(state, dt, 20)  # and the run goes on
