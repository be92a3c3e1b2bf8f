"""USD trajectory of a run (usd-core's ``pxr``, imported lazily).

Stage layout::

    /World                    Xform, the default prim
      Particles               UsdGeom.Points: points (time-sampled, m), extent (time-sampled),
                              widths = particle diameters (constant), ids (particle index),
                              primvars:displayColor per point -- constant by layer tag, or
                              time-sampled by speed (blue slow .. yellow fast) --,
                              primvars:tag (int per point)
      Tools
        <name>                UsdGeom.Mesh per tool mesh (vertices in its own frame, triangles,
                              subdivisionScheme none) with time-sampled xformOp:translate
                              (double3, m) and xformOp:orient (quatd)

Stage metadata: upAxis Z, metersPerUnit 1, startTimeCode 0, endTimeCode = last frame;
time code k is frame k and timeCodesPerSecond = framesPerSecond = frames per simulated second,
so a viewer plays the run at its real speed. ``customLayerData`` records the warpdem version,
the scene, dt and the frame stride.
"""
from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

# Layer-tag colours (linear RGB); tag k uses entry k % len (1 = topsoil, 2 = subsoil in the scenes).
TAG_COLORS = np.array(
    [
        [0.60, 0.60, 0.60],  # 0 grey
        [0.55, 0.36, 0.18],  # 1 topsoil brown
        [0.80, 0.62, 0.30],  # 2 subsoil ochre
        [0.20, 0.45, 0.75],  # 3 blue (tracers)
        [0.85, 0.20, 0.20],  # 4 red
        [0.25, 0.65, 0.30],  # 5 green
        [0.55, 0.30, 0.65],  # 6 purple
        [0.95, 0.80, 0.20],  # 7 yellow
    ],
    dtype=np.float32,
)
# viridis anchors for the speed colouring
_VIRIDIS = np.array(
    [[0.267, 0.005, 0.329], [0.283, 0.141, 0.458], [0.254, 0.265, 0.530], [0.207, 0.372, 0.553],
     [0.164, 0.471, 0.558], [0.128, 0.567, 0.551], [0.135, 0.659, 0.518], [0.267, 0.749, 0.441],
     [0.478, 0.821, 0.318], [0.741, 0.873, 0.150], [0.993, 0.906, 0.144]],
    dtype=np.float32,
)
COLOR_MODES = ("tag", "speed")


def require_pxr() -> tuple:
    """The pxr modules (Gf, Sdf, Tf, Usd, UsdGeom, Vt), or :class:`~warpdem.errors.ConfigError` saying how
    to install usd-core."""
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError:
        from ..errors import ConfigError

        raise ConfigError("usd-core is not installed: pip install usd-core, or run without USD output "
                          "(--no-usd)") from None
    return Gf, Sdf, Tf, Usd, UsdGeom, Vt


def _tag_colors(tags: np.ndarray) -> np.ndarray:
    """Linear RGB colour of each particle's layer tag (:data:`TAG_COLORS`), shape (N, 3)."""
    return TAG_COLORS[np.asarray(tags, dtype=np.int64) % len(TAG_COLORS)]


def _speed_colors(velocities: np.ndarray, speed_max: float) -> np.ndarray:
    """Viridis colour (linear RGB) of each particle's speed over 0 .. ``speed_max`` (m/s), the
    top colour above, shape (N, 3)."""
    s = np.linalg.norm(np.asarray(velocities, dtype=np.float32), axis=1) / np.float32(speed_max)
    x = np.clip(s, 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(x.astype(np.int64), len(_VIRIDIS) - 2)
    w = (x - i)[:, None]
    return ((1.0 - w) * _VIRIDIS[i] + w * _VIRIDIS[i + 1]).astype(np.float32)


def speed_scale(mesh_motion: Sequence[Sequence[Any]]) -> float:
    """The speed (m/s) at the top of the "speed" colour scale: the highest tool speed of the
    motion segments (each with a ``linear_velocity``, m/s) of every mesh, 1 m/s when none moves."""
    top = max((float(np.linalg.norm(s.linear_velocity)) for segs in mesh_motion for s in segs), default=0.0)
    return top if top > 0 else 1.0


def prim_names(names: list[str]) -> list[str]:
    """Valid, unique USD prim names for the tool meshes."""
    out: list[str] = []
    for k, name in enumerate(names):
        base = re.sub(r"[^A-Za-z0-9_]", "_", name or f"tool{k}")
        if not base or base[0].isdigit():
            base = f"tool_{base}"
        cand, j = base, 1
        while cand in out:
            cand, j = f"{base}_{j}", j + 1
        out.append(cand)
    return out


class UsdTrajectory:
    """Writes frames into a USD stage; :meth:`save` makes the file on disk complete up to the
    last frame written (called at checkpoints and at the end). Only reads its inputs."""

    def __init__(self, path: Path, stage: Any, color: str, speed_max: float, frames: int) -> None:
        self.path = path
        self._stage = stage
        self.color = color
        self.speed_max = speed_max
        self.frames = frames
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = require_pxr()
        self._points = UsdGeom.Points(stage.GetPrimAtPath("/World/Particles"))
        tools = stage.GetPrimAtPath("/World/Tools")
        self._tools = []
        if tools:
            for prim in tools.GetChildren():
                xf = UsdGeom.Xformable(prim)
                ops = {op.GetOpType(): op for op in xf.GetOrderedXformOps()}
                self._tools.append((ops[UsdGeom.XformOp.TypeTranslate], ops[UsdGeom.XformOp.TypeOrient]))
        self._color_pv = UsdGeom.PrimvarsAPI(self._points).GetPrimvar("displayColor")
        self._half_width = float(np.max(self._points.GetWidthsAttr().Get())) * 0.5

    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        *,
        radii: np.ndarray,
        tags: np.ndarray,
        tool_names: list[str],
        tool_vertices: list[np.ndarray],
        tool_indices: list[np.ndarray],
        frames_per_second: float,
        color: str = "tag",
        speed_max: float = 1.0,
        metadata: dict[str, Any] | None = None,
    ) -> UsdTrajectory:
        """Create the trajectory at ``path`` (z up, 1 m per unit) with no frame yet.

        Args:
            path: the file to create (replaced if it exists).
            radii: particle radii (m), shape (N,).
            tags: particle layer tags, shape (N,).
            tool_names: the tool mesh names (made valid, unique prim names).
            tool_vertices: each mesh's vertices (m) in its own frame, shape (V, 3).
            tool_indices: each mesh's triangles as vertex indices, shape (T, 3) or (3 T,).
            frames_per_second: frames per second of simulated time (1/s).
            color: what colours the particles, one of :data:`COLOR_MODES`.
            speed_max: the speed (m/s) at the top of the colour scale when ``color`` is "speed".
            metadata: stored as the root layer's custom data under "warpdem" (None values left
                out).

        Returns:
            The open trajectory.

        Raises:
            ConfigError: ``color`` is not one of :data:`COLOR_MODES`.
        """
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = require_pxr()
        if color not in COLOR_MODES:
            from ..errors import ConfigError

            raise ConfigError(f"usd colour = {color!r}: must be one of {COLOR_MODES}")
        path = Path(path)
        if path.exists():
            path.unlink()
        stage = Usd.Stage.CreateNew(str(path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(float(frames_per_second))
        stage.SetFramesPerSecond(float(frames_per_second))
        stage.SetStartTimeCode(0.0)
        stage.SetEndTimeCode(0.0)
        world = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(world.GetPrim())
        if metadata:
            layer = stage.GetRootLayer()
            layer.customLayerData = {"warpdem": {k: v for k, v in metadata.items() if v is not None}}

        n = len(radii)
        pts = UsdGeom.Points.Define(stage, "/World/Particles")
        pts.CreateWidthsAttr(Vt.FloatArray.FromNumpy(2.0 * np.asarray(radii, dtype=np.float32)))
        pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        pts.CreateIdsAttr(Vt.Int64Array.FromNumpy(np.arange(n, dtype=np.int64)))
        pts.CreatePointsAttr()
        pts.CreateExtentAttr()
        pv_api = UsdGeom.PrimvarsAPI(pts)
        col = pv_api.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
        if color == "tag":
            col.Set(Vt.Vec3fArray.FromNumpy(_tag_colors(tags)))
        tag_pv = pv_api.CreatePrimvar("tag", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex)
        tag_pv.Set(Vt.IntArray.FromNumpy(np.asarray(tags, dtype=np.int32)))

        if tool_names:
            UsdGeom.Scope.Define(stage, "/World/Tools")
        for name, v, ix in zip(prim_names(tool_names), tool_vertices, tool_indices):
            mesh = UsdGeom.Mesh.Define(stage, f"/World/Tools/{name}")
            v = np.asarray(v, dtype=np.float32)
            ix = np.asarray(ix, dtype=np.int32).reshape(-1)
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(ix) // 3, 3, dtype=np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(ix))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v.min(0))), Gf.Vec3f(*map(float, v.max(0)))]))
            mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.55, 0.57, 0.62)]))
            mesh.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
            mesh.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
        stage.GetRootLayer().Save()
        return cls(path, stage, color, speed_max, frames=0)

    @classmethod
    def reopen(cls, path: str | os.PathLike, frames: int, color: str, speed_max: float) -> UsdTrajectory:
        """Open a trajectory to continue after a checkpoint that holds ``frames`` frames: time
        samples of later frames (written after the checkpoint) are removed."""
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = require_pxr()
        path = Path(path)
        stage = Usd.Stage.Open(str(path))
        if stage is None:
            raise OSError(f"{path}: cannot open")
        for prim in stage.Traverse():
            for attr in prim.GetAttributes():
                for t in attr.GetTimeSamples():
                    if t > frames - 1 + 1e-9:
                        attr.ClearAtTime(t)
        stage.SetEndTimeCode(float(max(frames - 1, 0)))
        return cls(path, stage, color, speed_max, frames=frames)

    def write_frame(self, frame: dict[str, Any]) -> None:
        """Write the next frame (keys position, velocity, tool_position, tool_orientation xyzw)."""
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = require_pxr()
        k = self.frames
        tc = Usd.TimeCode(float(k))
        q = np.asarray(frame["position"], dtype=np.float32)
        self._points.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(q), tc)
        lo, hi = q.min(0) - self._half_width, q.max(0) + self._half_width
        self._points.GetExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), tc)
        if self.color == "speed":
            self._color_pv.Set(Vt.Vec3fArray.FromNumpy(_speed_colors(frame["velocity"], self.speed_max)), tc)
        pos, rot = frame["tool_position"], frame["tool_orientation"]
        for (t_op, o_op), p, r in zip(self._tools, pos, rot):
            t_op.Set(Gf.Vec3d(*map(float, p)), tc)
            o_op.Set(Gf.Quatd(float(r[3]), float(r[0]), float(r[1]), float(r[2])), tc)
        self._stage.SetEndTimeCode(float(k))
        self.frames = k + 1

    def save(self) -> None:
        """Save the stage: the file on disk holds every frame written so far."""
        self._stage.GetRootLayer().Save()

    def close(self) -> None:
        """Save and release the stage; closing again does nothing."""
        if self._stage is not None:
            self.save()
        self._stage = None


def check_compliance(path: str | os.PathLike) -> list[str]:
    """Problems usd-core's own checker finds in ``path`` (empty = compliant).

    usd-core before 25.x has ``UsdUtils.ComplianceChecker`` (what ``usdchecker`` ran); newer
    releases replaced it by the ``UsdValidation`` framework, run here with every registered
    validator (``usdchecker``'s default). Errors and warnings are reported, infos are not."""
    from pxr import Usd, UsdUtils

    if hasattr(UsdUtils, "ComplianceChecker"):
        checker = UsdUtils.ComplianceChecker(arkit=False, skipARKitRootLayerCheck=False, rootPackageOnly=False,
                                             skipVariants=False, verbose=False)
        checker.CheckCompliance(str(path))
        return list(checker.GetErrors()) + list(checker.GetFailedChecks())
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    stage = Usd.Stage.Open(str(path))
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    bad = (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors if e.GetType() in bad]
