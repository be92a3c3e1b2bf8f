"""Optional: the USD trajectory opens in a real viewer. Blender's USD importer (the ``bpy``
package on PyPI: Blender 5 as a Python module, headless) brings the particles in as an animated
point cloud and the opener as a moving mesh.

bpy is a ~370 MB download and pins its own Python and numpy, so it lives in a venv of its own::

    python3.11 -m venv /tmp/bpyenv && /tmp/bpyenv/bin/pip install bpy
    WARPDEM_BLENDER_PYTHON=/tmp/bpyenv/bin/python .venv/bin/python -m pytest -m blender tests/io/test_io_blender.py

Without ``WARPDEM_BLENDER_PYTHON`` (and without bpy importable here) the test is skipped.
"""
import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402
from toy import ToyExperiment, quiet  # noqa: E402

from warpdem.run import run_experiment  # noqa: E402

pytestmark = pytest.mark.blender

SCRIPT = r'''
import json, sys
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
result = bpy.ops.wm.usd_import(filepath=sys.argv[-2])
scene = bpy.context.scene
out = {"result": sorted(result), "frame_start": scene.frame_start, "frame_end": scene.frame_end, "objects": {}}
for ob in bpy.data.objects:
    out["objects"][ob.name] = {"type": ob.type, "modifiers": [m.type for m in ob.modifiers],
                               "constraints": [c.type for c in ob.constraints], "frames": {}}
for f in [int(x) for x in sys.argv[-1].split(",")]:
    scene.frame_set(f)
    dg = bpy.context.evaluated_depsgraph_get()
    for ob in bpy.data.objects:
        ev = ob.evaluated_get(dg)
        rec = out["objects"][ob.name]["frames"]
        if ob.type == "POINTCLOUD":
            rec[f] = {"points": [list(p.co) for p in ev.data.points],
                      "radius": [a.value for a in ev.data.attributes["radius"].data]}
        elif ob.type == "MESH":
            rec[f] = {"translation": list(ev.matrix_world.translation), "vertices": len(ev.data.vertices)}
print("BLENDER-JSON" + json.dumps(out))
'''


def _blender_python():
    exe = os.environ.get("WARPDEM_BLENDER_PYTHON")
    if exe:
        return exe
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    pytest.skip("Blender check: set WARPDEM_BLENDER_PYTHON to a Python with the bpy package (see module doc)")


def test_blender_imports_points_as_animated_point_cloud_and_opener_as_moving_mesh(tmp_path):
    exe = _blender_python()
    result = run_experiment(ToyExperiment(), tmp_path / "run", frame_stride=20, progress=False, log=quiet)
    usd = result.files["usd"]
    script = tmp_path / "blender_import.py"
    script.write_text(SCRIPT)
    frames = [0, 7, 15]
    p = subprocess.run([exe, str(script), str(usd), ",".join(map(str, frames))], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    data = json.loads(p.stdout.split("BLENDER-JSON", 1)[1].strip().splitlines()[0])
    assert data["result"] == ["FINISHED"]
    assert (data["frame_start"], data["frame_end"]) == (0, result.steps // 20)

    stage = Usd.Stage.Open(str(usd))
    points = UsdGeom.Points(stage.GetPrimAtPath("/World/Particles"))
    clouds = [o for o in data["objects"].values() if o["type"] == "POINTCLOUD"]
    assert len(clouds) == 1 and "MESH_SEQUENCE_CACHE" in clouds[0]["modifiers"]  # animated from the file
    for f in frames:
        got = np.array(clouds[0]["frames"][str(f)]["points"])
        np.testing.assert_allclose(got, np.array(points.GetPointsAttr().Get(f)), atol=1e-6)
    assert not np.allclose(clouds[0]["frames"]["0"]["points"], clouds[0]["frames"]["15"]["points"])
    np.testing.assert_allclose(clouds[0]["frames"]["0"]["radius"], 0.5 * np.array(points.GetWidthsAttr().Get()),
                               rtol=1e-6)

    blade = data["objects"]["blade"]
    assert blade["type"] == "MESH" and "TRANSFORM_CACHE" in blade["constraints"]
    mesh = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Tools/blade"))
    for f in frames:
        expected = np.array(mesh.ComputeLocalToWorldTransform(Usd.TimeCode(f)).ExtractTranslation())
        np.testing.assert_allclose(blade["frames"][str(f)]["translation"], expected, atol=1e-6)
        assert blade["frames"][str(f)]["vertices"] == 8
    assert blade["frames"]["15"]["translation"][0] > blade["frames"]["0"]["translation"][0] + 0.01  # it moved
