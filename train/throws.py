"""Generate a throw dataset: ``python -m train.throws --config configs/data/<object>.yaml``.

Simulates ``n_train`` + ``n_test`` throws of one object, records them like motion capture and
writes ``<out_dir>/<object>/`` (manifest + one ``.npz`` per throw), atomically: if the run fails,
a dataset already there is left as it was. Throw i of a split is drawn from its own seeded
generator ``[seed, split, i]``, so the same config gives the same files.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from torchcatch.config import describe_diff, flat_keys, parse_cli, settings_diff, to_dict
from torchcatch.data.dataset import SPLITS, DatasetWriter
from torchcatch.data.recording import Recording, RecordingConfig, sim_timestep_for, simulate_recording
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.provenance import object_digest
from torchcatch.sim.objects import get_object
from torchcatch.sim.throws import ThrowConfig, resolve_ranges

# A drawn throw may never come within the visibility range; draw again, up to this many times.
MAX_REDRAWS = 100


@dataclasses.dataclass
class DataConfig:
    """Dataset generation.

    Attributes:
        object: object name (bottle, box, hammer, racket, water_bottle).
        seed: seed of every random draw.
        n_train: throws in the training split.
        n_test: throws in the test split.
        out_dir: the dataset goes to ``<out_dir>/<object>``.
        progress: show a progress bar.
        throw: initial-state ranges and simulator options.
        recording: mocap rate, noise, dropouts, visibility.
    """

    object: str = "bottle"
    seed: int = 0
    n_train: int = 20
    n_test: int = 20
    out_dir: str = "data"
    progress: bool = True
    throw: ThrowConfig = dataclasses.field(default_factory=ThrowConfig)
    recording: RecordingConfig = dataclasses.field(default_factory=RecordingConfig)

    def __post_init__(self) -> None:
        get_object(self.object)  # unknown name -> error listing the known ones
        if self.n_train < 0 or self.n_test < 0 or self.n_train + self.n_test == 0:
            raise ConfigError(
                f"n_train and n_test must be >= 0 and not both 0, got {self.n_train}, {self.n_test}"
            )


# settings that change no recorded throw: how many there are (each is drawn from its own seed, so a dataset with more
# throws holds those of one with fewer), where they go and the progress bar
THROW_FREE = ("n_train", "n_test", "out_dir", "progress")


def dataset_differences(manifest: dict[str, Any], cfg: DataConfig) -> list[str]:
    """What makes the dataset of ``manifest`` not the one ``cfg`` generates: each differing setting ("throw.seed:
    0 there, 1 now", :data:`THROW_FREE` left out), or the object's MJCF edited since; empty when it is the same."""
    there, now = flat_keys(manifest.get("config", {})), flat_keys(to_dict(cfg))
    out = describe_diff(settings_diff(there, now, ignore=THROW_FREE))
    if manifest.get("object_model") != object_digest(cfg.object):
        out.append(
            f"the {cfg.object}'s MJCF (torchcatch/sim/assets/objects) is not the one its throws were simulated with"
        )
    return out


def _draw(cfg: DataConfig, split: str, i: int) -> Recording:
    rng = np.random.default_rng([cfg.seed, SPLITS.index(split), i])
    for _ in range(MAX_REDRAWS):
        try:
            rec, _ = simulate_recording(cfg.object, cfg.throw, cfg.recording, rng)
            return rec
        except DataError:  # never visible: the thrower missed the capture volume
            continue
    raise DataError(
        f"{cfg.object}: {MAX_REDRAWS} throws in a row never came within {cfg.recording.visibility_range_m} m of the"
        " robot; check the throw ranges"
    )


def run(cfg: DataConfig) -> dict[str, Any]:
    """Generate and write the dataset; returns a summary (path, counts, seconds, throws per second)."""
    ranges = resolve_ranges(cfg.throw, cfg.object)  # a bad preset fails before any work
    root = Path(cfg.out_dir) / cfg.object
    manifest = {
        "object": cfg.object,
        "rate_hz": cfg.recording.rate_hz,
        "sim_timestep_s": sim_timestep_for(cfg.recording.rate_hz, cfg.throw.timestep),
        "noise": {
            "position_m": cfg.recording.position_noise_m,
            "orientation_deg": cfg.recording.orientation_noise_deg,
            "dropout_prob": cfg.recording.dropout_prob,
            "dropout_max_frames": cfg.recording.dropout_max_frames,
        },
        "seed": cfg.seed,
        "ranges": to_dict(ranges),
        "config": to_dict(cfg),
        "object_model": object_digest(cfg.object),
    }
    jobs = [("train", i) for i in range(cfg.n_train)] + [("test", i) for i in range(cfg.n_test)]
    t0 = time.perf_counter()
    samples = 0
    with DatasetWriter(root, manifest) as writer:
        for split, i in tqdm(jobs, desc=f"throws {cfg.object}", disable=not cfg.progress, unit="throw"):
            rec = _draw(cfg, split, i)
            samples += len(rec)
            writer.add(split, rec)
    seconds = time.perf_counter() - t0
    return {
        "path": str(root),
        "object": cfg.object,
        "n_train": cfg.n_train,
        "n_test": cfg.n_test,
        "samples": samples,
        "seconds": seconds,
        "throws_per_s": len(jobs) / seconds,
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_cli(DataConfig, argv, prog="python -m train.throws", description=__doc__)
    summary = run(cfg)
    print(summary, flush=True)
    return summary


if __name__ == "__main__":
    main()
