"""The torchcatch hand: a palm, three 3-phalanx fingers and a 2-phalanx thumb on one synergy tendon.

The MJCF is ``assets/hand/torchcatch_hand.xml``; its header documents every figure. The hand is a
robosuite gripper (:class:`TorchcatchHand`, registered under its class name, so robosuite envs accept
``gripper_types="TorchcatchHand"``) and can also be driven directly in raw MuJoCo through
:func:`set_synergy` / :func:`finger_state`.

The finger state is the paper's 1-D finger variable ``xi_f`` (Sec. II-C, "a 1-D finger motion model"):
``s = L / L_closed`` with ``L`` the length of the ``synergy`` tendon, 0 open and 1 closed. One position
actuator sets the target tendon length, ``ctrl = s * L_closed``.

Palm frame (body and site ``palm``): origin at the centre of the palm's inner surface, ``+x`` the palm
normal pointing out of the palm towards the object, ``+z`` along the fingers (wrist to tips),
``+y = z x x`` across the palm. In the 9-D pose vector ``eta = [p; R[:, 0]; R[:, 1]]`` the palm normal
used by eq. 12 is therefore ``eta[3:6]`` (:data:`PALM_NORMAL_AXIS`); for the paper's Allegro hand it
was ``-R[:, 0]``.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import torch
from robosuite.models.grippers import GripperModel, register_gripper

from torchcatch.exceptions import DataError, ShapeError, unknown

__all__ = [
    "HAND_XML",
    "HANDS",
    "L_CLOSED",
    "PALM_NORMAL_AXIS",
    "RAW_FINGER_JOINTS",
    "TorchcatchHand",
    "action_to_synergy",
    "finger_state",
    "hand_class",
    "hand_names",
    "palm_normal",
    "set_synergy",
    "synergy_to_action",
]

HAND_XML = Path(__file__).resolve().parent / "assets" / "hand" / "torchcatch_hand.xml"

# Tendon length (m) with every finger joint at its upper limit; the MJCF header derives it.
L_CLOSED = 0.14434

# Column of the palm frame's rotation matrix that is the outward palm normal (eq. 12).
PALM_NORMAL_AXIS = 0

# Finger joints as written in the MJCF (robosuite prefixes them, e.g. "gripper0_right_f1_mcp").
RAW_FINGER_JOINTS: tuple[str, ...] = (
    "f1_mcp",
    "f1_pip",
    "f1_dip",
    "f2_mcp",
    "f2_pip",
    "f2_dip",
    "f3_mcp",
    "f3_pip",
    "f3_dip",
    "thumb_mcp",
    "thumb_ip",
)

_FINGER_COLLISION = [f"f{k}_{p}_collision" for k in (1, 2, 3) for p in ("proximal", "middle", "distal")]
_THUMB_COLLISION = ["thumb_proximal_collision", "thumb_distal_collision"]


@register_gripper
class TorchcatchHand(GripperModel):
    """robosuite gripper model of the torchcatch hand (one synergy input, eq. of Sec. II-C with d_f = 1).

    robosuite's gripper action ``a`` in [-1, 1] (-1 open, +1 closed) is passed through unchanged; its
    ``GRIP`` controller maps it linearly onto the actuator's control range ``[0, L_closed]``, so the
    commanded finger state is ``s = (a + 1) / 2`` (see :func:`synergy_to_action`).

    Args:
        idn: robosuite's instance id; the naming prefix becomes ``gripper<idn>_``.
    """

    def __init__(self, idn: int | str = 0) -> None:
        super().__init__(str(HAND_XML), idn=idn)

    def format_action(self, action: np.ndarray) -> np.ndarray:
        """Check and clip the 1-D gripper action (robosuite convention, -1 open, +1 closed).

        Args:
            action: (1,) gripper action.

        Returns:
            (1,) action for the single synergy actuator, clipped to [-1, 1].
        """
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (1,):
            raise ShapeError(
                f"TorchcatchHand takes a 1-D synergy action of shape (1,), got shape {action.shape}"
            )
        self.current_action = np.clip(action, -1.0, 1.0)
        return self.current_action

    @property
    def init_qpos(self) -> np.ndarray:
        return np.zeros(len(RAW_FINGER_JOINTS))

    @property
    def speed(self) -> float:
        return 1.0

    @property
    def dof(self) -> int:
        return 1

    @property
    def _important_geoms(self) -> dict[str, list[str]]:
        return {
            "left_finger": list(_FINGER_COLLISION),
            "right_finger": list(_THUMB_COLLISION),
            "left_fingerpad": [f"f{k}_distal_collision" for k in (1, 2, 3)],
            "right_fingerpad": ["thumb_distal_collision"],
            "palm": ["palm_collision"],
        }


HANDS: dict[str, type[GripperModel]] = {"torchcatch_hand": TorchcatchHand}


def hand_names() -> list[str]:
    """Names accepted wherever a hand is chosen, sorted."""
    return sorted(HANDS)


def hand_class(name: str) -> type[GripperModel]:
    """The robosuite gripper class registered as ``name``.

    Raises:
        UnknownNameError: ``name`` is not one of :func:`hand_names`.
    """
    if name not in HANDS:
        raise unknown("hand", name, HANDS)
    return HANDS[name]


def synergy_to_action(s: float | np.ndarray) -> np.ndarray:
    """Finger state ``s`` in [0, 1] -> robosuite gripper action ``2 s - 1`` in [-1, 1]."""
    s = np.asarray(s, dtype=np.float64)
    _check_unit(s, "finger state")
    return 2.0 * s - 1.0


def action_to_synergy(action: float | np.ndarray) -> np.ndarray:
    """robosuite gripper action in [-1, 1] -> finger state ``(a + 1) / 2`` in [0, 1] (clipped)."""
    return np.clip((np.asarray(action, dtype=np.float64) + 1.0) / 2.0, 0.0, 1.0)


def _check_unit(s: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(s)):
        raise DataError(f"{what} must be finite, got {s}")
    if np.any(s < 0.0) or np.any(s > 1.0):
        raise DataError(f"{what} must lie in [0, 1] (0 open, 1 closed), got {s}")


def _synergy_ids(model: mujoco.MjModel, prefix: str) -> tuple[int, int]:
    try:
        return model.actuator(prefix + "synergy").id, model.tendon(prefix + "synergy").id
    except KeyError:
        tendons = [model.tendon(i).name for i in range(model.ntendon)]
        known = [t[: -len("synergy")] for t in tendons if t.endswith("synergy")]
        raise unknown("hand prefix", prefix, known) from None


def set_synergy(
    model: mujoco.MjModel, data: mujoco.MjData, s: float, prefix: str = "gripper0_right_"
) -> None:
    """Command the finger state ``s`` (0 open, 1 closed) in a raw MuJoCo scene.

    Args:
        model: compiled model containing the hand.
        data: its data; ``data.ctrl`` of the synergy actuator is set to ``s * L_closed``.
        s: target finger state in [0, 1].
        prefix: naming prefix of the hand in the scene (robosuite's, by default).

    Raises:
        DataError: ``s`` is outside [0, 1] or not finite.
        UnknownNameError: no hand with this prefix in the model.
    """
    s_arr = np.asarray(s, dtype=np.float64)
    _check_unit(s_arr, "finger state")
    act, _ = _synergy_ids(model, prefix)
    data.ctrl[act] = float(s_arr) * L_CLOSED


def finger_state(model: mujoco.MjModel, data: mujoco.MjData, prefix: str = "gripper0_right_") -> float:
    """Measured finger state ``L / L_closed`` of the hand (0 open, 1 closed); needs a current ``mj_forward``.

    Args:
        model: compiled model containing the hand.
        data: its data.
        prefix: naming prefix of the hand in the scene.
    """
    _, tendon = _synergy_ids(model, prefix)
    return float(data.ten_length[tendon]) / L_CLOSED


def palm_normal(R: torch.Tensor) -> torch.Tensor:
    """Outward palm normal from palm-frame rotations.

    Args:
        R: (..., 3, 3) rotation of the palm frame (columns are its axes in the base frame).

    Returns:
        (..., 3) the palm normal, ``R[..., :, 0]``.
    """
    if R.shape[-2:] != (3, 3):
        raise ShapeError(f"palm_normal expects rotations of shape (..., 3, 3), got {tuple(R.shape)}")
    return R[..., :, PALM_NORMAL_AXIS]
