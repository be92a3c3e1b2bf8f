"""The loop end to end (``warpdem loop DATA.csv ...`` and :func:`close_loop`): baseline and
residual, noise floor, signatures and ranking (:func:`warpdem.loop.trace.trace`), then the
trace's pick switched on and calibrated on a training split, in stages (:class:`Stage`: while
more than noise is left, the trace again from the calibrated model, and everything found
calibrated together), with the error on the held-out conditions before and after
(:func:`warpdem.loop.calibrate.calibrate`), and the report:
``loop.md``, ``loop.json`` and (with matplotlib) ``loop.png``. Every run goes into
``<out>/runs/`` (validate's reusable run folders), so a second call reruns nothing.
"""
from __future__ import annotations

import functools
import math
import os
import shlex
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, check_whole
from ..validation.measured import MeasuredData, load_measured
from ..validation.validate import check_report_options, check_run_options, check_scene_set, check_seeds
from .calibrate import Calibration, _values_text, calibrate, held_out_split, split_conditions
from .candidates import CANDIDATES, Candidate, combined
from .trace import (
    NOISE_SEEDS,
    PAIR_CANDIDATES,
    SENSITIVITY_TRAJECTORIES,
    PairSignature,
    Signature,
    Trace,
    check_bed_scatter,
    check_pair_candidates,
    check_sensitivity_trajectories,
    check_trace_options,
    fitted_rows,
    noise_floor,
    switched_spread,
    trace,
    with_candidate,
)

__all__ = ["REPORT_FILES", "LoopResult", "Stage", "plot_loop", "close_loop"]

REPORT_FILES = {"markdown": "loop.md", "json": "loop.json", "plot": "loop.png"}
"""The loop report's files in the output folder, by key."""


@dataclass
class Stage:
    """One stage of the loop: the trace of what the model before it leaves and, where it
    switched candidates on (the trace's pick, and a second effect found beside it), their
    names, the calibration of everything switched on so far (together) and the chi-square
    p-value of what that calibration leaves."""

    trace: Trace
    switched_on: list[str] = field(default_factory=list)
    calibration: Calibration | None = None
    left_pvalue: float = math.nan

    def describe(self) -> dict:
        """JSON-able record (the first stage's trace is the result's own ``trace``)."""
        return {"switched_on": self.switched_on,
                "calibrated": None if self.calibration is None else {
                    "candidate": self.calibration.candidate.name, "values": self.calibration.values,
                    "std": self.calibration.std},
                "left_pvalue": self.left_pvalue if math.isfinite(self.left_pvalue) else None}


@dataclass
class LoopResult:
    """The trace, the calibration of the best candidate (None when none explains the residual
    beyond noise, or calibration was not asked for), and where the report went."""

    trace: Trace
    calibration: Calibration | None
    scene_set: str
    device: str
    out_dir: Path
    data_files: list[Path]
    noise_seeds: list[int]
    signature_seeds: list[int] | None = None
    created: str = field(default_factory=lambda: _time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    stages: list[Stage] = field(default_factory=list)
    """Every stage run (the first one's trace is :attr:`trace`; :attr:`calibration` is the last
    stage's, of every candidate switched on)."""
    max_stages: int = 2
    refine: int = 0
    sensitivity_trajectories: int = SENSITIVITY_TRAJECTORIES
    pair_candidates: int = PAIR_CANDIDATES
    holdout_every: int = 3
    held_out: list[str] | None = None
    worlds: int = 1
    """Runs of a validation packed as worlds of one model at most (1: one at a time)."""
    bed_scatter: bool = False
    """Whether the traces and calibrations counted a once-measured bed's scatter (:func:`close_loop`)."""

    @property
    def switched_on(self) -> list[str]:
        """The candidates the loop switched on, in the order the stages found them."""
        return [name for s in self.stages for name in s.switched_on]

    @property
    def command(self) -> str:
        """The ``warpdem loop`` command line that gives this result."""
        parts = ["warpdem loop", *(shlex.quote(str(p)) for p in self.data_files), "--scene-set", self.scene_set,
                 "--device", self.device, "--out", shlex.quote(str(self.out_dir))]
        if self.noise_seeds:
            parts += ["--noise-seeds", *map(str, self.noise_seeds)]
        if self.signature_seeds is not None:
            parts += ["--signature-seeds", *map(str, self.signature_seeds)]
        if self.max_stages != 2:
            parts += ["--stages", str(self.max_stages)]
        if self.refine:
            parts += ["--refine", str(self.refine)]
        if self.sensitivity_trajectories != SENSITIVITY_TRAJECTORIES:
            parts += ["--sensitivity-trajectories", str(self.sensitivity_trajectories)]
        if self.pair_candidates != PAIR_CANDIDATES:
            parts += ["--pair-candidates", str(self.pair_candidates)]
        if self.held_out:
            parts += [f"--hold-out {shlex.quote(c)}" for c in self.held_out]
        elif self.holdout_every != 3:
            parts += ["--holdout-every", str(self.holdout_every)]
        if self.worlds != 1:
            parts += ["--worlds", str(self.worlds)]
        if self.bed_scatter:
            parts += ["--bed-scatter"]
        return " ".join(parts)

    def describe(self) -> dict:
        """JSON-able record of the whole loop."""
        devices = sorted({r.device for r in self.trace.baseline.runs if r.device})
        particles = sorted({r.particle_count for r in self.trace.baseline.runs if r.particle_count})
        return {"command": self.command, "created": self.created, "scene_set": self.scene_set, "device": self.device,
                "devices_run": devices, "particle_counts": particles, "data_files": [str(p) for p in self.data_files],
                "trace": self.trace.describe(),
                "calibration": None if self.calibration is None else self.calibration.describe(),
                "switched_on": self.switched_on,
                "stages": [{**s.describe(), **({} if i == 0 else {"trace": s.trace.describe()})}
                           for i, s in enumerate(self.stages)],
                "baseline_runs": [r.describe() for r in self.trace.baseline.runs], "notes": self.notes}

    def markdown(self) -> str:
        """The report: command, scale and device, the trace's ranking, the calibration."""
        devices = sorted({r.device for r in self.trace.baseline.runs if r.device}) or [self.device]
        particles = sorted({r.particle_count for r in self.trace.baseline.runs if r.particle_count})
        lines = ["# The loop: residual, trace, calibration", "",
                 f"Scene set `{self.scene_set}`, device {', '.join(devices)}, particles "
                 f"{', '.join(map(str, particles)) or '?'}, baseline seeds scene"
                 + "".join(f", {s}" for s in self.noise_seeds) + f"; each signature a mean over "
                 f"{self.trace.noise.signature_seeds} seed(s), the calibration's design runs the scene's seed and "
                 f"its runs after every baseline seed; {self.created}.", "", f"Command: `{self.command}`", "",
                 self.trace.markdown()]
        for i, st in enumerate(self.stages[1:], start=2):
            prev = self.stages[i - 2].calibration
            assert prev is not None
            vals = ", ".join(f"{k} = {v:.4g}" for k, v in prev.values.items())
            lines.append(st.trace.markdown(f"Stage {i}: the trace again, from {prev.candidate.name} calibrated "
                                           f"({vals}; what it left: chi-square p = "
                                           f"{self.stages[i - 2].left_pvalue:.3g})"))
        if self.calibration is not None:
            lines.append(self.calibration.markdown())
        lines += [f"Note: {n}" for n in self.notes]
        return "\n".join(lines) + "\n"

    def write(self, out_dir: str | os.PathLike | None = None) -> dict[str, Path]:
        """Write ``loop.md``, ``loop.json`` and (with matplotlib) ``loop.png``; returns them."""
        from ..io.run_folder import write_json

        out = Path(out_dir or self.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files: dict[str, Path] = {}
        try:
            files["plot"] = plot_loop(out / REPORT_FILES["plot"], self)
        except ImportError as exc:
            note = f"no {REPORT_FILES['plot']}: {exc}"
            if note not in self.notes:
                self.notes.append(note)
        (out / REPORT_FILES["markdown"]).write_text(self.markdown())
        files["markdown"] = out / REPORT_FILES["markdown"]
        write_json(out / REPORT_FILES["json"], self.describe())
        files["json"] = out / REPORT_FILES["json"]
        self.files = {k: files[k] for k in REPORT_FILES if k in files}
        return self.files

    def summary(self) -> str:
        """A few lines for the terminal."""
        lines = [f"loop ({self.scene_set}): {self.trace.verdict}"]
        lines += [f"  stage {i}: {st.trace.verdict}" for i, st in enumerate(self.stages[1:], start=2)]
        for f in self.trace.ranking[:5]:
            lines.append(f"  {f.rank}. {f.candidate}: explained {100 * f.explained_fraction:.1f} %, F p "
                         f"{f.f_pvalue:.3g}, ΔBIC {f.delta_bic:+.2f}{'' if f.explains else ' (not beyond noise)'}")
        cal = self.calibration
        if cal is not None:
            vals = ", ".join(f"{k} = {v:.4g} ± {cal.std[k]:.2g}" for k, v in cal.values.items())
            h = {k: v["all"]["rms_normalised"] for k, v in cal.held_out().items()}
            lines.append(f"  calibrated {cal.candidate.name}: {vals}; held-out RMS residual/σ "
                         + " -> ".join("–" if h[k] is None else f"{h[k]:.3g}" for k in ("before", "after")))
        for key, p in self.files.items():
            lines.append(f"  {key:9s} {p}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def plot_loop(path: Path, result: LoopResult) -> Path:
    """Two panels: residual / sigma of every fitted row before and after calibration (held-out
    rows marked), and each candidate's explained fraction. Raises ImportError without matplotlib."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError("matplotlib is not installed (pip install matplotlib)") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    tr, cal = result.trace, result.calibration
    rows = tr.rows
    # the calibration's before and after are means over every baseline seed, the trace's over the residual's
    sigma, residual = (tr.noise.total, tr.residual) if cal is None else (cal.sigma, cal.residual_before)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(rows))
    before = np.array([residual[i] / sigma[i] for i in rows])
    ax1.bar(x - 0.2, before, 0.4, label="before", color="C0")
    if cal is not None:
        after = np.array([cal.residual_after[i] / sigma[i] for i in rows])
        ax1.bar(x + 0.2, after, 0.4, label=f"after ({cal.candidate.name})", color="C1")
        for xi, i in zip(x, rows):
            if i in cal.test:
                ax1.axvspan(xi - 0.5, xi + 0.5, color="0.9", zorder=0)
    ax1.axhline(0, color="k", lw=0.8)
    for s in (-1, 1):
        ax1.axhline(s, color="k", lw=0.5, ls="--")
    labels = [f"{tr.baseline.rows[i].row.metric}\n{'; '.join(tr.baseline.rows[i].row.overrides) or 'base'}"
              for i in rows]
    ax1.set_xticks(x, labels, rotation=60, ha="right", fontsize="xx-small")
    ax1.set_ylabel("residual / σ")
    ax1.set_title("residual per row (grey: held out)")
    ax1.legend(fontsize="small")
    names = [f.candidate for f in tr.ranking]
    frac = [f.explained_fraction for f in tr.ranking]
    ax2.barh(names[::-1], frac[::-1], color=["C2" if f.explains else "0.6" for f in tr.ranking[::-1]])
    ax2.set_xlim(min(0.0, min(frac, default=0.0)), 1.0)
    ax2.set_xlabel("explained fraction of the weighted residual")
    best = tr.best
    ax2.set_title("ranking: " + (f"{best.candidate} first (green: beyond noise)" if best is not None
                                 else "no candidate beyond noise"), fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_RUN_OPTIONS = ("cache_dir", "frame_stride", "fresh", "worlds", "plots")
"""The options of :func:`close_loop` that go on to :func:`~warpdem.validation.validate`."""


def _check_data(data: MeasuredData, noise_seeds: Sequence[int]) -> None:
    """Data the loop can fit, with noise seeds other than each scene's own, before anything runs."""
    if not data.rows:
        raise ConfigError(f"measured data ({', '.join(map(str, data.files)) or 'none given'}): no rows, nothing to "
                          f"fit")
    if not fitted_rows(data.rows):
        raise ConfigError(f"measured data ({', '.join(map(str, data.files))}): every row is of kind trend, which the "
                          f"loop reports but does not fit; give a value, ratio or sign_change_at row")
    for c in data.conditions():
        own = data.value_of(c, "seed")
        if own in noise_seeds:
            raise ConfigError(f"noise_seeds = {list(noise_seeds)!r}: {own} is the own seed of {c.scene_path.name} "
                              f"({'; '.join(c.overrides) or 'base'}), which the baseline runs already: the repeat "
                              f"would be the same run and show no seed-to-seed spread; give other seeds")


def _decided_by_training(options: Sequence[Sequence[str]],
                         calibration_of: Callable[[Sequence[str]], Callable[..., Calibration]], why: str
                         ) -> tuple[list[str], Calibration, str]:
    """Calibrate each option of ``options`` (candidates switched on together,
    ``calibration_of(names)(refine=0)``) and keep the one whose runs at its calibrated values fit
    the training rows best: the lowest chi-square over the training rows every one of them has a
    value on, plus k ln n for its k parameters over those n rows (BIC with sigma known). The
    trace's signatures are changes from the scene's values at two levels, a curve through them
    and the scene's value (and, for a pair, its corner); a calibration runs each option over its
    range, where effects that start alike part and a second effect that only fitted the noise of
    two levels calibrates to nothing. ``why``: the report's reason the options were compared.
    Returns the names kept, their calibration and a sentence for the report."""
    opts = [tuple(o) for o in options]
    cals = {o: calibration_of(list(o))(refine=0) for o in opts}
    first = cals[opts[0]]
    rows = [i for i in first.train if all(math.isfinite(c.residual_after[i]) for c in cals.values())]
    score = {o: float(sum((c.residual_after[i] / c.sigma[i]) ** 2 for i in rows)) + len(c.values) * math.log(
        max(1, len(rows))) for o, c in cals.items()}
    keep = min(opts, key=lambda o: score[o])
    said = (f"{why}: each was calibrated, and the training rows' chi-square after, plus k ln n, is " + ", ".join(
                f"{score[o]:.3g} with {' + '.join(o)} ({_values_text(cals[o].values)})" for o in opts)
            + f" over {len(rows)} rows: {' + '.join(keep)} is switched on")
    return list(keep), cals[keep], said


def close_loop(data: MeasuredData | str | os.PathLike | Sequence[str | os.PathLike],
               candidates: Sequence[str | Candidate] | None = None, *, scene_set: str = "cpu", device: str = "cpu",
               out_dir: str | os.PathLike = "out/loop", noise_seeds: Sequence[int] = NOISE_SEEDS,
               signature_seeds: Sequence[int] | None = None,
               min_relative_uncertainty: float = 0.01, alpha: float = 0.05, holdout_every: int = 3,
               held_out: Sequence[str] | None = None,
               design_points: int | None = None, calibrate_best: bool = True, stages: int = 2, refine: int = 0,
               write_report: bool = True, log: Callable[[str], None] | None = None,
               workers: int | None = None, scheduler: str | None = None,
               sensitivity_trajectories: int = SENSITIVITY_TRAJECTORIES, pair_candidates: int = PAIR_CANDIDATES,
               bed_scatter: bool = False, **validate_options: Any) -> LoopResult:
    """The loop on ``data`` (a :class:`MeasuredData` or CSV paths): trace every candidate
    (default all registered, :data:`~warpdem.loop.candidates.CANDIDATES`), switch on what the
    trace picks (:attr:`Trace.picks`; where the trace cannot tell its one pick from others, each
    is calibrated, and where it picks two at once, the two together and each alone are: the
    training rows decide, :func:`_decided_by_training`), calibrate it on the
    training split (one condition in ``holdout_every`` held out,
    :func:`~warpdem.loop.calibrate.split_conditions`; ``held_out``: the conditions named
    instead, :func:`~warpdem.loop.calibrate.held_out_split`) and, while more than noise is left
    and fewer than ``stages`` stages ran, trace again from the calibrated model and calibrate
    everything switched on so far together; the last calibration refined ``refine`` times
    (:func:`~warpdem.loop.calibrate.calibrate`); then report.
    ``workers`` and ``scheduler``: each trace's signatures and pairs run together on Dask, one
    task per candidate or pair (:func:`~warpdem.loop.trace.trace`); the baseline and the
    calibration run here.
    ``sensitivity_trajectories``: the Morris trajectories of each candidate of two or more
    parameters in each trace (:func:`~warpdem.loop.trace.signature`); ``pair_candidates``: the
    candidates of each trace whose pairs are run together (:func:`~warpdem.loop.trace.trace`): a
    pair that beats each of its candidates alone is picked at once (:attr:`Trace.picks`), and kept
    where its calibration fits the training rows better than each alone's.
    ``bed_scatter``: each trace's noise floor and each calibration's weights count the scatter
    of the one bed a row measured once was measured on (at least one run's seed spread of the
    model traced, :func:`~warpdem.loop.trace.noise_floor`); the yardstick after a calibration
    always does.
    ``validate_options`` go to :func:`warpdem.validation.validate` (``cache_dir``,
    ``frame_stride``, ``fresh``, ``worlds``: the runs of each validation packed as worlds of one
    model; ``plots``: the runs' own plots, default off: the report has the loop's). Every option
    is checked before anything runs (:func:`~warpdem.loop.trace.check_trace_options` and the
    ranges of the others: ``stages`` >= 1, ``refine`` >= 0, ``holdout_every`` >= 2,
    ``design_points`` >= 1 or None; noise seeds other than each scene's own), and so is the data
    (rows the loop fits): :class:`ConfigError` naming the key and what is allowed."""
    from .parallel import check_workers

    # every option before anything runs (the loading of the data included)
    unknown = sorted(set(validate_options) - set(_RUN_OPTIONS))
    if unknown:
        raise TypeError(f"close_loop() got unexpected keyword argument(s) {', '.join(unknown)}; the options that go "
                        f"to validate are {', '.join(_RUN_OPTIONS)}")
    check_scene_set(scene_set)
    check_trace_options(candidates, noise_seeds, signature_seeds, min_relative_uncertainty, alpha)
    check_whole("stages", stages, 1)
    check_whole("refine", refine, 0)
    check_whole("holdout_every", holdout_every, 2)
    check_whole("design_points", design_points, 1, "None: twice the response surface's terms")
    check_sensitivity_trajectories(sensitivity_trajectories)
    check_pair_candidates(pair_candidates)
    check_bed_scatter(bed_scatter)
    if not isinstance(calibrate_best, bool):
        raise ConfigError(f"calibrate_best = {calibrate_best!r}: must be True or False")
    check_report_options(write_report, log)
    validate_options.setdefault("plots", False)  # hundreds of runs: the report draws the loop's own
    check_run_options(out_dir, **validate_options)
    check_workers(workers, scheduler)
    if not isinstance(data, MeasuredData):
        data = load_measured(data)
    _check_data(data, check_seeds("noise_seeds", noise_seeds))
    say = log if log is not None else (lambda msg: print(msg, flush=True))
    notes: list[str] = []
    train = test = None
    if calibrate_best:  # the split is checked before anything runs
        train, test = (split_conditions(data, holdout_every) if held_out is None
                       else held_out_split(data, held_out))
    cands = candidates if candidates is not None else list(CANDIDATES)
    run = dict(scene_set=scene_set, device=device, out_dir=out_dir, log=say, **validate_options)
    done: list[Stage] = []
    switched: list[Candidate] = []
    measured_on: list[Signature | PairSignature] = []
    state: dict[str, float] = {}  # every switched candidate's parameters, "<candidate>.<parameter>" -> value
    current, start, cal, step = data, None, None, None
    rows = fitted_rows(data.rows)
    for k in range(stages):
        tr = trace(current, cands, noise_seeds=noise_seeds, signature_seeds=signature_seeds, baseline=start,
                   min_relative_uncertainty=min_relative_uncertainty, alpha=alpha, workers=workers,
                   scheduler=scheduler, sensitivity_trajectories=sensitivity_trajectories,
                   pair_candidates=pair_candidates, bed_scatter=bed_scatter, **run)
        stage = Stage(trace=tr)
        done.append(stage)
        # the pair found together, else the trace's pick and the second effect it found beside it
        picked = tr.picks
        again = [f.candidate for f in picked if f.candidate in {c.name for c in switched}]
        picked = [f for f in picked if f.candidate not in again]
        if not calibrate_best or not picked:
            if calibrate_best and k == 0:
                notes.append(f"nothing calibrated: {tr.verdict}")
            elif again:
                notes.append(f"stage {k + 1} picks {', '.join(again)} again, already switched on: the loop stops "
                             f"there")
            break
        new = [tr.signatures[f.candidate].candidate for f in picked]
        fits = {**{f.candidate: f for f in tr.ranking}, **{f.candidate: f for f in picked}}

        def stage_step(names: Sequence[str], tr: Trace = tr, fits: dict = fits,
                       on: tuple[Candidate, ...] = tuple(switched), measured: tuple = tuple(measured_on),
                       state: tuple[tuple[str, float], ...] = tuple(state.items())) -> functools.partial:
            """The calibration that switches on the candidates ``names`` of this trace beside
            those ``on`` already: alone, from this trace's baseline, or all together from the
            first's, with design points where runs exist."""
            cands = [tr.signatures[n].candidate for n in names]
            sigs = [tr.signatures[n] for n in names]
            if not on and len(cands) == 1:
                return functools.partial(calibrate, data, cands[0], tr.baseline,
                                         noise_floor(tr.baseline, min_relative_uncertainty, bed_scatter=bed_scatter),
                                         signature=sigs[0],
                                         train=train, test=test, design_points=design_points,
                                         seed_spread=switched_spread(tr.baseline, sigs), alpha=alpha, **run)
            # the settings run with several seeds with what is switched on: how much its runs scatter
            measured = (*measured, *sigs, *([tr.pair_signatures[tr.joint.candidate]] if tr.joint is not None else []))
            # design points beside the quasi-random ones: the model this stage traced, the new
            # candidates' signature levels from it (their runs exist) and the values the trace implies
            here = {**dict(state), **{f"{c.name}.{n}": v for c in cands for n, v in tr.signatures[c.name].base.items()}}
            levels = [{**here, f"{c.name}.{n}": lv} for c in cands for n in c.names
                      for lv in tr.signatures[c.name].levels[n]]
            if tr.joint is not None:  # the pair's corner: its runs exist
                levels.append({**here, **tr.pair_signatures[tr.joint.candidate].corner})
            wanted = {**here, **{f"{c.name}.{n}": float(np.clip(v, lo, hi)) for c in cands
                                 for n, v, (lo, hi) in zip(c.names, fits[c.name].implied, c.bounds())}}
            first = done[0].trace
            return functools.partial(calibrate, data, combined(*on, *cands), first.baseline,
                                     noise_floor(first.baseline, min_relative_uncertainty, bed_scatter=bed_scatter),
                                     train=train,
                                     test=test, design_points=design_points, extra_points=[here, *levels, wanted],
                                     seed_spread=switched_spread(first.baseline, list(measured)), alpha=alpha,
                                     **run)

        cal = None
        on_names = {c.name for c in switched}
        rivals = [n for n in tr.indistinct if n not in on_names]
        names = [c.name for c in new]
        options: list[list[str]] = []
        if len(new) == 1 and rivals:  # the trace cannot tell them apart: each calibrated, the training rows decide
            options = [names, *([r] for r in rivals)]
            why = f"the trace cannot tell {names[0]} from {', '.join(rivals)} (BIC within 2)"
        elif len(new) > 1:  # two at once: together and each alone calibrated, the training rows decide
            options = [names, *([n] for n in names)]
            why = (f"the trace picks {' and '.join(names)} "
                   + ("run together" if tr.joint is not None else "(the second beside the first)"))
        if options:
            names, cal, said = _decided_by_training(options, stage_step, why)
            notes.append(f"stage {k + 1}: {said}" if switched else said)
            new = [tr.signatures[n].candidate for n in names]
        step = stage_step(names)
        switched += new
        measured_on += [tr.signatures[c.name] for c in new]
        if tr.joint is not None and len(new) > 1:  # the pair's corner is a setting of the model switched on
            measured_on.append(tr.pair_signatures[tr.joint.candidate])
        # a stage's calibration only sets the model the next trace starts from: only the last is refined
        if cal is None:
            cal = step(refine=0)
        state = {f"{cal.candidate.name}.{n}" if len(switched) == 1 else n: v for n, v in cal.values.items()}
        stage.switched_on = [c.name for c in new]
        stage.calibration = cal
        assert cal.after is not None
        start = cal.after
        stage.left_pvalue = cal.left_pvalue(rows)
        if not stage.left_pvalue < alpha or k + 1 == stages:
            break
        current = with_candidate(data, cal.candidate, cal.values, scene_set)
    last = next((st for st in reversed(done) if st.calibration is not None), None)
    if last is not None:
        if refine and step is not None:
            cal = last.calibration = step(refine=refine)
            assert cal.after is not None
            last.left_pvalue = cal.left_pvalue(rows)
        if math.isnan(last.left_pvalue):
            notes.append(f"the runs with {cal.candidate.name} calibrated gave no value on any fitted row: what is "
                         f"left is not known, and the loop stops there")
        elif not last.left_pvalue < alpha:
            notes.append(f"what is left with {cal.candidate.name} calibrated is noise (chi-square p = "
                         f"{last.left_pvalue:.3g}): the loop stops there")
        elif last is done[-1] and len(done) == stages:
            notes.append(f"more than noise is left with {cal.candidate.name} calibrated (chi-square p = "
                         f"{last.left_pvalue:.3g}); more stages (--stages) would trace it further")
    result = LoopResult(trace=done[0].trace, calibration=cal, scene_set=scene_set, device=device,
                        out_dir=Path(out_dir), data_files=list(data.files), noise_seeds=list(noise_seeds),
                        signature_seeds=None if signature_seeds is None else list(signature_seeds), notes=notes,
                        stages=done, max_stages=stages, refine=refine,
                        sensitivity_trajectories=sensitivity_trajectories, pair_candidates=pair_candidates,
                        holdout_every=holdout_every, held_out=None if held_out is None else list(held_out),
                        worlds=validate_options.get("worlds", 1), bed_scatter=bool(bed_scatter))
    if write_report:
        result.write()
    return result
