"""The torchcatch hand: compiles, closes in 50-100 ms, maps the synergy, stops fast objects, bad names."""

import mujoco
import numpy as np
import pytest
import torch

from torchcatch.exceptions import DataError, ShapeError, UnknownNameError
from torchcatch.sim.hand import (
    L_CLOSED,
    TorchcatchHand,
    action_to_synergy,
    finger_state,
    hand_class,
    palm_normal,
    set_synergy,
    synergy_to_action,
)
from torchcatch.sim.robot import build_scene

CAPSULE = """<body name="ball" pos="0 0 0"><freejoint name="ball_free"/>
  <geom name="ball_geom" type="capsule" size="0.015 0.02" mass="0.1"/></body>"""


def _hand_scene(bodies=(), gravity=True):
    # Hand alone on a fixed mount 1 m above the floor: flange axis up, so the fingers point up.
    scene = build_scene(robot=None, bodies=bodies, base_pos=(0.0, 0.0, 1.0))
    if not gravity:
        scene.model.opt.gravity[:] = 0.0
    return scene


def _normalized_joints(scene):
    m, d = scene.model, scene.data
    ids = [m.jnt_qposadr.tolist().index(a) for a in scene.hand_qpos]
    return d.qpos[scene.hand_qpos] / m.jnt_range[ids, 1]


@pytest.mark.parametrize("robot", [None, "iiwa"])
@pytest.mark.parametrize("synergy", [0.0, 1.0])
def test_scene_steps_one_second_without_warnings(robot, synergy):
    scene = build_scene(robot=robot, base_pos=(0.0, 0.0, 1.0) if robot is None else (0.0, 0.0, 0.0))
    set_synergy(scene.model, scene.data, synergy)
    for _ in range(int(round(1.0 / scene.model.opt.timestep))):
        mujoco.mj_step(scene.model, scene.data)
    assert scene.warnings() == {}
    assert np.all(np.isfinite(scene.data.qpos))


def test_fingers_close_fully_within_50_to_100_ms():
    scene = _hand_scene()
    m, d = scene.model, scene.data
    set_synergy(m, d, 1.0)
    t_closed = None
    for k in range(1, 101):
        mujoco.mj_step(m, d)
        if t_closed is None and np.all(_normalized_joints(scene) >= 0.95):
            t_closed = k * m.opt.timestep
    assert t_closed is not None, "fingers did not reach 95% of their range in 200 ms"
    assert 0.05 <= t_closed <= 0.10, f"closed in {t_closed * 1e3:.0f} ms"


@pytest.mark.parametrize("target", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_synergy_input_sets_finger_state(target):
    scene = _hand_scene()
    m, d = scene.model, scene.data
    set_synergy(m, d, target)
    for _ in range(250):  # 0.5 s: settled
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    s = finger_state(m, d)
    u = _normalized_joints(scene)
    # kp = 3e4 N/m against the 30 N synergy spring: the state falls short of the command by <1%, and
    # gravity on the phalanges (fingers up, thumb pointing down) bends joints by up to ~8% of their range.
    assert s == pytest.approx(target, abs=0.015)
    assert np.all(np.abs(u - target) < 0.1), u
    if target == 0.0:
        assert np.all(np.abs(d.qpos[scene.hand_qpos]) < 0.02)


def test_synergy_is_monotonic():
    states = []
    for target in np.linspace(0.0, 1.0, 6):
        scene = _hand_scene()
        set_synergy(scene.model, scene.data, float(target))
        for _ in range(150):
            mujoco.mj_step(scene.model, scene.data)
        states.append(finger_state(scene.model, scene.data))
    assert np.all(np.diff(states) > 0.1)


def test_fingers_curl_towards_the_palm_normal():
    scene = _hand_scene(gravity=False)
    m, d = scene.model, scene.data
    p, R = scene.palm_pose()
    np.testing.assert_allclose(d.xpos[scene.palm_body], p, atol=1e-12)  # site and body frames coincide
    np.testing.assert_allclose(d.xmat[scene.palm_body].reshape(3, 3), R, atol=1e-12)
    set_synergy(m, d, 1.0)
    for _ in range(100):
        mujoco.mj_step(m, d)
    for body in ("f1_distal", "f2_distal", "f3_distal", "thumb_distal"):
        tip = R.T @ (d.xpos[m.body("gripper0_right_" + body).id] - p)
        assert tip[0] > 0.02, f"{body} closed to x = {tip[0]:.3f} m in the palm frame"
    normal = palm_normal(torch.as_tensor(R)).numpy()
    assert np.allclose(normal, R[:, 0])


@pytest.mark.parametrize("speed", [5.0, 7.0])
@pytest.mark.parametrize(
    "target",
    [
        (0.0, 0.0, 0.0),  # palm centre
        (0.0, 0.03, -0.03),  # palm, off centre
        (0.0, 0.0, 0.08),  # middle finger, proximal-middle joint region (open hand)
    ],
)
def test_fast_object_does_not_tunnel_through_the_open_hand(speed, target):
    scene = _hand_scene(bodies=[CAPSULE], gravity=False)
    m, d = scene.model, scene.data
    p, R = scene.palm_pose()
    start = p + R @ (np.array(target) + [0.05, 0.0, 0.0])
    j = m.joint("ball_free")
    adr, dof = j.qposadr[0], j.dofadr[0]
    d.qpos[adr : adr + 3] = start
    # Capsule axis along the palm's y axis (lying across a finger, the worst case for a thin finger).
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([R[:, 2], R[:, 0], R[:, 1]], axis=1).ravel())
    d.qpos[adr + 3 : adr + 7] = quat
    d.qvel[dof : dof + 3] = -speed * R[:, 0]  # straight at the palm, along -normal
    min_x = np.inf
    for _ in range(50):  # 0.1 s
        mujoco.mj_step(m, d)
        min_x = min(min_x, float(R[:, 0] @ (d.qpos[adr : adr + 3] - p)))
    final_vx = float(R[:, 0] @ d.qvel[dof : dof + 3])
    # The surface the capsule hits is at x = 0 (palm) or x = +0.01 (finger); its centre must stay in front
    # of the hit geom's mid-plane (x = -0.015 palm, 0 finger) and it must bounce or stop, not fly on.
    mid_plane = -0.015 if target[2] < 0.05 else 0.0
    assert min_x > mid_plane, f"capsule centre reached x = {min_x:.4f} m in the palm frame"
    assert final_vx > -0.5
    assert scene.warnings() == {}


def test_robosuite_gripper_model():
    from robosuite.models.grippers import GRIPPER_MAPPING, gripper_factory

    assert GRIPPER_MAPPING["TorchcatchHand"] is TorchcatchHand
    hand = gripper_factory("TorchcatchHand", idn="0_right")
    assert hand.dof == 1
    assert hand.actuators == ["gripper0_right_synergy"]
    assert len(hand.joints) == 11
    assert hand.format_action(np.array([2.0])).tolist() == [1.0]
    with pytest.raises(ShapeError, match=r"shape \(1,\)"):
        hand.format_action(np.zeros(2))
    model = hand.get_model()
    assert model.actuator_ctrlrange[0].tolist() == pytest.approx([0.0, L_CLOSED])


def test_synergy_action_mapping():
    s = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(synergy_to_action(s), 2 * s - 1)
    np.testing.assert_allclose(action_to_synergy(synergy_to_action(s)), s)
    assert synergy_to_action(0.0) == -1.0 and synergy_to_action(1.0) == 1.0
    with pytest.raises(DataError, match=r"must lie in \[0, 1\]"):
        synergy_to_action(1.5)
    scene = _hand_scene()
    with pytest.raises(DataError, match="finger state"):
        set_synergy(scene.model, scene.data, -0.1)
    with pytest.raises(UnknownNameError, match="unknown hand prefix 'gripper7_'; known: gripper0_right_"):
        finger_state(scene.model, scene.data, prefix="gripper7_")


def test_unknown_hand_name():
    with pytest.raises(UnknownNameError, match="unknown hand 'allegro'; known: torchcatch_hand"):
        hand_class("allegro")
    with pytest.raises(UnknownNameError, match="unknown hand 'allegro'"):
        build_scene(robot=None, hand="allegro")
    with pytest.raises(ShapeError, match=r"\(\.\.\., 3, 3\)"):
        palm_normal(torch.zeros(3, 4))
