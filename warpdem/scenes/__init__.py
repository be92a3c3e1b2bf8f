"""Ready-made scene pieces: opener geometry, soil bins and scene files (paper experiments).

``import warpdem.scenes`` is cheap: the submodules (and trimesh, which the opener meshes use)
load on first use of a name below.

* :func:`load_scene`, :func:`load_scene_dict`, :class:`Experiment` -- scene files
  (:mod:`warpdem.scenes.experiment`);
* :class:`SoilBin`, :class:`Layer`, :class:`SizeDistribution`, ... -- the particle factory
  (:mod:`warpdem.scenes.soil_bin`);
* :mod:`warpdem.scenes.openers` -- parametric opener meshes.

``DEFAULT_SCENE`` is the scene of ``warpdem demo``: ``scenes/demo_hoe.toml`` of the repository
(found relative to this package, so it needs the source checkout / an editable install).
"""
from __future__ import annotations

import importlib
from pathlib import Path

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
"""The repository's folder of scene files."""

DEFAULT_SCENE = str(SCENES_DIR / "demo_hoe.toml")
"""Path of the default demo scene: a small hoe opener pass through a two-layer bin."""

_LAZY = {
    "Experiment": "experiment",
    "PassRecord": "experiment",
    "SceneSpec": "experiment",
    "load_scene": "experiment",
    "load_scene_dict": "experiment",
    "Bonding": "soil_bin",
    "Compaction": "soil_bin",
    "Layer": "soil_bin",
    "LayerReport": "soil_bin",
    "SettleSettings": "soil_bin",
    "SettledBed": "soil_bin",
    "SizeDistribution": "soil_bin",
    "SoilBin": "soil_bin",
    "layer_report": "soil_bin",
}

__all__ = ["DEFAULT_SCENE", "SCENES_DIR", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
