"""Hold trials: a closed hand keeps a handle-sized cylinder under gravity and shaking."""

import numpy as np
import pytest

from torchcatch.exceptions import ConfigError, DataError, ShapeError, UnknownNameError
from torchcatch.sim.hold import grasp_pose_to_matrix, hold_trial, hold_trial_body, power_grasp_pose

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
@pytest.mark.parametrize(
    "name, along", [("hammer", 0.5), ("racket", 0.5), ("bottle", 0.7), ("water_bottle", 0.7)]
)
def test_shipped_objects_held(name, along):
    from torchcatch.sim.objects import get_object

    T = power_grasp_pose(get_object(name).graspable_part, along=along)
    assert hold_trial(name, T, seed=0)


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
    with pytest.raises(ConfigError, match="kind 'sphere' is not supported"):
        power_grasp_pose(type("P", (), {"kind": "sphere"})())
