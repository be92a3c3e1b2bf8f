#!/usr/bin/env python
"""Settle a polydisperse bed of N particles in a box; report speed as JSON.

Reports particle-steps per second of a plain run, then milliseconds per step split into
broadphase, contact forces, integration and the run monitor from a second, synchronised
(profiled) run, and the device memory per particle of the model and state. ``--laws`` runs the
same bed with each soil-soil contact law (``bonded`` = Hertz-Mindlin with bonds formed after the
warm-up), so the cost of cohesion and bonds is measured on identical work.

    python benchmarks/bench_settle.py --device cpu --particles 4000 --steps 200
    python benchmarks/bench_settle.py --device cuda:0 --particles 1000000 --steps 500 --laws hertz_mindlin jkr
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import warp as wp
from common import device_bytes, emit, list_slots, run_header

import warpdem as wd

LAWS = {
    "hertz_mindlin": {},
    "jkr": {"law": "jkr", "surface_energy": 5.5},  # seed 002, Table 1
    "hysteretic_spring": {"law": "hysteretic_spring", "loading_stiffness": 3.0e3, "cohesion_energy_density": 2.0e4},
    # seed 000, Table 1 critical stresses; stiffness per area chosen stiff enough to hold the bed
    "bonded": {"bond_radius": 0.00125, "bond_normal_stiffness": 1.0e9, "bond_shear_stiffness": 7.0e8,
               "bond_critical_normal_stress": 5.0e4, "bond_critical_shear_stress": 2.5e4},
}



def law_interaction(restitution: float, static_friction: float, rolling_friction: float,
                    law_params: dict) -> wd.Interaction:
    """A soil-soil interaction with a :data:`LAWS` entry (its ``law``, default Hertz-Mindlin, and
    the law's or bonds' parameters)."""
    params = dict(law_params)
    return wd.Interaction(restitution, static_friction, rolling_friction, params.pop("law", "hertz_mindlin"), params)

def settled_bed_builder(n: int, radius: float = 0.0025, seed: int = 0, law: str = "hertz_mindlin") -> wd.ModelBuilder:
    """A loose lattice of n polydisperse spheres (radius +-20 %) above the floor of a box."""
    rng = np.random.default_rng(seed)
    spacing = 2.0 * radius * 1.25
    nx = max(2, int(round((n / 0.5) ** (1 / 3))))  # bed twice as wide as it is tall
    ny = nx
    nz = int(np.ceil(n / (nx * ny)))
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)[:n]
    q = (g + 0.5) * spacing + rng.uniform(-0.05, 0.05, g.shape) * spacing
    radii = radius * rng.uniform(0.8, 1.2, n)
    b = wd.ModelBuilder()
    b.add_material(wd.Material("soil", density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6,
                               restitution=0.6, static_friction=0.6, rolling_friction=0.05))
    b.set_interaction("soil", "soil", law_interaction(0.6, 0.6, 0.05, LAWS[law]))
    b.add_particles(q, radii, "soil", velocities=rng.normal(0, 0.01, q.shape))
    b.add_box((0, 0, 0), (nx * spacing, ny * spacing, 10.0), "soil")
    return b


def run(device: str, n: int, steps: int, warmup: int, law: str = "hertz_mindlin") -> dict:
    model = settled_bed_builder(n, law=law).finalize(device)
    state = model.state()
    solver = wd.Solver(model)
    dt = min(0.3 * model.rayleigh_time_step, solver.max_time_step)  # cohesive laws and bonds may need less
    solver.advance(state, dt, warmup)  # compile, first list build, let the bed start moving
    bonds = solver.form_bonds(state, gap=solver.skin) if law == "bonded" else 0
    solver.advance(state, dt, 20)  # capture the graphs of the final arrays outside the timing
    wp.synchronize_device(device)
    rebuilds0 = solver.rebuild_count
    t0 = time.perf_counter()
    solver.advance(state, dt, steps)
    wp.synchronize_device(device)
    wall = time.perf_counter() - t0
    rebuilds = solver.rebuild_count - rebuilds0

    solver.profile = True
    solver.timings = {k: 0.0 for k in solver.PHASES}
    prof_steps = max(1, steps // 4)
    solver.advance(state, dt, prof_steps)
    split = {f"{k}_ms_per_step": 1e3 * v / prof_steps for k, v in solver.timings.items()}
    mem = sum(device_bytes(model, state, solver))  # every buffer, the cell grid included
    return {
        "benchmark": "settle_bed",
        "law": law,
        "bonds": bonds,
        "device": str(wp.get_device(device)),
        "device_name": wp.get_device(device).name,
        "particles": n,
        "steps": steps,
        "dt_s": dt,
        "particle_steps_per_s": n * steps / wall,
        "ms_per_step": 1e3 * wall / steps,
        "list_rebuilds": rebuilds,
        "slots_per_particle": list_slots(state) / n,  # contact-list storage, either layout
        "row_layouts": getattr(solver, "row_layout_count", None),
        "row_spills": getattr(solver, "row_spill_count", None),  # engines before the spill chunks: None
        **split,
        "device_bytes_per_particle": mem / n,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--particles", type=int, nargs="+", default=[4000])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--laws", nargs="+", default=["hertz_mindlin"], choices=sorted(LAWS))
    ap.add_argument("--out", help="write the JSON here as well as to stdout")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    results = [run(args.device, n, args.steps, args.warmup, law) for n in args.particles for law in args.laws]
    doc = {
        **run_header(),
        "results": results,
    }
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
