"""PNG plots of a run (matplotlib, imported lazily, Agg backend: no display needed)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        from .errors import ConfigError

        raise ConfigError("matplotlib is not installed: pip install matplotlib (needed for the plots)") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_tool_forces(path: str | os.PathLike, time: np.ndarray, force: np.ndarray, tool_names: list[str],
                     average_s: float | None = None) -> Path:
    """Draught (-F_x), vertical (F_z) and lateral (F_y) force of the soil on each tool over time.
    ``force`` has shape (T, M, 3) (N)."""
    plt = _pyplot()
    t = np.asarray(time, dtype=float)
    f = np.asarray(force, dtype=float).reshape(len(t), len(tool_names), 3)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for m, name in enumerate(tool_names):
        for ax, series in zip(axes, (-f[:, m, 0], f[:, m, 2], f[:, m, 1])):
            ax.plot(t, series, lw=1.0, label=name)
    for ax, label in zip(axes, ("draught $-F_x$ (N)", "vertical $F_z$ (N)", "lateral $F_y$ (N)")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.axhline(0.0, color="k", lw=0.5)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time (s)")
    title = "Force of the soil on the tool"
    if average_s:
        title += f" (mean over {average_s * 1e3:.3g} ms)"
    axes[0].set_title(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_furrow_profile(path: str | os.PathLike, profile) -> Path:
    """Surface before and after the pass (and the undisturbed bottom) across the furrow, from a
    :class:`warpdem.analysis.FurrowProfile`."""
    plt = _pyplot()
    y = profile.y
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(y * 1e3, profile.before * 1e3, "k--", lw=1.2, label="before")
    ax.plot(y * 1e3, profile.after * 1e3, "C0", lw=1.5, label="after (surface)")
    if profile.has_bottom:
        ax.plot(y * 1e3, profile.bottom * 1e3, "C3", lw=1.2, label="after (undisturbed soil)")
    x0, x1 = profile.x_range
    ax.set_title(f"Furrow profile, mean over x = {x0 * 1e3:.0f} .. {x1 * 1e3:.0f} mm")
    ax.set_xlabel("lateral position y (mm)")
    ax.set_ylabel("height z (mm)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
