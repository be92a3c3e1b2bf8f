#!/usr/bin/env python
"""Many small simulations in one model against running them one by one; JSON out.

A calibration study runs thousands of small simulations, a design study hundreds of tool passes.
Two worlds (``--scene``):

- ``heap``: a heap test, a column of ``--particles`` polydisperse spheres (radius 2.5 mm +-20 %,
  seed-001 soil with rolling friction) released in a small box, ``--steps`` steps of 0.3 x Rayleigh
  (each world its own seed);
- ``bin``: the soil bin and hoe pass of ``bench_soil_bin.py`` on its settled bed of ``--particles``
  (same cache, same dt), the tool started ``--lead-in`` (default 10 mm) before the bin, so that the
  ``--steps`` steps from rest are a pass through the soil (every world the same bed and pass).

W copies go into one model with ``ModelBuilder.add_builder`` -- in the same place: the hash grid
is grouped by world, and each world's walls and tools touch only its own particles -- and are
advanced together. The same worlds run one by one (a fresh model and solver each, as a script
looping over runs would do) give the baseline. Kernel compilation and graph capture are excluded
from both by a warm-up run of the same shapes.

    python benchmarks/bench_many_worlds.py --device cpu --worlds 1 4 --particles 500 --steps 200
    python benchmarks/bench_many_worlds.py --device cuda:0 --worlds 1 16 64 256 1024
    python benchmarks/bench_many_worlds.py --device cuda:0 --scene bin --particles 100000 --worlds 1 4 10 --one-by-one 2
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import warp as wp
from bench_soil_bin import bed_for, bin_builder, time_step
from common import emit, run_header

import warpdem as wd


@dataclass
class Scene:
    """What one simulation of a study is: its builder for a seed, and its time step (s) in a model."""

    world: Callable[[int], wd.ModelBuilder]
    time_step: Callable[[wd.Model], float]


def heap_world(n: int, seed: int, radius: float = 0.0025) -> wd.ModelBuilder:
    """A loose column of n spheres in a box 12 radii square: one small calibration run."""
    rng = np.random.default_rng(seed)
    side = 6
    spacing = 2.0 * radius * 1.25
    layers = int(np.ceil(n / side**2))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)[:n]
    q = (g + 0.5) * spacing + rng.uniform(-0.05, 0.05, g.shape) * spacing
    b = wd.ModelBuilder()
    b.add_material(wd.Material("soil", density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6,
                               restitution=0.6, static_friction=0.6, rolling_friction=0.05))
    b.add_particles(q, radius * rng.uniform(0.8, 1.2, n), "soil")
    b.add_box((0, 0, 0), (side * spacing, side * spacing, 10.0), "soil")
    return b


def heap_scene(n: int) -> Scene:
    """The heap test of n particles, each world its own seed."""
    return Scene(lambda seed: heap_world(n, seed), lambda model: 0.3 * model.rayleigh_time_step)


def bin_scene(n: int, device: str, lead_in: float, cache: str | None) -> Scene:
    """The hoe pass of bench_soil_bin.py through its settled bed of n particles."""
    bed = bed_for(n, 0.0025, 1, None, device, cache)
    dt = time_step(bed, ["hertz_mindlin"], lead_in, device)
    return Scene(lambda seed: bin_builder(bed, "hertz_mindlin", True, lead_in)[0], lambda model: dt)


def run_together(device: str, scene: Scene, worlds: int, steps: int) -> float:
    """Wall time (s) of ``worlds`` simulations advanced as one model."""
    many = wd.ModelBuilder()
    for w in range(worlds):
        many.add_builder(scene.world(w))
    model = many.finalize(device)
    solver = wd.Solver(model)
    dt = scene.time_step(model)
    warm = model.state()
    solver.advance(warm, dt, 2 * wd.Solver.GRAPH_STEPS + 1)  # compile and capture
    state = model.state()  # a fresh state: its first list build is timed, as in a real run
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    solver.advance(state, dt, steps)
    wp.synchronize_device(device)
    return time.perf_counter() - t0


def run_one_by_one(device: str, scene: Scene, worlds: int, steps: int) -> float:
    """Wall time (s) of ``worlds`` simulations run one after the other, a model each."""
    total = 0.0
    for w in range(worlds):
        model = scene.world(w).finalize(device)
        solver = wd.Solver(model)
        dt = scene.time_step(model)
        state = model.state()
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        solver.advance(state, dt, steps)
        wp.synchronize_device(device)
        total += time.perf_counter() - t0
    return total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--scene", choices=["heap", "bin"], default="heap")
    ap.add_argument("--particles", type=int, default=1000, help="particles per world")
    ap.add_argument("--lead-in", type=float, default=0.01, help="bin: the tool starts this far (m) before the bin")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/warpdem/bench"),
                    help="bin: folder of cached settled beds ('' = no cache)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--one-by-one", type=int, default=8,
                    help="worlds actually run one by one; the baseline per world is their mean")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    device = args.device
    if args.scene == "bin":
        scene = bin_scene(args.particles, device, args.lead_in, args.cache or None)
    else:
        scene = heap_scene(args.particles)
    run_one_by_one(device, scene, 1, 2 * wd.Solver.GRAPH_STEPS + 1)  # compile and capture
    k = max(1, args.one_by_one)
    single = run_one_by_one(device, scene, k, args.steps) / k
    results = []
    for w in args.worlds:
        wall = run_together(device, scene, w, args.steps)
        results.append({
            "worlds": w,
            "particles": w * args.particles,
            "wall_s": wall,
            "simulations_per_hour": 3600.0 * w / wall,
            "simulations_per_hour_one_by_one": 3600.0 / single,
            "speedup_over_one_by_one": single * w / wall,
            "particle_steps_per_s": w * args.particles * args.steps / wall,
        })
        print(json.dumps(results[-1]), file=sys.stderr)
    doc = {
        "benchmark": "many_worlds",
        **run_header(),
        "device": str(wp.get_device(device)),
        "device_name": wp.get_device(device).name,
        "scene": args.scene,
        "lead_in_m": args.lead_in if args.scene == "bin" else None,
        "particles_per_world": args.particles,
        "steps": args.steps,
        "one_by_one_wall_s_per_simulation": single,
        "one_by_one_measured": k,
        "results": results,
    }
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
