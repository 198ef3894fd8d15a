"""The robosuite catching env: compiles, holds home, base = world, same flight as the throw simulator, contacts."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from torchcatch.exceptions import ConfigError, ShapeError

pytestmark = pytest.mark.slow  # every test builds a robosuite env (about 4 s)


@pytest.fixture(scope="module")
def env():
    import robosuite as suite

    import torchcatch.sim.catching_env  # noqa: F401  (registers CatchingEnv)

    e = suite.make("CatchingEnv", object_name="bottle", seed=0)
    yield e
    e.close()


def _hold_action(env, synergy: float = 0.0) -> np.ndarray:
    from torchcatch.sim.hand import synergy_to_action

    return np.concatenate([env.home_qpos, [float(synergy_to_action(synergy))]])


def test_registered_compiles_and_steps_without_warnings_holding_home(env):
    from torchcatch.sim.robot import HOME_QPOS

    env.reset()
    m = env.sim.model._model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.timestep == pytest.approx(0.002) and env.dt == pytest.approx(0.002)
    assert m.opt.density == pytest.approx(1.2) and m.opt.viscosity == pytest.approx(1.8e-5)
    for _ in range(500):  # 1 s at 500 Hz
        env.step(_hold_action(env))
    assert env.time == pytest.approx(1.0)
    assert env.warnings() == {}
    np.testing.assert_allclose(env.arm_qpos(), HOME_QPOS, atol=1e-4)


def test_robot_base_is_the_world_frame(env):
    from torchcatch.robot import RobotChain
    from torchcatch.sim.robot import HOME_QPOS

    env.reset()
    env.forward()
    m, d = env.sim.model._model, env.sim.data._data
    base = m.body("robot0_base").id
    np.testing.assert_allclose(d.xpos[base], 0.0, atol=1e-12)
    np.testing.assert_allclose(d.xmat[base].reshape(3, 3), np.eye(3), atol=1e-12)
    p, R = env.palm_pose()
    p_c, R_c = RobotChain.from_name().fk(torch.tensor(HOME_QPOS)[None])
    np.testing.assert_allclose(p, p_c[0].numpy(), atol=1e-9)
    np.testing.assert_allclose(R, R_c[0].numpy(), atol=1e-9)


@pytest.mark.parametrize("name", ["bottle", "water_bottle"])
def test_flight_far_from_robot_is_the_throw_simulators(name):
    import robosuite as suite

    from torchcatch.sim.throws import ThrowConfig, sample_throw, simulate_throw

    cfg = ThrowConfig()
    env = suite.make("CatchingEnv", object_name=name, throw=cfg, seed=1)
    init = sample_throw(name, cfg, np.random.default_rng(3))
    env.set_next_throw(init)
    env.reset()
    assert env.throw_init is init
    n = 150  # 0.3 s: the object is still more than a metre from the robot
    poses = []
    for _ in range(n):
        env.step(_hold_action(env))
        poses.append(np.concatenate(env.object_pose()))
    ref = simulate_throw(
        name, init.x0, init.v0, init.w0, q0=init.q0, internal_qpos=init.internal_qpos, max_time=n * 0.002,
        stop_below_z=None,
    )  # fmt: skip
    poses = np.stack(poses)
    assert np.linalg.norm(poses[-1, :3]) > 1.0
    np.testing.assert_allclose(poses[:, :3], ref.pos[1 : n + 1], atol=1e-9)
    np.testing.assert_allclose(poses[:, 3:], ref.quat[1 : n + 1], atol=1e-9)
    env.close()


def test_object_resting_in_the_closed_hand_is_held_and_on_the_floor_is_not(env):
    from torchcatch.sim.hold import nominal_grasp_pose
    from torchcatch.sim.throws import ThrowInit

    env.reset()
    env.forward()
    p_palm, R_palm = env.palm_pose()
    T_op = nominal_grasp_pose(env.spec.name)
    R_wo = R_palm @ T_op[:3, :3].T
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R_wo.reshape(9))
    zero = np.zeros(3)
    grasp = ThrowInit(p_palm - R_wo @ T_op[:3, 3], quat, zero, zero, np.zeros(0))
    for _ in range(150):  # the grasp forms around a still object (as the hold trials), then it is let go
        env.set_object_state(grasp)
        env.step(_hold_action(env, 1.0))
    for _ in range(250):
        env.step(_hold_action(env, 1.0))
    env.forward()
    assert env.contacts().hand and not env.contacts().floor
    assert "finger" in env.hand_parts_touching()  # held by the closed fingers
    assert env._check_success() and env.reward() == 1.0
    assert env.finger_state() > 0.5

    env.reset()
    env.set_object_state(
        ThrowInit(np.array([1.0, 0.5, 0.05]), np.array([1.0, 0, 0, 0]), zero, zero, np.zeros(0))
    )
    for _ in range(150):
        env.step(_hold_action(env))
    env.forward()
    contacts = env.contacts()
    assert contacts.floor and not contacts.hand
    assert env.hand_parts_touching() == ()
    assert not env._check_success() and env.reward() == 0.0


def test_every_colliding_hand_geom_belongs_to_the_part_its_name_says(env):
    from torchcatch.catching.online import FIRST_TOUCHES
    from torchcatch.sim.catching_env import HAND_PARTS

    assert FIRST_TOUCHES == (*HAND_PARTS, "several")  # first_touch names these parts

    m = env.sim.model._model
    parts = {}
    for g in env._hand_geoms:
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue  # visual only: never in a contact
        name = m.geom(int(g)).name.removeprefix("gripper0_right_")
        expected = (
            "thumb" if name.startswith("thumb") else "finger" if name[:2] in ("f1", "f2", "f3") else "palm"
        )
        parts[name] = HAND_PARTS[env._hand_part[g]]
        assert parts[name] == expected, name
    assert parts["palm_collision"] == "palm" and parts["f3_distal_collision"] == "finger"
    assert parts["thumb_distal_collision"] == "thumb" and set(parts.values()) == set(HAND_PARTS)


def test_limit_flags_see_a_joint_at_its_range(env):
    env.reset()
    assert env.limit_flags().joint is False
    m, d = env.sim.model._model, env.sim.data._data
    j = m.joint("robot0_joint_2")
    d.qpos[j.qposadr[0]] = j.range[1]
    assert env.limit_flags().joint is True


def test_bad_arguments_name_what_is_allowed():
    from torchcatch.sim.catching_env import CatchingEnv

    with pytest.raises(ConfigError, match="unknown integrator 'rk5'; valid choices: 'RK4'"):
        CatchingEnv(integrator="rk5")
    with pytest.raises(ConfigError, match="robots='IIWA' only"):
        CatchingEnv(robots="Panda")
    with pytest.raises(ShapeError, match="home_qpos must be 7 finite joint angles"):
        CatchingEnv(home_qpos=[0.0] * 6)


def test_free_flight_is_the_envs_flight_until_the_robot(env):
    from torchcatch.sim.throws import ThrowConfig, sample_throw

    init = sample_throw("bottle", ThrowConfig(), np.random.default_rng(5))
    env.set_next_throw(init)
    env.reset()
    flight = env.free_flight(max_time=1.0)
    assert flight.timestep == pytest.approx(env.dt)
    assert flight.pos[-1, 2] >= 0.0 and len(flight) <= 501  # it stops before the floor
    n = 100
    for k in range(1, n + 1):
        env.step(_hold_action(env))
        p, q = env.object_pose()
        np.testing.assert_allclose(p, flight.pos[k], atol=1e-9)
        np.testing.assert_allclose(q, flight.quat[k], atol=1e-9)


def test_robot_floor_contact_and_saturated_motors(env):
    env.reset()
    env.forward()
    assert env.robot_floor_contact() is False
    flags = env.limit_flags()
    assert flags.torque is False and flags.torque_motors == ()
    d = env.sim.data._data
    d.ctrl[env._arm_actuators[3]] = env._torque_range[3, 1]  # motor 4 at its torque limit
    flags = env.limit_flags()
    assert flags.torque is True and flags.torque_motors == (3,)
    m = env.sim.model._model
    j = m.joint("robot0_joint_2")  # the shoulder bent forward, far past its range: the arm lies on the floor
    d.qpos[j.qposadr[0]] = 2.5
    d.qpos[m.joint("robot0_joint_4").qposadr[0]] = 0.0
    env.forward()
    assert env.robot_floor_contact() is True


def test_servo_lag_is_the_servos_lag_behind_a_ramp_and_the_lead_takes_it_out(env):
    from torchcatch.sim.hand import synergy_to_action
    from torchcatch.sim.robot import servo_lag

    lag = servo_lag()  # the fixture's servo: the default gains
    speed, dt = 0.4, env.dt  # rad/s on joints 1 and 4, from home
    ramp = np.zeros(7)
    ramp[[0, 3]] = speed
    errors = {}
    for lead in (0.0, lag):
        env.reset()
        q0 = env.arm_qpos().copy()
        for k in range(1, 201):  # 0.4 s: the servo's transient (time constant 1 / sqrt(kp) = 32 ms) long gone
            q_des = q0 + ramp * k * dt
            env.step(np.concatenate([q_des + lead * ramp, [float(synergy_to_action(0.0))]]))
        errors[lead] = (q_des - env.arm_qpos())[[0, 3]]
    np.testing.assert_allclose(errors[0.0], speed * lag, rtol=0.1)  # the arm a lag behind
    assert np.abs(errors[lag]).max() < 0.05 * speed * lag  # on the ramp with the lead
    with pytest.raises(ConfigError, match="controller gains must be positive"):
        servo_lag(0.0)
