"""The default scene of ``make demo``: a hoe opener pass through a small two-layer soil bed.

Soil and steel properties follow seed 001 (Table 3: soil G = 1.0 MPa, nu = 0.38, rho = 2550
kg/m^3; 45 steel G = 79 GPa, nu = 0.3, rho = 7865 kg/m^3; soil-soil and soil-opener
restitution 0.6 and static friction 0.6; the paper's "dynamic friction" 0.4 / 0.05 is EDEM's
rolling friction). Particles are coarse (radius 2.5-3 mm) so that the pass runs on one CPU core
in well under a minute.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

import warpdem as wd


@dataclass(frozen=True)
class DemoScene:
    """Bin length x width (m, x along travel), bed depth (m), two layers split at
    ``layer_split`` (m from the floor), particle radii (m), hoe opener and its pass."""

    bin_length: float = 0.30
    bin_width: float = 0.12
    bed_depth: float = 0.04
    layer_split: float = 0.02
    radius_min: float = 0.0025
    radius_max: float = 0.0030
    rake_angle_deg: float = 60.0
    opener_width: float = 0.03
    opener_thickness: float = 0.008
    working_depth: float = 0.025
    speed: float = 0.5  # m/s travel
    entry_speed: float = 0.25  # m/s downwards during entry
    settle_time: float = 0.25  # s
    seed: int = 0

    @property
    def entry_time(self) -> float:
        return (self.working_depth + 0.005) / self.entry_speed

    @property
    def end_time(self) -> float:
        travel = self.bin_length - 0.14  # stop well short of the far wall
        return self.settle_time + travel / self.speed


def build(scene: DemoScene = DemoScene()) -> wd.ModelBuilder:
    """Loose jittered lattice above the floor (it settles in the first ``settle_time`` s); the
    opener waits above the soil, enters to the working depth, then travels along +x."""
    from .openers import HoeOpener, mesh_arrays

    rng = np.random.default_rng(scene.seed)
    b = wd.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(wd.Material("soil", density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6))
    b.add_material(wd.Material("steel", density=7865.0, poisson_ratio=0.3, shear_modulus=7.9e10))
    b.set_interaction("soil", "soil", restitution=0.6, static_friction=0.6, rolling_friction=0.4)
    b.set_interaction("soil", "steel", restitution=0.6, static_friction=0.6, rolling_friction=0.05)
    b.set_interaction("steel", "steel", restitution=0.6, static_friction=0.6)

    # settled random packing is ~0.6; a loose lattice fills 0.6/0.46 more height
    spacing = 2.05 * scene.radius_max
    nx, ny = int(scene.bin_length / spacing), int(scene.bin_width / spacing)
    nz = int(np.ceil(scene.bed_depth * 0.60 / 0.46 / spacing))
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    q = (g + 0.5) * spacing + rng.uniform(-0.02, 0.02, g.shape) * spacing
    radii = rng.uniform(scene.radius_min, scene.radius_max, len(q))
    split = scene.layer_split / scene.bed_depth * nz * spacing
    tags = np.where(q[:, 2] < split, 2, 1)  # 1 = topsoil, 2 = subsoil
    b.add_particles(q, radii, "soil", tags=tags, velocities=rng.normal(0.0, 0.01, q.shape))
    b.add_box((0, 0, 0), (scene.bin_length, scene.bin_width, 1.0), "steel")

    hoe = HoeOpener(width=scene.opener_width, thickness=scene.opener_thickness,
                    rake_angle_deg=scene.rake_angle_deg, height=0.10)
    vertices, indices = mesh_arrays(hoe.mesh())
    # the opener waits clear of the loose lattice, drops to just above the settled surface
    # during the last part of settling, then enters while travelling
    top = q[:, 2].max() + scene.radius_max + 0.005
    hover = scene.bed_depth + 0.005
    drop_speed = 0.5
    drop_start = scene.settle_time - (top - hover) / drop_speed
    b.add_mesh(
        vertices, indices, "steel", position=(0.06, 0.5 * scene.bin_width, top), name="hoe",
        motion=[
            wd.MotionSegment(0.0),
            wd.MotionSegment(drop_start, (0.0, 0.0, -drop_speed)),
            wd.MotionSegment(scene.settle_time, (scene.speed, 0.0, -scene.entry_speed)),
            wd.MotionSegment(scene.settle_time + scene.entry_time, (scene.speed, 0.0, 0.0)),
        ],
    )
    return b


def describe(scene: DemoScene) -> dict:
    return {"scene": "demo_hoe_pass", **asdict(scene)}
