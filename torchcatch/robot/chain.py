"""The arm's kinematic chain, built with pytorch-kinematics from the simulator's own MJCF.

One :class:`RobotChain` gives batched forward kinematics of the palm frame and its geometric
Jacobian, in float32 and float64, plus chunked FK for the million-configuration sweeps of the
reachable-space model (paper Sec. II-B2). Joint samplers for that sweep live here too:
:func:`sample_joint_grid` (the paper's ten slices per joint) and :func:`sample_joint_uniform`.
"""

from __future__ import annotations

import copy
import functools
import importlib.util
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import pytorch_kinematics as pk
import pytorch_kinematics.transforms as tf
import torch

from torchcatch.exceptions import ConfigError, DataError, ShapeError, unknown
from torchcatch.geometry import pose9_from_pR
from torchcatch.io import digest
from torchcatch.robot.limits import IIWA_HOME, N_JOINTS, JointLimits

__all__ = [
    "RobotConfig",
    "RobotChain",
    "ROBOTS",
    "HANDS",
    "robot_model",
    "model_digest",
    "bare_iiwa_mjcf",
    "BARE_PALM_OFFSET",
    "sample_joint_grid",
    "sample_joint_uniform",
]

ROBOTS = ("iiwa",)
# "torchcatch_hand": the simulator's IIWA with the custom hand (torchcatch.sim.robot); "bare": robosuite's
# IIWA robot.xml alone, with a `palm` site at BARE_PALM_OFFSET from its `right_hand` flange body.
HANDS = ("torchcatch_hand", "bare")

# Palm site of the bare arm, in the right_hand frame, m: a stand-in for a hand whose palm lies 10 cm
# beyond the flange, so that wrist rotations move the palm as they would with a hand mounted.
BARE_PALM_OFFSET = (0.0, 0.0, 0.1)
_BARE_JOINTS = tuple(f"joint_{i}" for i in range(1, N_JOINTS + 1))

_DTYPES = (torch.float32, torch.float64)
_SITE_PREFIX = "site:"


@dataclass
class RobotConfig:
    """Which robot and hand, its home configuration and its joint limits (``configs/robot/*.yaml``).

    Attributes:
        robot: robot name, one of :data:`ROBOTS`.
        hand: hand name, one of :data:`HANDS`.
        home: home (start) configuration, rad, 7 values.
        limits: joint position, velocity and acceleration limits.
        seed: seed for anything random done with this robot alone.
    """

    robot: Literal["iiwa"] = "iiwa"
    hand: Literal["torchcatch_hand", "bare"] = "torchcatch_hand"
    home: list[float] = field(default_factory=lambda: list(IIWA_HOME))
    limits: JointLimits = field(default_factory=JointLimits)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.robot not in ROBOTS:
            raise unknown("robot", self.robot, ROBOTS)
        if self.hand not in HANDS:
            raise unknown("hand", self.hand, HANDS)
        if len(self.home) != N_JOINTS:
            raise ConfigError(f"robot: 'home' needs {N_JOINTS} values, got {len(self.home)}")
        for i, (h, lo, hi) in enumerate(zip(self.home, self.limits.lower, self.limits.upper, strict=True)):
            if not lo <= h <= hi:
                raise ConfigError(f"robot: home of joint {i + 1} is {h} rad, outside the limits [{lo}, {hi}]")

    def home_tensor(self, batch: int = 1, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """The home configuration repeated, ``(batch, 7)``."""
        return torch.tensor(self.home, dtype=dtype).repeat(batch, 1)


def _iiwa_dir() -> Path:
    # Locate robosuite without importing it: its import prints warnings and takes about a second.
    spec = importlib.util.find_spec("robosuite")
    if spec is None or spec.origin is None:
        raise ConfigError("hand 'bare' needs robosuite's IIWA model, but robosuite is not installed")
    return Path(spec.origin).parent / "models" / "assets" / "robots" / "iiwa"


def bare_iiwa_mjcf(palm_offset: Sequence[float] = BARE_PALM_OFFSET) -> tuple[str, dict[str, bytes]]:
    """robosuite's IIWA ``robot.xml`` with a ``palm`` site added to its ``right_hand`` body.

    Args:
        palm_offset: position of the palm site in the ``right_hand`` frame, m, 3 values.

    Returns:
        ``(xml, assets)``: the MJCF text and its meshes, keyed as the XML names them.
    """
    root = _iiwa_dir()
    spec = mujoco.MjSpec.from_file(str(root / "robot.xml"))
    spec.body("right_hand").add_site(name="palm", pos=list(palm_offset), size=[0.01, 0.01, 0.01])
    assets = {f"meshes/{f.name}": f.read_bytes() for f in (root / "meshes").glob("*.stl")}
    return spec.to_xml(), assets


def robot_model(
    robot: str = "iiwa", hand: str = "torchcatch_hand"
) -> tuple[str, dict[str, bytes], str, list[str]]:
    """The MJCF of a named robot and hand, with the palm frame and arm joints to build a chain from.

    ``"torchcatch_hand"`` is the simulator's own model (:func:`torchcatch.sim.robot.robot_mjcf`), so
    FK and MuJoCo agree on the palm frame to rounding error. Assembling it imports robosuite (about
    10 s the first time); the result is cached per (robot, hand).

    Args:
        robot: one of :data:`ROBOTS`.
        hand: one of :data:`HANDS`.

    Returns:
        ``(xml, assets, end_frame, joint_names)``.

    Raises:
        UnknownNameError: for an unknown robot or hand name, listing the known ones.
    """
    if robot not in ROBOTS:
        raise unknown("robot", robot, ROBOTS)
    if hand not in HANDS:
        raise unknown("hand", hand, HANDS)
    xml, assets, end_frame, joints = _robot_model_cached(robot, hand)
    return xml, dict(assets), end_frame, list(joints)


@functools.lru_cache(maxsize=16)
def model_digest(robot: str = "iiwa", hand: str = "torchcatch_hand", *extra: str) -> str:
    """SHA-256 of :func:`robot_model`'s MJCF and mesh files (and of the ``extra`` texts, e.g. an object's MJCF).

    What was simulated or computed with the model is stale once this changes: the caches of demonstrations
    and grasp trials keep it with their settings.
    """
    xml, assets, _, _ = robot_model(robot, hand)
    return digest(xml, *(p for name in sorted(assets) for p in (name, assets[name])), *extra)


@functools.lru_cache(maxsize=4)
def _robot_model_cached(robot: str, hand: str) -> tuple[str, dict[str, bytes], str, tuple[str, ...]]:
    if hand == "bare":
        xml, assets = bare_iiwa_mjcf()
        return xml, assets, "palm", _BARE_JOINTS
    from torchcatch.sim.robot import ARM_JOINTS, PALM_BODY, robot_mjcf

    xml, assets = robot_mjcf(hand=hand, robot=robot)
    return xml, assets, PALM_BODY, tuple(ARM_JOINTS)


def _float64_offsets(frame: pk.Frame, model: mujoco.MjModel) -> None:
    """Rebuild every frame offset in float64 from the compiled model.

    pytorch-kinematics stores MJCF offsets in float32; recomputing them here keeps float64 FK within
    1e-12 m of MuJoCo instead of 1e-7 m.
    """
    f64 = torch.float64
    if frame.joint.name is None and frame.name != model.body(0).name:
        src = model.site(frame.name)  # pytorch-kinematics gives site frames an unnamed fixed joint
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame.name) >= 0:
            # MuJoCo lets a site share its body's name; pytorch-kinematics looks frames up by name,
            # so a shared name would splice the wrong frame into the serial chain.
            frame.name = frame.link.name = _SITE_PREFIX + frame.name
    else:
        src = model.body(frame.name)
    frame.link.offset = tf.Transform3d(
        rot=torch.tensor(src.quat, dtype=f64), pos=torch.tensor(src.pos, dtype=f64), dtype=f64
    )
    if frame.joint.joint_type != "fixed":
        jnt = model.joint(frame.joint.name)
        frame.joint.offset = tf.Transform3d(pos=torch.tensor(jnt.pos, dtype=f64), dtype=f64)
        axis = torch.tensor(jnt.axis, dtype=f64)
        frame.joint.axis = axis / axis.norm()
    elif frame.joint.offset is not None:
        frame.joint.offset = frame.joint.offset.to(dtype=f64)
    for child in frame.children:
        _float64_offsets(child, model)


class RobotChain:
    """Serial chain from the robot base to the palm frame: ``T_base_palm(q) = prod_i T_i(q_i)``.

    Forward kinematics returns the palm position ``p = T[:3, 3]`` and rotation ``R = T[:3, :3]`` in the
    MJCF's world frame, which is the robot base frame of the standalone robot model. The geometric
    Jacobian ``J(q)`` maps joint rates to the palm twist, ``[v; omega] = J(q) q_dot`` with both in the
    base frame; the catching pose ``eta`` of eq. 4 is ``[p; R[:, 0]; R[:, 1]]`` (:meth:`fk_pose9`).

    Args:
        xml: MJCF text of the robot (arm, optionally with hand).
        assets: meshes and other files the MJCF names, keyed as it names them.
        end_frame: body or site whose frame is the palm frame (the body, if a body and a site share the name).
        joint_names: the arm joints in chain order, to check the chain against; ``None`` skips the check.

    Raises:
        UnknownNameError: if ``end_frame`` is not a body or site of the model.
        ConfigError: if the chain to ``end_frame`` does not have the 7 joints ``joint_names``.
    """

    def __init__(
        self,
        xml: str,
        assets: Mapping[str, bytes] | None = None,
        end_frame: str = "palm",
        joint_names: Sequence[str] | None = None,
    ) -> None:
        assets = dict(assets or {})
        self.model = mujoco.MjModel.from_xml_string(xml, assets)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full = pk.build_chain_from_mjcf(xml, assets=assets)
        _float64_offsets(full._root, self.model)
        frame_names = [n for n in full.get_frame_names(exclude_fixed=False) if not n.startswith(_SITE_PREFIX)]
        if end_frame not in frame_names:
            raise unknown("end frame", end_frame, frame_names)
        self._chain64 = pk.SerialChain(full, end_frame, dtype=torch.float64)
        self._chain32 = copy.deepcopy(self._chain64).to(dtype=torch.float32)
        self.end_frame = end_frame
        self.joint_names: list[str] = list(self._chain64.get_joint_parameter_names())
        if len(self.joint_names) != N_JOINTS:
            raise ConfigError(
                f"the chain to '{end_frame}' has {len(self.joint_names)} joints {self.joint_names}; "
                f"expected {N_JOINTS} arm joints"
            )
        if joint_names is not None and list(joint_names) != self.joint_names:
            raise ConfigError(
                f"the chain to '{end_frame}' has joints {self.joint_names}; expected {list(joint_names)}"
            )
        ids = [self.model.joint(n).id for n in self.joint_names]
        self.qpos_adr: list[int] = [int(self.model.jnt_qposadr[i]) for i in ids]
        rng = self.model.jnt_range[ids]
        self.model_lower = torch.tensor(rng[:, 0], dtype=torch.float64)
        self.model_upper = torch.tensor(rng[:, 1], dtype=torch.float64)

    @classmethod
    def from_name(cls, robot: str = "iiwa", hand: str = "torchcatch_hand") -> RobotChain:
        """Chain of a named robot and hand (see :func:`robot_model`)."""
        xml, assets, end_frame, joints = robot_model(robot, hand)
        return cls(xml, assets, end_frame, joints)

    @classmethod
    def from_config(cls, cfg: RobotConfig) -> RobotChain:
        """Chain of ``cfg.robot`` with ``cfg.hand``, after checking ``cfg.limits`` against its joint range."""
        chain = cls.from_name(cfg.robot, cfg.hand)
        chain.check_limits(cfg.limits)
        return chain

    @property
    def n_joints(self) -> int:
        return N_JOINTS

    def check_limits(self, limits: JointLimits) -> None:
        """Raise :class:`ConfigError` unless every limit lies within this model's joint range."""
        limits.check_within(self.model_lower.tolist(), self.model_upper.tolist(), self.joint_names)

    def _chain_for(self, q: torch.Tensor) -> pk.SerialChain:
        if not isinstance(q, torch.Tensor):
            raise ShapeError(f"q must be a torch tensor of shape (B, {N_JOINTS}), got {type(q).__name__}")
        if q.ndim != 2 or q.shape[1] != N_JOINTS:
            raise ShapeError(f"q must have shape (B, {N_JOINTS}), got {tuple(q.shape)}")
        if q.dtype not in _DTYPES:
            raise DataError(f"q must be float32 or float64, got {q.dtype}")
        return self._chain64 if q.dtype == torch.float64 else self._chain32

    def fk_matrix(self, q: torch.Tensor, analytical_grad: bool = True) -> torch.Tensor:
        """Homogeneous palm pose ``T_base_palm``.

        Args:
            q: ``(B, 7)`` joint angles, rad, float32 or float64.
            analytical_grad: backpropagate through pytorch-kinematics' analytical Jacobian (fast);
                ``False`` replays the forward graph (needed for second derivatives).

        Returns:
            ``(B, 4, 4)`` in the dtype of ``q``.
        """
        chain = self._chain_for(q)
        return chain.forward_kinematics_tensor(q, analytical_grad=analytical_grad)[
            chain._serial_eef_frame_idx
        ]

    def fk(self, q: torch.Tensor, analytical_grad: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Palm position and rotation in the base frame.

        Args:
            q: ``(B, 7)`` joint angles, rad, float32 or float64.
            analytical_grad: see :meth:`fk_matrix`.

        Returns:
            ``p (B, 3)`` in m and ``R (B, 3, 3)``, in the dtype of ``q``.
        """
        T = self.fk_matrix(q, analytical_grad)
        return T[:, :3, 3], T[:, :3, :3]

    def fk_pose9(self, q: torch.Tensor) -> torch.Tensor:
        """Palm pose vector ``eta = [p; R[:, 0]; R[:, 1]]`` (paper eq. 4).

        Args:
            q: ``(B, 7)`` joint angles, rad.

        Returns:
            ``(B, 9)``.
        """
        p, R = self.fk(q)
        return pose9_from_pR(p, R)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian of the palm frame, ``[v; omega] = J q_dot``, both in the base frame.

        Args:
            q: ``(B, 7)`` joint angles, rad.

        Returns:
            ``J (B, 6, 7)``: rows 0-2 the linear velocity of the palm origin, rows 3-5 the angular velocity.
        """
        return self._chain_for(q).jacobian_tensor(q)

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Palm pose and Jacobian from one FK pass: ``p (B, 3), R (B, 3, 3), J (B, 6, 7)``."""
        J, T = self._chain_for(q).jacobian_tensor(q, ret_eef_pose=True)
        return T[:, :3, 3], T[:, :3, :3], J

    @torch.no_grad()
    def fk_chunked(self, q: torch.Tensor, chunk_size: int = 10_000) -> tuple[torch.Tensor, torch.Tensor]:
        """FK of a very large batch in chunks, so memory stays bounded by one chunk's transforms.

        One call on 1M configurations would hold every frame's ``(B, 4, 4)`` at once (8.6 GB measured);
        chunks of 10k keep it near 100 MB while running at the same speed.

        Args:
            q: ``(N, 7)`` joint angles, rad.
            chunk_size: configurations per FK call.

        Returns:
            ``p (N, 3), R (N, 3, 3)`` in the dtype of ``q``.
        """
        self._chain_for(q)
        if chunk_size < 1:
            raise ConfigError(f"chunk_size must be a positive integer, got {chunk_size}")
        n = q.shape[0]
        p_out = q.new_empty(n, 3)
        R_out = q.new_empty(n, 3, 3)
        for start in range(0, n, chunk_size):
            p, R = self.fk(q[start : start + chunk_size])
            p_out[start : start + chunk_size] = p
            R_out[start : start + chunk_size] = R
        return p_out, R_out

    def mujoco_palm(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reference palm pose from MuJoCo itself (``mj_kinematics`` on this chain's model), float64.

        Args:
            q: ``(B, 7)`` joint angles, rad.

        Returns:
            ``p (B, 3), R (B, 3, 3)`` float64, as MuJoCo's ``xpos``/``xmat`` (or ``site_xpos``/``site_xmat``).
        """
        self._chain_for(q)
        data = mujoco.MjData(self.model)
        is_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.end_frame) < 0
        ps, Rs = [], []
        for qi in q.detach().to(torch.float64).cpu().numpy():
            data.qpos[:] = self.model.qpos0
            data.qpos[self.qpos_adr] = qi
            mujoco.mj_kinematics(self.model, data)
            if is_site:
                ps.append(data.site(self.end_frame).xpos.copy())
                Rs.append(data.site(self.end_frame).xmat.reshape(3, 3).copy())
            else:
                ps.append(data.body(self.end_frame).xpos.copy())
                Rs.append(data.body(self.end_frame).xmat.reshape(3, 3).copy())
        return torch.from_numpy(np.stack(ps)), torch.from_numpy(np.stack(Rs))


def _check_chunk(chunk_size: int) -> None:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ConfigError(f"chunk_size must be a positive integer, got {chunk_size!r}")


def sample_joint_grid(
    limits: JointLimits, slices: int = 10, chunk_size: int = 10_000, dtype: torch.dtype = torch.float32
) -> Iterator[torch.Tensor]:
    """Every configuration of a regular grid over the joint ranges, in chunks (paper Sec. II-B2).

    Joint ``i`` takes ``slices`` evenly spaced values from ``lower[i]`` to ``upper[i]`` (ends included);
    the grid has ``slices ** 7`` configurations (10M for the paper's ten slices), yielded in
    lexicographic order with the last joint varying fastest.

    Args:
        limits: joint position limits.
        slices: values per joint, >= 2.
        chunk_size: configurations per yielded chunk.
        dtype: dtype of the chunks.

    Yields:
        ``q (n, 7)`` chunks with ``n <= chunk_size``.
    """
    if isinstance(slices, bool) or not isinstance(slices, int) or slices < 2:
        raise ConfigError(f"slices must be an integer >= 2, got {slices!r}")
    _check_chunk(chunk_size)
    lower, upper = limits.tensors(torch.float64)
    steps = torch.linspace(0.0, 1.0, slices, dtype=torch.float64)
    values = (lower[:, None] + (upper - lower)[:, None] * steps[None, :]).to(dtype)  # (7, slices)
    # Mixed-radix digits of the flat index pick each joint's slice.
    radix = slices ** torch.arange(N_JOINTS - 1, -1, -1, dtype=torch.int64)
    total = slices**N_JOINTS
    joint = torch.arange(N_JOINTS)
    for start in range(0, total, chunk_size):
        idx = torch.arange(start, min(start + chunk_size, total), dtype=torch.int64)
        digits = (idx[:, None] // radix[None, :]) % slices  # (n, 7)
        yield values[joint[None, :], digits]


def sample_joint_uniform(
    limits: JointLimits,
    n: int,
    generator: torch.Generator | None = None,
    chunk_size: int = 10_000,
    dtype: torch.dtype = torch.float32,
) -> Iterator[torch.Tensor]:
    """``n`` configurations drawn uniformly within the joint limits, in chunks.

    Args:
        limits: joint position limits.
        n: number of configurations.
        generator: torch generator for reproducible draws (seed it from the config).
        chunk_size: configurations per yielded chunk.
        dtype: dtype of the chunks.

    Yields:
        ``q (m, 7)`` chunks with ``m <= chunk_size``, ``n`` rows in all.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ConfigError(f"n must be a non-negative integer, got {n!r}")
    _check_chunk(chunk_size)
    lower, upper = limits.tensors(torch.float64)
    for start in range(0, n, chunk_size):
        m = min(chunk_size, n - start)
        u = torch.rand(m, N_JOINTS, generator=generator, dtype=torch.float64)
        yield (lower + (upper - lower) * u).to(dtype)
