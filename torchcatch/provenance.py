"""Which MJCF a trained model was made with, so that a model of an edited hand or object is not used unawares.

A model learned in simulation is only as current as the MJCF it was simulated with: the graspable space with the
hand and the object, the reachable space and the motion models with the arm and the hand, the flight dynamics with
the object. Each training stage records, next to the model files it writes, the SHA-256 of those models
(``mjcf.json`` in the model's folder: file name -> digest; :func:`record`), and the catching eval checks the files
it loads against the MJCF of now (:func:`check`). A file with no entry (trained before this was kept) is taken as
it is.
"""

from __future__ import annotations

from pathlib import Path

from torchcatch.exceptions import ModelFileError
from torchcatch.io import digest, locked, read_json, write_json

__all__ = ["SIDECAR", "arm_digest", "object_digest", "grasp_digest", "record", "check"]

SIDECAR = "mjcf.json"


def arm_digest(robot: str = "iiwa", hand: str = "torchcatch_hand") -> str:
    """The arm's and hand's MJCF (:func:`~torchcatch.robot.chain.model_digest`): the reachable space, the motion models."""
    from torchcatch.robot.chain import model_digest

    return model_digest(robot, hand)


def object_digest(name: str) -> str:
    """Object ``name``'s MJCF: its flights, and so its dynamics model and throw datasets."""
    from torchcatch.sim.objects import get_object

    return digest(get_object(name).body_xml())


def grasp_digest(name: str, robot: str = "iiwa", hand: str = "torchcatch_hand") -> str:
    """The arm, the hand and object ``name`` together: the hold trials its graspable space was learned from."""
    from torchcatch.robot.chain import model_digest
    from torchcatch.sim.objects import get_object

    return model_digest(robot, hand, get_object(name).body_xml())


def record(model_path: str | Path, mjcf: str) -> Path:
    """Keep ``mjcf`` (a digest above) as the MJCF ``model_path`` was trained with, in its folder's ``mjcf.json``.

    The update holds the sidecar's lock, so stages training into one folder at once keep every entry.
    """
    model_path = Path(model_path)
    sidecar = model_path.parent / SIDECAR
    with locked(sidecar):
        entries = read_json(sidecar) if sidecar.is_file() else {}
        entries[model_path.name] = mjcf
        return write_json(sidecar, dict(sorted(entries.items())))


def check(model_path: str | Path, mjcf: str, retrain: str) -> None:
    """Raise unless ``model_path`` was trained with the MJCF whose digest is ``mjcf`` (or has no entry).

    Raises:
        ModelFileError: the recorded digest differs; the message names the file and ``retrain``, the command that
            makes it again.
    """
    model_path = Path(model_path)
    sidecar = model_path.parent / SIDECAR
    if not sidecar.is_file():
        return
    kept = read_json(sidecar).get(model_path.name)
    if kept is not None and kept != mjcf:
        raise ModelFileError(
            f"{model_path} was trained with another MJCF than the one now (the hand's, the arm's or the object's: "
            f"torchcatch/sim/assets, or robosuite's arm; {sidecar} keeps its digest); retrain it: {retrain}"
        )
