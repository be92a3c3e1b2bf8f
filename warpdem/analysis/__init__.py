"""Soil-disturbance analysis of saved DEM states (pure numpy/scipy, no Warp).

Metrics follow the seed papers: 001 (tine opener: ridge height df, dumping
width T, cutting width W_fs, operating depth t, S Eq. 1, D Eq. 2, Fig. 14 layer
velocities), 002 (sliding-cut opener: disturbance rate rho Eq. 1, soil-return
depth h) and 003 (narrow opener: voidage-grid loosened area, ridge/dip/backfill
areas, lateral throw, critical depth, forward rupture ratio m, layer mixing
P_ti). Conventions: SI units (m, s, N; areas m^2), fractions not percent,
travel +x, lateral y, vertical z up. Every function only reads its inputs.
"""

from .furrow import (
    FurrowMetrics,
    cross_section_area,
    disturbance_rate,
    disturbance_rate_rho,
    furrow_metrics,
)
from .metrics import (
    LayerMixing,
    LayerVelocity,
    SeedZone,
    SoilFailure,
    broken_bond_fraction,
    compute_all,
    layer_mixing,
    mean_velocity_by_layer,
    soil_failure,
    tool_force_statistics,
)
from .profile import (
    FurrowProfile,
    SurfaceProfile,
    displaced_mask,
    furrow_profile,
    surface_profile,
)
from .run_metrics import ANALYSIS_PARAMETERS, check_analysis_parameters, pass_metrics, profile_parameters
from .voidage import LoosenedArea, loosened_area, voidage_grid

__all__ = [
    "ANALYSIS_PARAMETERS",
    "FurrowMetrics",
    "FurrowProfile",
    "LayerMixing",
    "LayerVelocity",
    "LoosenedArea",
    "SeedZone",
    "SoilFailure",
    "SurfaceProfile",
    "broken_bond_fraction",
    "check_analysis_parameters",
    "compute_all",
    "cross_section_area",
    "displaced_mask",
    "disturbance_rate",
    "disturbance_rate_rho",
    "furrow_metrics",
    "furrow_profile",
    "layer_mixing",
    "loosened_area",
    "mean_velocity_by_layer",
    "pass_metrics",
    "profile_parameters",
    "soil_failure",
    "surface_profile",
    "tool_force_statistics",
    "voidage_grid",
]
