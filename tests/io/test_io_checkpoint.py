"""Checkpoints: generic capture of State and Solver, byte-exact restore, atomic writes, rotation."""
import json

import numpy as np
import pytest
import warp as wp
from toy import ToyExperiment

from warpdem.contacts import ContactList
from warpdem.io import checkpoint as ck


def _stepped(steps=60):
    model, state, solver = ToyExperiment(nx=6, ny=4, nz=2).prepare("cpu")
    dt = ToyExperiment().dt
    for _ in range(steps):
        solver.step(state, dt)
    return model, state, solver, dt


def _same(a, b):
    """Equal content, field by field for struct arrays (padding bytes are not data)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.names:
        return a.shape == b.shape and all(_same(a[n], b[n]) for n in a.dtype.names)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def test_every_state_array_and_scalar_round_trips_and_the_run_continues_bit_identically(tmp_path):
    model, state, solver, dt = _stepped()
    path = ck.write_checkpoint(tmp_path, 60, state, solver, extra={"note": "x"})
    fresh_state, fresh_solver = model.state(), type(solver)(model)
    ckpt = ck.read_checkpoint(path)
    assert ckpt.step == 60 and ckpt.extra == {"note": "x"}
    ck.restore_checkpoint(ckpt, fresh_state, fresh_solver)
    saved, restored = state.to_arrays(), fresh_state.to_arrays()
    assert saved.keys() == restored.keys()
    for name, value in saved.items():
        assert _same(value, restored[name]), name
    for obj, fresh in ((state, fresh_state), (state.contact_list, fresh_state.contact_list)):
        for name, kind in obj.SCALARS:
            assert getattr(fresh, name) == getattr(obj, name) and type(getattr(fresh, name)) is kind, name
    assert state.contact_list.history.numpy().dtype.names  # an array of Warp structs was among them
    np.testing.assert_array_equal(fresh_state.contact_list.need_rebuild.numpy(),
                                  state.contact_list.need_rebuild.numpy())
    assert fresh_solver.rebuild_count == solver.rebuild_count
    assert fresh_solver.row_layout_count == solver.row_layout_count
    assert fresh_solver._dt_checked == solver._dt_checked
    for _ in range(40):
        solver.step(state, dt)
        fresh_solver.step(fresh_state, dt)
    for name in ("particle_q", "particle_qd", "particle_omega", "boundary_force"):
        assert getattr(state, name).numpy().tobytes() == getattr(fresh_state, name).numpy().tobytes(), name


# the contact list's work arrays of one update: not content
_WORK = set(ContactList.WORK_ARRAYS)


def test_every_device_array_of_a_state_is_in_its_checkpoint():
    """State.to_arrays names its arrays explicitly: an array added to the State or its contact
    list must be added there too (or be one of the list's work arrays)."""
    _model, state, _solver, _ = _stepped(5)
    saved = state.to_arrays()
    held = {name for name, v in vars(state).items() if isinstance(v, wp.array)}
    held |= {f"contact_list.{name}" for name, v in vars(state.contact_list).items()
             if isinstance(v, wp.array) and name not in _WORK}
    scalars = {name for name, v in saved.items() if v.ndim == 0}
    assert held == saved.keys() - scalars
    assert {"time", "step_count", "bonds_once", "contact_list.half_list", "contact_list.headroom",
            "contact_list.last_overflow_step"} == scalars


def test_a_checkpoint_that_lacks_an_array_of_the_state_is_refused(tmp_path):
    model, state, solver, _ = _stepped(5)
    payload = ck.snapshot(5, state, solver)
    del payload["state/contact_list.history"]
    meta = json.loads(str(payload["meta"]))
    meta["state"]["names"].remove("contact_list.history")
    payload["meta"] = np.array(json.dumps(meta))
    ck.write_snapshot(tmp_path, payload)
    with pytest.raises(ck.CheckpointError, match="contact_list.history"):
        ck.restore_checkpoint(ck.latest_checkpoint(tmp_path), model.state())
    fresh = model.state()  # the complete checkpoint restores into it
    ck.write_checkpoint(tmp_path / "whole", 5, state, solver)
    ck.restore_checkpoint(ck.latest_checkpoint(tmp_path / "whole"), fresh)
    assert _same(fresh.contact_list.history.numpy(), state.contact_list.history.numpy())


def test_keeps_the_newest_two_and_skips_temporary_and_damaged_files(tmp_path):
    model, state, solver, _ = _stepped(2)
    for step in (10, 20, 30, 40):
        ck.write_checkpoint(tmp_path, step, state, solver)
    assert [p.name for p in ck.list_checkpoints(tmp_path)] == ["step_000000000030.npz", "step_000000000040.npz"]
    (tmp_path / ".step_000000000050.npz.123.tmp").write_bytes(b"half a checkpoint")  # killed mid-write
    assert ck.latest_checkpoint(tmp_path).step == 40
    ck.checkpoint_path(tmp_path, 40).write_bytes(b"garbage")  # damaged newest: fall back
    assert ck.latest_checkpoint(tmp_path).step == 30


def test_a_write_that_fails_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    model, state, solver, _ = _stepped(2)
    ck.write_checkpoint(tmp_path, 10, state, solver)

    def boom(f, **arrays):
        f.write(b"PK partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ck.np, "savez", boom)
    with pytest.raises(OSError):
        ck.write_checkpoint(tmp_path, 20, state, solver)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["step_000000000010.npz"]  # no temp file left
    assert ck.latest_checkpoint(tmp_path).step == 10


def test_solver_configuration_is_not_checkpointed(tmp_path):
    """How a solver runs on its device (graphs, pair evaluation) belongs to the solver that a
    checkpoint is restored into: a CPU checkpoint resumed on a GPU must gather its pairs there."""
    model, state, solver, _ = _stepped(5)
    payload = ck.snapshot(5, state, solver)
    saved = {k.split("/", 1)[1] for k in payload if k.startswith("solver/")}
    assert saved == {"rebuilds", "mesh_relists", "row_spills", "row_layouts", "checked_time_step_s"}
    assert not saved & {"profile", "use_graph", "gather_pairs", "pairs_once", "local_rebuild"}
    # the state says how its list is kept, so that a solver of the other pair scheme relists it
    assert payload["state/contact_list.half_list"][()] is np.True_  # the CPU evaluates pairs once


def test_bonds_round_trip_and_the_run_continues_bit_identically(tmp_path):
    """A bonded block's bond rows, states and broken bits, and whether each bond is held once,
    come back from a checkpoint; the restored run breaks the same bonds and moves bit for bit."""
    from helpers import BOND_R as R
    from helpers import bonded_cluster

    state, solver, dt = bonded_cluster(False, speed=0.05)
    solver.form_bonds(state, gap=0.05 * R)
    solver.advance(state, dt, 50)
    path = ck.write_checkpoint(tmp_path, 50, state, solver)
    fresh_state, fresh_solver = solver.model.state(), type(solver)(solver.model, max_rayleigh_fraction=1.0)
    ck.restore_checkpoint(ck.read_checkpoint(path), fresh_state, fresh_solver)
    assert fresh_state.bonds_once and fresh_state.bond_total == state.bond_total
    assert fresh_state.bonds_broken == state.bonds_broken > 0
    solver.advance(state, dt, 50)
    fresh_solver.advance(fresh_state, dt, 50)
    assert fresh_state.bonds_broken == state.bonds_broken
    assert fresh_state.particle_q.numpy().tobytes() == state.particle_q.numpy().tobytes()


def test_a_checkpoint_refuses_a_strided_view():
    """A checkpoint holds storage: a lane view of a packed array (what ``Model.particle_radius``
    is) is refused by name, while a host copy of it is the lane's values."""
    from types import SimpleNamespace

    from warpdem.device_arrays import host_arrays, host_copy, lane_view

    packed = wp.array(np.arange(12, dtype=np.float32).reshape(3, 4), dtype=wp.vec4, device="cpu")
    view = lane_view(packed, 3, float)
    np.testing.assert_array_equal(host_copy(view), [3.0, 7.0, 11.0])
    with pytest.raises(ValueError, match="radius: a non-contiguous view"):
        host_arrays(SimpleNamespace(radius=view), ["radius"], [])
