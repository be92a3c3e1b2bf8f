"""Writers and checkpoints of a run: HDF5 results, USD trajectory, forces.csv, checkpoints, and
the run folder with its record (run.json).

h5py and pxr are imported only by the functions that use them, so the engine (and this package)
imports on machines without them.
"""
from .checkpoint import (
    Checkpoint,
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    read_checkpoint,
    restore_checkpoint,
    snapshot,
    write_checkpoint,
    write_snapshot,
)
from .csv import read_forces_csv, write_forces_csv
from .hdf5 import PassResults, ResultsFile, block_means, read_pass
from .run_folder import FILES, RUN_FORMAT, read_run_json
from .usd import UsdTrajectory, check_compliance

__all__ = [
    "FILES",
    "RUN_FORMAT",
    "Checkpoint",
    "CheckpointError",
    "PassResults",
    "ResultsFile",
    "UsdTrajectory",
    "block_means",
    "check_compliance",
    "latest_checkpoint",
    "list_checkpoints",
    "read_checkpoint",
    "read_forces_csv",
    "read_pass",
    "read_run_json",
    "restore_checkpoint",
    "snapshot",
    "write_checkpoint",
    "write_forces_csv",
    "write_snapshot",
]
