"""``forces.csv``: the block-averaged tool forces, one row per sample (written with :mod:`csv`)."""
from __future__ import annotations

import csv as _csv
import os
from pathlib import Path

import numpy as np


def _force_columns(tool_names: list[str]) -> list[str]:
    """The header of ``forces.csv`` for the tools ``tool_names``."""
    cols = ["time_s"]
    for name in tool_names:
        cols += [f"{name}_force_x_N", f"{name}_force_y_N", f"{name}_force_z_N",
                 f"{name}_torque_x_Nm", f"{name}_torque_y_Nm", f"{name}_torque_z_Nm", f"{name}_draught_N"]
    return cols


def write_forces_csv(path: str | os.PathLike, tool_names: list[str], time: np.ndarray, force: np.ndarray,
                     torque: np.ndarray) -> Path:
    """One row per sample: time (s), then per tool force (N, soil on tool), torque about the
    tool's origin (N m) and draught -F_x (N). ``force``/``torque`` have shape (T, M, 3)."""
    path = Path(path)
    t = np.asarray(time, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64).reshape(len(t), len(tool_names), 3)
    q = np.asarray(torque, dtype=np.float64).reshape(len(t), len(tool_names), 3)
    with open(path, "w", newline="") as fh:
        w = _csv.writer(fh)
        w.writerow(_force_columns(tool_names))
        for i in range(len(t)):
            row = [repr(float(t[i]))]
            for m in range(len(tool_names)):
                row += [f"{v:.9g}" for v in f[i, m]] + [f"{v:.9g}" for v in q[i, m]] + [f"{-f[i, m, 0]:.9g}"]
            w.writerow(row)
    return path


def read_forces_csv(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """Header and values of a ``forces.csv``."""
    with open(path, newline="") as fh:
        rows = list(_csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=np.float64).reshape(-1, len(rows[0]))
