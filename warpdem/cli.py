"""Command line: ``warpdem info`` and ``warpdem demo`` (``python -m warpdem ...``)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _info(_args: argparse.Namespace) -> int:
    import warp as wp

    import warpdem

    wp.config.quiet = True
    wp.init()
    print(f"warpdem {warpdem.__version__}, warp-lang {wp.__version__}")
    for d in wp.get_devices():
        print(f"  {d.alias:8s} {d.name}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    import warp as wp

    import warpdem as wd
    from warpdem.scenes.demo import DemoScene, build, describe

    wp.config.quiet = True
    scene = DemoScene()
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise wd.ConfigError(f"--out = {str(out)!r}: cannot create ({exc.strerror})") from None
    model = build(scene).finalize(args.device)
    state = model.state()
    solver = wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    steps = int(np.ceil(scene.end_time / dt))
    record_every = max(1, int(round(1e-3 / dt)))  # tool forces at ~1 kHz
    print(f"demo: {model.particle_count} particles, {steps} steps of {dt:.3g} s on {model.device}")
    rows = []
    settled = None
    t0 = time.perf_counter()
    force = np.zeros(3)
    for k in range(steps):
        solver.step(state, dt)
        force += state.mesh_force(model)[0]
        if (k + 1) % record_every == 0:
            f = force / record_every  # mean over the interval: forces fluctuate step to step
            rows.append((state.time, *f, -f[0]))
            force[:] = 0.0
        if settled is None and state.time >= scene.settle_time:
            settled = state.particle_q.numpy().copy()
    wall = time.perf_counter() - t0
    forces_csv = out / "forces.csv"
    np.savetxt(forces_csv, np.array(rows), delimiter=",", fmt="%.6g",
               header="time_s,force_x_N,force_y_N,force_z_N,draught_N", comments="")
    particles = out / "particles.npz"
    np.savez_compressed(
        particles, settled_positions_m=settled, final_positions_m=state.particle_q.numpy(),
        final_velocities_m_per_s=state.particle_qd.numpy(), radii_m=model.particle_radius.numpy(),
        tags=model.particle_tag.numpy(),
    )
    arr = np.array(rows)
    travel = arr[:, 0] > scene.settle_time + scene.entry_time + 0.05
    summary = {
        "wall_time_s": wall,
        "steps": steps,
        "particle_steps_per_s": model.particle_count * steps / wall,
        "steady_draught_N": float(arr[travel, 4].mean()) if travel.any() else None,
        "steady_vertical_force_N": float(arr[travel, 3].mean()) if travel.any() else None,
    }
    run_json = out / "run.json"
    run_json.write_text(json.dumps({"scene": describe(scene), "model": model.describe(), "dt_s": dt,
                                    "device": str(model.device), "summary": summary}, indent=2))
    print(f"done in {wall:.1f} s ({summary['particle_steps_per_s']:.3g} particle-steps/s); "
          f"steady draught {summary['steady_draught_N']:.3g} N")
    for p in (forces_csv, particles, run_json):
        print(f"  wrote {p}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from warpdem.errors import ConfigError, SimulationError

    ap = argparse.ArgumentParser(prog="warpdem", description="DEM soil-tool simulation on NVIDIA Warp")
    ap.add_argument("--traceback", action="store_true", help="show the full traceback on errors")
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="Warp version and available devices").set_defaults(func=_info)
    demo = sub.add_parser("demo", help="run the default scene (hoe opener pass) and write its outputs")
    demo.add_argument("--device", default="cpu")
    demo.add_argument("--out", default="out/demo")
    demo.set_defaults(func=_demo)
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, SimulationError) as exc:
        if args.traceback:
            raise
        print(f"warpdem: error: {exc}", file=sys.stderr)
        return 2
