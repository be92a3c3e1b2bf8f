#!/usr/bin/env python
"""Write frames through :class:`warpdem.io.hdf5.ResultsFile` with each frame filter; report the
time per frame and the file size as JSON.

A frame is what the run's writer thread appends: position, velocity and angular_velocity of N
particles, float32 (N, 3) each, with the run's chunking (one frame, up to 65 536 particles, per
chunk). Frames are filled like a bed's: positions uniform in a 0.8 x 0.4 x 0.2 m bin, small random
velocities (0.05 m/s) and angular velocities (5 rad/s). Random low bits compress worse than a
settled bed's, so the sizes are an upper bound and the times a fair measure of the filter's work.
Every filter usable here is timed: h5py's built-ins, and hdf5plugin's when it is installed. The
time per frame counts the appends and the final flush and close, over ``--frames`` frames.

    python benchmarks/bench_frames.py                       # 285 945 particles (seed 001's row scene)
    python benchmarks/bench_frames.py --particles 20000 --frames 10 --out frames.json
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np
from common import emit, run_header

from warpdem.io.hdf5 import FRAME_COMPRESSION, ResultsFile, available_frame_compressions

BIN_M = (0.8, 0.4, 0.2)
DISTINCT_FRAMES = 4  # frames cycle through this many random fills: generating each would dominate the time


def _frames(n: int, seed: int) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(DISTINCT_FRAMES):
        out.append({
            "position": (rng.random((n, 3)) * np.asarray(BIN_M)).astype(np.float32),
            "velocity": rng.normal(0.0, 0.05, (n, 3)).astype(np.float32),
            "angular_velocity": rng.normal(0.0, 5.0, (n, 3)).astype(np.float32),
        })
    return out


def _write(path: str, name: str, fills: list[dict], frames: int) -> dict:
    n = len(fills[0]["position"])
    box = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], dtype=np.float64)
    h5 = ResultsFile.create(
        path, attrs={}, json_attrs={}, tool_names=["tool"], tool_vertices=[box],
        tool_indices=[np.array([0, 1, 2], dtype=np.int32)], primary_tool="tool",
        particles={"radius": np.full(n, 0.004, np.float32), "tag": np.ones(n, np.int32),
                   "material": np.zeros(n, np.int32), "mass": np.full(n, 1e-4, np.float32)},
        frame_compression=name)
    appends = []
    t0 = time.perf_counter()
    for k in range(frames):
        frame = {"step": k, "time": k * 1e-2, "tool_position": np.zeros((1, 3)),
                 "tool_orientation": np.array([[0.0, 0.0, 0.0, 1.0]]), **fills[k % DISTINCT_FRAMES]}
        a = time.perf_counter()
        h5.append_frame(frame)
        appends.append(time.perf_counter() - a)
    h5.close()
    total = time.perf_counter() - t0
    import h5py

    with h5py.File(path, "r") as f:  # the plugin filters were registered by create
        last = (frames - 1) % DISTINCT_FRAMES
        same = all(np.array_equal(f["frames"][k][frames - 1], fills[last][k])
                   for k in ("position", "velocity", "angular_velocity"))
    size = os.path.getsize(path)
    raw = frames * 3 * n * 3 * 4
    return {"filter": name, "ms_per_frame": 1e3 * total / frames,
            "append_ms_median": 1e3 * float(np.median(appends)), "append_ms_max": 1e3 * float(np.max(appends)),
            "bytes_per_frame": size / frames, "ratio_to_raw": size / raw, "read_back_identical": bool(same)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", type=int, default=285_945, help="N (default: seed 001's row scene)")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--filters", nargs="+", choices=FRAME_COMPRESSION.choices,
                    help="filters to time (default: every one usable here)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    names = args.filters or list(available_frame_compressions())
    fills = _frames(args.particles, args.seed)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            rows.append(_write(os.path.join(tmp, f"{name}.h5"), name, fills, args.frames))
            print(f"{name:12s} {rows[-1]['ms_per_frame']:8.1f} ms/frame {rows[-1]['bytes_per_frame'] / 1e6:7.2f} MB",
                  file=sys.stderr, flush=True)
    try:
        import hdf5plugin

        plugin = hdf5plugin.version
    except ImportError:
        plugin = None
    import h5py

    doc = {**run_header(), "benchmark": "frames", "particles": args.particles, "frames": args.frames,
           "cpu_count": os.cpu_count(), "h5py_version": h5py.__version__, "hdf5_version": h5py.version.hdf5_version,
           "hdf5plugin_version": plugin, "default": FRAME_COMPRESSION.default, "results": rows}
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
