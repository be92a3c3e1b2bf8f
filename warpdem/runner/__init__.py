"""The run loop and its observers.

:func:`run_loop` advances a state in chunks and calls observers between them; settling a bed
(:meth:`warpdem.scenes.SoilBin.generate`), a tool pass (:meth:`warpdem.scenes.Experiment.run_pass`)
and ``warpdem run`` / ``resume`` (:mod:`warpdem.run`) are this loop with different observers:

* :class:`ForceRecorder` -- block-mean tool forces in memory (a pass);
* :class:`KineticEnergyStop` -- stops settling once the bed is at rest;
* :class:`Report` -- a log line every tenth of the loop;
* :class:`StepForceWriter`, :class:`FrameWriter`, :class:`Checkpointer` -- the files of a run
  (:class:`RunFiles`, written by one :class:`BackgroundWriter` thread);
* :class:`Progress` -- a tqdm bar;
* :class:`SignalGuard` -- SIGINT/SIGTERM answered between two advance calls
  (:class:`Interrupted`).
"""
from .loop import Interrupted, LoopRun, Observer, run_loop, steps_for, steps_per_interval
from .observers import ForceRecorder, KineticEnergyStop, Report
from .outputs import (
    STEP_BLOCK,
    Checkpointer,
    FrameWriter,
    RunFiles,
    StepForceWriter,
    bond_counts,
)
from .progress import Progress
from .signals import SignalGuard, signal_number
from .writer import BackgroundWriter, WriterFailed

__all__ = [
    "STEP_BLOCK",
    "BackgroundWriter",
    "Checkpointer",
    "ForceRecorder",
    "FrameWriter",
    "Interrupted",
    "KineticEnergyStop",
    "LoopRun",
    "Observer",
    "Progress",
    "Report",
    "RunFiles",
    "SignalGuard",
    "StepForceWriter",
    "WriterFailed",
    "bond_counts",
    "run_loop",
    "signal_number",
    "steps_for",
    "steps_per_interval",
]
