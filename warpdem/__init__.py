"""warpdem: discrete element method (DEM) for soil-tool interaction on NVIDIA Warp.

Data flows one way: :class:`ModelBuilder` -> :class:`Model` (static, on a device) ->
:class:`Solver` advancing a :class:`State` -> writers and analysis (read only).
"""
from .builder import ModelBuilder
from .errors import ConfigError, SimulationError
from .materials import Interaction, Material
from .model import Model, MotionSegment, State, rayleigh_time_step
from .solver import BoundaryLog, Solver

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "Interaction",
    "Material",
    "Model",
    "ModelBuilder",
    "MotionSegment",
    "SimulationError",
    "BoundaryLog",
    "Solver",
    "State",
    "__version__",
    "rayleigh_time_step",
]
