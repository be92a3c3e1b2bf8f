#!/usr/bin/env python
"""Whether the soil-bin benchmark's settled bed stays at rest under a law stiff at rest at a
given time step: the bed of ``bench_soil_bin.py`` (no tool), restarted with JKR (``--law jkr``)
or bonded where it rests (``--law bonded``, the bonds of ``bench_settle.py``), run for
``--chunks`` x ``--chunk-time`` seconds at each ``--fractions`` of the critical time step; mean
speed, mean spin (omega R), mean rise of the bed and bonds broken after each chunk; JSON out.

    python benchmarks/probe_time_step.py --particles 20000 --fractions 0.24 0.33 0.49
    python benchmarks/probe_time_step.py --particles 20000 --law bonded --fractions 0.25 0.85
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_settle import LAWS  # noqa: E402
from bench_soil_bin import SOIL_SOIL, add_bed_arguments, bed_from_arguments, soil_builder  # noqa: E402
from common import emit, run_header  # noqa: E402

import warpdem as wd  # noqa: E402


def bed_model(bed: dict, law: str, device: str, soil_soil: dict | None = None, law_params: dict | None = None):
    """The settled bed in its box, with no tool, under ``law`` (``soil_soil``: the soil pair's
    interaction, the benchmark's by default), finalized on ``device``."""
    b = soil_builder(law, dict(SOIL_SOIL) if soil_soil is None else soil_soil, law_params)
    b.add_particles(bed["q"], bed["r"], "soil")
    b.add_box((0.0, 0.0, 0.0), (bed["box_length_m"], bed["box_width_m"], max(10.0, 4.0 * bed["surface_m"])), "soil")
    return b.finalize(device)


def bonded_bed(args: argparse.Namespace):
    """The bed of :func:`add_bed_arguments` under the bonded law, its bonds formed as
    ``bench_soil_bin.py`` forms them, after a step (the contact list built) and from every listed
    pair within the skin: ``(model, state, solver, dt, bonds)``, dt the solver's largest stable
    step. (Formed before the first step, from the list that form_bonds builds, the rows of bonds
    are not in the order of the list that the step then builds.)"""
    model = bed_model(bed_from_arguments(args), "bonded", args.device)
    state, solver = model.state(), wd.Solver(model)
    dt = solver.max_time_step
    solver.advance(state, dt, 1)
    bonds = solver.form_bonds(state, gap=solver.skin)
    return model, state, solver, dt, bonds


def probe(bed: dict, law: str, fraction: float, chunks: int, chunk_time: float, device: str, surface_energy: float,
          friction: bool) -> dict:
    ss = dict(SOIL_SOIL) if friction else dict(SOIL_SOIL, static_friction=0.0, rolling_friction=0.0)
    model = bed_model(bed, law, device, ss, dict(LAWS[law], surface_energy=surface_energy) if law == "jkr" else None)
    state, solver = model.state(), wd.Solver(model, max_critical_fraction=1.0, max_rayleigh_fraction=1.0)
    dt = fraction * model.critical_time_step
    q0 = state.particle_q.numpy().astype(np.float64)
    r_mean = float(np.mean(bed["r"]))
    bonds = solver.form_bonds(state, gap=solver.skin) if law == "bonded" else 0
    rows = []
    for _ in range(chunks):
        solver.advance(state, dt, max(1, int(round(chunk_time / dt))))
        q = state.particle_q.numpy().astype(np.float64)
        rows.append({"time_s": state.time,
                     "mean_speed_m_per_s": float(np.linalg.norm(state.particle_qd.numpy(), axis=1).mean()),
                     "mean_spin_speed_m_per_s": float(np.linalg.norm(state.particle_omega.numpy(), axis=1).mean())
                     * r_mean,
                     "mean_rise_m": float(np.mean(q[:, 2] - q0[:, 2])), "bonds_broken": state.bonds_broken})
    return {"critical_fraction": fraction, "rayleigh_fraction": dt / model.rayleigh_time_step, "dt_s": dt,
            "critical_time_step_s": model.critical_time_step, "friction": friction, "bonds": bonds, "chunks": rows,
            "rebuilds": solver.rebuild_count}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bed_arguments(ap)
    ap.add_argument("--law", choices=["jkr", "bonded"], default="jkr")
    ap.add_argument("--surface-energy", type=float, default=5.5, help="JKR gamma (J/m^2); seed 002's by default")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.24, 0.33, 0.49])
    ap.add_argument("--chunks", type=int, default=4)
    ap.add_argument("--chunk-time", type=float, default=0.0304, help="simulated seconds per chunk")
    ap.add_argument("--no-friction", action="store_true", help="no sliding or rolling friction")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    n = args.particles
    bed = bed_from_arguments(args)
    runs = []
    for f in args.fractions:
        runs.append(probe(bed, args.law, f, args.chunks, args.chunk_time, args.device, args.surface_energy,
                          not args.no_friction))
        last = runs[-1]["chunks"][-1]
        print(f"fraction {f}: speed {last['mean_speed_m_per_s']:.3g} m/s, spin {last['mean_spin_speed_m_per_s']:.3g}"
              f" m/s, rise {1e3 * last['mean_rise_m']:.3g} mm, bonds broken {last['bonds_broken']}", file=sys.stderr,
              flush=True)
    emit({**run_header(), "benchmark": "probe_time_step", "particles": n, "law": args.law,
          "surface_energy_J_per_m2": args.surface_energy if args.law == "jkr" else None, "runs": runs}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
