"""Command line (``warpdem ...`` or ``python -m warpdem ...``).

    warpdem info                         Warp version and the devices available
    warpdem run SCENE.toml [options]     run a scene; every output goes into --out DIR
    warpdem resume DIR                   continue an interrupted run from its newest checkpoint
    warpdem demo [--device] [--out]      the default scene (same options as run)
    warpdem validate [DATA.csv ...]      run the conditions of measured data, write the error report
    warpdem loop DATA.csv [...]          trace the residual to a missing effect, calibrate it, report
    warpdem export RUN_OR_BED --to FMT   write a bed or a run's frame for LIGGGHTS, as CSV, for EDEM,
                                         or a run as a VTK series for ParaView
    warpdem sweep SWEEP.toml [...]       run every point of a sweep (on Dask), write the results table

Errors a user can cause (missing file, bad key, unknown device, unwritable output directory)
print one line ``warpdem: error: ...`` and exit with status 2; ``--traceback`` (or
``WARPDEM_TRACEBACK=1``) shows the traceback instead. A solver failure exits with 3; a
failed write (a full disk, a quota: one line naming the path and the error) with 4, after the
run's files are closed (``warpdem resume DIR`` then goes on from the newest checkpoint); an
interrupted run (SIGINT, SIGTERM) with 128 + the signal number (130, 143) after saying how to
resume it. A sweep some of whose points failed exits with 3 after writing its table.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import warp as wp

from warpdem import __version__
from warpdem.errors import ConfigError, SimulationError
from warpdem.io.hdf5 import FRAME_COMPRESSION
from warpdem.io.run_folder import check_run_name
from warpdem.io.usd import COLOR_MODES
from warpdem.run import EXIT_WRITE, RunInterrupted, RunResult, RunWriteFailed, check_device, resume, run_experiment
from warpdem.runner import signal_number
from warpdem.scenes import DEFAULT_SCENE, Experiment
from warpdem.scenes.calibration import CalibrationExperiment, load_any_scene
from warpdem.validation import SCENE_SETS, load_measured, validate

MEASURED_DIR = Path(__file__).resolve().parents[1] / "data" / "measured"
"""The repository's measured data (the default of ``warpdem validate``)."""

EXIT_CONFIG = 2
EXIT_SIMULATION = 3
# EXIT_WRITE = 4 (a failed write) is warpdem.run's, beside RunWriteFailed


def _quiet_warp() -> None:
    """No banner and no module-load lines (before Warp initialises)."""
    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):  # Warp >= 1.1x: module-load lines
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)


def _info(_args: argparse.Namespace) -> int:
    wp.init()
    print(f"warpdem {__version__}, warp-lang {wp.__version__}")
    for d in wp.get_devices():
        print(f"  {d.alias:8s} {d.name}")
    return 0


def _run_options(args: argparse.Namespace) -> dict:
    return dict(
        device=args.device, frame_stride=args.frame_stride, checkpoint_every=args.checkpoint_every,
        checkpoint_interval_s=args.checkpoint_interval,
        force_average=args.force_average, usd=not args.no_usd, usd_color=args.usd_color,
        frame_compression=args.frame_compression, vtk=True if args.vtk else None,
        progress=not args.no_progress, overwrite=args.overwrite, cache_dir=args.cache_dir,
    )


def _load_scene(path: str, overrides: list[str]) -> Experiment | CalibrationExperiment:
    for o in overrides:  # the loader checks this too; here the message names the flag
        if "=" not in o or not o.split("=", 1)[0].strip():
            raise ConfigError(f"--set {o!r}: must be KEY=VALUE (e.g. --set opener.speed_m_per_s=0.8)")
    return load_any_scene(path, overrides)


def _report(result: RunResult) -> None:
    print(result.summary(), flush=True)


def _run(args: argparse.Namespace) -> int:
    check_device(args.device)  # before the scene is built: a bad device is reported at once
    exp = _load_scene(args.scene, args.set or [])
    out = args.out or os.path.join("out", check_run_name(exp.name))
    _report(run_experiment(exp, out, **_run_options(args)))
    return 0


def _resume(args: argparse.Namespace) -> int:
    _report(resume(args.dir, device=args.device, progress=not args.no_progress))
    return 0


def _demo(args: argparse.Namespace) -> int:
    """``run`` on the default scene (``scenes/demo_hoe.toml``), into out/demo by default."""
    if not Path(DEFAULT_SCENE).is_file():
        raise ConfigError(f"the default scene {DEFAULT_SCENE!r} is missing (it ships with the source checkout)")
    args.scene = str(DEFAULT_SCENE)
    if args.out is None:
        args.out = "out/demo"
    args.overwrite = True  # `make demo` again starts the demo again (`warpdem resume out/demo` continues one)
    return _run(args)


VALIDATE_EPILOG = """\
Measured data: CSV files with the columns (in this order)
  source, table, experiment, scene, overrides, metric, kind, value, unit, uncertainty,
  replicates, paper_dem_value, note
one row per condition and metric:
  scene            a scene file, relative to the CSV's folder, else to the repository's scenes/
  overrides        ';'-separated dotted.key=value (TOML values, as --set takes them); empty:
                   the scene file's own values
  metric           a metrics.json key (e.g. cross_section_area_m2, draught_mean_N; with several
                   openers also <opener name>_<metric>) or repose_angle_deg
  kind             value | ratio (note: relative_to=<overrides>) | sign_change_at (note:
                   swept=<dotted.key>) | trend (+1/-1; note: swept=<dotted.key>); the swept
                   levels are values=[...] in the note, else the scene file's [sweep] levels
  value, uncertainty (one standard deviation), replicates (';'-separated), paper_dem_value
                   (the paper's own EDEM result) in unit, as the paper writes it (cm, cm2,
                   mm, N, %, deg, ...): converted to the metric's SI unit
Lines starting with '#' are comments. Each condition runs once (its folder under OUT/runs is
reused when complete, resumed when interrupted); the report is OUT/validation.md, .json, .png.
"""


def _validate(args: argparse.Namespace) -> int:
    check_device(args.device)
    paths = args.data or sorted(str(p) for p in MEASURED_DIR.glob("*.csv"))
    if not paths:
        raise ConfigError(f"no measured data: name DATA.csv files (the repository's {MEASURED_DIR} holds none)")
    data = load_measured(paths)
    out = args.out or os.path.join("out", f"validate-{args.scene_set}")
    result = validate(data, scene_set=args.scene_set, device=args.device, out_dir=out, seeds=args.seed,
                      cache_dir=args.cache_dir, fresh=args.fresh, frame_stride=args.frame_stride,
                      worlds=args.worlds)
    print(result.summary(), flush=True)
    return 0


LOOP_EPILOG = VALIDATE_EPILOG.split("Lines starting")[0] + """\
Lines starting with '#' are comments. Rows of kind trend are reported, not fitted.

The loop: the baseline (every condition with the scene's seed and each --noise-seeds), the
residual (the mean over the noise seeds no signature runs, less the measured value), the
noise floor per row (the measurement's uncertainty, the simulation's seed-to-seed spread and
--min-relative-uncertainty), each candidate's signature (every condition run again with it
switched on), a weighted least-squares fit of the residual on each signature (explained
fraction, F-test and chi-square p-values, AIC/BIC), then the best candidate calibrated on the
training conditions (one in --holdout-every held out: those most inside the range of the
others, whatever the file's order; or those named by --hold-out) and the error on the held-out
ones before and after. Where the best acts only beyond its physical range, it is calibrated
within it; where the calibration leaves more than noise, the trace runs again from the
calibrated model (--stages) and everything found is calibrated together. Runs go into OUT/runs
and are reused; the report is OUT/loop.md, .json and .png. Candidates: """


def _loop(args: argparse.Namespace) -> int:
    from warpdem.loop.loop import close_loop

    check_device(args.device)
    names = [n.strip() for n in args.candidates.split(",") if n.strip()] if args.candidates else None
    out = args.out or os.path.join("out", f"loop-{args.scene_set}")
    result = close_loop(load_measured(args.data), names, scene_set=args.scene_set, device=args.device, out_dir=out,
                      noise_seeds=args.noise_seeds, signature_seeds=args.signature_seeds,
                      min_relative_uncertainty=args.min_relative_uncertainty,
                      alpha=args.alpha, holdout_every=args.holdout_every, held_out=args.hold_out,
                      design_points=args.design_points,
                      calibrate_best=not args.no_calibrate, stages=args.stages, refine=args.refine,
                      cache_dir=args.cache_dir, fresh=args.fresh, frame_stride=args.frame_stride,
                      worlds=args.worlds, workers=args.workers, scheduler=args.scheduler,
                      sensitivity_trajectories=args.sensitivity_trajectories,
                      pair_candidates=args.pair_candidates, bed_scatter=args.bed_scatter)
    print(result.summary(), flush=True)
    return 0


EXPORT_EPILOG = """\
RUN_OR_BED is a run folder (or its results.h5: --frame picks the frame, default 0, the bed the
pass started from; negative counts from the end), a settled bed's .npz from the bed cache, or a
scene .toml (its bed, from the cache or settled now). Formats:
  liggghts   a read_data file (atom_style sphere, units si: id type diameter density x y z, and
             Velocities where known); a bed .npz holds no densities: give --density
  csv        warpdem's particle CSV (id, x_m, y_m, z_m, radius_m, [vx_m_per_s ... wz_rad_per_s,]
             tag, material), floats as %.17g: read back bit for bit ([bin] initial_particles)
  edem-csv   ID, Position X (m), ..., Radius (m), Type
  vtk        a run's VTK series (every frame) into --out DIR (default RUN/vtk)
The liggghts and edem-csv types number the (tag, material) pairs; the [bin.initial_particles_types]
table printed maps them back when the file is loaded into a scene.
"""


def _export(args: argparse.Namespace) -> int:
    from warpdem.io.beds import SUFFIXES, read_exportable, type_table, type_table_toml, write_bed

    src = Path(args.source)
    if args.to == "vtk":
        from warpdem.io.vtk import write_vtk_series

        results = src / "results.h5" if src.is_dir() else src
        if not results.is_file():
            raise ConfigError(f"{args.source}: no results.h5 (--to vtk writes a run folder's frames)")
        out = Path(args.out) if args.out else results.parent / "vtk"
        print(f"warpdem: wrote {write_vtk_series(results, out)}", flush=True)
        return 0
    bed = read_exportable(src, frame=args.frame, density=args.density, cache_dir=args.cache_dir)
    stem = src.name if src.is_dir() else src.stem
    if src.is_dir() or src.suffix in (".h5", ".hdf5"):
        stem = f"{src.resolve().name if src.is_dir() else src.resolve().parent.name}_frame{args.frame}"
    out = Path(args.out) if args.out else Path(stem + SUFFIXES[args.to])
    write_bed(out, bed, args.to)
    print(f"warpdem: wrote {bed.count} particles to {out}", flush=True)
    if args.to in ("liggghts", "edem-csv"):
        _, pairs = type_table(bed.tags, bed.materials)
        print("to load it into a scene, add to its [bin] table initial_particles = "
              f"\"{out.name}\" and:\n" + type_table_toml(pairs), end="", flush=True)
    return 0


SWEEP_EPILOG = """\
A sweep file names a base scene (relative to the sweep file) and one of [grid] (every
combination), [[list]] (explicit override sets) or [design] (method = "central_composite" or
"latin_hypercube" over [design.ranges]); a scene file with its own [sweep] table is a sweep too.
Keys: docs/sweeps.md. Each point runs in OUT/points/<scene>-<hash of its configuration and the
engine>: a complete point is not run again, an interrupted one is resumed. The table of every
point is OUT/results.csv and OUT/results.parquet.
"""


def _sweep(args: argparse.Namespace) -> int:
    from warpdem.sweep import load_sweep, run_sweep

    for o in args.set or []:
        if "=" not in o or not o.split("=", 1)[0].strip():
            raise ConfigError(f"--set {o!r}: must be KEY=VALUE (e.g. --set preset=cpu)")
    sweep = load_sweep(args.sweep, args.set or [])
    if args.cache_dir:
        sweep.run_options["cache_dir"] = args.cache_dir
    out = args.out or os.path.join("out", f"sweep-{sweep.name}")
    result = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers, device=args.device,
                       retries=args.retries, progress=not args.no_progress, fresh=args.fresh, worlds=args.worlds)
    print(result.summary(), flush=True)
    return EXIT_SIMULATION if result.counts()["failed"] else 0


def _add_measured_run_options(p: argparse.ArgumentParser, command: str) -> None:
    """The options of a command that runs the conditions of measured data (validate, loop)."""
    p.add_argument("--scene-set", choices=tuple(SCENE_SETS), default="cpu",
                   help="paper: the scene files' own values; cpu (default) or smoke: that preset of each")
    p.add_argument("--device", default="cpu", help="Warp device: cpu (default), cuda:0, ...")
    p.add_argument("--out", metavar="DIR", help=f"report and runs (default: out/{command}-<scene set>)")
    p.add_argument("--cache-dir", metavar="DIR", help="cache of settled beds (default: the scenes')")
    p.add_argument("--frame-stride", type=int, metavar="STEPS",
                   help="steps between the saved frames of each run (default: the runner's; the metrics come from "
                        "the first and last states and the forces, so a large value saves the frames' time)")
    p.add_argument("--fresh", action="store_true",
                   help="run every condition again (default: reuse the complete runs in OUT/runs, resume "
                        "interrupted ones)")
    p.add_argument("--worlds", type=int, default=1, metavar="N",
                   help="run up to N runs as worlds of one model, advanced together (tool passes that share "
                        "materials, time step and pass: the conditions of a scene and their seeds; "
                        "each keeps its own folder, none keeps checkpoints; default 1: one at a time)")


def _add_run_options(p: argparse.ArgumentParser, out_default: str | None) -> None:
    p.add_argument("--device", default="cpu", help="Warp device: cpu (default), cuda:0, ...")
    p.add_argument("--out", default=out_default, metavar="DIR",
                   help="output directory (default: out/<scene name>)")
    p.add_argument("--frame-stride", type=int, metavar="STEPS",
                   help="steps between frames of the USD and HDF5 particle data (default: 10 ms simulated)")
    p.add_argument("--checkpoint-every", type=int, metavar="STEPS",
                   help="steps between checkpoints (0: only at the last step and on interrupt; default: "
                        "every --checkpoint-interval seconds)")
    p.add_argument("--checkpoint-interval", type=float, default=60.0, metavar="SECONDS",
                   help="wall-clock seconds between checkpoints when --checkpoint-every is not given "
                        "(default 60)")
    p.add_argument("--force-average", type=int, metavar="STEPS",
                   help="steps per tool-force sample in forces.csv and the metrics (default: the scene's "
                        "run.record_interval_s)")
    p.add_argument("--usd-color", choices=COLOR_MODES, default="tag",
                   help="particle colour in the USD file: layer tag (default) or speed")
    p.add_argument("--frame-compression", choices=FRAME_COMPRESSION.choices, default=FRAME_COMPRESSION.default,
                   help=f"HDF5 filter of the frames' particle arrays (default: {FRAME_COMPRESSION.default}; "
                        f"blosc2-lz4 and zstd need hdf5plugin)")
    p.add_argument("--no-usd", action="store_true", help="do not write the USD trajectory")
    p.add_argument("--vtk", action="store_true",
                   help="also write a VTK series for ParaView (vtk/series.pvd; needs meshio; default: the scene's "
                        "[output] vtk)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    p.add_argument("--cache-dir", metavar="DIR", help="cache of settled beds (default: the scene's)")


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``) and return the exit status: 0 on
    success, 2 (:data:`EXIT_CONFIG`) for an error a user can cause, 3 (:data:`EXIT_SIMULATION`)
    for a solver failure, 4 (:data:`EXIT_WRITE`) for a failed write, 128 + the signal number for
    an interrupted run."""
    _quiet_warp()  # before Warp initialises: no banner, no module-load lines
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--traceback", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback on errors")
    ap = argparse.ArgumentParser(prog="warpdem", description="DEM soil-tool simulation on NVIDIA Warp",
                                 parents=[common])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="Warp version and available devices", parents=[common]).set_defaults(func=_info)

    run = sub.add_parser("run", help="run a scene file and write its outputs", parents=[common])
    run.add_argument("scene", metavar="SCENE.toml")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scene setting (dotted key), may be repeated")
    _add_run_options(run, None)
    run.set_defaults(func=_run)

    res = sub.add_parser("resume", help="continue an interrupted run", parents=[common])
    res.add_argument("dir", metavar="DIR")
    res.add_argument("--device", default=None, help="device to continue on (default: the run's)")
    res.add_argument("--no-progress", action="store_true", help="no progress bar")
    res.set_defaults(func=_resume)

    demo = sub.add_parser("demo", help="run the default scene (hoe opener pass) and write its outputs",
                          parents=[common])
    _add_run_options(demo, "out/demo")
    demo.add_argument("--set", action="append", metavar="KEY=VALUE", help=argparse.SUPPRESS)
    demo.set_defaults(func=_demo)

    val = sub.add_parser("validate", help="run the conditions of measured data and write the error report",
                         parents=[common], epilog=VALIDATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                         description="Run every condition the measured-data files name (each once) and compare "
                                     "each row with its simulation: residual, relative error, the paper's EDEM "
                                     "error beside it, residual / uncertainty.")
    val.add_argument("data", nargs="*", metavar="DATA.csv",
                     help="measured-data files (default: the repository's data/measured/*.csv)")
    _add_measured_run_options(val, "validate")
    val.add_argument("--seed", type=int, action="append", metavar="N",
                     help="particle-factory seed of every run, may be repeated (metrics averaged over the "
                          "seeds; default: each scene file's own)")
    val.set_defaults(func=_validate)

    from warpdem.loop import CANDIDATES
    from warpdem.loop.trace import NOISE_SEEDS, PAIR_CANDIDATES, SENSITIVITY_TRAJECTORIES

    lp = sub.add_parser("loop", help="trace the residual to the effect the model lacks, calibrate it, report "
                                     "the held-out error before and after", parents=[common],
                        epilog=LOOP_EPILOG + ", ".join(CANDIDATES) + ".\n",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Which physical effect does the model lack? Rank the candidate effects by how "
                                    "much of the measured residual their simulated signature explains, switch on "
                                    "the best, calibrate it and report the error on held-out conditions.")
    lp.add_argument("data", nargs="+", metavar="DATA.csv", help="measured-data files (any folder)")
    _add_measured_run_options(lp, "loop")
    lp.add_argument("--candidates", metavar="A,B", help="comma-separated candidate names (default: all)")
    lp.add_argument("--noise-seeds", type=int, nargs="*", default=list(NOISE_SEEDS), metavar="N",
                    help="particle seeds of the repeat baseline runs beside the scene's own (default: "
                         f"{' '.join(map(str, NOISE_SEEDS))})")
    lp.add_argument("--signature-seeds", type=int, nargs="*", metavar="N",
                    help="noise seeds besides the scene's that each signature is averaged over; the residual is "
                         "the mean over the other noise seeds, so that its seed noise is not the signatures' "
                         "(default: the first half of the noise seeds; none given: the scene's only)")
    lp.add_argument("--min-relative-uncertainty", type=float, default=0.01, metavar="F",
                    help="relative floor of each row's sigma (default 0.01)")
    lp.add_argument("--bed-scatter", action="store_true",
                    help="a row measured once (no replicates) is one bed: its sigma counts at least one run's "
                         "seed-to-seed spread, in the trace and the calibration's weights too (the yardstick "
                         "after a calibration always counts it)")
    lp.add_argument("--alpha", type=float, default=0.05,
                    help="significance level, divided by the number of candidates (default 0.05)")
    lp.add_argument("--holdout-every", type=int, default=3, metavar="N",
                    help="hold out one condition in N from calibration, those most inside the range "
                         "the others span (default 3)")
    lp.add_argument("--hold-out", action="append", metavar="SCENE.toml:OVERRIDES",
                    help="hold out this condition instead (repeatable): the scene file's name and its "
                         "';'-separated overrides as in the data (the overrides alone where the data have one "
                         "scene file; 'SCENE.toml:' the scene as it is), with every row that needs it")
    lp.add_argument("--design-points", type=int, metavar="N",
                    help="quasi-random calibration points per parameter (default: twice the response "
                         "surface's terms in all)")
    lp.add_argument("--refine", type=int, default=0, metavar="N",
                    help="times the last calibration lays a new design in a box about its optimum (a quarter of "
                         "the range each side, halved each time) and fits again inside it (default 0)")
    lp.add_argument("--no-calibrate", action="store_true", help="trace and rank only")
    lp.add_argument("--stages", type=int, default=2, metavar="N",
                    help="at most N traces: after each calibration that leaves more than noise, trace again from "
                         "the calibrated model and calibrate everything found together (default 2; 1: one effect)")
    lp.add_argument("--workers", type=int, metavar="N",
                    help="worker processes here for the candidates' signatures and the pairs run together, "
                         "one candidate or pair each (Dask; default 1: one after another in this process)")
    lp.add_argument("--scheduler", metavar="ADDRESS",
                    help="a running Dask cluster for the candidates' signatures and the pairs run together: "
                         "scheduler address (tcp://host:8786) or scheduler file")
    lp.add_argument("--sensitivity-trajectories", type=int, default=SENSITIVITY_TRAJECTORIES, metavar="R",
                    help="Morris trajectories (SALib) of a candidate of two or more parameters: its signature is "
                         "the mean elementary effect over the box from the scene's values to each parameter's "
                         "farthest level, R (k + 1) settings of its k parameters, each run at every condition and "
                         f"signature seed (default {SENSITIVITY_TRAJECTORIES}, at least 2; a candidate of one "
                         f"parameter runs one at a time, at its levels)")
    lp.add_argument("--pair-candidates", type=int, default=PAIR_CANDIDATES, metavar="N",
                    help="where the first-ranked candidate leaves more than noise, the N one-parameter candidates "
                         "that explain most of the residual on their own are run two at a time, both at their "
                         "farthest level, at every condition and signature seed, and "
                         "each pair fitted with its interaction: two effects that act on each other are found "
                         f"together (N (N - 1) / 2 settings more; default {PAIR_CANDIDATES}; 0: none)")
    lp.set_defaults(func=_loop)

    from warpdem.io.beds import EXPORT_FORMATS

    ex = sub.add_parser("export", help="write a bed or a run's frame for LIGGGHTS, as CSV or for EDEM, or a run "
                                       "as a VTK series", parents=[common], epilog=EXPORT_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("source", metavar="RUN_OR_BED", help="run folder, results.h5, bed .npz or scene .toml")
    ex.add_argument("--to", required=True, choices=(*EXPORT_FORMATS, "vtk"), help="the format to write")
    ex.add_argument("--frame", type=int, default=0, metavar="N",
                    help="frame of a run (default 0: the bed the pass started from; -1: the last)")
    ex.add_argument("--out", metavar="FILE", help="file to write (default: <name>_frame<N>.data/.csv/-edem.csv "
                                                 "here; --to vtk: a folder, default RUN/vtk)")
    ex.add_argument("--density", type=float, metavar="KG_PER_M3",
                    help="particle density for a bed .npz, which holds material names only")
    ex.add_argument("--cache-dir", metavar="DIR", help="cache of settled beds (a scene .toml's bed)")
    ex.set_defaults(func=_export)

    sw = sub.add_parser("sweep", help="run every point of a sweep (grid, list or design; on Dask) and write the "
                                      "results table", parents=[common], epilog=SWEEP_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Run each point of a sweep as one run with its overrides, on a Dask cluster "
                                    "(this machine's by default: one worker per device), resumably, and gather "
                                    "the conditions, every metric and each run's status into one table.")
    sw.add_argument("sweep", metavar="SWEEP.toml", help="a sweep file, or a scene file with a [sweep] table")
    sw.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override of every point (dotted key, e.g. preset=cpu), may be repeated")
    sw.add_argument("--out", metavar="DIR", help="the sweep's folder (default: out/sweep-<name>)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="a running Dask cluster: scheduler address (tcp://host:8786) or scheduler file")
    sw.add_argument("--workers", type=int, metavar="N",
                    help="worker processes here (default: one per device; 0: one by one in this process)")
    sw.add_argument("--device", default="cpu", help="cpu (default), cuda (every GPU), cuda:N or cuda:N,cuda:M")
    sw.add_argument("--retries", type=int, metavar="N", help="tries of a failed point after the first "
                                                             "(default: the sweep file's retries, else 1)")
    sw.add_argument("--cache-dir", metavar="DIR", help="cache of settled beds (default: the sweep's or the scene's)")
    sw.add_argument("--fresh", action="store_true", help="run every point again")
    sw.add_argument("--worlds", type=int, default=1, metavar="N",
                    help="first run up to N points at a time as worlds of one model here, on the first device (tool "
                         "passes that share materials, time step and pass; each keeps its folder, none "
                         "keeps checkpoints); the rest as above (default 1: none)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(func=_sweep)

    args = ap.parse_args(argv)
    show_tb = getattr(args, "traceback", False) or os.environ.get("WARPDEM_TRACEBACK", "") not in ("", "0")
    try:
        return args.func(args)
    except RunInterrupted as exc:
        print(f"warpdem: {exc}", file=sys.stderr, flush=True)
        return exc.exit_code
    except RunWriteFailed as exc:
        if show_tb:
            raise
        print(f"warpdem: error: {exc}", file=sys.stderr, flush=True)
        if exc.hdf5_damaged:  # the HDF5 library may crash releasing the file it failed to write: end now
            sys.stdout.flush()
            os._exit(EXIT_WRITE)
        return EXIT_WRITE
    except (ConfigError, SimulationError, OSError) as exc:
        if show_tb:
            raise
        msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else f"{exc.filename}: {exc.strerror}"
        print(f"warpdem: error: {msg}", file=sys.stderr, flush=True)
        return EXIT_SIMULATION if isinstance(exc, SimulationError) else EXIT_CONFIG
    except KeyboardInterrupt as exc:  # a signal outside a run's loop (SignalGuard names it)
        print("warpdem: interrupted", file=sys.stderr, flush=True)
        return 128 + signal_number(exc)
