#!/usr/bin/env python
"""A scene file at paper size on the GPU: settle (timed) and the base pass; JSON into $OUT.

    OUT=out python benchmarks/bench_paper_scene.py tine_rows_seed001 [dotted.key=value ...]
    (DEVICE=cpu for a CPU run; default cuda:0)
"""
import json
import os
import sys
import time

import numpy as np
import warp as wp

from warpdem.scenes import SCENES_DIR, load_scene

wp.config.quiet = True  # Warp initialises on first use, after this
out_dir = os.environ.get("OUT", "/tmp")
name = sys.argv[1]
extra = sys.argv[2:]
exp = load_scene(SCENES_DIR / f"{name}.toml", extra)
log_lines = []


def log(m):
    print(m, flush=True)
    log_lines.append(m)


t0 = time.perf_counter()
DEVICE = os.environ.get("DEVICE", "cuda:0")
model, state, solver = exp.prepare(DEVICE, cache_dir=os.path.join(out_dir, "beds"), log=log)
prep = time.perf_counter() - t0
d = exp.describe()
res = {"scene": name, "overrides": extra, "device": wp.get_device(DEVICE).name, "particles": model.particle_count,
       "prepare_wall_s": prep, "settle": d["bed"]["settle"], "layers": d["bed"]["layers"], "dt_s": exp.dt,
       "steps": exp.steps}
json.dump(res, open(os.path.join(out_dir, f"{name}.json"), "w"), indent=1, default=str)
rec = exp.run_pass(model, state, solver, log=log)
w0, w1 = exp.analysis_parameters()["force_window"]
sel = (rec.time >= w0) & (rec.time <= w1)
res.update(pass_wall_s=rec.wall_time_s, pass_steps=rec.steps,
           steady_draught_N={n: float(rec.draught[sel, i].mean()) for i, n in enumerate(rec.tool_names)},
           steady_vertical_N={n: float(rec.force[sel, i, 2].mean()) for i, n in enumerate(rec.tool_names)})
np.savetxt(os.path.join(out_dir, f"{name}_draught.csv"), np.column_stack([rec.time, rec.draught]), delimiter=",",
           header="time_s," + ",".join(f"{n}_draught_N" for n in rec.tool_names), comments="")
json.dump(res, open(os.path.join(out_dir, f"{name}.json"), "w"), indent=1, default=str)
print(json.dumps({k: v for k, v in res.items() if k not in ("settle", "layers")}, default=str))
