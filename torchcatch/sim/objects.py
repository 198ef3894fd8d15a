"""The five thrown objects: one definition shared by the throw simulator, the grasp models and the env.

Each object is one MJCF file under ``assets/objects/`` (real dimensions, masses and inertias; see the
comments in each file) plus an :class:`ObjectSpec` here that names its file, its graspable part and
its nominal mass. Everything physical (mass, centre of mass, inertia) is read back from the compiled
MJCF, so there is exactly one source of truth.

Conventions shared by all objects:

* The body frame of the object IS its measurement frame (site ``measurement``), the frame a motion
  capture system reports. It is never at the centre of mass (paper footnote 1).
* Names get the prefix ``"<object>_"`` in both raw MuJoCo scenes (:meth:`ObjectSpec.body_xml`) and
  robosuite (:meth:`ObjectSpec.robosuite_object`): body ``bottle_main``, free joint ``bottle_free``,
  site ``bottle_measurement``, geom ``bottle_neck``.
* Geoms use MuJoCo's ellipsoid fluid model; the scene's ``<option density viscosity>`` switch it on.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np
import torch

from torchcatch.exceptions import unknown

__all__ = ["ASSETS_DIR", "GraspablePart", "ObjectSpec", "OBJECTS", "get_object", "object_names"]

ASSETS_DIR = Path(__file__).resolve().parent / "assets" / "objects"


@dataclasses.dataclass(frozen=True)
class GraspablePart:
    """Where a hand may close on an object, in its measurement frame.

    The part is a segment from ``start`` to ``end`` (m). For ``kind="cylinder"`` (a handle, a neck)
    the surface is the cylinder of ``radius`` around that segment, and a power grasp may approach from
    any direction around the axis. For ``kind="edge"`` (a box edge) the segment is the edge itself
    and the hand wraps it from the exterior quadrant between the two outward face ``normals``. For
    ``kind="slab"`` (a flat box held across its thickness) the segment is the midline of the end face
    the palm lies against, ``radius`` is half the thickness, ``normals`` are that face's outward normal
    and the thickness direction: the fingers close on one of the two faces, the thumb on the other.

    Attributes:
        geoms: names of the geoms that make up the part (without the object prefix).
        kind: "cylinder", "edge" or "slab".
        start: (3,) one end of the axis segment, measurement frame (m).
        end: (3,) the other end (m).
        radius: radius of the part around the segment (m); 0 for an edge; half the thickness for a slab.
        normals: for an edge, the two outward unit normals of the faces that meet there; for a slab,
            the end face's outward normal and the thickness direction; else empty.
        description: what a person would grasp.
    """

    geoms: tuple[str, ...]
    kind: Literal["cylinder", "edge", "slab"]
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float
    description: str
    normals: tuple[tuple[float, float, float], ...] = ()

    @property
    def axis(self) -> torch.Tensor:
        """(3,) unit vector from ``start`` to ``end``, float64."""
        d = torch.tensor(self.end, dtype=torch.float64) - torch.tensor(self.start, dtype=torch.float64)
        return d / d.norm()

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.end, self.start)))


# A rigid motion of an object onto itself: (R as three rows, t), x -> R x + t in the measurement frame.
_Symmetry = tuple[tuple[tuple[float, float, float], ...], tuple[float, float, float]]


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """A thrown object: its MJCF file, its graspable part, and its physical properties read from the MJCF.

    Attributes:
        name: registry name, e.g. ``"bottle"``.
        xml_file: file name under :data:`ASSETS_DIR`, in robosuite's MujocoXMLObject layout.
        description: one line on what the object is.
        nominal_mass: the mass the object must have (kg), from the paper or a real object; tests check
            the MJCF against it.
        graspable_part: where the hand closes, in the measurement frame.
        internal_joints: joints inside the object (the water of ``water_bottle``), without prefix.
        grasp_symmetries: rigid motions ``(R (3x3 rows), t)`` that map the object onto itself, shape and
            mass; the graspable part's copies under them are graspable too (:meth:`symmetry_transforms`).
            The identity is implied.
    """

    name: str
    xml_file: str
    description: str
    nominal_mass: float
    graspable_part: GraspablePart
    internal_joints: tuple[str, ...] = ()
    grasp_symmetries: tuple[_Symmetry, ...] = ()

    def symmetry_transforms(self) -> np.ndarray:
        """``(S, 4, 4)`` homogeneous transforms, the identity first, then :attr:`grasp_symmetries`."""
        out = [np.eye(4)]
        for R, t in self.grasp_symmetries:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
            out.append(T)
        return np.stack(out)

    @property
    def xml_path(self) -> Path:
        return ASSETS_DIR / self.xml_file

    @property
    def prefix(self) -> str:
        """Name prefix of every element of this object in a scene (robosuite's naming convention)."""
        return f"{self.name}_"

    def _object_element(self) -> ET.Element:
        root = ET.parse(self.xml_path).getroot()
        body = root.find("./worldbody/body/body[@name='object']")
        if body is None:  # a broken asset is a programming error in this package, not user input
            raise RuntimeError(f"{self.xml_path}: no <body name='object'> inside the outer body")
        return body

    def body_xml(self, prefix: str | None = None, pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> str:
        """The object as an MJCF ``<body>`` fragment with a free joint, for raw MuJoCo scenes.

        Args:
            prefix: prepended to every name; default ``"<object>_"``, as robosuite does.
            pos: body position in its parent (m).

        Returns:
            XML text of ``<body name="<prefix>main"><freejoint name="<prefix>free"/>...</body>``.
        """
        prefix = self.prefix if prefix is None else prefix
        body = copy.deepcopy(self._object_element())
        for el in body.iter():
            if "name" in el.attrib:
                el.set("name", prefix + el.get("name"))
        body.set("name", prefix + "main")
        body.set("pos", " ".join(repr(float(v)) for v in pos))
        body.insert(0, ET.Element("freejoint", {"name": prefix + "free"}))
        ET.indent(body, space="  ")
        return ET.tostring(body, encoding="unicode")

    def robosuite_object(self, name: str | None = None) -> Any:
        """The same MJCF as a robosuite ``MujocoXMLObject`` (free joint ``<name>_free``), for robosuite envs.

        Args:
            name: robosuite object name (the naming prefix without ``_``); default the registry name.
        """
        from robosuite.models.objects import MujocoXMLObject  # robosuite is slow to import

        return MujocoXMLObject(
            str(self.xml_path),
            name=self.name if name is None else name,
            joints=[{"type": "free", "name": "free"}],
            obj_type="all",
            # Each geom is both collision and visual already; a duplicate would double its mass.
            duplicate_collision_geoms=False,
        )

    def scene_xml(self, density: float = 1.2, viscosity: float = 1.8e-5, timestep: float = 0.002) -> str:
        """A raw MuJoCo scene with only this object (no floor), air on by default.

        Args:
            density: air density (kg/m^3); 0 turns the fluid model off.
            viscosity: air dynamic viscosity (Pa s).
            timestep: physics timestep (s).
        """
        # RK4: at 2 ms it tracks a 0.2 ms reference to 1e-5 m over 0.5 s, where implicitfast and Euler are
        # off by 0.5-1.5 cm and their positions lag their velocities by half a step; fluid forces stay stable.
        return (
            f'<mujoco model="{self.name}_scene">\n'
            f'  <option timestep="{timestep!r}" density="{density!r}" viscosity="{viscosity!r}"'
            ' integrator="RK4"/>\n'
            f"  <worldbody>\n{self.body_xml()}\n  </worldbody>\n</mujoco>\n"
        )

    @functools.cached_property
    def _rest(self) -> dict[str, np.ndarray | float]:
        model = mujoco.MjModel.from_xml_string(self.scene_xml())
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        root = model.body(self.prefix + "main").id
        bodies = [b for b in range(model.nbody) if b == root or model.body_rootid[b] == root]
        mass = float(sum(model.body_mass[b] for b in bodies))
        com = data.subtree_com[root].copy()
        inertia = np.zeros((3, 3))
        for b in bodies:
            R = data.ximat[b].reshape(3, 3)  # principal axes of body b, in the world (= measurement) frame
            d = data.xipos[b] - com
            inertia += R @ np.diag(model.body_inertia[b]) @ R.T
            inertia += model.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
        return {"mass": mass, "com": com, "inertia": inertia}

    @property
    def mass(self) -> float:
        """Total mass (kg), internal masses included."""
        return float(self._rest["mass"])

    @property
    def com_in_measurement(self) -> torch.Tensor:
        """(3,) centre of mass in the measurement frame (m), float64; internal masses at rest."""
        return torch.as_tensor(self._rest["com"], dtype=torch.float64).clone()

    @property
    def inertia(self) -> torch.Tensor:
        """(3, 3) inertia about the centre of mass, measurement-frame axes (kg m^2), float64."""
        return torch.as_tensor(self._rest["inertia"], dtype=torch.float64).clone()


# Both bottles are caught by the body, around the water, not by the neck: a palm that meets the neck
# takes the impact 0.15-0.2 m from the centre of mass, and the bottle pivots about it and swings past
# the hand (with neck grasps, seed 1000: 1 of 27 water bottles caught, 21 of 37 empty ones).
_BOTTLE_BODY = GraspablePart(
    geoms=("wall",),
    kind="cylinder",
    start=(0.0, 0.0, 0.03),
    end=(0.0, 0.0, 0.17),
    radius=0.04,
    description="the body, 80 mm across, between the base and the shoulder",
)

OBJECTS: dict[str, ObjectSpec] = {
    spec.name: spec
    for spec in (
        ObjectSpec(
            name="hammer",
            xml_file="hammer.xml",
            description="claw hammer, 16 oz steel head on a 0.32 m hickory handle",
            nominal_mass=0.60,
            graspable_part=GraspablePart(
                geoms=("handle",),
                kind="cylinder",
                start=(0.0, 0.0, 0.02),
                end=(0.0, 0.0, 0.14),
                radius=0.0145,
                description="the lower part of the handle (paper, introduction), 29 mm across",
            ),
        ),
        ObjectSpec(
            name="racket",
            xml_file="racket.xml",
            description="tennis racket, 0.685 m, 298 g strung, 100 sq in head",
            nominal_mass=0.298,
            graspable_part=GraspablePart(
                geoms=("handle",),
                kind="cylinder",
                start=(0.0, 0.0, 0.02),
                end=(0.0, 0.0, 0.17),
                radius=0.0165,
                description="the grip, 33 mm across, below the throat",
            ),
        ),
        ObjectSpec(
            name="bottle",
            xml_file="bottle.xml",
            description="empty 1 L PET bottle, 33 g (paper, section III-B)",
            nominal_mass=0.033,
            graspable_part=_BOTTLE_BODY,
        ),
        ObjectSpec(
            name="water_bottle",
            xml_file="water_bottle.xml",
            description="the 33 g bottle with 100 g of water that moves inside (paper, section III-B)",
            nominal_mass=0.133,
            graspable_part=_BOTTLE_BODY,
            internal_joints=("water_x", "water_y", "water_z"),
        ),
        ObjectSpec(
            name="box",
            xml_file="box.xml",
            description="empty cardboard box, 0.20 x 0.15 x 0.08 m, 64 g",
            nominal_mass=0.064,
            graspable_part=GraspablePart(
                geoms=("shell",),
                kind="slab",
                start=(0.2, 0.03, 0.04),
                end=(0.2, 0.12, 0.04),
                radius=0.04,
                description="the 8 cm thickness at the 0.15 m end: palm on the end face, fingers over one "
                "0.20 x 0.15 m face, thumb on the other",
                normals=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
            ),
            # The other 0.15 m end: a half turn about the vertical axis through the centre. (The half
            # turn about the long axis is the fingers-over-the-other-face grasp, already sampled.)
            grasp_symmetries=((((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)), (0.2, 0.15, 0.0)),),
        ),
    )
}


def object_names() -> list[str]:
    """Registry names of all objects, sorted."""
    return sorted(OBJECTS)


def get_object(name: str) -> ObjectSpec:
    """The :class:`ObjectSpec` called ``name``.

    Raises:
        UnknownNameError: ``name`` is not one of :func:`object_names`.
    """
    if name not in OBJECTS:
        raise unknown("object", name, OBJECTS)
    return OBJECTS[name]
