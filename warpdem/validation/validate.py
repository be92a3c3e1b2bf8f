"""Running the conditions of measured data and the error report: how far is the simulation
from the soil bin, metric by metric.

:func:`validate` runs every condition the rows of a :class:`~warpdem.validation.MeasuredData`
need once (each shared by all its rows): the scene file with the scene set's preset
(:data:`SCENE_SETS`: ``cpu``, ``smoke``; ``paper`` applies none), then the condition's
overrides, through :func:`warpdem.run.run_experiment` (USD off, progress off), each in its own
folder ``<out_dir>/runs/<scene>-<hash>`` keyed by a hash of the scene's table with the
overrides applied, the scene set, the seed and the warpdem version. A folder that holds a
complete run is read, not run again, and one that holds an interrupted run is resumed: an
interrupted validate loses nothing, and a scene file that changed gets new runs (``fresh``
runs every condition again; the report says which runs were reused).

Per row it computes the simulated value (:func:`row_value`: the metric, or a ``ratio``,
``sign_change_at`` or ``trend`` of the metric over the row's conditions), the residual
(simulated - measured, SI), the relative error (residual / |measured|), the paper's own EDEM
relative error ((paper_dem_value - measured) / |measured|) and the normalised residual
(residual / uncertainty, where an uncertainty is given); with several seeds the metrics are
the mean over them. :meth:`ValidationResult.write` writes ``validation.md`` (a table),
``validation.json`` and ``validation.png`` (simulated against measured with the measurement's
error bars; skipped with a note when matplotlib is missing).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.metric_names import clipped_flag
from ..errors import ConfigError, SimulationError
from ..params import parameters
from .measured import Condition, MeasuredData, MeasuredRow, convert_unit, with_level

__all__ = [
    "SCENE_SETS",
    "check_report_options",
    "check_run_options",
    "check_scene_set",
    "check_seeds",
    "ConditionRun",
    "RowResult",
    "ValidationResult",
    "ratio_value",
    "row_value",
    "sign_change_at",
    "trend_sign",
    "validate",
]

SCENE_SETS: dict[str, str | None] = {"paper": None, "cpu": "cpu", "smoke": "smoke"}
"""Scene set -> the preset of the scene files it applies (``paper``: the files' own values)."""

REPORT_FILES = {"markdown": "validation.md", "json": "validation.json", "plot": "validation.png"}
"""The report's files in ``out_dir``, by key."""


# --------------------------------------------------------------------------------------------
# trend kinds from the metrics of their conditions
# --------------------------------------------------------------------------------------------


def ratio_value(metric: float, reference: float) -> float | None:
    """The ratio metric / reference, or None when the reference is 0."""
    return None if reference == 0 else float(metric) / float(reference)


def _levels_and_values(levels: Sequence[float], values: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(levels, dtype=float)
    y = np.asarray(values, dtype=float)
    if x.shape != y.shape or x.ndim != 1 or x.size < 2:
        raise ValueError(f"levels and values must be two 1-D sequences of the same length >= 2, got {x.shape} "
                         f"and {y.shape}")
    order = np.argsort(x, kind="stable")
    return x[order], y[order]


def sign_change_at(levels: Sequence[float], values: Sequence[float]) -> float | None:
    """The swept key's value where ``values`` (the metric at each of the ``levels``) changes
    sign, by linear interpolation between the two levels around the first change (in
    increasing level); a level where the metric is exactly 0 between values of opposite sign
    is that level. None when the sign does not change."""
    x, y = _levels_and_values(levels, values)
    for i in range(x.size - 1):
        a, b = y[i], y[i + 1]
        if a == 0.0:
            if i > 0 and y[i - 1] * b < 0:
                return float(x[i])
            continue
        if a * b < 0:
            return float(x[i] - a * (x[i + 1] - x[i]) / (b - a))
        if b == 0.0 and i + 2 < x.size and a * y[i + 2] < 0:
            return float(x[i + 1])
    return None


def trend_sign(levels: Sequence[float], values: Sequence[float]) -> float:
    """The sign (+1, -1, or 0 when flat) of the least-squares slope of ``values`` over ``levels``."""
    x, y = _levels_and_values(levels, values)
    dx = x - x.mean()
    slope = float(np.dot(dx, y - y.mean()))
    return float(np.sign(slope)) if np.dot(dx, dx) > 0 else 0.0


def row_value(row: MeasuredRow, metric_of: Callable[[Condition], float | None]) -> float | None:
    """The simulated value of ``row`` (SI) from ``metric_of(condition)``, the row's metric in
    each of its conditions (None where a run gave none): the metric (``value``), the ratio to
    the reference condition (``ratio``), where it changes sign over the swept key
    (``sign_change_at``) or the sign of its slope (``trend``). None when a metric is missing."""
    conds = row.conditions()
    vals = [metric_of(c) for c in conds]
    if any(v is None or not math.isfinite(v) for v in vals):
        return None
    if row.kind == "value":
        return float(vals[0])
    if row.kind == "ratio":
        return ratio_value(vals[0], vals[1])
    levels = [float(v) for v in row.swept_values]
    if row.kind == "sign_change_at":
        return sign_change_at(levels, vals)
    if row.kind == "trend":
        return trend_sign(levels, vals)
    raise ValueError(f"kind {row.kind!r}: unknown")


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------


@dataclass
class ConditionRun:
    """One run of a condition: its folder, how it came about (``ran``, ``resumed``, ``reused``,
    ``failed``), the metrics of ``metrics.json`` and the run's device, particles and wall time (s)."""

    condition: Condition
    seed: int | None
    out_dir: Path
    status: str
    metrics: dict[str, Any] = field(default_factory=dict)
    device: str | None = None
    particle_count: int | None = None
    wall_time_s: float | None = None
    error: str | None = None

    def describe(self) -> dict:
        """JSON-able record of the run."""
        return {"scene": str(self.condition.scene_path), "overrides": list(self.condition.overrides),
                "seed": self.seed, "out_dir": str(self.out_dir), "status": self.status, "device": self.device,
                "particle_count": self.particle_count, "wall_time_s": self.wall_time_s, "error": self.error}


def _relative(residual: float | None, measured: float) -> float | None:
    return None if residual is None or measured == 0 else residual / abs(measured)


@dataclass
class RowResult:
    """The comparison of one measured row: ``simulated`` (SI, mean over seeds; ``per_seed`` the
    value of each seed), and from it the residual (simulated - measured, SI), the relative error
    (residual / |measured|), the paper's EDEM relative error and the normalised residual
    (residual / uncertainty). ``why`` says why there is no simulated value; ``clipped``, that a
    run flagged the metric as clipped by its analysis window (``<metric>_clipped``): the
    simulated value is then a bound, not a value, and is not ranked against the paper's EDEM."""

    row: MeasuredRow
    simulated: float | None
    per_seed: list[float | None] = field(default_factory=list)
    runs: list[str] = field(default_factory=list)
    why: str | None = None
    clipped: bool = False

    @property
    def measured(self) -> float:
        """The measured value (SI)."""
        return self.row.value

    @property
    def residual(self) -> float | None:
        """The residual simulated - measured (SI), None without a simulated value."""
        return None if self.simulated is None else self.simulated - self.row.value

    @property
    def relative_error(self) -> float | None:
        """The relative error residual / |measured|, None without a simulated value or for a measured 0."""
        return _relative(self.residual, self.row.value)

    @property
    def paper_dem_relative_error(self) -> float | None:
        """(paper's EDEM value - measured) / |measured|, None without the paper's value."""
        p = self.row.paper_dem_value
        return None if p is None else _relative(p - self.row.value, self.row.value)

    @property
    def normalised_residual(self) -> float | None:
        """The residual over the uncertainty, None without either (or for a zero uncertainty)."""
        u, r = self.row.uncertainty, self.residual
        return None if r is None or not u else r / u

    @property
    def further_than_paper_dem(self) -> bool | None:
        """Whether warpdem is further from the measurement than the paper's EDEM was (|residual|
        larger than |paper's EDEM - measured|); None without either, or for a clipped metric."""
        p, r = self.row.paper_dem_value, self.residual
        return None if p is None or r is None or self.clipped else abs(r) > abs(p - self.row.value)

    @property
    def simulated_std(self) -> float | None:
        """Sample standard deviation of the per-seed values (None for fewer than two)."""
        vals = [v for v in self.per_seed if v is not None]
        return float(np.std(vals, ddof=1)) if len(vals) > 1 else None

    def describe(self) -> dict:
        """JSON-able record: the row (SI values and where it is) and the comparison."""
        r = self.row
        return {
            "source": r.source, "table": r.table, "experiment": r.experiment, "scene": str(r.scene_path),
            "overrides": list(r.overrides), "metric": r.metric, "kind": r.kind, "si_unit": r.si_unit,
            "unit_as_written": r.unit, "file": str(r.file), "line": r.line,
            "relative_to": None if r.relative_to is None else list(r.relative_to), "swept": r.swept,
            "swept_values": list(r.swept_values),
            "measured": r.value, "uncertainty": r.uncertainty, "replicates": list(r.replicates),
            "paper_dem_value": r.paper_dem_value, "simulated": self.simulated, "simulated_per_seed": self.per_seed,
            "simulated_std": self.simulated_std, "clipped": self.clipped, "residual": self.residual,
            "relative_error": self.relative_error,
            "paper_dem_relative_error": self.paper_dem_relative_error,
            "normalised_residual": self.normalised_residual, "further_than_paper_dem": self.further_than_paper_dem,
            "runs": self.runs, "why_missing": self.why,
        }


def _in_unit(row: MeasuredRow, v: float | None) -> float | None:
    """A SI value of ``row`` in the unit the data file writes it in."""
    return None if v is None else v / convert_unit(row.unit, row.si_unit)


def _fmt(v: float | None, pct: bool = False) -> str:
    if v is None:
        return "–"
    return f"{100 * v:+.1f} %" if pct else f"{v:.4g}"


@dataclass
class ValidationResult:
    """What :func:`validate` found: a :class:`RowResult` per measured row, a
    :class:`ConditionRun` per condition and seed, the scene set, device and output folder, and
    ``files`` (the report written by :meth:`write`: keys of :data:`REPORT_FILES`)."""

    rows: list[RowResult]
    runs: list[ConditionRun]
    scene_set: str
    device: str
    out_dir: Path
    seeds: list[int | None]
    data_files: list[Path] = field(default_factory=list)
    created: str = field(default_factory=lambda: _time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def command(self) -> str:
        """The ``warpdem validate`` command line that gives this validation."""
        parts = ["warpdem validate", *(shlex.quote(str(p)) for p in self.data_files), "--scene-set", self.scene_set,
                 "--device", self.device, "--out", shlex.quote(str(self.out_dir))]
        parts += [f"--seed {s}" for s in self.seeds if s is not None]
        return " ".join(parts)

    def describe(self) -> dict:
        """JSON-able record of the whole validation."""
        return {"scene_set": self.scene_set, "device": self.device, "seeds": self.seeds, "created": self.created,
                "command": self.command, "data_files": [str(p) for p in self.data_files], "out_dir": str(self.out_dir),
                "rows": [r.describe() for r in self.rows], "runs": [r.describe() for r in self.runs],
                "notes": self.notes}

    def markdown(self) -> str:
        """The error table (values in the data file's units; errors in percent of the measured value)."""
        devices = sorted({r.device for r in self.runs if r.device})
        lines = [
            "# Validation against measurements", "",
            f"Scene set `{self.scene_set}`, device {', '.join(devices) or self.device}, seeds "
            f"{', '.join('scene' if s is None else str(s) for s in self.seeds)}, {self.created}.", "",
            f"Command: `{self.command}`", "",
            "| source | table | metric | kind | condition | unit | measured | ± | warpdem | residual | error | "
            "paper EDEM | EDEM error | residual / σ | vs EDEM |",
            "| --- | --- | --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
        ]
        for rr in self.rows:
            r = rr.row
            cond = "; ".join(r.overrides) or "base"
            if r.kind == "ratio":
                cond += f" / ({'; '.join(r.relative_to or ()) or 'base'})"
            elif r.swept:
                cond += f" over {r.swept}"
            sim = _fmt(_in_unit(r, rr.simulated)) if rr.simulated is not None else f"– ({rr.why})"
            if rr.clipped:
                sim += " (clipped by the analysis window: a bound)"
            nres = rr.normalised_residual
            error = _fmt(rr.relative_error, True)
            if r.kind == "trend" and rr.simulated is not None:  # a sign: it agrees or it does not
                error = {0.0: "agrees"}.get(rr.residual, "flat" if rr.simulated == 0 else "opposite")
            further = rr.further_than_paper_dem
            vs = "–" if further is None else ("further" if further else "as close or closer")
            lines.append(
                f"| {r.source} | {r.table} | `{r.metric}` | {r.kind} | {cond} | {r.unit or '1'} | "
                f"{_fmt(_in_unit(r, r.value))} | {_fmt(_in_unit(r, r.uncertainty))} | {sim} | "
                f"{_fmt(_in_unit(r, rr.residual))} | {error} | "
                f"{_fmt(_in_unit(r, r.paper_dem_value))} | {_fmt(rr.paper_dem_relative_error, True)} | "
                f"{'–' if nres is None else f'{nres:+.2f}'} | {vs} |")
        lines += ["", "Runs:", ""]
        for run in self.runs:
            cond = "; ".join(run.condition.overrides) or "base"
            seed = "" if run.seed is None else f", seed {run.seed}"
            extra = f" ({run.error})" if run.error else ""
            lines.append(f"- `{run.condition.scene_path.name}` {cond}{seed}: {run.status} on {run.device or '?'}, "
                         f"{run.particle_count or '?'} particles, `{run.out_dir}`{extra}")
        if self.notes:
            lines += ["", *[f"Note: {n}" for n in self.notes]]
        return "\n".join(lines) + "\n"

    def write(self, out_dir: str | os.PathLike | None = None) -> dict[str, Path]:
        """Write ``validation.md``, ``validation.json`` and (with matplotlib) ``validation.png``
        into ``out_dir`` (default the validation's folder); returns the files written."""
        from ..io.run_folder import write_json

        out = Path(out_dir or self.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files: dict[str, Path] = {}
        try:
            files["plot"] = plot_validation(out / REPORT_FILES["plot"], self)
        except ImportError as exc:
            note = f"no {REPORT_FILES['plot']}: {exc}"
            if note not in self.notes:
                self.notes.append(note)
        md = out / REPORT_FILES["markdown"]
        md.write_text(self.markdown())
        files["markdown"] = md
        write_json(out / REPORT_FILES["json"], self.describe())
        files["json"] = out / REPORT_FILES["json"]
        self.files = {k: files[k] for k in REPORT_FILES if k in files}
        return self.files

    def summary(self) -> str:
        """A few lines for the terminal: rows compared, the largest relative errors, the report files."""
        have = [r for r in self.rows if r.relative_error is not None]
        lines = [f"validate ({self.scene_set}): {len(self.rows)} rows, {len(have)} with a simulated value, "
                 f"{len(self.runs)} runs"]
        for rr in sorted(have, key=lambda r: -abs(r.relative_error or 0.0))[:10]:
            edem = rr.paper_dem_relative_error
            lines.append(f"  {rr.row.label}: error {_fmt(rr.relative_error, True)}"
                         + (f" (paper's EDEM {_fmt(edem, True)})" if edem is not None else ""))
        for key, p in self.files.items():
            lines.append(f"  {key:9s} {p}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def plot_validation(path: Path, result: ValidationResult) -> Path:
    """Simulated against measured, one panel per unit (the data files' units), with the
    measurement's uncertainty as error bars, the paper's EDEM values beside and the line of
    equality. Raises ImportError without matplotlib."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError("matplotlib is not installed (pip install matplotlib)") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    groups: dict[str, list[RowResult]] = {}
    for rr in result.rows:
        unit = rr.row.unit or "1"
        label = f"{rr.row.kind} ({unit})" if rr.row.kind != "value" else unit
        groups.setdefault(label, []).append(rr)
    n = max(1, len(groups))
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, (label, items) in zip(axes.flat, groups.items()):
        meas = [_in_unit(r.row, r.row.value) for r in items]
        err = [_in_unit(r.row, r.row.uncertainty) or 0.0 for r in items]
        sim = [np.nan if r.simulated is None else _in_unit(r.row, r.simulated) for r in items]
        edem = [np.nan if r.row.paper_dem_value is None else _in_unit(r.row, r.row.paper_dem_value) for r in items]
        ax.errorbar(meas, sim, xerr=err, fmt="o", color="C0", capsize=3, label="warpdem")
        if not all(np.isnan(edem)):
            ax.plot(meas, edem, "s", mfc="none", color="C1", label="paper's EDEM")
        bounds = [m + sign * e for m, e in zip(meas, err) for sign in (-1.0, 1.0)]
        finite = [v for v in (*bounds, *sim, *edem) if v is not None and np.isfinite(v)]
        if finite:
            lo, hi = min(finite), max(finite)
            pad = 0.08 * (hi - lo or abs(hi) or 1.0)
            lim = (lo - pad, hi + pad)
            ax.plot(lim, lim, "k--", lw=0.8)
            ax.set_xlim(lim)
            ax.set_ylim(lim)
            ax.set_aspect("equal", adjustable="box")
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.yaxis.set_major_locator(MaxNLocator(4))
        ax.set_xlabel(f"measured ({label})")
        ax.set_ylabel(f"simulated ({label})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="best")
    fig.suptitle(f"warpdem against the soil bin: scene set {result.scene_set}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# running the conditions
# --------------------------------------------------------------------------------------------


def _scene_overrides(condition: Condition, scene_set: str, seed: int | None) -> list[str]:
    preset = SCENE_SETS[scene_set]
    out = [] if preset is None else [f"preset={preset}"]
    out += list(condition.overrides)
    if seed is not None:
        out = list(with_level(out, "seed", int(seed)))
    return out


def _run_folder(out_dir: Path, data: MeasuredData, condition: Condition, scene_set: str, seed: int | None) -> Path:
    from .. import __version__

    # the version too: another warpdem keeps its own folders (a folder made by other engine source
    # within one version is run again: warpdem.sweep.folder_is_complete)
    key = json.dumps([data.key(condition), scene_set, seed, __version__])
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    return out_dir / "runs" / f"{condition.scene_path.stem}-{digest}"


def _note_condition(folder: Path, condition: Condition, seed: int | None) -> None:
    """``folder/condition.json``: the condition and seed its run is of."""
    from ..io.run_folder import write_json

    write_json(folder / "condition.json", {"scene": str(condition.scene_path), "overrides": list(condition.overrides),
                                           "seed": seed})


def _run_condition(experiment: Any, condition: Condition, seed: int | None, folder: Path, device: str,
                   run_options: Mapping[str, Any], fresh: bool, log: Callable[[str], None],
                   ran_as_world: bool = False) -> ConditionRun:
    """Run ``experiment`` into ``folder``, or read the complete run there, or resume the
    interrupted one (``fresh``: run it again in any case): :func:`warpdem.sweep.run_in_folder`,
    the same a sweep's point runs through. ``ran_as_world``: the folder's run was just made as
    a world of a packed model (:func:`_run_as_worlds`): it is read, and counted as run."""
    from ..sweep.folder import run_in_folder

    done = run_in_folder(lambda: experiment, folder, device, {"usd": False, **run_options},
                         fresh=fresh and not ran_as_world,
                         before_run=lambda f: _note_condition(f, condition, seed), log=log)
    rec = done.record
    action = "ran" if ran_as_world and done.action == "reused" else done.action
    return ConditionRun(condition, seed, folder, action, metrics=dict(done.metrics), device=rec.get("device"),
                        particle_count=rec.get("particle_count"), wall_time_s=rec.get("wall_time_s"),
                        error=done.metrics_error or (rec.get("summary") or {}).get("metrics_error"))


def _run_as_worlds(todo: Sequence[tuple[Any, Condition, int | None, Path]], device: str,
                   run_options: Mapping[str, Any], worlds: int, fresh: bool, log: Callable[[str], None]) -> set[Path]:
    """Run the runs of ``todo`` (experiment, condition, seed, folder) whose folder holds no
    complete run (``fresh``: every one) as worlds of one model, at most ``worlds`` to a model,
    those of one :func:`~warpdem.run.pack_key` together (:func:`~warpdem.run.run_worlds`).
    Returns the folders so made. A model whose worlds cannot run together (materials the key
    does not tell apart, a solver failure) is reported and left to run one by one."""
    from ..run import run_worlds, world_batches
    from ..sweep.folder import folder_is_complete, world_options

    todo = [item for item in todo if fresh or folder_is_complete(item[3], lambda _m: None) is None]
    made: set[Path] = set()
    for indices in world_batches([item[0] for item in todo], worlds):
        batch = [todo[k] for k in indices]
        for _e, c, s, folder in batch:
            folder.mkdir(parents=True, exist_ok=True)
            _note_condition(folder, c, s)
        log(f"validate: {len(batch)} runs as worlds of one model: {', '.join(str(b[3].name) for b in batch)}")
        try:
            run_worlds([b[0] for b in batch], [b[3] for b in batch], device=device, overwrite=True, log=log,
                       **world_options(run_options))
        except (ConfigError, SimulationError) as exc:
            log(f"validate: the {len(batch)} worlds did not run together ({exc}); they run one by one")
        # a model of another time step may have run before the one that failed
        made.update(b[3] for b in batch if folder_is_complete(b[3], lambda _m: None) is not None)
    return made


def check_seeds(key: str, seeds: Any) -> list[int]:
    """``seeds`` (a sequence of particle-factory seeds) as a list of ints, else
    :class:`ConfigError` naming ``key``: each a whole number in the scene's ``seed`` range, each
    once (a seed given twice would be one run counted twice: no seed-to-seed spread)."""
    import numbers

    from ..scenes.config import SceneSpec

    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, (Sequence, np.ndarray)):
        raise ConfigError(f"{key} = {seeds!r}: must be a list of whole numbers (particle-factory seeds)")
    declared = parameters(SceneSpec)["seed"]
    out = []
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, numbers.Integral):
            raise ConfigError(f"{key}[{i}] = {s!r}: must be a whole number (a particle-factory seed)")
        declared.check_number(f"{key}[{i}]", int(s))
        out.append(int(s))
    twice = sorted({s for s in out if out.count(s) > 1})
    if twice:
        raise ConfigError(f"{key} = {list(seeds)!r}: {', '.join(map(str, twice))} given twice; each seed once")
    return out


def check_scene_set(scene_set: Any) -> None:
    """:class:`ConfigError` naming the scene sets unless ``scene_set`` is one of :data:`SCENE_SETS`."""
    if not isinstance(scene_set, str) or scene_set not in SCENE_SETS:
        raise ConfigError(f"scene set {scene_set!r}: must be one of {', '.join(SCENE_SETS)}")


def check_run_options(out_dir: Any = "out", cache_dir: Any = None, frame_stride: Any = None,
                      fresh: Any = False, worlds: Any = 1, plots: Any = True) -> None:
    """The options of the runs (:func:`validate`'s, the loop's), else :class:`ConfigError`
    naming the key: ``out_dir`` and ``cache_dir`` folders (or not there yet), not files;
    ``frame_stride`` a whole number of steps >= 1 or None; ``fresh`` and ``plots`` True or
    False; ``worlds`` (:func:`warpdem.run.check_worlds`)."""
    from ..run import check_plots, check_worlds

    for key, value in (("out_dir", out_dir), ("cache_dir", cache_dir)):
        if value is None and key == "cache_dir":
            continue
        if not isinstance(value, (str, os.PathLike)) or not str(value).strip():
            raise ConfigError(f"{key} = {value!r}: must be a folder")
        if Path(value).exists() and not Path(value).is_dir():
            raise ConfigError(f"{key} = {str(value)!r}: a file, not a folder")
    if frame_stride is not None and (isinstance(frame_stride, bool) or not isinstance(frame_stride, int)
                                     or frame_stride < 1):
        raise ConfigError(f"frame_stride = {frame_stride!r}: must be a whole number of steps >= 1 (None: the "
                          f"runner's)")
    if not isinstance(fresh, bool):
        raise ConfigError(f"fresh = {fresh!r}: must be True or False")
    check_worlds(worlds)
    check_plots(plots)


def _check_options(data: Any, seeds: Any, write_report: Any, log: Any) -> None:
    """:func:`validate`'s arguments besides the runs' options, before anything runs."""
    if not isinstance(data, MeasuredData):
        raise ConfigError(f"data = {type(data).__name__}: must be measured data (warpdem.validation.load_measured)")
    if not data.rows:
        files = ", ".join(map(str, data.files)) or "none given"
        raise ConfigError(f"measured data ({files}): no rows, nothing to compare with")
    if seeds is not None:
        check_seeds("seeds", seeds)
    check_report_options(write_report, log)


def check_report_options(write_report: Any, log: Any) -> None:
    """``write_report`` True or False and ``log`` None (print) or a function taking each
    message (:func:`validate`'s, the loop's), else :class:`ConfigError` naming the key."""
    if not isinstance(write_report, bool):
        raise ConfigError(f"write_report = {write_report!r}: must be True or False")
    if log is not None and not callable(log):
        raise ConfigError(f"log = {log!r}: must be a function taking each message (None: print)")


def validate(
    data: MeasuredData,
    scene_set: str = "cpu",
    device: str = "cpu",
    out_dir: str | os.PathLike = "out/validate",
    seeds: Sequence[int] | None = None,
    *,
    cache_dir: str | os.PathLike | None = None,
    frame_stride: int | None = None,
    fresh: bool = False,
    worlds: int = 1,
    plots: bool = True,
    write_report: bool = True,
    log: Callable[[str], None] | None = None,
) -> ValidationResult:
    """Run every condition ``data`` needs (once each, per seed) and compare each row with its
    simulation (the module docstring says how).

    Args:
        data: the measured rows (:func:`~warpdem.validation.load_measured`).
        scene_set: ``paper`` (the scene files' own values), ``cpu`` or ``smoke`` (that preset
            of every scene file, which must have it).
        device: the Warp device of the runs ("cpu", "cuda:0", ...).
        out_dir: the report goes here, the runs into ``out_dir/runs/``.
        seeds: particle-factory seeds to run each condition with (metrics averaged over
            them); default the scene files' own seed.
        cache_dir: the cache of settled beds (default the scenes' default).
        frame_stride: steps between saved frames of each run (default the runner's).
        fresh: run every condition again, replacing the runs in ``out_dir/runs`` (by default a
            complete run there is reused and an interrupted one resumed).
        worlds: the runs not done yet go, at most this many at a time, into one model as its
            worlds (:func:`warpdem.run.run_worlds`): tool passes of soil beds that
            share materials, time step and pass (the conditions of one scene, their seeds). Each
            still gets its own folder; worlds keep no checkpoints. 1: one run at a time.
        plots: each run draws its plots (``tool_forces.png``, ``furrow_profile.png``).
        write_report: write ``validation.md``, ``validation.json`` and ``validation.png``.
        log: takes each progress message; default print.

    Raises:
        ConfigError: an unknown scene set, data without rows, a bad seed (not a whole number
            in the scene's ``seed`` range, or given twice), frame stride (a whole number >= 1) or
            folder (a file), ``worlds`` (a whole number >= 1), a condition whose scene does not
            build (checked for every condition before anything runs), a bad device.
        RunInterrupted: a run was interrupted (the finished runs are kept and reused next time).
    """
    from ..run import check_device
    from ..scenes.calibration import load_any_scene as load_scene

    check_scene_set(scene_set)
    if not isinstance(device, str):
        raise ConfigError(f"device = {device!r}: must be a Warp device name (cpu, cuda:0, ...)")
    _check_options(data, seeds, write_report, log)
    check_run_options(out_dir, cache_dir, frame_stride, fresh, worlds, plots)
    say = log if log is not None else (lambda msg: print(msg, flush=True))
    check_device(device)
    out = Path(out_dir)
    seed_list: list[int | None] = [None] if seeds is None or len(seeds) == 0 else [int(s) for s in seeds]
    conditions = data.conditions()
    experiments = {}
    for c in conditions:  # every condition must build before anything runs
        for s in seed_list:
            try:
                experiments[(data.key(c), s)] = load_scene(c.scene_path, _scene_overrides(c, scene_set, s))
            except ConfigError as exc:
                raise ConfigError(f"condition {'; '.join(c.overrides) or 'base'} of {c.scene_path.name} "
                                  f"(scene set {scene_set}): {exc}") from None
    run_options: dict[str, Any] = {"cache_dir": cache_dir, "plots": plots}
    if frame_stride is not None:
        run_options["frame_stride"] = frame_stride
    packed: set[Path] = set()
    if worlds > 1:
        packed = _run_as_worlds([(experiments[(data.key(c), s)], c, s, _run_folder(out, data, c, scene_set, s))
                                 for c in conditions for s in seed_list], device, run_options, worlds, fresh, say)
    runs: dict[tuple[str, int | None], ConditionRun] = {}
    for i, c in enumerate(conditions):
        for s in seed_list:
            folder = _run_folder(out, data, c, scene_set, s)
            seed = "" if s is None else f", seed {s}"
            say(f"validate: condition {i + 1}/{len(conditions)}{seed}: {c.scene_path.name} "
                f"{'; '.join(c.overrides) or '(base)'} -> {folder}")
            try:
                runs[(data.key(c), s)] = _run_condition(experiments[(data.key(c), s)], c, s, folder, device,
                                                        run_options, fresh, say, folder in packed)
            except SimulationError as exc:  # the other conditions still run; the report says which failed
                say(f"validate: {folder}: the run failed: {exc}")
                runs[(data.key(c), s)] = ConditionRun(c, s, folder, "failed", error=f"the run failed: {exc}")
    rows = [_compare(row, data, runs, seed_list) for row in data.rows]
    result = ValidationResult(rows=rows, runs=list(runs.values()), scene_set=scene_set, device=device, out_dir=out,
                              seeds=seed_list, data_files=list(data.files))
    if write_report:
        result.write()
    return result


def _compare(row: MeasuredRow, data: MeasuredData, runs: Mapping[tuple[str, int | None], ConditionRun],
             seeds: list[int | None]) -> RowResult:
    missing: list[str] = []

    def metric_of(seed: int | None | str) -> Callable[[Condition], float | None]:
        def get(c: Condition) -> float | None:
            picked = [runs[(data.key(c), s)] for s in (seeds if seed == "mean" else [seed])]
            vals = []
            for run in picked:
                v = run.metrics.get(row.metric)
                if not isinstance(v, (int, float)) or isinstance(v, bool):
                    missing.append(f"{row.metric} not in the metrics of {run.out_dir.name}"
                                   + (f": {run.error}" if run.error else ""))
                    return None
                vals.append(float(v))
            return float(np.mean(vals))
        return get

    sim = row_value(row, metric_of("mean"))
    per_seed = [row_value(row, metric_of(s)) for s in seeds] if len(seeds) > 1 else [sim]
    folders = list(dict.fromkeys(str(runs[(data.key(c), s)].out_dir) for c in row.conditions() for s in seeds))
    flag = clipped_flag(row.metric)
    clipped = any(bool(runs[(data.key(c), s)].metrics.get(flag)) for c in row.conditions() for s in seeds)
    why = None
    if sim is None:
        why = missing[0] if missing else {"ratio": "the reference is 0",
                                          "sign_change_at": "no sign change over the levels"}.get(row.kind, "none")
    return RowResult(row=row, simulated=sim, per_seed=per_seed, runs=folders, why=why, clipped=clipped)
