#!/usr/bin/env python
"""What the bond kernel's time goes on: the bonded bed of ``probe_time_step.py --law bonded``
(the settled bed of ``bench_soil_bin.py``, bonded where it rests, no tool), stepped to the
critical time step's limit, then ``compute_bond_forces`` timed as shipped and in variants with
one part of its work removed each -- diagnostics, not physics (their forces are wrong): JSON out.

- ``partner_parameters``: every bond takes material pair 0's parameters (no partner properties read);
- ``rotation``: the tangential force and bending moment are not turned onto the new tangent plane;
- ``partner_wrench``: the partner's equal and opposite force and moment are not added (no reductions);
- ``state_store``: the bond's new state is not stored.

Then the shipped kernel under each launch configuration of ``--configs`` (``REGISTERS:BLOCK``, a
register cap per thread, 0 for none, and threads per block), the same code otherwise.

    python benchmarks/probe_bond_kernel.py --device cuda:0 --particles 1000000 --configs 0:256 80:128
"""
from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_soil_bin import add_bed_arguments  # noqa: E402
from common import emit, run_header  # noqa: E402
from probe_time_step import bonded_bed  # noqa: E402

from warpdem.kernels import bonds as bond_kernels  # noqa: E402

# each variant: the edits that remove its part, as alternatives (the first whose texts are all in
# the shipped kernel is applied), so that the probe follows the kernel as it is rewritten
VARIANTS = {
    "partner_parameters": [[(
        "p = pair_parameters(particles.pair_params, particles.num_materials, mat_i,\n"
        "                            particle_material(particles.properties, j, particles.num_materials))",
        "p = particles.pair_params[0]")], [(
        "p = pair_parameters(pair_params, num_materials, mat_i, particle_material(particle_properties, j, "
        "num_materials))",
        "p = pair_params[0]")], [(
        "p = pair_params[mat_i * num_materials + particle_material(particle_properties, j, num_materials)]",
        "p = pair_params[0]")], [(
        "p = pair_params[mat_i * num_materials + property_material(load_vec4(particle_properties, j))]",
        "p = pair_params[0]")]],
    "rotation": [[("rotate_onto_tangent_plane(b.tangential_force, n)", "b.tangential_force"),
                  ("rotate_onto_tangent_plane(b.bending_moment, n)", "b.bending_moment")]],
    "partner_wrench": [[("add_wrench(particle_wrench, j, -force, -(wp.cross(lever_j, force) + moment))", "pass")]],
    "state_store": [[("store_bond_state(bond_state, slot, b)", "pass")], [("bond_state[slot] = b", "pass")]],
}


def variant_source(name: str) -> str:
    """The source of ``compute_bond_forces`` with variant ``name``'s part removed."""
    source = inspect.getsource(bond_kernels.compute_bond_forces.func)
    edits = next((e for e in VARIANTS[name] if all(old in source for old, _ in e)), None)
    if edits is None:
        raise RuntimeError(f"variant {name}: the bond kernel no longer holds the part it removes")
    for old, new in edits:
        source = source.replace(old, new)
    return source


def config_source(registers: int) -> str:
    """The source of the shipped ``compute_bond_forces`` capped at ``registers`` per thread (0: uncapped)."""
    source = inspect.getsource(bond_kernels.compute_bond_forces.func)
    decorator = f"@wp.kernel(cuda_max_registers={registers})" if registers else "@wp.kernel"
    return re.sub(r"^@wp\.kernel(\(.*?\))?$", decorator, source, count=1, flags=re.M)


def variant_kernel(name: str, directory: str, source: str | None = None):
    """:func:`variant_source`'s kernel (or that of ``source``), in a module of its own that takes
    everything else from :mod:`warpdem.kernels.bonds` (the same structs)."""
    path = os.path.join(directory, f"bond_kernel_{name}.py")
    with open(path, "w") as fh:
        fh.write("import warp as wp\n"
                 "from warpdem.kernels.bonds import *  # noqa: F401,F403\n\n"
                 + (source if source is not None else variant_source(name)))
    spec = importlib.util.spec_from_file_location(f"bond_kernel_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.compute_bond_forces


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bed_arguments(ap)
    ap.add_argument("--launches", type=int, default=200, help="launches timed per variant")
    ap.add_argument("--configs", nargs="*", default=[],
                    help="launch configurations REGISTERS:BLOCK to time the shipped kernel under (0: no cap)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    n = args.particles
    model, state, solver, dt, bonds = bonded_bed(args)
    solver.advance(state, dt, 50)
    wp.synchronize_device(args.device)
    t0 = time.perf_counter()
    solver.advance(state, dt, 100)
    wp.synchronize_device(args.device)
    step_ms = (time.perf_counter() - t0) * 10.0
    bond_rows = [state.bond_slice_start, state.bond_count, state.bond, state.bond_state, int(state.bonds_once), dt]
    if hasattr(solver, "_particle_arrays"):  # the particle arrays in one struct
        inputs = [solver._running, solver._particle_arrays(state), *bond_rows]
    else:
        inputs = [solver._running, model.particle_properties, state.particle_sphere, state.particle_qd,
                  state.particle_omega, model.pair_params, model.num_materials, *bond_rows]
    outputs = [state.particle_wrench, state.bond_broken_count]
    configs = [tuple(int(v) for v in c.split(":")) for c in args.configs]
    shipped_block = bond_kernels.BOND_KERNEL_BLOCK
    timings = {}
    with tempfile.TemporaryDirectory() as directory:
        # the shipped kernel first and last, to show the drift between them
        runs = [("shipped", bond_kernels.compute_bond_forces, shipped_block)]
        runs += [(name, variant_kernel(name, directory), shipped_block) for name in VARIANTS]
        runs += [(f"config_{r}_{b}", variant_kernel(f"config_{r}_{b}", directory, config_source(r)), b)
                 for r, b in configs]
        runs += [("shipped_again", bond_kernels.compute_bond_forces, shipped_block)]
        for name, kernel, block in runs:
            wp.launch(kernel, dim=n, inputs=inputs, outputs=outputs, device=args.device, block_dim=block)
            wp.synchronize_device(args.device)
            t0 = time.perf_counter()
            for _ in range(args.launches):
                wp.launch(kernel, dim=n, inputs=inputs, outputs=outputs, device=args.device, block_dim=block)
            wp.synchronize_device(args.device)
            timings[name] = (time.perf_counter() - t0) * 1e3 / args.launches
            print(f"{name}: {timings[name]:.4f} ms per launch", file=sys.stderr, flush=True)
    shipped = 0.5 * (timings["shipped"] + timings["shipped_again"])
    emit({**run_header(), "benchmark": "probe_bond_kernel", "device": args.device, "particles": n,
          "bonds": bonds, "bonds_held_per_particle": float(np.mean(state.bond_count.numpy())), "dt_s": dt,
          "step_ms": step_ms, "bond_kernel_ms": timings,
          "shipped_config": [bond_kernels.BOND_KERNEL_REGISTERS, shipped_block],
          "removed_part_ms": {k: shipped - timings[k] for k in VARIANTS}}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
