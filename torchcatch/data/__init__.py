"""Flight data: mocap-like recording of simulated throws, preprocessing as in the paper, datasets on disk.

* :mod:`~torchcatch.data.recording`: sample, add noise and dropouts, start when visible.
* :mod:`~torchcatch.data.preprocess`: Butterworth low-pass, cubic-spline derivatives, quaternion
  normalization and sign continuity; learning samples zeta = [xi; xi_dot] -> xi_ddot.
* :mod:`~torchcatch.data.dataset`: one folder per object, one ``.npz`` per throw, a JSON manifest,
  written atomically; :class:`~torchcatch.data.dataset.ThrowSamples` for torch.
* :mod:`~torchcatch.data.csv_reader`: users' recordings, CSV ``t, x, y, z, qw, qx, qy, qz``.
"""

from torchcatch.data.csv_reader import COLUMNS, load_csv_trajectories, read_csv, write_csv
from torchcatch.data.dataset import (
    FORMAT_VERSION,
    DatasetWriter,
    ThrowSamples,
    load_recording,
    load_recordings,
    load_trajectories,
    read_manifest,
    save_recording,
    split_throws,
)
from torchcatch.data.preprocess import PreprocessConfig, Trajectory, check_throw_arrays, preprocess
from torchcatch.data.recording import Recording, RecordingConfig, record, sim_timestep_for, simulate_recording

__all__ = [
    "COLUMNS",
    "FORMAT_VERSION",
    "DatasetWriter",
    "PreprocessConfig",
    "Recording",
    "RecordingConfig",
    "ThrowSamples",
    "Trajectory",
    "check_throw_arrays",
    "load_csv_trajectories",
    "load_recording",
    "load_recordings",
    "load_trajectories",
    "preprocess",
    "read_csv",
    "read_manifest",
    "record",
    "save_recording",
    "sim_timestep_for",
    "split_throws",
    "simulate_recording",
    "write_csv",
]
