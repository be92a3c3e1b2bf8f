"""USD trajectory: round trip through pxr, stage metadata, compliance checker."""
import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402
from toy import R, ToyExperiment, quiet  # noqa: E402

from warpdem.io.usd import check_compliance  # noqa: E402
from warpdem.run import run_experiment  # noqa: E402

STRIDE = 20


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    record = {}
    exp = ToyExperiment(record=record)
    result = run_experiment(exp, tmp_path_factory.mktemp("usd") / "run", frame_stride=STRIDE, checkpoint_every=0,
                            progress=False, log=quiet)
    return exp, record, result


def test_frames_time_codes_and_stage_metadata(toy_run):
    exp, record, result = toy_run
    stage = Usd.Stage.Open(str(result.files["usd"]))
    frames = result.steps // STRIDE + 1
    points = UsdGeom.Points(stage.GetPrimAtPath("/World/Particles"))
    assert points.GetPointsAttr().GetTimeSamples() == [float(k) for k in range(frames)]
    assert points.GetExtentAttr().GetNumTimeSamples() == frames
    assert stage.GetStartTimeCode() == 0.0
    assert stage.GetEndTimeCode() == frames - 1
    fps = 1.0 / (STRIDE * exp.dt)  # frames per simulated second: the viewer plays in real time
    assert stage.GetTimeCodesPerSecond() == pytest.approx(fps, rel=1e-12)
    assert stage.GetFramesPerSecond() == pytest.approx(fps, rel=1e-12)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert stage.GetRootLayer().customLayerData["warpdem"]["frame_stride"] == STRIDE


def test_positions_of_each_frame_equal_the_solver_state(toy_run):
    exp, record, result = toy_run
    stage = Usd.Stage.Open(str(result.files["usd"]))
    points = UsdGeom.Points(stage.GetPrimAtPath("/World/Particles"))
    for k in points.GetPointsAttr().GetTimeSamples():
        q = np.array(points.GetPointsAttr().Get(k))
        np.testing.assert_array_equal(q, record[int(k) * STRIDE][0])  # bit for bit (float32)
    n = len(record[0][0])
    np.testing.assert_allclose(np.array(points.GetWidthsAttr().Get()), np.full(n, 2 * R, np.float32))
    assert points.GetWidthsInterpolation() == UsdGeom.Tokens.vertex
    colors = UsdGeom.PrimvarsAPI(points).GetPrimvar("displayColor")
    assert colors.GetInterpolation() == UsdGeom.Tokens.vertex
    tags = np.array(UsdGeom.PrimvarsAPI(points).GetPrimvar("tag").Get())
    c = np.array(colors.Get())
    assert set(np.unique(tags)) == {1, 2}
    for t in (1, 2):  # one colour per layer tag
        assert len(np.unique(c[tags == t], axis=0)) == 1
    assert not np.allclose(c[tags == 1][0], c[tags == 2][0])


def test_tool_mesh_moves_with_its_time_sampled_transform(toy_run):
    exp, record, result = toy_run
    stage = Usd.Stage.Open(str(result.files["usd"]))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tools/blade"))
    assert mesh
    assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    model, _, _ = exp.prepare("cpu")
    np.testing.assert_allclose(np.array(mesh.GetPointsAttr().Get()), model.mesh_vertices[0], atol=1e-7)
    ops = mesh.GetOrderedXformOps()
    assert [op.GetOpType() for op in ops] == [UsdGeom.XformOp.TypeTranslate, UsdGeom.XformOp.TypeOrient]
    assert all(op.GetNumTimeSamples() == result.steps // STRIDE + 1 for op in ops)
    x0 = -0.006
    for k in (0, 5, 10):
        m = mesh.ComputeLocalToWorldTransform(Usd.TimeCode(k))
        t = k * STRIDE * exp.dt
        assert m.ExtractTranslation()[0] == pytest.approx(x0 + exp.config["speed"] * t, abs=1e-6)
        np.testing.assert_allclose(np.array(m.ExtractRotationMatrix()), np.eye(3), atol=1e-6)


def test_file_passes_the_usd_compliance_checker(toy_run):
    assert check_compliance(toy_run[2].files["usd"]) == []


def test_compliance_checker_does_flag_a_bad_stage(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.Points.Define(stage, "/P")
    stage.Save()
    problems = check_compliance(tmp_path / "bad.usda")
    assert any("upAxis" in p for p in problems) and any("defaultPrim" in p for p in problems)


def test_colour_by_speed_is_time_sampled(tmp_path):
    exp = ToyExperiment(duration=0.01)
    result = run_experiment(exp, tmp_path / "run", frame_stride=20, usd_color="speed", progress=False, log=quiet)
    stage = Usd.Stage.Open(str(result.files["usd"]))
    colors = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Particles")).GetPrimvar("displayColor")
    samples = colors.GetAttr().GetTimeSamples()
    assert len(samples) == result.steps // 20 + 1
    assert not np.allclose(np.array(colors.Get(samples[0])), np.array(colors.Get(samples[-1])))
    assert check_compliance(result.files["usd"]) == []
