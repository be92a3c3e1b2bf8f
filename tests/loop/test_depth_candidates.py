"""The depth-dependent candidates reach the model: on the two-layer tiny bin, whose layers share
one soil material, a density factor gives the bottom layer's grains that much more mass per
volume and leaves the top layer's as it was (a model built, its bed not settled)."""
from pathlib import Path

import numpy as np
import pytest

from warpdem.loop import CANDIDATES
from warpdem.loop.candidates import combined
from warpdem.scenes.config import apply_preset_and_overrides, read_scene_file
from warpdem.scenes.experiment import load_scene

LAYERED = Path(__file__).with_name("tiny_bin_layered.toml")


def _model(overrides):
    model, _state, _solver = load_scene(LAYERED, overrides).prepare("cpu", settle=False)
    return model


def _density_by_tag(model):
    """Tag -> the particle densities (kg/m^3) of its grains: mass / volume, each grain a sphere."""
    mass, radius, tag = (np.asarray(a) for a in (model.particle_mass, model.particle_radius, model.particle_tag))
    rho = mass / (4.0 / 3.0 * np.pi * radius**3)
    return {int(t): rho[tag == t] for t in np.unique(tag)}


def test_a_denser_subsoil_weighs_the_bottom_layers_grains_only():
    table = apply_preset_and_overrides(read_scene_file(LAYERED), str(LAYERED), [])
    soil = float(table["materials"]["soil"]["density_kg_per_m3"])
    over = CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 1.5})
    got = _density_by_tag(_model(over))
    assert set(got) == {1, 2} and min(len(v) for v in got.values()) > 0
    assert got[1] == pytest.approx(soil, rel=1e-5)
    assert got[2] == pytest.approx(1.5 * soil, rel=1e-5)


def test_the_copied_layer_touches_everything_as_the_soil_does_and_a_soil_effect_reaches_it():
    """Every pair of the copy is the soil's own (none falls back to the model's defaults for a
    pair no row sets), and a soil friction switched on together with it sets the copy's too."""
    table = apply_preset_and_overrides(read_scene_file(LAYERED), str(LAYERED), [])
    both = combined(CANDIDATES["subsoil_density"], CANDIDATES["soil_friction"])
    for friction, over in ((None, CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 1.5})),
                           (0.9, both.scene_overrides(table, {"subsoil_density.density_factor": 1.5,
                                                              "soil_friction.static_friction": 0.9}))):
        model = _model(over)
        pairs = {tuple(sorted(it["materials"])): {k: v for k, v in it.items() if k != "materials"}
                 for it in model.describe()["interactions"]}
        copy = next(m.name for m in model.materials if m.name not in table["materials"])
        soil = pairs[("soil", "soil")]
        assert soil["static_friction"] == (0.6 if friction is None else friction)
        for other in ("soil", copy):
            assert pairs[tuple(sorted((copy, other)))] == soil
        for other in ("steel", "tool"):
            assert pairs[tuple(sorted((copy, other)))] == pairs[tuple(sorted(("soil", other)))]
