"""Runs as worlds of one model (warpdem.run.run_worlds, validate(worlds=...)): each world writes
the folder a run of its own writes, the first world is that run bit for bit, and the others
start from their own settled beds, walls and tools."""
import csv
import json
import os
import signal
from pathlib import Path

import h5py
import numpy as np
import pytest

import warpdem.run as wrun
from warpdem.errors import ConfigError
from warpdem.run import RunInterrupted, pack_key, run_experiment, run_worlds
from warpdem.scenes.calibration import load_any_scene
from warpdem.sweep.folder import folder_is_complete
from warpdem.validation import COLUMNS, load_measured, validate

TINY = Path(__file__).resolve().parents[1] / "loop" / "tiny_bin.toml"
SHORT = ["opener.stop_before_wall_m=0.25"]  # a short pass: the tool enters and cuts for about 0.1 s
CONDITIONS = ["opener.shape.rake_angle_deg=30.0;opener.depth_m=0.007",
              "opener.shape.rake_angle_deg=90.0;opener.depth_m=0.013",
              "opener.shape.rake_angle_deg=60.0;opener.depth_m=0.013"]


FIRST_STEPS = 50
"""Steps before any world of the tests' packs has moved half a skin (no rebuild of the lists)."""


BONDED = ("bonding.enabled=true", "bonding.bond_radius_m=0.00125", "bonding.normal_stiffness_N_per_m3=1e9",
          "bonding.shear_stiffness_N_per_m3=5e8", "bonding.critical_normal_stress_Pa=5e4",
          "bonding.critical_shear_stress_Pa=2.5e4")


def quiet(_msg: str) -> None:
    pass


def _scene(condition: str, *more: str):
    return load_any_scene(TINY, [*SHORT, *condition.split(";"), *more])


def _h5(folder: Path) -> dict[str, np.ndarray]:
    with h5py.File(folder / "results.h5", "r") as f:
        return {"step_force": f["tools/step_force"][:], "final": f["final/position"][:],
                "frame0": f["frames/position"][0]}


@pytest.fixture(scope="module")
def beds(tmp_path_factory):
    return tmp_path_factory.mktemp("beds")


@pytest.fixture(scope="module")
def packed(tmp_path_factory, beds):
    """Condition 1 of seed 1 (A) and condition 0 of seed 2 (B) alone; A packed with A again
    (``pair``); A, A and B packed (``trio``)."""
    root = tmp_path_factory.mktemp("worlds")
    a, b = (CONDITIONS[1], "seed=1"), (CONDITIONS[0], "seed=2")
    for name, (c, seed) in (("alone_a", a), ("alone_b", b)):
        run_experiment(_scene(c, seed), root / name, usd=False, progress=False, cache_dir=beds, log=quiet)
    pair = run_worlds([_scene(*a), _scene(*a)], [root / "pair0", root / "pair1"], cache_dir=beds, log=quiet)
    trio = run_worlds([_scene(*a), _scene(*a), _scene(*b)], [root / "trio0", root / "trio1", root / "trio2"],
                      cache_dir=beds, log=quiet)
    return root, pair, trio


def test_a_world_beside_its_copy_is_its_run_alone_bit_for_bit(packed):
    """Two copies of one run move alike, so the packed model rebuilds its contact lists at the
    steps the run alone does: world 0 is that run to the bit, and world 1's particles are world
    0's. World 1's tool force is summed over its particles at other indices of the packed model,
    which changes its last bits only."""
    root, pair, _ = packed
    alone, w0, w1 = _h5(root / "alone_a"), _h5(root / "pair0"), _h5(root / "pair1")
    assert np.array_equal(alone["step_force"], w0["step_force"]) and np.array_equal(alone["final"], w0["final"])
    assert np.array_equal(w0["final"], w1["final"])
    scale = np.abs(w0["step_force"]).max()
    assert scale > 0.1  # the tool cuts
    assert np.abs(w1["step_force"] - w0["step_force"]).max() < 1e-6 * scale
    assert pair[0].metrics == json.loads((root / "alone_a" / "metrics.json").read_text())


def test_worlds_of_other_beds_start_from_their_own_and_never_touch_each_other(packed):
    """Beside a world of another bed, each world starts from its own settled bed, walls and
    tool (frame 0 and the first steps' tool forces are its run alone's) and the copies stay
    each other's to the bit: no particle, wall or tool of one world touches another's. The
    contact lists of the whole model are rebuilt when any world's particles have moved far
    enough, at other steps than a run alone; a rebuild lists the same contacts in another
    order, so a world then drifts from its run alone by rounding, as a DEM run on another
    machine does."""
    root, _, trio = packed
    for world, alone in ((0, "alone_a"), (1, "alone_a"), (2, "alone_b")):
        w, a = _h5(root / f"trio{world}"), _h5(root / alone)
        assert np.array_equal(w["frame0"], a["frame0"])
        scale = np.abs(a["step_force"]).max()
        assert np.abs(w["step_force"][:FIRST_STEPS] - a["step_force"][:FIRST_STEPS]).max() < 1e-6 * scale
    assert np.array_equal(_h5(root / "trio0")["final"], _h5(root / "trio1")["final"])


def test_every_world_writes_a_complete_run_folder_that_says_which_world(packed):
    root, _, trio = packed
    for w, r in enumerate(trio):
        folder = root / f"trio{w}"
        rec = json.loads((folder / "run.json").read_text())
        assert rec["status"] == "complete" and folder_is_complete(folder, quiet) is not None
        assert rec["worlds"]["count"] == 3 and rec["worlds"]["world"] == w
        assert rec["options"]["checkpoints"] is False and not list((folder / "checkpoints").glob("*.npz"))
        assert (folder / "metrics.json").is_file() and (folder / "forces.csv").is_file()
        assert rec["particle_count"] == r.particle_count
    assert json.loads((root / "trio2" / "run.json").read_text())["config"]["seed"] == 2
    assert trio[2].metrics["undisturbed_voidage"] == json.loads(
        (root / "alone_b" / "metrics.json").read_text())["undisturbed_voidage"]


def test_the_pack_key_groups_the_conditions_of_a_scene_and_their_seeds():
    keys = {pack_key(_scene(c, f"seed={s}")) for c in CONDITIONS for s in (1, 2)}
    assert len(keys) == 1 and None not in keys
    assert pack_key(_scene(CONDITIONS[0], "interactions.0.rolling_friction=0.3")) not in keys
    assert pack_key(_scene(CONDITIONS[0], *BONDED)) not in keys | {None}


def test_bonded_beds_pack_with_the_bonds_of_each_world_its_own(tmp_path, beds):
    """Bonds form along the packed model's contact list, which never pairs particles of two
    worlds: each world holds the bonds its run alone forms, breaks them as it does (two copies
    are the run alone to the bit) and counts its own."""
    alone = run_experiment(_scene(CONDITIONS[1], "seed=1", *BONDED), tmp_path / "alone", usd=False, progress=False,
                           cache_dir=beds, log=quiet)
    other = _scene(CONDITIONS[0], "seed=2", *BONDED)
    packed = run_worlds([_scene(CONDITIONS[1], "seed=1", *BONDED), _scene(CONDITIONS[1], "seed=1", *BONDED)],
                        [tmp_path / "w0", tmp_path / "w1"], cache_dir=beds, log=quiet)
    a, w0, w1 = _h5(tmp_path / "alone"), _h5(tmp_path / "w0"), _h5(tmp_path / "w1")
    assert np.array_equal(a["step_force"], w0["step_force"]) and np.array_equal(a["final"], w0["final"])
    assert np.array_equal(w0["final"], w1["final"])
    assert packed[0].metrics == alone.metrics
    assert packed[1].metrics["broken_bond_fraction"] == alone.metrics["broken_bond_fraction"] > 0  # the tool breaks

    def bonds(folder):
        with h5py.File(folder / "results.h5", "r") as f:
            return int(f["final"].attrs["bonds_total"]), int(f["final"].attrs["bonds_broken"])

    pair = run_worlds([_scene(CONDITIONS[1], "seed=1", *BONDED), other], [tmp_path / "t0", tmp_path / "t1"],
                      cache_dir=beds, log=quiet)
    assert bonds(tmp_path / "t0")[0] == bonds(tmp_path / "alone")[0] > 0  # beside another bed: its own bonds
    assert bonds(tmp_path / "t1")[0] > 0 and pair[1].metrics["broken_bond_fraction"] > 0


def test_worlds_that_cannot_run_together_are_refused(tmp_path, beds):
    with pytest.raises(ConfigError, match="a folder twice"):
        run_worlds([_scene(CONDITIONS[0]), _scene(CONDITIONS[1])], [tmp_path / "a", tmp_path / "a"], log=quiet)
    with pytest.raises(ConfigError, match="one folder each"):
        run_worlds([_scene(CONDITIONS[0])], [], log=quiet)
    with pytest.raises(ConfigError, match="defined differently|set differently"):
        run_worlds([_scene(CONDITIONS[0]), _scene(CONDITIONS[0], "interactions.2.static_friction=0.4")],
                   [tmp_path / "b", tmp_path / "c"], cache_dir=beds, log=quiet)
    assert json.loads((tmp_path / "b" / "run.json").read_text())["status"] == "failed"


def test_worlds_of_other_time_steps_run_as_models_of_their_own(tmp_path, beds):
    steps = (None, "run.time_step_fraction=0.2", None)
    results = run_worlds([_scene(CONDITIONS[k], *([s] if s else [])) for k, s in enumerate(steps)],
                         [tmp_path / f"w{k}" for k in range(3)], cache_dir=beds, log=quiet)
    worlds = [json.loads((tmp_path / f"w{k}" / "run.json").read_text())["worlds"] for k in range(3)]
    assert [(w["count"], w["world"]) for w in worlds] == [(2, 0), (1, 0), (2, 1)]
    assert [r.status for r in results] == ["complete"] * 3
    assert results[1].steps > results[0].steps == results[2].steps


def _measured(folder: Path) -> Path:
    path = folder / "measured.csv"
    (folder / TINY.name).write_text(TINY.read_text())
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for c in CONDITIONS:
            w.writerow(["synthetic", "", "", TINY.name, ";".join([*SHORT, c]), "draught_mean_N", "value", "1.0", "N",
                        "0.03", "", "", ""])
    return path


def test_validate_packs_the_runs_it_has_not_made_and_reads_them_as_its_own(tmp_path, beds):
    data = load_measured(_measured(tmp_path))
    said: list[str] = []
    packed = validate(data, "paper", out_dir=tmp_path / "packed", seeds=[1, 2], worlds=4, plots=False,
                      cache_dir=beds, write_report=False, log=said.append)
    assert [r.status for r in packed.runs] == ["ran"] * 6
    assert not [p for r in packed.runs for p in r.out_dir.glob("*.png")]  # plots=False: the runs draw none
    assert json.loads((packed.runs[0].out_dir / "run.json").read_text())["options"]["plots"] is False
    assert sum("4 runs as worlds of one model" in m for m in said) == 1
    assert sum("2 runs as worlds of one model" in m for m in said) == 1
    counts = sorted(json.loads((r.out_dir / "run.json").read_text())["worlds"]["count"] for r in packed.runs)
    assert counts == [2, 2, 4, 4, 4, 4]
    again = validate(data, "paper", out_dir=tmp_path / "packed", seeds=[1, 2], worlds=4, cache_dir=beds,
                     write_report=False, log=quiet)
    assert [r.status for r in again.runs] == ["reused"] * 6
    assert [r.simulated for r in again.rows] == [r.simulated for r in packed.rows]
    with pytest.raises(ConfigError, match="worlds = 0"):
        validate(data, "paper", out_dir=tmp_path / "packed", worlds=0, write_report=False, log=quiet)


def test_an_interrupted_pack_is_recorded_in_every_folder_and_runs_again(tmp_path, beds, monkeypatch):
    real = wrun._Worlds.observe
    calls = []

    def signalled(self, run):
        calls.append(run.step)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, run)

    monkeypatch.setattr(wrun._Worlds, "observe", signalled)
    data = load_measured(_measured(tmp_path))
    with pytest.raises(RunInterrupted, match="keep no checkpoints"):
        validate(data, "paper", out_dir=tmp_path / "out", seeds=[1], worlds=3, cache_dir=beds, write_report=False,
                 log=quiet)
    folders = sorted((tmp_path / "out" / "runs").iterdir())
    assert len(folders) == 3
    assert [json.loads((f / "run.json").read_text())["status"] for f in folders] == ["interrupted"] * 3
    monkeypatch.undo()
    result = validate(data, "paper", out_dir=tmp_path / "out", seeds=[1], worlds=1, cache_dir=beds,
                      write_report=False, log=quiet)
    assert [r.status for r in result.runs] == ["ran"] * 3


def test_worlds_run_on_every_device(tmp_path, beds, device):
    """A pack of two copies on each device: complete folders, the same start, and tool forces
    that agree over the first steps (on CUDA the sums of atomic adds differ in their last bits
    from run to run, so the copies drift apart later)."""
    results = run_worlds([_scene(CONDITIONS[1], "seed=1"), _scene(CONDITIONS[1], "seed=1")],
                         [tmp_path / "w0", tmp_path / "w1"], device=device, cache_dir=beds, log=quiet)
    assert [r.status for r in results] == ["complete", "complete"] and results[0].device == device
    w0, w1 = _h5(tmp_path / "w0"), _h5(tmp_path / "w1")
    assert np.array_equal(w0["frame0"], w1["frame0"])
    scale = np.abs(w0["step_force"]).max()
    assert np.abs(w1["step_force"][:FIRST_STEPS] - w0["step_force"][:FIRST_STEPS]).max() < 1e-4 * scale


def test_multi_sphere_bodies_pack_like_spheres(tmp_path, beds):
    """Dual spheres (bodies of two spheres, each world's bodies after the last world's): two
    copies packed are the run alone to the bit, bodies and all."""
    shape = ('layers.0.shape.template="dual_sphere"', "layers.0.shape.center_distance_ratio=0.35")
    alone = run_experiment(_scene(CONDITIONS[1], "seed=1", *shape), tmp_path / "alone", usd=False, progress=False,
                           cache_dir=beds, log=quiet)
    packed = run_worlds([_scene(CONDITIONS[1], "seed=1", *shape) for _ in range(2)], [tmp_path / "w0", tmp_path / "w1"],
                        cache_dir=beds, log=quiet)
    a, w0, w1 = _h5(tmp_path / "alone"), _h5(tmp_path / "w0"), _h5(tmp_path / "w1")
    assert np.array_equal(a["step_force"], w0["step_force"]) and np.array_equal(a["final"], w0["final"])
    assert np.array_equal(w0["final"], w1["final"])
    assert packed[0].metrics == alone.metrics
