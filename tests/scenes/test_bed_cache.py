"""Settled-bed cache: keyed on the engine, checksummed, damaged files named and re-settled (CPU, tiny bed)."""
import shutil

import numpy as np
import pytest

import warpdem as wd
from warpdem.scenes import soil_bin
from warpdem.scenes.soil_bin import Layer, SettledBed, SettleSettings, SizeDistribution, SoilBin

SOIL = wd.Material("soil", density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6)
STEEL = wd.Material("steel", density=7865.0, poisson_ratio=0.3, shear_modulus=7.9e10)
PAIRS = {("soil", "soil"): wd.Interaction(0.6, 0.6, 0.4), ("soil", "steel"): wd.Interaction(0.6, 0.6, 0.05)}
FAST = SettleSettings(min_time_s=0.01, kinetic_energy_threshold_J_per_kg=1e-4)


def tiny_bin() -> SoilBin:
    """One layer of a few hundred 5 mm spheres."""
    layers = [Layer(name="soil", tag=1, depth_range_m=[0.0, 0.02], material="soil",
                    size=SizeDistribution("uniform", min_diameter_m=0.0045, max_diameter_m=0.005))]
    return SoilBin(length_m=0.06, width_m=0.04, height_m=0.02, layers=layers,
                   materials={"soil": SOIL, "steel": STEEL}, interactions=PAIRS, wall_material="steel",
                   settle=FAST, seed=0)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A settled bed and the cache file it was saved to (kept pristine: tests copy it)."""
    cache = tmp_path_factory.mktemp("beds")
    bed = tiny_bin().generate("cpu", cache_dir=cache)
    assert not bed.info["loaded_from_cache"] and 100 < bed.count < 1000
    return bed, tiny_bin().cache_path(cache)


@pytest.fixture
def cache(saved, tmp_path):
    """A cache folder holding a copy of the saved bed's file."""
    shutil.copy(saved[1], tmp_path / saved[1].name)
    return tmp_path


def counting_fill(monkeypatch) -> list:
    """Count the settles ``generate`` runs (the real settle still runs)."""
    calls = []
    real = SoilBin._fill

    def fill(self, device, log, settle):
        calls.append(settle)
        return real(self, device, log, settle)

    monkeypatch.setattr(SoilBin, "_fill", fill)
    return calls


def resave_tampered(path, change) -> None:
    """Rewrite the file with ``change`` applied to its arrays, keeping the checksum it holds."""
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    change(arrays)
    np.savez_compressed(path, **arrays)


def test_the_key_covers_the_engine_source_and_warp(monkeypatch):
    key = tiny_bin().cache_key()
    monkeypatch.setattr(soil_bin, "engine_source_hash", lambda: "0" * 64)
    other_source = tiny_bin().cache_key()
    assert other_source != key
    monkeypatch.setattr(soil_bin.wp.config, "version", "0.0.0")
    assert tiny_bin().cache_key() not in (key, other_source)
    monkeypatch.undo()
    assert tiny_bin().cache_key() == key


def test_the_source_hashes_read_the_engine_and_the_analysis():
    from warpdem import provenance

    def files(patterns):
        return {f.relative_to(provenance._PACKAGE).as_posix() for pattern in patterns
                for f in provenance._PACKAGE.glob(pattern)}

    bed = files(soil_bin.BED_ENGINE_SOURCES)
    assert {"solver.py", "contacts.py", "scenes/soil_bin.py", "scenes/insertion.py"} <= bed
    assert any(f.startswith("kernels/") for f in bed)
    run = files(provenance.RUN_ENGINE_SOURCES)
    assert bed <= run and {"run.py", "scenes/openers.py", "runner/writer.py"} <= run
    analysis = files(provenance.ANALYSIS_SOURCES)
    assert {"analysis/voidage.py", "analysis/metrics.py"} <= analysis and not analysis & run
    assert soil_bin.engine_source_hash() == soil_bin.engine_source_hash() == provenance.source_sha256(
        soil_bin.BED_ENGINE_SOURCES)
    sources = provenance.run_sources()
    assert set(sources) == {"engine", "analysis"} and sources["engine"] != soil_bin.engine_source_hash()


def test_an_intact_bed_is_checksummed_and_loads_without_settling(saved, cache, monkeypatch):
    bed, path = saved
    with np.load(cache / path.name, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    assert str(arrays.pop("checksum")) == soil_bin._arrays_checksum(arrays)
    calls = counting_fill(monkeypatch)
    lines = []
    again = tiny_bin().generate("cpu", cache_dir=cache, log=lines.append)
    assert calls == [] and again.info["loaded_from_cache"]
    assert np.array_equal(again.positions, bed.positions) and again.report == bed.report
    assert not any("settling again" in line for line in lines)


def damaged_case(saved, cache, monkeypatch, damage, what):
    """Damage the cached file, build again: one log line naming the file and ``what``, one
    settle, the file replaced by an intact bed equal to the first one."""
    bed, path = saved
    target = cache / path.name
    damage(target)
    damaged = shutil.copy(target, cache / "damaged.npz")
    calls = counting_fill(monkeypatch)
    lines = []
    again = tiny_bin().generate("cpu", cache_dir=cache, log=lines.append)
    named = [line for line in lines if str(target) in line and "settling again" in line]
    assert len(named) == 1 and what in named[0]
    assert calls == [True] and not again.info["loaded_from_cache"]
    assert np.array_equal(again.positions, bed.positions)
    back = SettledBed.load(target)  # replaced: intact again
    assert np.array_equal(back.positions, bed.positions)
    with pytest.raises(soil_bin.BedCacheError, match=what):
        SettledBed.load(damaged)


def test_a_truncated_bed_is_named_and_settled_again(saved, cache, monkeypatch):
    def truncate(p):
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])

    damaged_case(saved, cache, monkeypatch, truncate, "unreadable")


def test_a_bed_with_a_particle_moved_is_named_and_settled_again(saved, cache, monkeypatch):
    def move(arrays):
        arrays["positions"] = arrays["positions"].copy()
        arrays["positions"][0, 2] += 1.0

    damaged_case(saved, cache, monkeypatch, lambda p: resave_tampered(p, move), "checksum mismatch")


def test_a_bed_with_a_particle_missing_is_named_and_settled_again(saved, cache, monkeypatch):
    def remove(arrays):
        for k in ("positions", "radii", "tags", "layer_index", "material_index", "body"):
            arrays[k] = arrays[k][:-1]

    damaged_case(saved, cache, monkeypatch, lambda p: resave_tampered(p, remove), "checksum mismatch")
