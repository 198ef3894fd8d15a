"""torchcatch.provenance: the MJCF each model was trained with, kept next to it and checked when it is used."""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import pytest

from torchcatch import provenance
from torchcatch.exceptions import ModelFileError
from torchcatch.io import read_json

MODELS = Path(__file__).resolve().parents[1] / "models"


def test_a_model_of_another_mjcf_is_refused_by_name(tmp_path):
    model = tmp_path / "box.safetensors"
    model.write_bytes(b"a model")
    provenance.check(model, "abc", "retrain me")  # no mjcf.json: taken as it is
    provenance.record(model, "abc")
    provenance.record(tmp_path / "hammer.safetensors", "def")  # the folder's other models keep their entries
    provenance.check(model, "abc", "retrain me")
    provenance.check(tmp_path / "racket.safetensors", "xyz", "retrain me")  # no entry: taken as it is
    with pytest.raises(
        ModelFileError, match=r"box.safetensors was trained with another MJCF .*retrain it: retrain me"
    ):
        provenance.check(model, "abd", "retrain me")
    provenance.check(tmp_path / "hammer.safetensors", "def", "retrain me")


def _record_many(folder: str, worker: int) -> None:
    for i in range(40):
        provenance.record(Path(folder) / f"model_{worker}_{i}.safetensors", f"digest {worker} {i}")


def test_stages_recording_into_one_folder_at_once_keep_every_entry(tmp_path):
    """Each record is a read-modify-write of mjcf.json: unlocked, processes writing at once lose entries."""
    ctx = multiprocessing.get_context(
        "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    )
    workers = [ctx.Process(target=_record_many, args=(str(tmp_path), w)) for w in range(4)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=60)
        assert w.exitcode == 0
    entries = read_json(tmp_path / provenance.SIDECAR)
    assert entries == {f"model_{w}_{i}.safetensors": f"digest {w} {i}" for w in range(4) for i in range(40)}


def test_the_digests_tell_the_models_apart():
    arm = provenance.arm_digest()
    assert arm == provenance.arm_digest("iiwa", "torchcatch_hand") != provenance.arm_digest("iiwa", "bare")
    assert provenance.grasp_digest("box") not in (arm, provenance.grasp_digest("hammer"))
    assert provenance.object_digest("box") != provenance.object_digest("hammer")


@pytest.mark.parametrize("folder", ["grasp", "dynamics", "reach", "motion"])
def test_the_shipped_models_were_trained_with_the_mjcf_of_now(folder):
    """Edited the hand's, the arm's or an object's MJCF? This fails until the models it feeds are retrained."""
    files = sorted((MODELS / folder).glob("*.safetensors"))
    assert files and (MODELS / folder / provenance.SIDECAR).is_file()
    digests = {
        "grasp": provenance.grasp_digest,
        "dynamics": provenance.object_digest,
        "reach": lambda _: provenance.arm_digest(),
        "motion": lambda _: provenance.arm_digest(),
    }
    for f in files:
        mjcf = digests[folder](f.stem)
        provenance.check(f, mjcf, "make train")
        assert read_json(MODELS / folder / provenance.SIDECAR)[f.name] == mjcf
