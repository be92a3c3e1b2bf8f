"""Ready-made scene pieces: opener geometry, soil bins and scene files (paper experiments).

* :func:`load_scene`, :func:`load_scene_dict`, :class:`Experiment` -- a scene file's experiment
  (:mod:`warpdem.scenes.experiment`); :class:`SceneSpec` and the rest of a scene file's schema,
  ``extends``, presets, overrides and sweeps: :mod:`warpdem.scenes.config`;
* :class:`SoilBin`, :class:`Layer`, :class:`SizeDistribution`, ... -- the particle factory
  (:mod:`warpdem.scenes.soil_bin`);
* :mod:`warpdem.scenes.openers` -- parametric opener meshes (imports trimesh where installed;
  reading a scene file does not need it).

``DEFAULT_SCENE`` is the scene of ``warpdem demo``: ``scenes/demo_hoe.toml`` of the repository
(found relative to this package, so it needs the source checkout / an editable install).
"""
from __future__ import annotations

from pathlib import Path

from .config import SceneSpec
from .experiment import Experiment, PassRecord, load_scene, load_scene_dict
from .soil_bin import (
    Bonding,
    Compaction,
    Layer,
    LayerReport,
    SettledBed,
    SettleSettings,
    SizeDistribution,
    SoilBin,
    layer_report,
)

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
"""The repository's folder of scene files."""

DEFAULT_SCENE = str(SCENES_DIR / "demo_hoe.toml")
"""Path of the default demo scene: a small hoe opener pass through a two-layer bin."""

__all__ = [
    "DEFAULT_SCENE",
    "SCENES_DIR",
    "Bonding",
    "Compaction",
    "Experiment",
    "Layer",
    "LayerReport",
    "PassRecord",
    "SceneSpec",
    "SettleSettings",
    "SettledBed",
    "SizeDistribution",
    "SoilBin",
    "layer_report",
    "load_scene",
    "load_scene_dict",
]
