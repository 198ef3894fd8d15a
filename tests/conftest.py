import os

import numpy as np
import pytest
import torch

# Offscreen rendering on the CPU (llvmpipe); must be set before mujoco is imported anywhere.
os.environ.setdefault("MUJOCO_GL", "egl")

# The library's work is many small tensor ops; on 2 shared cores a second thread makes them up to 10-50x slower.
torch.set_num_threads(1)


@pytest.fixture
def seed() -> int:
    """One seed for a test; also seeds torch and numpy's global generators."""
    value = 1234
    torch.manual_seed(value)
    np.random.seed(value)  # noqa: NPY002 (seeds code that still uses the legacy global generator)
    return value


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)
