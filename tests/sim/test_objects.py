"""The five objects: scenes compile and step cleanly, masses and inertias are physical, frames as documented."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
import torch

from torchcatch.exceptions import UnknownNameError
from torchcatch.sim.objects import OBJECTS, get_object, object_names

NAMES = object_names()


def _model(name: str, **kw: float) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(get_object(name).scene_xml(**kw))


def test_registry_has_the_five_objects() -> None:
    assert NAMES == ["bottle", "box", "hammer", "racket", "water_bottle"]


def test_unknown_object_names_the_known_ones() -> None:
    with pytest.raises(
        UnknownNameError, match="unknown object 'botle'; known: bottle, box, hammer, racket, water_bottle"
    ):
        get_object("botle")


@pytest.mark.parametrize("name", NAMES)
def test_scene_compiles_and_steps_one_second_without_warnings(name: str) -> None:
    model = _model(name)
    data = mujoco.MjData(model)
    spec = get_object(name)
    jnt = model.joint(spec.prefix + "free")
    data.qpos[jnt.qposadr[0] + 2] = 5.0
    data.qvel[jnt.dofadr[0] : jnt.dofadr[0] + 6] = [5.0, 0.0, 3.0, 8.0, -6.0, 10.0]  # a throw, spinning
    for _ in range(round(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()


@pytest.mark.parametrize("name", NAMES)
def test_mass_is_the_specified_one(name: str) -> None:
    spec = get_object(name)
    assert spec.mass == pytest.approx(spec.nominal_mass, abs=1e-9)


def test_paper_masses_of_the_bottles() -> None:
    # Paper, section III-B: the empty bottle weighs 33 g; 100 g of water is poured in.
    assert get_object("bottle").mass == pytest.approx(0.033)
    assert get_object("water_bottle").mass == pytest.approx(0.033 + 0.100)


@pytest.mark.parametrize("name", NAMES)
def test_inertia_is_physical(name: str) -> None:
    inertia = get_object(name).inertia
    assert torch.allclose(inertia, inertia.T)
    moments = torch.linalg.eigvalsh(inertia)
    assert (moments > 0).all()
    a, b, c = moments.tolist()
    assert c <= a + b + 1e-12  # triangle inequality of principal moments


def _lamina(m: float, half: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Inertia (3, 3) about the origin of a uniform rectangular lamina (one half-size is 0) centred at ``centre``."""
    h2 = half**2
    local = m / 3 * np.diag([h2[1] + h2[2], h2[0] + h2[2], h2[0] + h2[1]])
    return local + m * (centre @ centre * np.eye(3) - np.outer(centre, centre))


def test_box_inertia_is_a_thin_cardboard_shell() -> None:
    # Six faces with mass in proportion to area, about the box centre: a hollow box, not a solid one.
    half, m = np.array([0.10, 0.075, 0.04]), 0.064
    area = 8 * (half[1] * half[2] + half[0] * half[2] + half[0] * half[1])
    inertia = np.zeros((3, 3))
    for axis in range(3):
        face = half.copy()
        face[axis] = 0.0
        mf = m * 4 * np.prod(face[face > 0]) / area
        for sign in (-1.0, 1.0):
            centre = np.zeros(3)
            centre[axis] = sign * half[axis]
            inertia += _lamina(mf, face, centre)
    assert np.allclose(get_object("box").inertia.numpy(), inertia, rtol=1e-9, atol=1e-12)
    solid = (
        m
        / 3
        * np.array([half[1] ** 2 + half[2] ** 2, half[0] ** 2 + half[2] ** 2, half[0] ** 2 + half[1] ** 2])
    )
    # A hollow box's moments exceed a solid one's: by 1.47-1.66x for these 20 x 15 x 8 cm proportions.
    assert (np.diag(inertia) > 1.4 * solid).all()


def test_racket_balance_and_swingweight_are_those_of_a_real_racket() -> None:
    spec = get_object("racket")
    com = spec.com_in_measurement.numpy()
    assert 0.31 <= com[2] <= 0.36  # balance point of adult rackets, from the butt
    # Swingweight: inertia about the swing axis (y, across the head, the face moving along its normal x)
    # through a point 10 cm from the butt.
    swing = spec.inertia[1, 1].item() + spec.mass * (com[2] - 0.10) ** 2
    assert 0.028 <= swing <= 0.036  # 280-360 kg cm^2


def test_hammer_centre_of_mass_is_near_the_head() -> None:
    com = get_object("hammer").com_in_measurement.numpy()
    assert 0.25 <= com[2] <= 0.32  # head at 0.31-0.34 m up the handle


@pytest.mark.parametrize("name", NAMES)
def test_measurement_frame_is_the_body_frame_and_not_at_the_com(name: str) -> None:
    spec = get_object(name)
    model = _model(name)
    site = model.site(spec.prefix + "measurement")
    assert site.bodyid[0] == model.body(spec.prefix + "main").id
    assert np.allclose(site.pos, 0.0) and np.allclose(site.quat, [1, 0, 0, 0])
    assert spec.com_in_measurement.norm().item() > 0.1  # paper footnote 1: grasp points away from the COM


@pytest.mark.parametrize("name", NAMES)
def test_graspable_part_lies_on_its_geoms(name: str) -> None:
    spec = get_object(name)
    part = spec.graspable_part
    model = _model(name)
    geoms = [model.geom(spec.prefix + g) for g in part.geoms]
    pts = np.linspace(part.start, part.end, 5)
    if part.kind == "cylinder":
        (geom,) = geoms
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER
        assert geom.size[0] == pytest.approx(part.radius)
        axis = part.axis.numpy()
        # The segment runs along the cylinder's axis and inside its length.
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, geom.quat)
        assert abs(abs(R.reshape(3, 3)[:, 2] @ axis) - 1.0) < 1e-9
        rel = pts - geom.pos
        assert np.allclose(np.cross(rel, axis), 0.0, atol=1e-12)
        assert (np.abs(rel @ axis) <= geom.size[1] + 1e-12).all()
    elif part.kind == "slab":
        (geom,) = geoms
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_BOX
        face, thickness = (np.array(n) for n in part.normals)
        rel = pts - geom.pos
        # The segment is the midline of the end face; the radius is half the box's thickness.
        assert np.allclose(rel @ face, geom.size @ np.abs(face), atol=1e-12)
        assert np.allclose(rel @ thickness, 0.0, atol=1e-12)
        assert part.radius == pytest.approx(geom.size @ np.abs(thickness))
        assert (np.abs(rel) <= geom.size + 1e-12).all()
    else:
        (geom,) = geoms
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_BOX
        rel = np.abs(pts - geom.pos)
        on_face = np.isclose(rel, geom.size, atol=1e-12)
        assert (on_face.sum(axis=1) >= 2).all()  # on two faces at once: an edge
        for n in part.normals:
            assert np.allclose((pts - geom.pos) @ np.array(n), geom.size @ np.abs(n))


def test_water_bottle_has_the_bottle_geoms() -> None:
    def geoms(name: str) -> dict[str, dict[str, str]]:
        root = ET.parse(get_object(name).xml_path).getroot()
        body = root.find("./worldbody/body/body[@name='object']")
        return {g.get("name"): dict(g.attrib) for g in body.findall("geom")}

    assert geoms("water_bottle") == geoms("bottle")


def test_water_is_a_movable_internal_mass() -> None:
    spec = get_object("water_bottle")
    model = _model("water_bottle")
    water = model.body(spec.prefix + "water")
    assert water.mass[0] == pytest.approx(0.100)
    for j in spec.internal_joints:
        jnt = model.joint(spec.prefix + j)
        assert jnt.type[0] == mujoco.mjtJoint.mjJNT_SLIDE and jnt.limited[0] and jnt.range[1] > jnt.range[0]
        assert model.dof_damping[jnt.dofadr[0]] > 0
    assert model.geom(spec.prefix + "water").contype[0] == 0  # inside the bottle: no contacts


@pytest.mark.parametrize("name", NAMES)
def test_body_xml_names_follow_robosuite(name: str) -> None:
    spec = get_object(name)
    model = _model(name)
    assert model.body(f"{name}_main").id > 0
    assert model.joint(f"{name}_free").type[0] == mujoco.mjtJoint.mjJNT_FREE
    for g in spec.graspable_part.geoms:
        model.geom(f"{name}_{g}")
    assert OBJECTS[name] is spec


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_robosuite_object_is_the_same_model(name: str) -> None:
    from robosuite.models import MujocoWorldBase

    spec = get_object(name)
    obj = spec.robosuite_object()
    world = MujocoWorldBase()
    world.merge_assets(obj)
    world.worldbody.append(obj.get_obj())
    rs = world.get_model(mode="mujoco")
    raw = _model(name)
    rs_main, raw_main = rs.body(f"{name}_main").id, raw.body(f"{name}_main").id
    assert rs.body_subtreemass[rs_main] == pytest.approx(raw.body_subtreemass[raw_main])
    assert np.allclose(rs.body_inertia[rs_main], raw.body_inertia[raw_main])
    assert rs.joint(f"{name}_free").type[0] == mujoco.mjtJoint.mjJNT_FREE
    raw_geoms = {raw.geom(i).name for i in range(raw.ngeom)}
    rs_geoms = {rs.geom(i).name for i in range(rs.ngeom)}
    assert raw_geoms <= rs_geoms
    assert rs.site(f"{name}_measurement").bodyid[0] == rs_main


@pytest.mark.parametrize("name", object_names())
def test_grasp_symmetries_map_the_object_onto_itself(name: str) -> None:
    # A grasp copied by a symmetry must hold the same body: the same centre of mass and inertia.
    spec = get_object(name)
    T = spec.symmetry_transforms()
    np.testing.assert_array_equal(T[0], np.eye(4))
    com, inertia = spec.com_in_measurement.numpy(), spec.inertia.numpy()
    for Tk in T[1:]:
        R, t = Tk[:3, :3], Tk[:3, 3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R @ com + t, com, atol=1e-6)
        np.testing.assert_allclose(R @ inertia @ R.T, inertia, atol=1e-9)
    assert (len(T) > 1) == (name == "box")
