"""Arm + hand model: standalone MJCF, pytorch-kinematics FK against MuJoCo, control, limits, bad input."""

import math

import mujoco
import numpy as np
import pytest
import torch

from torchcatch.exceptions import ConfigError, DataError, ShapeError, UnknownNameError
from torchcatch.sim.robot import (
    ARM_JOINTS,
    DEFAULT_VELOCITY_LIMITS,
    HOME_QPOS,
    PALM_BODY,
    PALM_SITE,
    JointPositionServo,
    build_scene,
    clip_joint_targets,
    controller_config,
    robot_mjcf,
    robot_model,
)


@pytest.fixture(scope="module")
def mjcf():
    return robot_mjcf()


def _float64_chain(xml, assets, model):
    """pytorch-kinematics chain with its offsets rebuilt in float64 (it stores them in float32)."""
    import pytorch_kinematics as pk
    import pytorch_kinematics.transforms as tf

    chain = pk.build_chain_from_mjcf(xml, assets=assets)

    def rebuild(frame):
        is_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame.name) >= 0
        src = model.body(frame.name) if is_body and frame.joint.name is not None else None
        if src is None and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame.name) >= 0:
            src = model.site(frame.name)  # pytorch-kinematics adds sites as frames with an unnamed joint
        if src is not None:
            frame.link.offset = tf.Transform3d(
                rot=torch.tensor(src.quat, dtype=torch.float64),
                pos=torch.tensor(src.pos, dtype=torch.float64),
                dtype=torch.float64,
            )
        else:
            frame.link.offset = frame.link.offset.to("cpu", dtype=torch.float64)
        if frame.joint.joint_type != "fixed":
            jnt = model.joint(frame.joint.name)
            frame.joint.offset = tf.Transform3d(
                pos=torch.tensor(jnt.pos, dtype=torch.float64), dtype=torch.float64
            )
            axis = torch.tensor(jnt.axis, dtype=torch.float64)
            frame.joint.axis = axis / axis.norm()
        elif frame.joint.offset is not None:
            frame.joint.offset = frame.joint.offset.to("cpu", dtype=torch.float64)
        for child in frame.children:
            rebuild(child)

    rebuild(chain._root)
    return pk.Chain(chain._root, dtype=torch.float64)  # the Chain caches offsets at construction


def test_standalone_mjcf_compiles_with_expected_names(mjcf):
    xml, assets = mjcf
    assert "/" not in "".join(k.split("/", 1)[0] for k in assets)  # short keys, no machine paths
    assert all(not v.startswith(b"version https://git-lfs") for v in assets.values())
    model = mujoco.MjModel.from_xml_string(xml, assets)
    assert [model.joint(i).name for i in range(7)] == list(ARM_JOINTS)
    assert model.body(PALM_BODY).id > 0 and model.site(PALM_SITE).id >= 0
    assert model.nu == 8  # 7 arm torque motors + the hand's synergy


@pytest.mark.slow  # ~2 s: building the pytorch-kinematics chain
def test_pytorch_kinematics_palm_fk_matches_mujoco(mjcf, rng):
    xml, assets = mjcf
    model = mujoco.MjModel.from_xml_string(xml, assets)
    data = mujoco.MjData(model)
    chain = _float64_chain(xml, assets, model)
    names = chain.get_joint_parameter_names()
    assert names[:7] == list(ARM_JOINTS)
    palm = model.body(PALM_BODY).id
    for _ in range(5):
        data.qpos[:] = rng.uniform(model.jnt_range[:, 0], model.jnt_range[:, 1])
        mujoco.mj_forward(model, data)
        theta = torch.tensor([[data.qpos[model.joint(n).qposadr[0]] for n in names]], dtype=torch.float64)
        T = chain.forward_kinematics(theta)[PALM_BODY].get_matrix()[0].numpy()
        assert np.abs(T[:3, 3] - data.xpos[palm]).max() < 1e-8
        assert np.abs(T[:3, :3] - data.xmat[palm].reshape(3, 3)).max() < 1e-8
        # The palm site coincides with the palm body frame.
        np.testing.assert_allclose(data.site_xpos[model.site(PALM_SITE).id], data.xpos[palm], atol=1e-12)


def test_standalone_model_equals_scene_kinematics(mjcf, rng):
    xml, assets = mjcf
    model = mujoco.MjModel.from_xml_string(xml, assets)
    data = mujoco.MjData(model)
    scene = build_scene()
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, size=7)
        data.qpos[:7] = q
        mujoco.mj_forward(model, data)
        scene.set_arm_qpos(q)
        np.testing.assert_allclose(scene.palm_pose()[0], data.site_xpos[model.site(PALM_SITE).id], atol=1e-12)


def test_scene_floor_and_base():
    scene = build_scene()
    m, d = scene.model, scene.data
    floor = m.geom("floor")
    assert m.geom_type[floor.id] == mujoco.mjtGeom.mjGEOM_PLANE and d.geom_xpos[floor.id][2] == 0.0
    np.testing.assert_allclose(d.xpos[m.body("robot0_base").id], 0.0)
    p, R = scene.palm_pose()
    # home: palm up in the air on the thrower's side (objects come from x < 0), its normal facing them
    assert 0.6 < p[2] < 1.0 and p[0] < -0.4 and R[0, 0] < -0.9 and R[2, 2] > 0.9
    np.testing.assert_allclose(d.qpos[scene.arm_qpos], HOME_QPOS)
    moved = build_scene(base_pos=(0.1, 0.2, 0.3), base_quat=(0.0, 0.0, 0.0, 1.0))
    np.testing.assert_allclose(moved.data.xpos[moved.model.body("robot0_base").id], [0.1, 0.2, 0.3])
    p2, R2 = moved.palm_pose()
    np.testing.assert_allclose(p2, [0.1 - p[0], 0.2 - p[1], 0.3 + p[2]], atol=1e-9)


def test_clip_joint_targets_enforces_velocity_limits(rng):
    dt = 1.0 / 500
    q_cur = rng.uniform(-1, 1, size=(100, 7))
    q_tgt = q_cur + rng.uniform(-0.05, 0.05, size=(100, 7))
    out = clip_joint_targets(q_tgt, q_cur, dt)
    step = np.abs(out - q_cur)
    assert np.all(step <= DEFAULT_VELOCITY_LIMITS * dt + 1e-15)
    small = np.abs(q_tgt - q_cur) <= DEFAULT_VELOCITY_LIMITS * dt
    np.testing.assert_array_equal(out[small], q_tgt[small])  # within the limit: untouched
    np.testing.assert_allclose(np.sign(out - q_cur)[~small], np.sign(q_tgt - q_cur)[~small])
    assert DEFAULT_VELOCITY_LIMITS[0] == pytest.approx(math.radians(112.5))
    assert DEFAULT_VELOCITY_LIMITS[6] == pytest.approx(math.radians(180.0))
    custom = clip_joint_targets(np.ones(7), np.zeros(7), 0.1, vel_limits=np.arange(1, 8))
    np.testing.assert_allclose(custom, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])


def test_clip_joint_targets_bad_input():
    with pytest.raises(ShapeError, match=r"q_target must have shape \(\.\.\., 7\)"):
        clip_joint_targets(np.zeros(6), np.zeros(7), 0.002)
    with pytest.raises(DataError, match="dt must be a positive"):
        clip_joint_targets(np.zeros(7), np.zeros(7), 0.0)
    with pytest.raises(DataError, match="vel_limits must be positive"):
        clip_joint_targets(np.zeros(7), np.zeros(7), 0.002, vel_limits=-np.ones(7))
    with pytest.raises(DataError, match="q_current must be finite"):
        clip_joint_targets(np.zeros(7), np.full(7, np.nan), 0.002)


def test_joint_position_servo_tracks_velocity_limited_targets():
    scene = build_scene()
    servo = JointPositionServo(scene)
    target = HOME_QPOS + np.array([0.3, -0.2, 0.3, 0.2, -0.3, 0.3, 0.5])
    m, d = scene.model, scene.data
    prev = servo.q_cmd.copy()
    for _ in range(500):  # 1 s
        cmd = servo.command(target)
        assert np.all(np.abs(cmd - prev) <= DEFAULT_VELOCITY_LIMITS * m.opt.timestep + 1e-12)
        prev = cmd
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(d.qpos[scene.arm_qpos], target, atol=2e-3)
    assert scene.warnings() == {}


def test_controller_config_layout():
    cfg = controller_config()
    arm = cfg["body_parts"]["right"]
    assert cfg["type"] == "BASIC" and arm["type"] == "JOINT_POSITION" and arm["input_type"] == "absolute"
    assert arm["gripper"] == {"type": "GRIP"}
    with pytest.raises(ConfigError, match="gains must be positive"):
        controller_config(kp=-1.0)


@pytest.mark.slow
def test_robosuite_env_joint_position_absolute_at_500_hz():
    import robosuite as suite

    import torchcatch.sim.hand  # noqa: F401  (registers the gripper)

    env = suite.make(
        "Lift",
        robots="IIWA",
        gripper_types="TorchcatchHand",
        controller_configs=controller_config(),
        control_freq=500,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        ignore_done=True,
    )
    env.reset()
    robot = env.robots[0]
    q0 = np.array(env.sim.data.qpos[robot._ref_joint_pos_indexes])
    target = q0 + np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.1, 0.2])
    for _ in range(500):
        env.step(np.concatenate([target, [1.0]]))
    np.testing.assert_allclose(env.sim.data.qpos[robot._ref_joint_pos_indexes], target, atol=2e-3)
    tendon = env.sim.model._model.tendon("gripper0_right_synergy").id
    assert env.sim.data._data.ten_length[tendon] / 0.14434 > 0.97
    env.close()


def test_unknown_robot_and_bad_scene_input():
    with pytest.raises(UnknownNameError, match="unknown robot 'ur5'; known: iiwa"):
        robot_model("ur5")
    with pytest.raises(UnknownNameError, match="unknown robot 'ur5'; known: iiwa"):
        robot_mjcf(robot="ur5")
    with pytest.raises(UnknownNameError, match="unknown hand 'barrett'; known: torchcatch_hand"):
        robot_mjcf(hand="barrett")
    with pytest.raises(ConfigError, match=r"bodies\[0\] is not valid XML"):
        build_scene(bodies=["<body"])
    with pytest.raises(ConfigError, match=r"bodies\[0\] must be a <body> element, got <geom>"):
        build_scene(bodies=['<geom type="sphere" size="0.1"/>'])
    with pytest.raises(ShapeError, match=r"base_pos must have shape \(3,\)"):
        build_scene(base_pos=(0.0, 0.0))
    with pytest.raises(ShapeError, match=r"arm configuration q must have shape \(7,\)"):
        build_scene(arm_qpos=np.zeros(6))
    with pytest.raises(ConfigError, match="needs a scene with a robot arm"):
        JointPositionServo(build_scene(robot=None))
