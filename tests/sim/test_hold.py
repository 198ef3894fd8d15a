"""Hold trials: a closed hand keeps a handle-sized cylinder under gravity and shaking."""

import numpy as np
import pytest

from torchcatch.exceptions import ConfigError, DataError, ShapeError, UnknownNameError
from torchcatch.sim.hold import (
    HoldRig,
    grasp_pose_to_matrix,
    hold_success_rate,
    hold_trial,
    hold_trial_body,
    nominal_grasp_pose,
    power_grasp_pose,
)
from torchcatch.sim.objects import GraspablePart, get_object, object_names

# 3 cm diameter, 10 cm long, 150 g: a handle.
CYLINDER = """<body name="cyl"><freejoint name="cyl_free"/>
  <geom name="cyl_geom" type="cylinder" size="0.015 0.05" mass="0.15"/></body>"""


class _Part:
    kind = "cylinder"
    start = (0.0, 0.0, -0.04)
    end = (0.0, 0.0, 0.04)
    radius = 0.015
    normals = ()


def test_power_grasp_pose_geometry():
    T = power_grasp_pose(_Part(), along=0.5, gap=0.001, palm_offset=0.02)
    R, p = T[:3, :3], T[:3, 3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 1], [0.0, 0.0, 1.0])  # axis across the palm
    # The axis point seen from the palm: 1 mm + radius out along the normal, 2 cm towards the fingers.
    np.testing.assert_allclose(R.T @ (np.zeros(3) - p), [0.016, 0.0, 0.02], atol=1e-12)
    with pytest.raises(ConfigError, match=r"'along' must lie in \[0, 1\]"):
        power_grasp_pose(_Part(), along=1.5)


def test_grasp_pose_vector_and_matrix_agree(rng):
    T = power_grasp_pose(_Part(), around=0.7)
    eta = np.concatenate([T[:3, 3], T[:3, 0], T[:3, 1]])
    np.testing.assert_allclose(grasp_pose_to_matrix(eta), T, atol=1e-12)
    np.testing.assert_allclose(grasp_pose_to_matrix(T), T, atol=1e-12)
    noisy = eta + np.concatenate([np.zeros(3), 1e-3 * rng.standard_normal(6)])
    R = grasp_pose_to_matrix(noisy)[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    with pytest.raises(ShapeError, match=r"\(9,\) pose vector or a \(4, 4\) matrix"):
        grasp_pose_to_matrix(np.zeros(7))
    with pytest.raises(DataError, match="degenerate"):
        grasp_pose_to_matrix(np.zeros(9))


def test_cylinder_held_under_gravity_and_shaking_short():
    T = power_grasp_pose(_Part())
    result = hold_trial_body(CYLINDER, "cyl", T, seed=0, duration=0.4)
    assert result.held and result.in_contact and not result.touched_floor
    assert result.slip < 0.01
    assert result.palm_travel > 0.05  # the arm did move
    assert 0.7 < result.finger_state < 0.95  # closed on the cylinder, not on air
    assert result.warnings == {}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_cylinder_held_for_two_seconds_at_one_rad_per_s(seed):
    result = hold_trial_body(CYLINDER, "cyl", power_grasp_pose(_Part(), around=seed), seed=seed)
    assert result.held, result
    assert result.slip < 0.01
    assert result.palm_travel > 0.5


def test_object_outside_the_hand_is_not_held():
    T = power_grasp_pose(_Part(), gap=0.15)  # 15 cm in front of the palm: the fingers close on air
    result = hold_trial_body(CYLINDER, "cyl", T, seed=0, duration=0.4)
    assert not result.held
    assert result.finger_state > 0.97


@pytest.mark.slow
@pytest.mark.parametrize("name", object_names())
def test_shipped_objects_held_in_their_nominal_grasp(name):
    assert hold_trial(name, nominal_grasp_pose(name), seed=0)


@pytest.mark.parametrize("name", object_names())
def test_nominal_grasps_start_clear_of_the_hand(name):
    assert HoldRig.for_object(name).place(nominal_grasp_pose(name)) <= 1e-3


def test_low_bottle_neck_grasp_starts_inside_the_shoulder_and_is_not_simulated():
    rig = HoldRig.for_object("bottle")
    neck = GraspablePart(("neck",), "cylinder", (0.0, 0.0, 0.23), (0.0, 0.0, 0.28), 0.0135, "the neck")
    T = power_grasp_pose(neck, along=0.3)
    assert rig.place(T) > 0.01  # the 9 cm palm plate overlaps the 8 cm shoulder by centimetres
    result = rig.trial(T, seed=0, duration=0.1, max_start_penetration=1e-3)
    assert not result.held and not result.simulated and result.slip == float("inf")


def test_rig_reuse_gives_the_fresh_scene_result():
    T = power_grasp_pose(_Part(), around=0.4, roll=0.2)
    fresh = hold_trial_body(CYLINDER, "cyl", T, seed=4, duration=0.1)
    rig = HoldRig(CYLINDER, "cyl")
    rig.trial(power_grasp_pose(_Part(), gap=0.15), seed=1, duration=0.1)  # a different trial first
    again = rig.trial(T, seed=4, duration=0.1)
    assert again == fresh


def test_slab_grasp_geometry():
    part = get_object("box").graspable_part
    T = power_grasp_pose(part, along=0.5, gap=0.015, palm_offset=0.005)
    R, p = T[:3, :3], T[:3, 3]
    np.testing.assert_allclose(R[:, 0], [-1.0, 0.0, 0.0], atol=1e-12)  # palm against the +x end face
    np.testing.assert_allclose(R[:, 1], [0.0, 1.0, 0.0], atol=1e-12)  # the face midline across the palm
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-12)  # fingers across the thickness
    np.testing.assert_allclose(p, [0.2 + 0.015, 0.075, 0.04 + 0.005], atol=1e-12)
    flipped = power_grasp_pose(part, along=0.5, gap=0.015, palm_offset=0.005, flip=True)
    np.testing.assert_allclose(flipped[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)  # fingers the other way
    # roll and tilt turn the hand about the grasp centre: it stays at palm coordinates (gap, 0, offset).
    T2 = power_grasp_pose(part, along=0.5, gap=0.015, palm_offset=0.005, roll=0.3, tilt=-0.1)
    centre = np.array([0.2, 0.075, 0.04])
    np.testing.assert_allclose(T2[:3, :3].T @ (centre - T2[:3, 3]), [0.015, 0.0, 0.005], atol=1e-12)


def test_hold_trial_bad_input():
    T = power_grasp_pose(_Part())
    with pytest.raises(ConfigError, match="'duration' must be positive"):
        hold_trial_body(CYLINDER, "cyl", T, seed=0, duration=-1.0)
    with pytest.raises(ConfigError, match="body 'nope' is not in body_xml"):
        hold_trial_body(CYLINDER, "nope", T, seed=0, duration=0.1)
    with pytest.raises(ConfigError, match="needs a free joint"):
        hold_trial_body(
            '<body name="b"><geom type="sphere" size="0.01"/></body>', "b", T, seed=0, duration=0.1
        )
    with pytest.raises(UnknownNameError, match="unknown object 'botle'; known: bottle, box"):
        hold_trial("botle", T, seed=0)
    with pytest.raises(
        ConfigError, match="kind 'sphere' is not supported; valid kinds: 'cylinder', 'edge', 'slab'"
    ):
        power_grasp_pose(type("P", (), {"kind": "sphere"})())
    with pytest.raises(ConfigError, match="'n_trials' must be a positive integer"):
        hold_success_rate("hammer", n_trials=0)
    with pytest.raises(ConfigError, match="'max_start_penetration' must be >= 0"):
        HoldRig(CYLINDER, "cyl").trial(T, seed=0, duration=0.1, max_start_penetration=-1.0)
