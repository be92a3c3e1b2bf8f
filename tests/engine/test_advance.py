"""The fast paths give the results of the plain path: many steps per call, device-side rebuild
decisions (particles and tools), slot growth mid-run, particle order, many worlds in one model,
and CUDA graphs."""
import numpy as np
import pytest
import warp as wp
from helpers import box_mesh, soft_material

import warpdem as wd
from warpdem.io.checkpoint import capture, restore

R = 0.004


def _bed_builder(seed=0, order=None, gravity=(0.0, 0.0, -9.81), tool_speed=0.4):
    """A loose polydisperse bed in a box with a box-shaped tool driven through it."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(8), np.arange(5), np.arange(4), indexing="ij"), -1).reshape(-1, 3)
    q = (g + 0.5) * 2.3 * R + rng.uniform(-0.1, 0.1, g.shape) * R
    radii = R * rng.uniform(0.8, 1.1, len(q))
    qd = rng.normal(0.0, 0.05, q.shape)
    if order is not None:
        q, radii, qd = q[order], radii[order], qd[order]
    b = wd.ModelBuilder(gravity=gravity)
    b.add_material(soft_material(friction=0.6, rolling=0.1))
    b.add_material(wd.Material("steel", density=7800.0, poisson_ratio=0.3, shear_modulus=7.0e10, restitution=0.5,
                               static_friction=0.5, rolling_friction=0.05))
    b.add_particles(q, radii, "soil", velocities=qd)
    b.add_box((0, 0, 0), (8 * 2.3 * R, 5 * 2.3 * R, 1.0), "steel")
    v, f = box_mesh((-0.004, -0.006, 0.0), (0.004, 0.006, 0.03))
    b.add_mesh(v, f, "steel", position=(-0.004, 2.5 * 2.3 * R, 0.003),
               motion=[wd.MotionSegment(0.0, linear_velocity=(tool_speed, 0.0, 0.0))], name="tool")
    return b, len(q)


def _trajectory(model, state, solver, dt, steps, every=1, advance=False):
    out = []
    for _ in range(steps // every):
        if advance:
            solver.advance(state, dt, every)
        else:
            for _ in range(every):
                solver.step(state, dt)
        out.append((state.particle_q.numpy().copy(), state.mesh_force(model).copy()))
    return out


def test_advance_equals_single_steps():
    """One advance call of many steps, with rebuilds decided on the device, is bit for bit
    the same as stepping one at a time."""
    runs = []
    for advance in (False, True):
        model = _bed_builder()[0].finalize("cpu")
        state, solver = model.state(), wd.Solver(model)
        dt = 0.3 * model.rayleigh_time_step
        runs.append((_trajectory(model, state, solver, dt, 400, every=100, advance=advance), solver.rebuild_count,
                     state.time, state.step_count))
    (a, rebuilds_a, t_a, n_a), (b, rebuilds_b, t_b, n_b) = runs
    assert rebuilds_a == rebuilds_b > 5 and n_a == n_b == 400 and t_a == t_b
    for (qa, fa), (qb, fb) in zip(a, b):
        np.testing.assert_array_equal(qa, qb)
        np.testing.assert_array_equal(fa, fb)
    assert np.abs(a[-1][1][0][0]) > 0.0  # the tool pushed soil


def test_boundary_log_holds_every_step():
    model = _bed_builder()[0].finalize("cpu")
    state, solver = model.state(), wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    solver.advance(state, dt, 150)
    expected = []
    twin = model.state()
    restore(twin, capture(state)[0])
    twin_solver = wd.Solver(model)
    for _ in range(40):
        twin_solver.step(twin, dt)
        expected.append(twin.boundary_force.numpy().copy())
    log = wd.BoundaryLog(model, 64)
    solver.advance(state, dt, 40, log)
    force, _ = solver.reaction_log(log, 40)
    np.testing.assert_array_equal(force, np.array(expected))
    assert np.abs(force[:, model.plane_count]).max() > 0.0  # the tool is in the bed


def test_a_tool_moving_into_resting_particles_is_never_missed():
    """Nothing but the tool moves: the particles never ask for a rebuild, so only the tool's
    own displacement check can list the contact before the tool arrives. The particle must be
    hit when the tool face reaches it, whatever the skin."""
    hits = {}
    for skin in (0.2 * R, 2.0 * R):
        b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        b.add_material(soft_material(restitution=0.5))
        b.add_particle((0.05, 0.0, 0.0), R, "soil")
        v, f = box_mesh((-0.01, -0.01, -0.01), (0.0, 0.01, 0.01))  # face at x = 0 of its frame
        speed = 2.0
        b.add_mesh(v, f, "soil", motion=[wd.MotionSegment(0.0, linear_velocity=(speed, 0.0, 0.0))])
        model = b.finalize("cpu")
        state, solver = model.state(), wd.Solver(model, skin=skin)
        dt = 0.1 * model.rayleigh_time_step
        t_contact = (0.05 - R) / speed
        touched = None
        while state.time < 1.5 * t_contact:
            solver.advance(state, dt, 10)
            if touched is None and state.particle_qd.numpy()[0][0] > 0.0:
                touched = state.time
        hits[skin] = touched
        assert solver.rebuild_count > 1  # the tool asked for rebuilds
        assert state.particle_qd.numpy()[0][0] > speed  # launched ahead of the tool
    for touched in hits.values():
        assert touched is not None and abs(touched - t_contact) < 12 * dt


@pytest.mark.parametrize("gather", [False, True], ids=["pairs-once", "gather"])
def test_rows_that_overflow_mid_run_give_the_same_result(monkeypatch, gather):
    """Rows of no room beyond their slices' longest counts overflow at most rebuilds: the slices
    that overflow get spill chunks on the device and the rebuild is redone by the same movers,
    and where the chunks' slots run out the run stops and the host lays the rows out anew --
    the same result, bit for bit, as rows with room to spare that never overflow, and the same
    contacts with the same history (read through spill chunks: test_history)."""
    import warpdem.contacts

    runs = []
    for spare in (0, 48):
        monkeypatch.setattr(warpdem.contacts, "ROW_SPARE", spare)
        monkeypatch.setattr(warpdem.contacts, "SPILL_SPARE", spare)
        model = _bed_builder()[0].finalize("cpu")
        state, solver = wd.State(model, initial_slots=2), wd.Solver(model, gather_pairs=gather)
        dt = 0.3 * model.rayleigh_time_step
        solver.advance(state, dt, 200)
        runs.append((state.particle_q.numpy().copy(), solver.row_layout_count, solver.row_spill_count,
                     solver.rebuild_count, state.step_count, state.contacts()))
    tight, roomy = runs
    # roomy: the first build overflows the two initial slots once, and nothing after it
    assert roomy[1] == 2 and roomy[2] == 0
    assert tight[1] > 2 and tight[2] > 5 and tight[4] == roomy[4] == 200
    assert tight[3] == roomy[3] > 3
    np.testing.assert_array_equal(tight[0], roomy[0])
    for a, b_ in zip(tight[5], roomy[5]):
        np.testing.assert_array_equal(a, b_)


def _converging_cloud(steps: int, calls: int):
    """216 particles converging (many collisions, rows that keep growing), advanced ``steps``
    steps in ``calls`` calls: (positions, layouts, contact headroom, state)."""
    rng = np.random.default_rng(7)
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.02
    q = g + rng.uniform(-2e-3, 2e-3, g.shape)
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(restitution=0.5, friction=0.5, rolling=0.1))
    b.add_particles(q, rng.uniform(0.006, 0.0095, len(q)), "soil",
                    velocities=rng.normal(0, 0.3, q.shape) - 0.3 * (q - q.mean(0)))
    model = b.finalize("cpu")
    state, solver = model.state(), wd.Solver(model)
    dt = 0.2 * model.rayleigh_time_step
    for _ in range(calls):
        solver.advance(state, dt, steps // calls)
    return state.particle_q.numpy().copy(), solver.row_layout_count, state.contact_list.headroom, state


def test_contact_headroom_doubles_while_the_spill_chunks_keep_running_out(monkeypatch):
    """A converging cloud's rows keep outgrowing their layout, and the free slots for spill
    chunks run out again and again. Each time they do within HEADROOM_WINDOW_STEPS of the last
    time, the state's contact headroom doubles, up to MAX_CONTACT_HEADROOM. The host then lays
    the rows out about half as often as with a fixed 5 %, and the run is the same bit for bit
    (layouts move rows, not physics). The step count that decides it is the same whether the
    steps come in one call or in many."""
    import warpdem.contacts

    q, layouts, headroom, state = _converging_cloud(600, 1)
    assert headroom == warpdem.contacts.MAX_CONTACT_HEADROOM
    q_calls, layouts_calls, headroom_calls, _ = _converging_cloud(600, 60)
    assert (layouts_calls, headroom_calls) == (layouts, headroom)
    np.testing.assert_array_equal(q_calls, q)
    monkeypatch.setattr(warpdem.contacts, "HEADROOM_WINDOW_STEPS", 0)  # never widened: a fixed 5 %
    q_fixed, layouts_fixed, headroom_fixed, _ = _converging_cloud(600, 1)
    assert headroom_fixed == warpdem.contacts.CONTACT_HEADROOM
    assert layouts < 0.7 * layouts_fixed
    np.testing.assert_array_equal(q_fixed, q)


def test_mesh_candidate_list_grows_mid_run_without_changing_the_result():
    """Room for one particle near the tool: the first build that finds more stops the run, the
    list grows and the rebuild is redone -- the tool force is that of a roomy list, bit for bit."""
    runs = []
    for room in (1, None):
        model = _bed_builder()[0].finalize("cpu")
        state, solver = model.state(), wd.Solver(model)
        if room is not None:
            state.contact_list.mesh_candidates = wp.zeros(room, dtype=wp.int32, device=model.device)
        dt = 0.3 * model.rayleigh_time_step
        forces = []
        for _ in range(4):
            solver.advance(state, dt, 100)
            forces.append(state.mesh_force(model).copy())
        runs.append((np.array(forces), state.particle_q.numpy().copy(), state.contact_list.mesh_candidates.size,
                     int(state.contact_list.mesh_candidate_count.numpy()[0])))
    (f_small, q_small, size_small, count_small), (f_roomy, q_roomy, size_roomy, _) = runs
    assert np.abs(f_roomy[-1]).max() > 0.0  # the tool is in the bed
    assert 1 < count_small <= size_small < size_roomy
    np.testing.assert_array_equal(f_small, f_roomy)
    np.testing.assert_array_equal(q_small, q_roomy)


def test_particle_order_does_not_change_the_physics():
    """The same bed stored in another particle order (as a spatial sort would store it): the
    same forces on every particle, up to float32 summation order."""
    n = _bed_builder()[1]
    perm = np.random.default_rng(3).permutation(n)
    forces = []
    for order in (None, perm):
        model = _bed_builder(order=order)[0].finalize("cpu")
        state, solver = model.state(), wd.Solver(model)
        dt = 0.3 * model.rayleigh_time_step
        solver.advance(state, dt, 60)
        f = state.particle_f.numpy().copy()
        q = state.particle_q.numpy().copy()
        if order is not None:  # back to the first order
            inverse = np.argsort(order)
            f, q = f[inverse], q[inverse]
        forces.append((f, q, state.mesh_force(model).copy()))
    (f0, q0, m0), (f1, q1, m1) = forces
    np.testing.assert_allclose(q1, q0, atol=1e-7)
    scale = np.abs(f0).max()
    np.testing.assert_allclose(f1, f0, atol=1e-3 * scale)
    np.testing.assert_allclose(m1, m0, atol=1e-3 * np.abs(m0).max())


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0)], ids=["overlapping", "side-by-side"])
def test_many_worlds_run_as_each_alone(offset):
    """Three copies of the bed (with its box and tool) in one model, in the same place or side
    by side: each world evolves as the bed alone -- no particle or boundary of one world
    touches another's. Side by side, coordinates near 1 m round differently in float32 than
    near 0, and a granular bed amplifies rounding, so that case is compared over fewer steps."""
    steps = 150 if offset[0] == 0.0 else 30
    single, n = _bed_builder()
    model = single.finalize("cpu")
    state, solver = model.state(), wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    solver.advance(state, dt, steps)
    alone = state.particle_q.numpy().copy()
    alone_force = state.mesh_force(model).copy()

    many = wd.ModelBuilder()
    worlds = [many.add_builder(_bed_builder()[0], offset=np.multiply(offset, w)) for w in range(3)]
    assert worlds == [0, 1, 2]
    model = many.finalize("cpu")
    assert model.world_count == 3 and model.particle_count == 3 * n and model.mesh_count == 3
    state, solver = model.state(), wd.Solver(model)
    solver.advance(state, dt, steps)
    q = state.particle_q.numpy()
    force = state.mesh_force(model)
    for w in range(3):
        np.testing.assert_allclose(q[w * n:(w + 1) * n] - np.multiply(offset, w), alone, atol=2e-6)
        if offset[0] == 0.0:  # the tool's first touch is not resolved to float32 at 1 m from the origin
            np.testing.assert_allclose(force[w], alone_force[0], atol=2e-3 * np.abs(alone_force).max())


def test_add_builder_refuses_a_different_material_of_the_same_name():
    a, _ = _bed_builder()
    b = wd.ModelBuilder()
    b.add_material(soft_material(shear=2.0e6))
    with pytest.raises(wd.ConfigError, match="material 'soil' is defined differently"):
        b.add_builder(a)


@pytest.mark.parametrize("spare", [None, 0])
def test_graphs_give_the_plain_launch_results(monkeypatch, spare, device):
    """advance() replaying captured graphs (conditional rebuild nodes) against plain launches
    on the same device -- a CUDA graph on a GPU, the graph Warp records and replays on the CPU --,
    pairs gathered (no atomics in the pair forces, so that a GPU run repeats bit for bit):
    identical particle states, rebuilds and step count. Boundary reactions are float atomic sums
    (on a GPU their order varies from run to run), so they agree to rounding only. Rows of no
    spare room overflow often: spill chunks and relists nested in the rebuild's conditional
    node, and host layouts, give the same run."""
    import warpdem.contacts

    if spare is not None:
        monkeypatch.setattr(warpdem.contacts, "ROW_SPARE", spare)
        monkeypatch.setattr(warpdem.contacts, "SPILL_SPARE", spare)
    runs = []
    for use_graph in (True, False):
        model = _bed_builder()[0].finalize(device)
        state, solver = wd.State(model, initial_slots=2), wd.Solver(model, use_graph=use_graph, gather_pairs=True)
        assert solver.use_graph == use_graph
        dt = 0.3 * model.rayleigh_time_step
        log = wd.BoundaryLog(model, 300)
        solver.advance(state, dt, 300, log)
        assert bool(solver._graphs) == use_graph  # the graphs ran (or none was captured)
        runs.append((state.particle_q.numpy(), solver.reaction_log(log, 300)[0], solver.rebuild_count,
                     state.step_count, state.time, state.contact_list.slice_start.numpy(),
                     (solver.row_spill_count, solver.row_layout_count)))
    (qa, fa, ra, na, ta, ka, sa), (qb, fb, rb, nb, tb, kb, sb) = runs
    assert ra == rb > 5 and na == nb == 300 and ta == tb and sa == sb
    if spare == 0:
        assert sa[0] > 5
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(qa, qb)
    np.testing.assert_allclose(fa, fb, rtol=1e-5, atol=1e-6 * np.abs(fa).max())


@pytest.mark.gpu
def test_mesh_pass_beside_the_pair_kernel_gives_the_serial_results():
    """On CUDA the tool-mesh pass runs on a second stream beside the pair kernel (forked and
    joined inside the captured graphs' conditional nodes); run on the main stream after it
    instead, the particle states and the tool force are the same (pairs gathered: a GPU run
    repeats bit for bit)."""
    runs = []
    for beside in (True, False):
        model = _bed_builder()[0].finalize("cuda:0")
        state, solver = model.state(), wd.Solver(model, gather_pairs=True)
        assert solver.use_graph and solver._mesh_stream is not None
        if not beside:
            solver._mesh_stream = None
        dt = 0.3 * model.rayleigh_time_step
        log = wd.BoundaryLog(model, 300)
        solver.advance(state, dt, 300, log)
        runs.append((state.particle_q.numpy(), solver.reaction_log(log, 300)[0], solver.rebuild_count))
    (qa, fa, ra), (qb, fb, rb) = runs
    assert ra == rb > 5
    np.testing.assert_array_equal(qa, qb)
    np.testing.assert_allclose(fa, fb, rtol=1e-5, atol=1e-6 * np.abs(fa).max())


def test_spatial_order_is_a_permutation_that_keeps_neighbours_close():
    from warpdem.grid import spatial_order

    rng = np.random.default_rng(0)
    q = rng.uniform(0.0, 0.1, (4000, 3))
    order = spatial_order(q, 0.01)
    assert np.array_equal(np.sort(order), np.arange(len(q)))
    step = np.linalg.norm(np.diff(q[order], axis=0), axis=1)
    random_step = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert np.median(step) < 0.25 * np.median(random_step)  # consecutive particles are near in space


def test_pairs_once_agree_with_gathering(device):
    """Each pair evaluated once, by the particle that lists it, which adds the partner's force too (plain
    additions on the CPU, where a launch runs on one thread; vector float reductions on a GPU,
    whose order varies from run to run), against every pair gathered twice, once per particle:
    the same motion to rounding over 100 steps, and the same forces, torques and tool force."""
    runs = []
    for gather in (False, True):
        model = _bed_builder()[0].finalize(device)
        state, solver = model.state(), wd.Solver(model, gather_pairs=gather)
        dt = 0.3 * model.rayleigh_time_step
        solver.advance(state, dt, 100)
        runs.append((state.particle_q.numpy().copy(), state.particle_f.numpy().copy(),
                     state.particle_torque.numpy().copy(), state.mesh_force(model).copy()))
    (q0, f0, t0, m0), (q1, f1, t1, m1) = runs
    np.testing.assert_allclose(q1, q0, atol=1e-7)
    np.testing.assert_allclose(f1, f0, atol=1e-4 * np.abs(f0).max())
    np.testing.assert_allclose(t1, t0, atol=1e-4 * np.abs(t0).max())
    np.testing.assert_allclose(m1, m0, atol=1e-4 * np.abs(m0).max())


def test_particles_of_several_materials_keep_their_order():
    """One material per particle: the model holds them in the order given (a bed stored in cell
    order stays so), each with its own material; a count that does not match is refused."""
    b = wd.ModelBuilder()
    b.add_material(soft_material())
    b.add_material(wd.Material("clay", density=2000.0, poisson_ratio=0.3, shear_modulus=2.0e6))
    q = np.arange(15, dtype=float).reshape(5, 3) * 0.01
    assert b.add_particles(q, 0.002, ["soil", "clay", "clay", "soil", 1]) == range(0, 5)
    model = b.finalize("cpu")
    np.testing.assert_array_equal(model.initial_particle_q, q.astype(np.float32))
    names = [model.materials[k].name for k in model.particle_material.numpy()]
    assert names == ["soil", "clay", "clay", "soil", "clay"]
    with pytest.raises(wd.ConfigError, match="one per particle"):
        wd.ModelBuilder().add_particles(q, 0.002, ["soil", "clay"])


def test_velocity_damping_decays_exponentially(device):
    """The solver's velocity damping c (1/s) scales a free particle's velocity and spin by
    exp(-c dt) each step: after n steps v = v0 exp(-c n dt), and the position follows the sum
    of the damped velocities (symplectic Euler: x moves by the step's velocity before it is
    damped)."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(soft_material())
    v0, w0 = np.array([0.3, -0.1, 0.2]), np.array([1.0, 2.0, -3.0])
    b.add_particles(np.array([[0.0, 0.0, 0.0]]), np.array([R]), "soil", velocities=v0[None],
                    angular_velocities=w0[None])
    model = b.finalize(device)
    c, dt, n = 40.0, 1e-4, 250
    solver, state = wd.Solver(model, velocity_damping=c), model.state()
    solver.advance(state, dt, n)
    decay = np.exp(-c * dt)
    np.testing.assert_allclose(state.particle_qd.numpy()[0], v0 * decay ** n, rtol=2e-5)
    np.testing.assert_allclose(state.particle_omega.numpy()[0], w0 * decay ** n, rtol=2e-5)
    np.testing.assert_allclose(state.particle_q.numpy()[0], v0 * dt * np.sum(decay ** np.arange(n)), rtol=2e-5)
    assert solver.describe()["velocity_damping_per_s"] == c


def test_velocity_damping_leaves_fixed_particles_alone(device):
    """A fixed (kinematic) particle keeps its prescribed velocity under the solver's velocity
    damping, and moves by it, while a free one beside it is damped."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(soft_material())
    v0, w0 = np.array([0.3, -0.1, 0.2]), np.array([1.0, 2.0, -3.0])
    b.add_particles(np.array([[0.0, 0.0, 0.0]]), np.array([R]), "soil", velocities=v0[None],
                    angular_velocities=w0[None], fixed=True)
    b.add_particles(np.array([[0.0, 0.1, 0.0]]), np.array([R]), "soil", velocities=v0[None],
                    angular_velocities=w0[None])
    model = b.finalize(device)
    c, dt, n = 40.0, 1e-4, 250
    solver, state = wd.Solver(model, velocity_damping=c), model.state()
    solver.advance(state, dt, n)
    np.testing.assert_array_equal(state.particle_qd.numpy()[0], v0.astype(np.float32))
    np.testing.assert_array_equal(state.particle_omega.numpy()[0], w0.astype(np.float32))
    np.testing.assert_allclose(state.particle_q.numpy()[0], v0 * dt * n, rtol=2e-5)
    np.testing.assert_allclose(state.particle_qd.numpy()[1], v0 * np.exp(-c * dt * n), rtol=2e-5)


def test_velocity_damping_decays_a_body_as_a_sphere(device):
    """A free multi-sphere body's velocity and angular momentum decay by the law of free spheres
    (exp(-c dt) each step, after the pose update), and its components move with it."""
    from warpdem.shapes import MultiSphereTemplate

    template = MultiSphereTemplate("triple", [(0, 0, 0), (0.0025, 0, 0), (0.0, 0.0018, 0.0008)],
                                   [R, 0.8 * R, 0.6 * R])
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(soft_material())
    v0 = np.array([0.3, -0.1, 0.2])
    b.add_bodies(template, [(0.0, 0.0, 0.0)], "soil", velocities=[v0], angular_velocities=[(3.0, 30.0, -5.0)])
    model = b.finalize(device)
    c, dt, n = 40.0, 5e-5, 500  # within 0.4 of the body's Rayleigh step (2.5e-4 s)
    solver, state = wd.Solver(model, velocity_damping=c), model.state()
    L0 = state.body_angular_momentum.numpy()[0].astype(float)
    x0 = state.body_q.numpy()[0].astype(float)
    solver.advance(state, dt, n)
    decay = np.exp(-c * dt)
    np.testing.assert_allclose(state.body_qd.numpy()[0], v0 * decay ** n, rtol=2e-5)
    np.testing.assert_allclose(state.body_angular_momentum.numpy()[0], L0 * decay ** n, rtol=2e-5)
    np.testing.assert_allclose(state.body_q.numpy()[0] - x0, v0 * dt * np.sum(decay ** np.arange(n)), rtol=2e-5)
    # the components' velocities are the body's: v_b + w x r
    r = state.particle_q.numpy().astype(float) - state.body_q.numpy()[0]
    w = state.body_omega.numpy()[0].astype(float)
    np.testing.assert_allclose(state.particle_qd.numpy(), state.body_qd.numpy()[0] + np.cross(w, r),
                               rtol=1e-5, atol=1e-7)


def test_velocity_damping_out_of_range_is_refused():
    model = _bed_builder()[0].finalize("cpu")
    with pytest.raises(wd.ConfigError, match=r"velocity_damping = -1.*1/s.*\[0, inf\)"):
        wd.Solver(model, velocity_damping=-1.0)
