"""The online catching loop: mocap model, frozen GMR, the Catcher's stages and the outcome classes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchcatch.catching.online import (
    CatcherConfig,
    ClassifyConfig,
    FrozenGMR,
    Mocap,
    MotionConfig,
    _quat_matrices,
    classify,
    contact_direction,
    first_touch,
    plannable_slices,
)
from torchcatch.data.recording import RecordingConfig
from torchcatch.ds import TimingController
from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.geometry import quat_to_matrix
from torchcatch.robot import IIWA_HOME

Q_ID = np.array([1.0, 0.0, 0.0, 0.0])


# ---------------------------------------------------------------------- slices
def test_plannable_slices_end_at_the_floor_and_keep_range_and_height():
    cfg = CatcherConfig(floor_z=0.05, max_slice_distance=1.5, min_catch_height=0.25)
    pos = torch.tensor(
        [
            [-2.0, 0.0, 1.0],  # too far
            [-1.0, 0.0, 1.0],  # in
            [-1.0, 0.0, 0.2],  # too low to catch at, flight goes on
            [-0.5, 0.0, 0.6],  # in
            [-0.4, 0.0, 0.04],  # the floor: the flight ends here
            [-0.3, 0.0, 0.6],  # after the end (a bounce): never planned on
        ],
        dtype=torch.float64,
    )
    assert plannable_slices(pos, cfg).tolist() == [False, True, False, True, False, False]
    assert plannable_slices(pos[:2], CatcherConfig(min_catch_height=None)).tolist() == [False, True]


@pytest.mark.parametrize("step", [0.015, 0.005, 0.0, float("nan")])
def test_forecast_step_must_be_a_whole_multiple_of_the_slice_spacing(step):
    assert CatcherConfig(forecast_dt=0.01, forecast_step=0.03).forecast_step == 0.03
    with pytest.raises(ConfigError, match=r"key 'forecast_step': expected null or a whole multiple"):
        CatcherConfig(forecast_dt=0.01, forecast_step=step)


def test_forecast_kernel_dtype_is_float32_or_float64():
    assert CatcherConfig().forecast_kernel_dtype == "float32"
    assert CatcherConfig(forecast_kernel_dtype="float64").forecast_kernel_dtype == "float64"
    with pytest.raises(
        ConfigError, match="key 'forecast_kernel_dtype': unknown choice 'half'; valid choices"
    ):
        CatcherConfig(forecast_kernel_dtype="half")


def test_numpy_quaternion_matrices_equal_quat_to_matrix():
    q = torch.randn(50, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2.0
    torch.testing.assert_close(
        torch.from_numpy(_quat_matrices(q.numpy())), quat_to_matrix(q), rtol=0, atol=1e-14
    )


def test_numpy_point_velocity_is_v_plus_the_geometry_modules_omega_cross_r():
    from torchcatch.catching.online import point_velocity
    from torchcatch.geometry import quat_rate_to_angular_velocity

    gen = torch.Generator().manual_seed(1)
    q = torch.nn.functional.normalize(torch.randn(30, 4, generator=gen, dtype=torch.float64), dim=-1)
    q_dot, v = (
        torch.randn(30, 4, generator=gen, dtype=torch.float64),
        torch.randn(30, 3, generator=gen, dtype=torch.float64),
    )
    r = torch.tensor([0.02, -0.03, 0.27], dtype=torch.float64)
    R = quat_to_matrix(q)
    expected = v + torch.linalg.cross(quat_rate_to_angular_velocity(q, q_dot), R @ r, dim=-1)
    got = point_velocity(v.numpy(), q.numpy(), q_dot.numpy(), R.numpy(), r.numpy())
    torch.testing.assert_close(torch.from_numpy(got), expected, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- mocap
def test_mocap_frames_come_at_240_hz_on_a_500_hz_clock():
    mocap = Mocap(RecordingConfig(dropout_prob=0.0), np.random.default_rng(0))
    times = []
    for k in range(501):  # 1 s of 2 ms ticks
        t = k * 0.002
        if mocap.due(t):
            assert mocap.measure(t, np.array([-1.0, 0.0, 1.0]), Q_ID) is not None
            times.append(t)
    assert len(times) == 241  # frames 0 .. 240 of the 1/240 s grid
    gaps = np.diff(times)
    assert gaps.min() >= 0.004 - 1e-9 and gaps.max() <= 0.006 + 1e-9  # 1/240 s rounded to 2 ms ticks


def test_mocap_noise_matches_the_recording_model():
    cfg = RecordingConfig(position_noise_m=0.003, orientation_noise_deg=2.0, dropout_prob=0.0)
    mocap = Mocap(cfg, np.random.default_rng(1))
    p = np.array([-1.0, 0.2, 1.0])
    z = np.stack([mocap.measure(k / 240.0, p, Q_ID) for k in range(4000)])
    assert np.std(z[:, :3] - p, axis=0) == pytest.approx([0.003] * 3, rel=0.06)
    # q = q_true (x) exp(rotvec / 2): the vector part is sin(|r| / 2) r / |r| ~ r / 2 for small noise.
    assert np.std(2 * z[:, 4:], axis=0) == pytest.approx([math.radians(2.0)] * 3, rel=0.06)
    np.testing.assert_allclose(np.linalg.norm(z[:, 3:], axis=1), 1.0, atol=1e-12)


def test_mocap_dropouts_and_visibility():
    cfg = RecordingConfig(dropout_prob=0.05, dropout_max_frames=5, visibility_range_m=3.5)
    mocap = Mocap(cfg, np.random.default_rng(2))
    seen = [mocap.measure(k / 240.0, np.array([-1.0, 0.0, 1.0]), Q_ID) is not None for k in range(8000)]
    # A dropout starts with p = 0.05 per frame and lasts 3 frames on average: 1 / (1 + 0.05 * 3) seen.
    assert np.mean(seen) == pytest.approx(1 / 1.15, abs=0.03)
    assert mocap.n_dropped + mocap.n_seen == mocap.n_frames
    far = Mocap(RecordingConfig(dropout_prob=0.0), np.random.default_rng(0))
    assert far.measure(0.0, np.array([-3.6, 0.0, 0.0]), Q_ID) is None
    assert far.measure(1 / 240, np.array([-3.4, 0.0, 0.0]), Q_ID) is not None
    assert far.n_invisible == 1


def test_mocap_noise_rotation_is_the_geometry_modules():
    from torchcatch.catching.online import _quat_mul_rotvec
    from torchcatch.geometry import axis_angle_to_quat, quat_mul

    rng = np.random.default_rng(3)
    for scale in (1e-8, 0.02, 1.0):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = rng.normal(scale=scale, size=3)
        ref = quat_mul(torch.as_tensor(q), axis_angle_to_quat(torch.as_tensor(r))).numpy()
        np.testing.assert_allclose(_quat_mul_rotvec(q, r), ref, atol=1e-14)


def test_mocap_is_seeded():
    def run(seed):
        m = Mocap(RecordingConfig(), np.random.default_rng(seed))
        out = [m.measure(k / 240.0, np.zeros(3), Q_ID) for k in range(200)]
        return np.stack([np.full(7, np.nan) if z is None else z for z in out])

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6), equal_nan=True)


# ---------------------------------------------------------------------- frozen GMR
@pytest.fixture(scope="module")
def seds():
    from torchcatch.ds import SEDS

    gen = torch.Generator().manual_seed(0)
    A = torch.tensor([[-2.0, 0.5, 0.0], [-0.5, -1.0, 0.0], [0.0, 0.0, -3.0]], dtype=torch.float64)
    demos, vels = [], []
    for _ in range(3):  # rollouts of a linear stable DS
        x = [torch.randn(3, generator=gen, dtype=torch.float64)]
        for _ in range(30):
            x.append(x[-1] + 0.1 * (A @ x[-1]))
        x = torch.stack(x)
        demos.append(x - x[-1])
        vels.append(demos[-1] @ A.T)
    model = SEDS(2, max_outer=6, max_inner=20, seed=0)
    model.fit(demos, vels, attractor=torch.zeros(3, dtype=torch.float64))
    return model


def test_frozen_gmr_equals_the_module(seds):
    frozen = FrozenGMR(seds)
    x = torch.randn(50, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = seds(x)
    torch.testing.assert_close(frozen(x), ref, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(frozen(x[0]), ref[0], atol=1e-12, rtol=1e-12)
    np.testing.assert_allclose(frozen.numpy(np.zeros(3)), 0.0, atol=1e-15)  # the attractor
    # one state through the compiled kernel (the 500 Hz tick's path): the same values, a fresh array each call
    xs = x.numpy()
    ones = [frozen.one(xs[i]) for i in range(len(xs))]
    np.testing.assert_allclose(np.stack(ones), ref.numpy(), atol=1e-12, rtol=1e-12)
    assert ones[0] is not ones[1] and not np.shares_memory(ones[0], ones[1])
    with pytest.raises(ShapeError, match=r"x must have shape \(3,\), got \(1, 3\)"):
        frozen.one(xs[:1])


def test_frozen_gmr_compiled_reach_time_equals_the_timing_controllers_integration(seds):
    frozen = FrozenGMR(seds)
    compiled = TimingController(frozen, dt=0.01, reach_radius=0.005)
    reference = TimingController(lambda e: seds(e[None])[0], dt=0.01, reach_radius=0.005)
    gen = torch.Generator().manual_seed(2)
    times = []
    for boost, time_left in ((10.0, 0.5), (30.0, 0.3), (1.0, 0.3), (50.0, 0.1)):
        x = torch.randn(3, dtype=torch.float64, generator=gen)
        target = torch.randn(3, dtype=torch.float64, generator=gen)
        with torch.no_grad():
            want = reference.predict_reach_time(x, target, boost, time_left)
        got = compiled.predict_reach_time(x, target, boost, time_left)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
        times.append(got)
    assert any(math.isinf(t) for t in times) and any(math.isfinite(t) and t > 0 for t in times)
    assert compiled.predict_reach_time(torch.zeros(3), torch.full((3,), 1e-3), 1.0, 0.5) == 0.0


# ---------------------------------------------------------------------- outcome classes
@pytest.mark.parametrize(
    ("args", "expected"),
    [
        ((False, True, True, False, 0.0, 0.0), "unreachable"),
        ((True, True, True, True, 0.5, 90.0), "success"),
        # (ever_feasible, held, hand_contact, limit_hit, palm_error, palm_angle): the cause decides.
        ((True, False, True, False, 0.01, 5.0), "bounced"),  # the palm was there, the object left
        ((True, False, True, True, 0.01, 5.0), "bounced"),  # a limit on the way did not stop the arm
        ((True, False, True, True, 0.5, 90.0), "limits"),  # a late arm met the object on its way
        ((True, False, True, False, 0.5, 90.0), "late"),
        ((True, False, False, True, 0.10, 0.0), "limits"),
        ((True, False, False, True, 0.0, 0.0), "other"),  # saturated, but the palm was there on time
        ((True, False, False, False, 0.10, 0.0), "late"),
        ((True, False, False, False, 0.01, 45.0), "late"),
        ((True, False, False, False, None, None), "late"),
        ((True, False, False, False, 0.01, 5.0), "other"),
    ],
)
def test_classify_by_cause(args, expected):
    assert classify(*args, cfg=ClassifyConfig()) == expected


@pytest.mark.parametrize(
    ("v", "expected"),
    [
        ([-3.0, 0.0, 0.0], "head_on"),  # along -x, into the palm
        ([-3.0, 1.0, 1.0], "head_on"),  # 0.3 of the speed along y and z: still head-on
        ([-2.0, 0.5, 2.5], "toward_tips"),  # sliding along the fingers (+z) to their open tips
        ([-2.0, 0.5, -2.5], "toward_wrist"),  # toward the thumb and the wrist
        ([-2.0, -3.0, 1.0], "across"),
        ([0.0, 0.0, 0.0], "head_on"),
    ],
)
def test_contact_direction_in_the_palm_frame(v, expected):
    assert contact_direction(v) == expected
    assert contact_direction(2.0 * np.asarray(v)) == expected  # the direction, not the speed


def test_first_touch_is_the_one_part_touched_or_several():
    assert first_touch(["thumb"]) == "thumb"
    assert first_touch(["finger", "finger"]) == "finger"
    assert first_touch(["palm", "thumb"]) == "several"
    for bad in ([], ["wrist"], ["finger", "thumbs"]):
        with pytest.raises(DataError, match="first contact parts must be a non-empty list of"):
            first_touch(bad)


def test_contact_direction_rejects_a_bad_velocity():
    with pytest.raises(ShapeError, match="v_palm must be a finite"):
        contact_direction([1.0, 2.0])
    with pytest.raises(ShapeError, match="v_palm must be a finite"):
        contact_direction([1.0, np.nan, 0.0])


def test_bad_motion_config_names_the_key():
    with pytest.raises(ConfigError, match="key 'position_frame': unknown choice 'world'"):
        MotionConfig(position_frame="world")
    with pytest.raises(ConfigError, match="key 'timing_period'"):
        MotionConfig(timing_period=0)


# ---------------------------------------------------------------------- the Catcher on a real flight
@pytest.fixture(scope="module")
def parts(seds):
    """Real stages, small: chain, a reach GMM from FK samples, a grasp GMM, ballistic dynamics, SEDS, CDS."""
    from torchcatch.catching import CatchPlanner, PlannerConfig
    from torchcatch.ds import CDS, CDSConfig, hand_finger_demonstrations
    from torchcatch.geometry import pose9_from_pR
    from torchcatch.mixtures import GaussianMixture
    from torchcatch.robot import JointLimits, RobotChain, sample_joint_uniform

    chain = RobotChain.from_name()
    gen = torch.Generator().manual_seed(0)
    q = torch.cat(list(sample_joint_uniform(JointLimits(), 4000, gen, dtype=torch.float64)))
    p, R = chain.fk(q)
    eta = pose9_from_pR(p, R)
    reach = GaussianMixture(6, dim=9, seed=0, reg_covar=1e-4)
    reach.fit(eta)
    reach.fit_threshold(eta, 0.05)
    # Grasp poses around a vertical handle in the object frame: palm normal toward the axis.
    a = torch.rand(300, generator=gen, dtype=torch.float64) * 2 * math.pi
    h = 0.05 + 0.1 * torch.rand(300, generator=gen, dtype=torch.float64)
    out = torch.stack([torch.cos(a), torch.sin(a), torch.zeros_like(a)], -1)
    zaxis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(300, 3)
    Rg = torch.stack([-out, zaxis, torch.linalg.cross(-out, zaxis)], -1)
    pg = out * 0.03 + h[:, None] * zaxis
    gpose = pose9_from_pR(pg, Rg) + 1e-3 * torch.randn(300, 9, generator=gen, dtype=torch.float64)
    grasp = GaussianMixture(4, dim=9, seed=0, reg_covar=1e-4)
    grasp.fit(gpose)
    grasp.fit_threshold(gpose, 0.05)
    planner = CatchPlanner(grasp, reach, PlannerConfig(palm_axis="+x", palm_d=-0.99))
    fingers = hand_finger_demonstrations(n_demos=4, n_samples=60, duration=0.5, seed=0)
    cds, _ = CDS.fit(
        fingers, master=seds, n_inference=2, n_slave=2, config=CDSConfig(dt=0.002),
        seds_options={"max_outer": 10, "max_inner": 30}, inference_iters=50,
    )  # fmt: skip
    return chain, planner, cds


class RecordingPlanner:
    """The real planner, with the shapes of every call kept (a spy, not a stand-in)."""

    def __init__(self, planner):
        self.planner = planner
        self.calls = []

    def plan(self, forecast_t, obj_p, obj_R, obj_v, hand_eta):
        self.calls.append(tuple(tuple(x.shape) for x in (forecast_t, obj_p, obj_R, obj_v, hand_eta)))
        return self.planner.plan(forecast_t, obj_p, obj_R, obj_v, hand_eta)


@pytest.mark.slow
def test_catcher_stages_get_the_right_shapes_and_commands_stay_within_limits(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    spy = RecordingPlanner(planner)
    # No time-to-reach cut: this short throw passes 0.4 m above the home palm 0.3 s after release.
    cfg = CatcherConfig(measurement=RecordingConfig(dropout_prob=0.0), palm_speed=None)
    catcher = Catcher(chain, spy, BallisticModel(), seds, seds, cds, cfg, seed=0)
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.6)  # fmt: skip
    home = catcher.home
    catcher.reset(home, seed=0)
    q_prev, ticks, measured = home.copy(), 0, 0
    v_max = catcher.vel_limits
    for k in range(len(flight.t)):
        out = catcher.tick(float(flight.t[k]), flight.pos[k], flight.quat[k])
        assert out.q.shape == (7,) and 0.0 <= out.synergy <= 1.0
        assert np.all(np.abs(out.q - q_prev) <= v_max * cfg.control_dt + 1e-12)
        q_prev = out.q
        ticks += 1
        measured += out.measured
    assert measured == pytest.approx(0.6 * 240, abs=2)
    assert catcher.ekf.n_updates == measured  # 3 frames started the EKF, every later one updated it
    assert spy.calls, "the planner never ran"
    for t_shape, p_shape, R_shape, v_shape, hand_shape in spy.calls:
        T = t_shape[0]
        assert p_shape == (T, 3) and R_shape == (T, 3, 3) and v_shape == (T, 3) and hand_shape == (9,)
    assert len(spy.calls) == catcher.n_plans <= measured - cfg.ekf_init_frames + 1
    assert len(catcher.timings["tick_ms"]) == ticks
    if catcher.target is not None:  # once frozen, no plan was made within 0.09 s of the contact
        assert catcher.frozen or catcher.target.t - flight.t[-1] >= cfg.replan.stop_before_contact


def test_bad_catcher_config_names_the_key():
    from torchcatch.catching.online import CatcherConfig

    with pytest.raises(ConfigError, match="key 'max_palm_reach': expected null or a positive distance"):
        CatcherConfig(max_palm_reach=-1.0)
    with pytest.raises(ConfigError, match="key 'palm_speed': expected null or a positive speed"):
        CatcherConfig(palm_speed=0.0)
    with pytest.raises(ConfigError, match="key 'reach_center': expected 3 finite numbers"):
        CatcherConfig(reach_center=[0.0, 0.0])
    with pytest.raises(ConfigError, match="key 'horizon_margin': expected null or a number of seconds"):
        CatcherConfig(horizon_margin=-0.1)


def _eta(p):
    return torch.cat([torch.as_tensor(p, dtype=torch.float64), torch.zeros(6, dtype=torch.float64)])


def test_plans_beyond_the_stretched_arm_are_not_followed(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.robot import IIWA_HOME

    chain, planner, cds = parts
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(), seed=0)
    center = torch.tensor(CatcherConfig().reach_center, dtype=torch.float64)
    # The straight arm's palm (every joint at 0) is the farthest the palm gets from the shoulder.
    p_straight = chain.fk(torch.zeros(1, 7, dtype=torch.float64))[0][0]
    reach = float((p_straight - center).norm())
    assert 0.95 < reach < 1.05
    assert catcher._within_reach(_eta(chain.fk(torch.tensor([IIWA_HOME], dtype=torch.float64))[0][0]))
    assert not catcher._within_reach(
        _eta(center + torch.tensor([0.0, 1.1 * reach, 0.0], dtype=torch.float64))
    )
    off = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(max_palm_reach=None))
    assert off._within_reach(_eta(center + torch.tensor([0.0, 5.0, 0.0], dtype=torch.float64)))


class TimedPlanner(RecordingPlanner):
    """The real planner; keeps the slice times it was offered and the commanded arm's palm at each call."""

    def __init__(self, planner, catcher_ref):
        super().__init__(planner)
        self.catcher_ref = catcher_ref
        self.offered = []

    def plan(self, forecast_t, obj_p, obj_R, obj_v, hand_eta):
        c = self.catcher_ref[0]
        p_arm = torch.from_numpy(c.kin.fk_jacobian(c.q_cmd)[0].copy())
        ts, pos = (torch.as_tensor(x).clone() for x in (forecast_t, obj_p))  # the loop passes arrays
        self.offered.append((ts, pos, p_arm, c.target is not None))
        return super().plan(forecast_t, obj_p, obj_R, obj_v, hand_eta)


@pytest.mark.slow
def test_planner_is_offered_only_slices_the_palm_can_reach_in_time(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    ref = []
    spy = TimedPlanner(planner, ref)
    cfg = CatcherConfig(measurement=RecordingConfig(dropout_prob=0.0), palm_speed=4.0, joint_reach=None)
    catcher = Catcher(chain, spy, BallisticModel(), seds, seds, cds, cfg, seed=0)
    ref.append(catcher)
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.6)  # fmt: skip
    catcher.reset(catcher.home, seed=0)
    n_calls, first_slice_lead = 0, []
    for k in range(len(flight.t)):
        t = float(flight.t[k])
        catcher.tick(t, flight.pos[k], flight.quat[k])
        for ts, pos, p_arm, had_target in spy.offered[n_calls:]:
            if had_target:  # the first plan may fall back to every slice in range
                lead = cfg.replan.stop_before_contact + (pos - p_arm).norm(dim=-1) / cfg.palm_speed
                assert bool((ts - t >= lead - 1e-9).all())
                first_slice_lead.append(float(ts[0]) - t)
        n_calls = len(spy.offered)
    assert first_slice_lead, "the planner never replanned"
    # The forecast starts at the measurement: the cut removed its first slices (at least 0.09 s of them).
    assert min(first_slice_lead) >= cfg.replan.stop_before_contact


def test_forecast_stops_after_the_catch_window_and_keeps_every_slice_in_it(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    cfg = CatcherConfig(measurement=RecordingConfig(dropout_prob=0.0))
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg, seed=0)
    flight = simulate_throw("hammer", np.array([-2.4, 0.1, 0.9]), np.array([4.5, 0.0, 3.0]), np.array([3.0, -4.0, 2.0]),
                            max_time=1.2)  # fmt: skip
    usable = (np.linalg.norm(flight.pos, axis=1) <= cfg.max_slice_distance) & (
        flight.pos[:, 2] >= cfg.floor_z
    )
    t_last = float(flight.t[np.nonzero(usable)[0][-1]])  # the last moment a slice could be planned on
    catcher.reset(catcher.home, seed=0)
    windows = []
    for k in range(0, len(flight.t), 5):
        t = float(flight.t[k])
        catcher.tick(t, flight.pos[k], flight.quat[k])
        if catcher.ekf.t is not None and t < t_last:
            windows.append((t, catcher._catch_window()))
    assert windows
    assert all(w >= min(t_last - t, cfg.forecast_horizon) for t, w in windows)  # no usable slice is cut
    assert min(w for _, w in windows) < 0.5 * cfg.forecast_horizon  # and late forecasts are short


# ---------------------------------------------------------------------- the numpy tick
@pytest.fixture(scope="module")
def chain_ik(parts):
    from torchcatch.robot import DLSIK, IKConfig, JointLimits

    chain = parts[0]
    rest = [0.0, -0.2, 0.0, 1.7, 0.0, 1.5, 0.0]
    return chain, DLSIK(chain, JointLimits(), IKConfig(null_gain=0.1, rest=rest))


@pytest.fixture(scope="module", params=[None, 0.05], ids=["limit_damping_none", "limit_damping_0.05"])
def chain_ik_limit(chain_ik, request):
    """:func:`chain_ik` with and without ``limit_damping``: the three implementations of the update agree."""
    import dataclasses

    from torchcatch.robot import DLSIK

    chain, ik = chain_ik
    return chain, DLSIK(chain, ik.limits, dataclasses.replace(ik.config, limit_damping=request.param))


def test_numpy_kinematics_and_dls_step_are_the_chains_and_the_solvers(chain_ik_limit):
    from torchcatch.catching.online import ArmKinematics, _exp_rotation

    chain, ik = chain_ik_limit
    kin = ArmKinematics(ik)
    assert kin.compiled  # the compiled kernels agreed with MuJoCo, so they are what is checked here
    rng = np.random.default_rng(0)
    for k in range(4):
        # Random postures, the last one with joints pushed onto their limits (the projection path).
        q = rng.uniform(-2.5, 2.5, 7) if k < 3 else np.asarray(ik.limits.upper) * np.sign(rng.normal(size=7))
        p, R, J = kin.fk_jacobian(q)
        p_t, R_t, J_t = chain.fk_jacobian(torch.tensor(q)[None])
        np.testing.assert_allclose(p, p_t[0].numpy(), atol=1e-12)
        np.testing.assert_allclose(R, R_t[0].numpy(), atol=1e-12)
        np.testing.assert_allclose(J, J_t[0].numpy(), atol=1e-12)
        target_p = p + rng.normal(scale=0.2, size=3)
        target_R = _exp_rotation(rng.normal(scale=0.6, size=3)) @ R
        ours = kin.dls_step(q, target_p, target_R, iters=3)
        ref = ik.dls_step(
            torch.tensor(q)[None], torch.tensor(target_p)[None], torch.tensor(target_R)[None], iters=3
        )
        np.testing.assert_allclose(ours, ref[0].numpy(), atol=1e-10)
        assert np.all(ours >= kin.lower) and np.all(ours <= kin.upper)


def test_compiled_dls_step_is_the_numpy_one_over_many_updates(chain_ik_limit):
    from torchcatch.catching.online import ArmKinematics, _exp_rotation

    kin = ArmKinematics(chain_ik_limit[1])
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(kin.lower, kin.upper)
        p, R, _ = kin.fk_jacobian(q)
        target_p = p + rng.normal(scale=0.3, size=3)
        target_R = _exp_rotation(rng.normal(scale=1.0, size=3)) @ R
        ours = kin.dls_step(q, target_p, target_R, iters=40)
        np.testing.assert_allclose(ours, kin._dls_step_numpy(q, target_p, target_R, iters=40), atol=1e-9)


def test_limit_damping_stops_the_dls_update_zigzagging_against_a_joint_limit(parts):
    """A palm pose that needs joint 6 0.14 rad past its limit (a box face seen in the loop): the undamped second
    pass, joint 6 held, solves the 6-D task with the six other joints near a singularity and reverses them every
    update by up to the 0.3 rad step cap; with ``limit_damping`` the updates settle next to the pose."""
    from torchcatch.catching.online import ArmKinematics
    from torchcatch.robot import DLSIK, IKConfig, JointLimits

    rest = [-0.907, -1.422, -0.905, -1.617, 1.255, 0.959, -0.555]
    q_past = np.array([-0.9, -1.0, -2.0, -0.6, 0.0, 2.15, -1.95])
    runs = {}
    for damping in (None, 0.05):
        ik = DLSIK(parts[0], JointLimits(), IKConfig(null_gain=0.1, rest=rest, limit_damping=damping))
        kin = ArmKinematics(ik)
        p, R, _ = kin.fk_jacobian(q_past)
        q = np.clip(q_past, kin.lower, kin.upper)
        steps = []
        for _ in range(100):  # 100 ticks of the online IK, the target held
            q_next = kin.dls_step(q, p, R, iters=1)
            steps.append(q_next - q)
            q = q_next
        d = np.array(steps)
        reversed_ = (np.sign(d[1:]) != np.sign(d[:-1])) & (np.abs(d[1:]) > 0.01) & (np.abs(d[:-1]) > 0.01)
        runs[damping] = (int(reversed_.any(1).sum()), float(np.abs(d[50:]).max()), q, p, kin)
    zigzags, late_step, *_ = runs[None]
    assert zigzags > 90 and late_step > 0.1  # the defect the option removes
    zigzags, late_step, q, p, kin = runs[0.05]
    assert zigzags <= 2 and late_step < 1e-4
    assert q[5] == pytest.approx(kin.upper[5])  # held at the limit, the others as close as they get
    assert np.linalg.norm(kin.fk_jacobian(q)[0] - p) < 0.02


def test_compiled_first_in_time_is_the_numpy_check(chain_ik_limit):
    """The joint-reach check in one compiled call picks the same candidate as the NumPy reference: poses
    near and far (some the DLS does not get to), unnormalized columns, budgets either side of the need."""
    from torchcatch.catching.online import ArmKinematics, _exp_rotation

    kin = ArmKinematics(chain_ik_limit[1])
    vel = np.radians([112.5, 112.5, 112.5, 112.5, 180.0, 180.0, 180.0])
    rng = np.random.default_rng(5)
    picks = []
    for _ in range(12):
        q = rng.uniform(kin.lower, kin.upper) * 0.8
        p, R, _ = kin.fk_jacobian(q)
        etas = []
        for scale in rng.uniform(0.02, 0.6, 6):
            Rk = _exp_rotation(rng.normal(scale=scale * 2.0, size=3)) @ R
            etas.append(
                np.concatenate(
                    (p + rng.normal(scale=scale, size=3), 1.3 * Rk[:, 0], Rk[:, 1] + 0.1 * Rk[:, 0])
                )
            )
        etas = np.asarray(etas)
        budgets = rng.uniform(0.0, 0.8, 6)
        needs, needs_ref = np.full(6, -1.0), np.full(6, -1.0)
        ours = kin.first_in_time(q, etas, budgets, 40, vel, 0.01, 0.1, needs)
        ref = kin._first_in_time_numpy(q, etas, budgets, 40, vel, 0.01, 0.1, needs_ref)
        assert ours == ref
        tried = 6 if ours < 0 else ours + 1  # the joint times of the poses tried (inf: not reached)
        np.testing.assert_allclose(needs[:tried], needs_ref[:tried], atol=1e-9)
        assert np.all(needs[tried:] == -1.0)
        picks.append(ours)
        # A budget of zero is met by no pose that needs any motion.
        assert kin.first_in_time(q, etas, np.zeros(6), 40, vel, 0.01, 0.1) == -1
    assert -1 in picks and any(k > 0 for k in picks)  # both outcomes and a later candidate were exercised


def test_joint_check_null_gain_reaches_the_converged_joints_sooner(chain_ik):
    """``null_gain`` of the joint-reach check: the compiled check equals the NumPy one with it, and from
    joints away from the rest posture 15 updates with a pull of 0.3 end near where 300 of the IK's 0.1 do
    (the pull's fixed point), which 15 of 0.1 do not; the config refuses gains outside [0, 1]."""
    from torchcatch.catching.online import ArmKinematics, JointReachConfig, _exp_rotation

    kin = ArmKinematics(chain_ik[1])
    vel = np.radians([112.5, 112.5, 112.5, 112.5, 180.0, 180.0, 180.0])
    rng = np.random.default_rng(11)
    fast, slow = [], []
    for _ in range(10):
        q = np.clip(
            kin.rest + rng.normal(scale=0.8, size=7), kin.lower, kin.upper
        )  # far from the rest posture
        p, R, _ = kin.fk_jacobian(q)
        eta = np.concatenate(
            (
                p + rng.normal(scale=0.15, size=3),
                (_exp_rotation(rng.normal(scale=0.3, size=3)) @ R)[:, :2].T.ravel(),
            )
        )
        never = np.full(1, -1.0)  # no budget: every pose's need is computed
        need = {}
        for iters, gain in ((300, 0.1), (15, 0.3), (15, 0.1)):
            out = np.full(1, np.nan)
            kin.first_in_time(q, eta[None], never, iters, vel, 0.01, 0.1, out, null_gain=gain)
            need[iters, gain] = out[0]
        ref = np.full(1, np.nan)
        kin._first_in_time_numpy(q, eta[None], never, 15, vel, 0.01, 0.1, ref, null_gain=0.3)
        np.testing.assert_allclose(need[15, 0.3], ref[0], atol=1e-9)
        if not np.isfinite(need[300, 0.1]):  # a target out of reach: nothing to compare
            continue
        fast.append(abs(need[15, 0.3] - need[300, 0.1]))
        slow.append(abs(need[15, 0.1] - need[300, 0.1]))
    assert len(fast) >= 5
    # s of joint time: 15 updates of 0.3 are never more than 15 ms off; of 0.1 some are 40 ms off
    assert max(fast) < 0.015 < max(slow)
    for bad in (-0.1, 1.5, True, "0.3"):
        with pytest.raises(ConfigError, match="key 'null_gain': expected null or a number in"):
            JointReachConfig(null_gain=bad)


def test_numpy_gram_schmidt_is_the_geometry_modules():
    from torchcatch.catching.online import _gram_schmidt
    from torchcatch.geometry import gram_schmidt

    rng = np.random.default_rng(4)
    for _ in range(5):
        x, y = rng.normal(size=3), rng.normal(size=3)
        R = _gram_schmidt(x, y)
        np.testing.assert_allclose(R, gram_schmidt(torch.tensor(x), torch.tensor(y)).numpy(), atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.7, 2.0, math.pi - 1e-7, math.pi])
def test_compiled_rotation_log_is_the_numpy_one(angle):
    from torchcatch.catching._arm_numba import log_rotation
    from torchcatch.catching.online import _exp_rotation, _log_rotation

    for axis in ([0.3, -0.5, 0.8], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]):
        r = np.asarray(axis) / np.linalg.norm(axis) * angle
        R = _exp_rotation(r)
        out = np.empty(3)
        log_rotation(R, out)
        ref = _log_rotation(R)
        if angle > math.pi - 1e-6:  # at pi, r and -r are the same rotation
            assert min(np.abs(out - ref).max(), np.abs(out + ref).max()) < 1e-9
        else:
            np.testing.assert_allclose(out, ref, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.7, 2.0, math.pi - 1e-7, math.pi])
def test_numpy_rotation_log_and_exp_are_the_geometry_modules(angle):
    from torchcatch.catching.online import _exp_rotation, _log_rotation
    from torchcatch.geometry import axis_angle_to_matrix, matrix_to_axis_angle

    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    r = axis * angle
    R = _exp_rotation(r)
    np.testing.assert_allclose(R, axis_angle_to_matrix(torch.tensor(r)).numpy(), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    log = _log_rotation(R)
    np.testing.assert_allclose(log, matrix_to_axis_angle(torch.tensor(R)).numpy(), atol=1e-9)
    if angle < math.pi - 1e-6:  # at pi, r and -r are the same rotation
        np.testing.assert_allclose(log, r, atol=1e-9)


def test_spd_solve_solves():
    from torchcatch.catching.online import _spd_solve

    rng = np.random.default_rng(1)
    M = rng.normal(size=(6, 6))
    A = M @ M.T + 1e-2 * np.eye(6)
    B = rng.normal(size=(6, 8))
    np.testing.assert_allclose(A @ _spd_solve(A, B), B, atol=1e-9)


# ---------------------------------------------------------------------- truth forecasts (a diagnostic)
def test_forecast_source_is_checked():
    from torchcatch.catching.online import CatcherConfig

    with pytest.raises(
        ConfigError, match="key 'forecast_source': unknown choice 'oracle'; valid choices: 'model', 'truth'"
    ):
        CatcherConfig(forecast_source="oracle")
    with pytest.raises(ConfigError, match="key 'velocity_steps': expected an int >= 1"):
        ClassifyConfig(velocity_steps=0)


def test_truth_forecast_is_the_true_flight_from_the_measurement_on(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    cfg = CatcherConfig(forecast_source="truth", forecast_dt=0.01, forecast_horizon=0.3)
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg, seed=0)
    flight = simulate_throw("bottle", np.array([-2.0, 0.1, 0.9]), np.array([4.5, 0.0, 2.5]), np.array([0.0, 3.0, 1.0]),
                            max_time=0.8)  # fmt: skip
    z = np.concatenate([flight.pos[0], flight.quat[0]])
    with pytest.raises(ConfigError, match="needs the true flight: call Catcher.set_true_flight"):
        catcher.on_measurement(0.0, z)
    catcher.set_true_flight(flight)
    t = 0.25  # a multiple of the flight's 2 ms step, as the control clock
    fc = catcher._true_forecast(t)
    k0 = int(round(t / flight.timestep))
    idx = k0 + 5 * np.arange(31)  # every 0.01 s for 0.3 s
    np.testing.assert_allclose(fc.t.numpy(), flight.t[idx], atol=1e-12)
    np.testing.assert_allclose(fc.position[0].numpy(), flight.pos[idx], atol=1e-12)
    np.testing.assert_allclose(fc.velocity[0].numpy(), flight.vel[idx], atol=1e-12)
    np.testing.assert_allclose(fc.quaternion[0].numpy(), flight.quat[idx], atol=1e-12)
    np.testing.assert_allclose(fc.angular_velocity[0].numpy(), flight.omega[idx], atol=1e-9)
    # Near the end of the flight the forecast stops with it.
    end = catcher._true_forecast(float(flight.t[-3]))
    assert end.t.shape[0] == 1 and float(end.t[0]) == pytest.approx(flight.t[-3])
    catcher.reset(catcher.home)
    with pytest.raises(ConfigError, match="needs the true flight"):  # reset forgets the flight
        catcher.on_measurement(0.0, z)


def test_true_state_forecast_is_the_learned_dynamics_from_the_true_state(parts, seds):
    # With ballistic dynamics and a drag-free, spin-free throw the model is exact: forecasting it from the true
    # state must give back the true flight (to RK4's accuracy), between the flight's grid points too.
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    cfg = CatcherConfig(forecast_source="true_state", forecast_dt=0.01, forecast_step=None, horizon_margin=None,
                        forecast_horizon=0.3)  # fmt: skip
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg, seed=0)
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    z = np.concatenate([flight.pos[0], flight.quat[0]])
    with pytest.raises(ConfigError, match="forecast_source 'true_state' needs the true flight"):
        catcher.on_measurement(0.0, z)
    catcher.set_true_flight(flight)
    for t in (0.25, 0.2513):  # on the 2 ms grid and between its points
        x = catcher._true_state(t)
        k = int(t / flight.timestep)
        w = t / flight.timestep - k
        np.testing.assert_allclose(x[:3], (1 - w) * flight.pos[k] + w * flight.pos[k + 1], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(x[3:7]), 1.0, atol=1e-12)
        times, zeta = catcher._forecast_from(x, t)
        assert times.shape[0] == 31 and times[0] == pytest.approx(t)
        # the ballistic truth from x: p + v s - g s^2 / 2
        s_ = times - t
        exact = x[:3] + x[7:10] * s_[:, None] + 0.5 * np.array([0.0, 0.0, -9.81]) * s_[:, None] ** 2
        np.testing.assert_allclose(zeta[:, :3], exact, atol=1e-9)
        if t == 0.25:
            fc = catcher._true_forecast(t)
            np.testing.assert_allclose(
                zeta[:, :3], fc.position[0].numpy(), atol=1e-4
            )  # the simulator's flight
    cfg_bad = pytest.raises(ConfigError, match="key 'forecast_source': unknown choice 'oracle'")
    with cfg_bad:
        CatcherConfig(forecast_source="oracle")


def test_fingers_wait_at_the_preshape_until_close_lead_before_t_star(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, MotionConfig, Target
    from torchcatch.flight import BallisticModel

    chain, planner, cds = parts
    motion = MotionConfig(close_lead=0.02, preshape=0.1)
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(motion=motion), seed=0)
    free = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(), seed=0)
    p, R = chain.fk(torch.tensor(catcher.home)[None])
    t_star = 0.3
    synergies, free_synergies = [], []
    for c, out in ((catcher, synergies), (free, free_synergies)):
        c.reset(c.home)
        c.target = Target(p[0] + torch.tensor([0.0, 0.0, 0.02], dtype=torch.float64), R[0], t_star, None)
        for k in range(200):
            out.append(c.control(k * 0.002)[1])
    t = 0.002 * np.arange(200)
    before = t < t_star - motion.close_lead
    assert max(free_synergies) > 0.5  # CDS alone closes the hand as soon as the desired palm nears the target
    assert np.all(np.asarray(synergies)[before] <= motion.preshape + 1e-12)
    assert np.all(np.asarray(synergies)[~before] == 1.0)
    with pytest.raises(ConfigError, match="key 'preshape': expected null or a finger state in"):
        MotionConfig(preshape=1.5)


def test_plans_near_the_floor_are_not_followed(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel

    chain, planner, cds = parts
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(min_catch_height=0.25))
    assert catcher._within_reach(_eta([0.5, 0.0, 0.30]))
    assert not catcher._within_reach(_eta([0.5, 0.0, 0.20]))  # the fingers would be on the floor
    off = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(min_catch_height=None))
    assert off._within_reach(_eta([0.5, 0.0, 0.20]))


def _catcher_moving(parts, seds, motion):
    """A catcher with these motion options, reset to its ready posture (its target to be set)."""
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel

    chain, planner, cds = parts
    c = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(motion=motion))
    c.reset(c.home)
    return c


def test_the_desired_palm_never_outruns_max_speed(parts, seds):
    from torchcatch.catching.online import MotionConfig, Target

    chain = parts[0]
    p, R = chain.fk(torch.tensor(IIWA_HOME, dtype=torch.float64)[None])
    speeds = {}
    for cap in (None, 1.5):
        c = _catcher_moving(parts, seds, MotionConfig(max_speed=cap))
        c.target = Target(
            p[0] + torch.tensor([0.3, -0.3, 0.0], dtype=torch.float64), R[0], 0.25, None
        )  # 0.42 m in 0.1 s
        path = []
        for k in range(40):
            c.control(k * 0.002)
            path.append(c._p.copy())
        speeds[cap] = np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1).max() / 0.002
    assert speeds[None] > 3.0  # the boosted DS asks for more than the arm can do
    assert speeds[1.5] <= 1.5 + 1e-9
    with pytest.raises(ConfigError, match="key 'max_speed': expected null or a positive speed"):
        MotionConfig(max_speed=0.0)


def test_servo_lead_sends_the_filtered_command_ahead_by_its_velocity_and_changes_nothing_else(parts, seds):
    from torchcatch.catching.online import MotionConfig, Target

    chain = parts[0]
    p, R = chain.fk(torch.tensor(IIWA_HOME, dtype=torch.float64)[None])
    lead = 0.0365
    outs, cmds = {}, {}
    for value in (0.0, lead):
        c = _catcher_moving(parts, seds, MotionConfig(servo_lead=value))
        c.target = Target(p[0] + torch.tensor([0.2, -0.2, 0.1], dtype=torch.float64), R[0], 0.4, None)
        outs[value], cmds[value] = [], [c.q_cmd.copy()]
        for k in range(60):
            outs[value].append(c.control(k * 0.002)[0])
            cmds[value].append(c.q_cmd.copy())
    plain, led, q_cmd = np.asarray(outs[0.0]), np.asarray(outs[lead]), np.asarray(cmds[lead])
    np.testing.assert_array_equal(q_cmd, np.asarray(cmds[0.0]))  # the lead does not feed back
    np.testing.assert_array_equal(plain, q_cmd[1:])
    velocity = np.diff(q_cmd, axis=0) / 0.002
    assert np.abs(velocity).max() > 0.5  # the arm is on its way
    np.testing.assert_allclose(led, q_cmd[1:] + lead * velocity, rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="key 'servo_lead': expected a time >= 0"):
        MotionConfig(servo_lead=-0.01)


def test_joint_approach_goes_straight_in_joint_space_at_the_speed_fraction_and_ends_on_the_target(
    parts, seds
):
    from torchcatch.catching.online import Catcher, CatcherConfig, MotionConfig, Target
    from torchcatch.flight import BallisticModel

    chain, planner, cds = parts
    motion = MotionConfig(approach="joint", joint_speed_fraction=0.8)
    c = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(motion=motion))
    c.reset(c.home)
    q_far = c.home + np.array([0.6, 0.3, -0.4, -0.5, 0.5, 0.4, -0.6])
    p, R = chain.fk(torch.from_numpy(q_far)[None])
    c.target = Target(p[0], R[0], 2.0, None)
    qs, cmds = [c._q.copy()], [c.q_cmd.copy()]
    for k in range(500):
        c.control(k * 0.002)
        qs.append(c._q.copy())
        cmds.append(c.q_cmd.copy())
    qs, cmds = np.asarray(qs), np.asarray(cmds)
    goal = c.kin.dls_step(c.home, p[0].numpy(), R[0].numpy(), iters=motion.joint_iters)
    d = goal - c.home
    steps = np.diff(qs, axis=0)
    moving = np.flatnonzero(np.abs(steps).max(axis=1) > 1e-9)
    n = int(np.max(np.abs(d) / (0.8 * c.vel_limits * 0.002)))  # whole ticks at the fraction of the limits
    approach = steps[: n - 1]
    # straight: every step along the same joint-space direction; synchronized: the slowest joint at 0.8
    # of its limit on every step (all joints arrive together)
    np.testing.assert_allclose(approach / np.linalg.norm(approach, axis=1, keepdims=True),
                               np.broadcast_to(d / np.linalg.norm(d), approach.shape), atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(np.max(np.abs(approach) / (c.vel_limits * 0.002), axis=1), 0.8, rtol=1e-9)
    assert moving[0] == 0 and n - 1 <= moving.size
    # the commands stay within the velocity limits, and the arm ends on the target pose
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= c.vel_limits * 0.002 * (1 + 1e-9))
    p_end, R_end, _ = c.kin.fk_jacobian(cmds[-1])
    assert np.linalg.norm(p_end - p[0].numpy()) < 1e-3
    assert np.degrees(np.arccos(np.clip((np.trace(R[0].numpy().T @ R_end) - 1) / 2, -1, 1))) < 0.5
    np.testing.assert_allclose(c._p, c.kin.fk_jacobian(c._q)[0], atol=1e-12)  # the desired palm is the FK
    with pytest.raises(ConfigError, match="key 'approach': unknown choice 'cartesian'"):
        MotionConfig(approach="cartesian")
    for bad in (0.0, 1.5):
        with pytest.raises(ConfigError, match="key 'joint_speed_fraction': expected a fraction in"):
            MotionConfig(joint_speed_fraction=bad)


def test_log_rotations_is_log_rotation_batched(chain_ik):
    from torchcatch.catching.online import _exp_rotation, _log_rotation, _log_rotations

    rng = np.random.default_rng(3)
    r = rng.standard_normal((40, 3))
    r *= (rng.uniform(0.0, math.pi, 40) / np.linalg.norm(r, axis=1))[:, None]
    r[0] = 0.0
    r[1] *= (math.pi - 1e-9) / np.linalg.norm(r[1])  # a half turn: the axis only up to its sign
    R = np.stack([_exp_rotation(x) for x in r])
    out = _log_rotations(R)
    ref = np.stack([_log_rotation(x) for x in R])
    np.testing.assert_allclose(out[2:], ref[2:], atol=1e-9)
    np.testing.assert_allclose(out[0], 0.0, atol=1e-12)
    assert min(np.abs(out[1] - ref[1]).max(), np.abs(out[1] + ref[1]).max()) < 1e-6


def test_grasp_samples_give_a_feasible_target_timed_by_the_joint_check(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, JointReachConfig, true_flight_slices
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    cfg = CatcherConfig(joint_reach=JointReachConfig(samples=200))
    c = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg)
    c.reset(c.home)
    assert c._samples.shape[1] == 9 and 50 < c._samples.shape[0] <= 200
    np.testing.assert_array_equal(c._samples, planner.grasp_samples(200, seed=planner.cfg.seed))
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    ts, P, R, V = (x.numpy() for x in true_flight_slices(cfg, flight))
    p_arm, R_arm, J = c.kin.fk_jacobian(c.q_cmd)
    choice = c._sampled_slice(ts, P, R, V, 0.0, p_arm, R_arm, J)
    assert choice is not None
    k, lead = choice.k, cfg.motion.arrival_lead
    assert choice.t == ts[k] > lead
    # a feasible catching pose by the planner's own rule, within the arm's reach ...
    eta = choice.eta
    assert planner.pose_feasible(eta, torch.from_numpy(P[k]), torch.from_numpy(R[k]), torch.from_numpy(V[k]))
    assert c._within_reach(eta)
    # ... timed as the planner's candidates are: its excess is the DLS check's
    needs = np.full(1, np.inf)
    c._first_in_time(eta.numpy()[None], np.array([choice.t - lead]), needs)
    assert np.isfinite(needs[0]) and choice.excess == pytest.approx(needs[0] - (choice.t - lead), abs=1e-12)
    # nearer in joint time than the ascent's optimum on its slice (the pose it stands in for)
    hand = torch.from_numpy(np.concatenate((p_arm, R_arm[:, 0], R_arm[:, 1])))
    plan = planner.plan(*(torch.from_numpy(x) for x in (ts, P, R, V)), hand)
    best = np.full(1, np.inf)
    c._first_in_time(plan.slice_eta[k].double().numpy()[None], np.array([-1.0]), best)
    assert needs[0] <= best[0]
    # no slice with time left: nothing
    assert c._sampled_slice(ts, P, R, V, float(ts[-1]), p_arm, R_arm, J) is None
    off = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig())
    assert off._samples is None
    for bad in (-1, 2.5, True):
        with pytest.raises(ConfigError, match="key 'samples': expected an int >= 0"):
            JointReachConfig(samples=bad)
    with pytest.raises(ConfigError, match="key 'sample_checks'"):
        JointReachConfig(sample_checks=0)


def _plan_at(eta, t):
    """A one-slice feasible PlanResult at pose ``eta (9,)`` and time ``t``."""
    from torchcatch.catching.planner import PlanResult

    one = torch.ones(1, dtype=torch.float64)
    return PlanResult(
        eta=eta, t=t, log_likelihood=0.0, index=0, feasible=True, slice_eta=eta[None], slice_start=eta[None],
        slice_log_likelihood=0 * one, slice_grasp_log_prob=0 * one, slice_reach_log_prob=0 * one,
        slice_palm_cos=one, slice_feasible=torch.ones(1, dtype=torch.bool), slice_kept=one,
    )  # fmt: skip


def test_a_plan_is_followed_only_if_the_joints_get_there_in_time(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, JointReachConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import pose9_from_pR

    chain, planner, cds = parts
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig())
    catcher.reset(catcher.home)
    q_far = torch.tensor(IIWA_HOME, dtype=torch.float64) + torch.tensor([1.2, 0.3, 0.0, -0.4, 0.0, 0.0, 0.0])
    p, R = chain.fk(q_far[None])
    eta = pose9_from_pR(p[0], R[0])
    p_home, _ = chain.fk(torch.tensor(IIWA_HOME, dtype=torch.float64)[None])
    assert float((p[0] - p_home[0]).norm()) > 0.5
    lead = catcher.cfg.motion.arrival_lead
    soon = lead + 0.08  # 0.5 m and more in 80 ms: no configuration of the arm gets there
    late = lead + 2.0
    assert catcher._reachable_slice(_plan_at(eta, soon), np.array([soon]), 0.0) is None
    chosen = catcher._reachable_slice(_plan_at(eta, late), np.array([late]), 0.0)
    assert chosen is not None and chosen[0] == pytest.approx(late)
    assert catcher._reachable_slice(_plan_at(eta, late), np.array([late]), late - lead + 0.01) is None  # past
    off = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig(joint_reach=None))
    assert off._reachable_slice(_plan_at(eta, soon), np.array([soon]), 0.0)[0] == pytest.approx(soon)
    with pytest.raises(ConfigError, match="key 'speed_fraction'"):
        JointReachConfig(speed_fraction=0.0)


def test_follow_late_lets_a_correction_be_late_by_that_much_and_no_more(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, JointReachConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import pose9_from_pR

    chain, planner, cds = parts
    cfg = CatcherConfig(follow_object=True, follow_late=0.1, joint_reach=JointReachConfig(speed_fraction=1.0))
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg)
    catcher.reset(catcher.home)
    q_far = torch.tensor(IIWA_HOME, dtype=torch.float64) + torch.tensor([0.8, 0.3, 0.0, -0.4, 0.0, 0.0, 0.0])
    p, R = chain.fk(q_far[None])
    eta = pose9_from_pR(p[0], R[0]).numpy()
    needs = np.full(1, np.inf)
    catcher._first_in_time(eta[None], np.zeros(1), needs)
    need, lead = float(needs[0]), catcher.cfg.motion.arrival_lead
    assert 0.2 < need < 1.0
    assert catcher._in_time(eta, lead + need + 0.01, 0.0)
    short = lead + need - 0.05  # the joints need 50 ms more than the time left
    assert not catcher._in_time(eta, short, 0.0)
    assert catcher._in_time(eta, short, 0.0, late=cfg.follow_late)
    assert not catcher._in_time(eta, lead + need - 0.15, 0.0, late=cfg.follow_late)
    assert catcher._in_time(eta, lead, 0.0, late=math.inf)  # any correction the IK converges to
    for bad in (-0.01, math.nan):
        with pytest.raises(ConfigError, match="key 'follow_late': expected a time >= 0"):
            CatcherConfig(follow_late=bad)


def test_target_slack_takes_a_replacement_no_later_than_a_late_target(parts, seds):
    """With a target the arm is late for, ``target_slack`` lets a plan replace it if it is no later than the
    target plus the slack; without it (None) only plans in time do; with a target in time nothing changes."""
    from torchcatch.catching.online import Catcher, CatcherConfig, JointReachConfig, Target
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import pose9_from_pR

    chain, planner, cds = parts

    def pose(dq):
        p, R = chain.fk((torch.tensor(IIWA_HOME, dtype=torch.float64) + torch.tensor(dq))[None])
        return p[0], R[0], pose9_from_pR(p[0], R[0])

    slack = 0.02
    with_slack = CatcherConfig(joint_reach=JointReachConfig(target_slack=slack))
    catchers = {
        k: Catcher(chain, planner, BallisticModel(), seds, seds, cds, c)
        for k, c in (("slack", with_slack), ("strict", CatcherConfig()))
    }
    p_t, R_t, eta_t = pose([0.8, 0.3, 0.0, -0.4, 0.0, 0.0, 0.0])  # the target
    _, _, eta_n = pose([0.7, 0.3, 0.0, -0.4, 0.0, 0.0, 0.0])  # a nearer new plan
    c = catchers["slack"]
    c.reset(c.home)
    lead = c.cfg.motion.arrival_lead
    needs = np.full(2, np.inf)
    c._first_in_time(np.stack([eta_t.numpy(), eta_n.numpy()]), np.full(2, -np.inf), needs)
    need_t, need_n = needs
    assert 0.2 < need_n < need_t < 1.0
    t_star = lead + need_t - 0.1  # the target is 0.1 s late by the joint check
    for c in catchers.values():
        c.reset(c.home)
        c.target = Target(p_t, R_t, t_star, None)
    # The new plan at t_n is later than its time left by need_n - (t_n - lead): pick it 0.1 + slack / 2 late
    # (no later than the target plus the slack) and 0.1 + 2 slack late (later).
    ok_t, late_t = lead + need_n - 0.1 - slack / 2, lead + need_n - 0.1 - 2 * slack
    chosen = catchers["slack"]._reachable_slice(_plan_at(eta_n, ok_t), np.array([ok_t]), 0.0)
    assert chosen is not None and chosen.t == pytest.approx(ok_t)
    assert catchers["slack"]._reachable_slice(_plan_at(eta_n, late_t), np.array([late_t]), 0.0) is None
    assert catchers["strict"]._reachable_slice(_plan_at(eta_n, ok_t), np.array([ok_t]), 0.0) is None
    # A target in time: the slack gives no lateness.
    c = catchers["slack"]
    c.reset(c.home)
    c.target = Target(p_t, R_t, lead + need_t + 0.2, None)
    assert c._target_allowance(0.0) == 0.0
    for bad in (math.nan, True, "0.1"):
        with pytest.raises(ConfigError, match="key 'target_slack': expected null or a time"):
            JointReachConfig(target_slack=bad)


def test_without_a_target_the_least_late_pose_is_taken_up_to_first_target_excess(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, JointReachConfig, Target
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import pose9_from_pR

    chain, planner, cds = parts
    cfg = CatcherConfig(joint_reach=JointReachConfig(first_target_excess=0.1))
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg)
    catcher.reset(catcher.home)
    q_far = torch.tensor(IIWA_HOME, dtype=torch.float64) + torch.tensor([0.8, 0.3, 0.0, -0.4, 0.0, 0.0, 0.0])
    p, R = chain.fk(q_far[None])
    eta = pose9_from_pR(p[0], R[0])
    needs = np.full(1, np.inf)
    assert catcher._first_in_time(eta.numpy()[None], np.zeros(1), needs) == -1
    need, lead = float(needs[0]), catcher.cfg.motion.arrival_lead
    assert (
        0.2 < need < 1.0
    )  # the slowest joint at its limit (the DLS finds a configuration nearer than q_far)
    a_bit_late, too_late = lead + need - 0.05, lead + need - 0.15
    chosen = catcher._reachable_slice(_plan_at(eta, a_bit_late), np.array([a_bit_late]), 0.0)
    assert chosen is not None and chosen[0] == pytest.approx(a_bit_late)
    assert catcher._reachable_slice(_plan_at(eta, too_late), np.array([too_late]), 0.0) is None
    # With a target the arm is already moving: a late pose does not replace it.
    catcher.target = Target(p[0], R[0], 1.0, None)
    assert catcher._reachable_slice(_plan_at(eta, a_bit_late), np.array([a_bit_late]), 0.0) is None
    default = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig())
    default.reset(default.home)
    assert default._reachable_slice(_plan_at(eta, a_bit_late), np.array([a_bit_late]), 0.0) is None
    with pytest.raises(ConfigError, match="key 'first_target_excess'"):
        JointReachConfig(first_target_excess=-0.1)


def test_a_flight_through_the_grasp_space_is_catchable_and_one_thrown_away_is_not(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig())
    catcher.reset(catcher.home)
    toward = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    away = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([-4.5, 0.0, 2.5]), np.zeros(3),
                          density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    assert catcher.catchable(toward)
    assert not catcher.catchable(away)


def test_palm_velocity_grasp_point_is_the_velocity_of_the_object_point_at_the_mean_grasp(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, point_velocity, true_flight_slices
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    w, means = planner.grasp.weights.double(), planner.grasp.means[:, :3].double()
    r = planner.grasp_point
    np.testing.assert_allclose(r, ((w[:, None] * means).sum(0) / w.sum()).numpy(), atol=1e-12)
    assert np.linalg.norm(r) > 0.05  # up the handle: spin moves it
    # A hammer lying on its side, spun at 12 rad/s about the vertical: the handle sweeps round.
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.array([0.0, 0.0, 12.0]),
                            q0=np.array([1.0, 1.0, 0.0, 0.0]) / math.sqrt(2.0), density=0.0, viscosity=0.0,
                            max_time=0.8)  # fmt: skip
    cfg = CatcherConfig(palm_velocity="grasp_point")
    ts, ps, Rs, vs = true_flight_slices(cfg, flight, grasp_point=r)
    _, _, _, v_frame = true_flight_slices(CatcherConfig(), flight)
    # Ground truth: central differences of the point's path p + R r on the flight's own 2 ms grid.
    t = np.asarray(flight.t)
    h = t[1] - t[0]
    k = np.rint(ts.numpy() / h).astype(int)
    k = k[(k > 0) & (k < t.shape[0] - 1)]
    Rq = quat_to_matrix(torch.as_tensor(np.asarray(flight.quat))).numpy()
    path = np.asarray(flight.pos) + Rq @ r
    fd = (path[k + 1] - path[k - 1]) / (2 * h)
    rows = np.searchsorted(np.rint(ts.numpy() / h).astype(int), k)
    np.testing.assert_allclose(vs.numpy()[rows], fd, atol=2e-3)
    assert float(np.abs(vs - v_frame).max()) > 0.5
    # The same velocity in the loop (forecast states) and unchanged by the quaternion's scale.
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg)
    zeta = np.concatenate([flight.pos, flight.quat, flight.vel, flight.quat_dot], axis=-1)[k]
    np.testing.assert_allclose(catcher._palm_velocity(zeta, Rq[k]), fd, atol=2e-3)
    scaled = point_velocity(zeta[:, 7:10], 2.0 * zeta[:, 3:7], 2.0 * zeta[:, 10:14], Rq[k], r)
    np.testing.assert_allclose(scaled, catcher._palm_velocity(zeta, Rq[k]), atol=1e-12)
    # The default is the paper's: the frame's velocity.
    default = Catcher(chain, planner, BallisticModel(), seds, seds, cds, CatcherConfig())
    np.testing.assert_array_equal(default._palm_velocity(zeta, Rq[k]), zeta[:, 7:10])
    with pytest.raises(ConfigError, match="needs the grasp_point"):
        true_flight_slices(cfg, flight)
    with pytest.raises(
        ConfigError, match="key 'palm_velocity': unknown choice 'com'; valid choices: 'object'"
    ):
        CatcherConfig(palm_velocity="com")


def test_follow_object_moves_the_target_with_the_object_and_keeps_the_grasp(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, Target, _quat_matrices, true_flight_slices
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import axis_angle_to_matrix, gram_schmidt, matrix_to_quat, quat_to_matrix
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    cfg = CatcherConfig(follow_object=True)
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg)
    catcher.reset(catcher.home)
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    ts, ps, Rs, vs = true_flight_slices(cfg, flight)
    p_arm, R_arm, _ = catcher.kin.fk_jacobian(catcher.home)
    plan = planner.plan(ts, ps, Rs, vs, torch.from_numpy(np.concatenate((p_arm, R_arm[:, 0], R_arm[:, 1]))))
    k = int(plan.index)
    assert plan.feasible
    eta = plan.eta.to(torch.float64)

    def set_target() -> None:
        catcher.target = Target(p=eta[:3].clone(), R=gram_schmidt(eta[3:6], eta[6:9]), t=float(ts[k]), plan=plan,
                                object_p=ps[k].numpy().copy(), object_R=Rs[k].numpy().copy())  # fmt: skip

    # the new forecast: the object 1.5 cm further along y and turned 3 deg about z at every slice
    D = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.radians(3.0)], dtype=torch.float64)).numpy()
    q = np.asarray(flight.quat)
    zeta = np.concatenate([flight.pos, q, flight.vel, flight.quat_dot], axis=-1)
    times = np.asarray(flight.t)
    keep = np.isin(times, ts.numpy())
    times, zeta = times[keep], zeta[keep]
    shift = np.array([0.0, 0.015, 0.0])
    Rq = _quat_matrices(zeta[:, 3:7])
    moved = zeta.copy()
    moved[:, :3] += shift
    moved[:, 3:7] = matrix_to_quat(torch.from_numpy(D @ Rq)).numpy()  # each slice turned by D
    set_target()
    # the arm already at the target (its joints from the IK), so a small correction is in time
    e = eta.numpy()
    catcher.q_cmd = catcher.kin.dls_step(
        catcher.home, e[:3], gram_schmidt(eta[3:6], eta[6:9]).numpy(), iters=300
    )
    assert catcher._in_time(e, float(ts[k]), 0.0)
    assert catcher._follow_object(times, moved, 0.0)
    assert catcher._follow_outcome == "moved"
    tgt = catcher.target
    j = int(np.argmin(np.abs(times - float(ts[k]))))
    R_new = quat_to_matrix(torch.from_numpy(moved[j, 3:7])).numpy()
    # the same palm pose relative to the object
    rel_old = Rs[k].numpy().T @ (eta[:3].numpy() - ps[k].numpy())
    rel_new = R_new.T @ (tgt.p.numpy() - moved[j, :3])
    np.testing.assert_allclose(rel_new, rel_old, atol=1e-9)
    R_old = gram_schmidt(eta[3:6], eta[6:9]).numpy()
    np.testing.assert_allclose(R_new.T @ tgt.R.numpy(), Rs[k].numpy().T @ R_old, atol=1e-9)
    assert tgt.t == pytest.approx(float(ts[k]))
    # an object now predicted 1 m away cannot be followed in time: the target stays
    set_target()
    far = zeta.copy()
    far[:, :3] += np.array([0.0, 1.0, 0.0])
    before = catcher.target
    assert not catcher._follow_object(times, far, 0.0)
    assert catcher.target is before
    assert catcher._follow_outcome == "out_of_reach"  # the reason the trace records
    set_target()
    assert not catcher._follow_object(times, zeta, 0.0)  # the forecast did not move
    assert catcher._follow_outcome == "unchanged"


def test_follow_palm_d_lets_a_correction_leave_the_planners_palm_cone(parts, seds):
    """A correction whose moved grasp breaks only the planner's palm cone (the forecast turned the object, its
    flight unchanged) is refused by default and taken with ``follow_palm_d`` below its palm cosine."""
    from torchcatch.catching.online import Catcher, CatcherConfig, Target, _quat_matrices, true_flight_slices
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import axis_angle_to_matrix, gram_schmidt, matrix_to_quat
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    planner = planner.with_search_options(palm_d=0.5)  # the paper's cone (the fixture's is all but open)
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    cfg = CatcherConfig(follow_object=True)
    ts, ps, Rs, vs = true_flight_slices(cfg, flight)
    catcher = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg)
    catcher.reset(catcher.home)
    p_arm, R_arm, _ = catcher.kin.fk_jacobian(catcher.home)
    plan = planner.plan(ts, ps, Rs, vs, torch.from_numpy(np.concatenate((p_arm, R_arm[:, 0], R_arm[:, 1]))))
    k = int(plan.index)
    assert plan.feasible
    eta = plan.eta.to(torch.float64)
    R_t = gram_schmidt(eta[3:6], eta[6:9])
    times = np.asarray(flight.t)
    keep = np.isin(times, ts.numpy())
    zeta = np.concatenate(
        [np.asarray(x) for x in (flight.pos, flight.quat, flight.vel, flight.quat_dot)], axis=-1
    )
    zeta, times = zeta[keep], times[keep]
    Rq = _quat_matrices(zeta[:, 3:7])
    # the forecast turns the object about its own position; its flight (and so eq. 12's velocity) stays
    found = None
    for deg in range(10, 90, 5):
        for axis in np.eye(3):
            D = axis_angle_to_matrix(torch.from_numpy(axis * math.radians(deg))).numpy()
            p_new = D @ (eta[:3].numpy() - ps[k].numpy()) + ps[k].numpy()
            e_new = np.concatenate((p_new, (D @ R_t.numpy())[:, 0], (D @ R_t.numpy())[:, 1]))
            fig = planner.pose_figures(e_new, ps[k], D @ Rs[k].numpy(), vs[k])
            if fig.failed == ("palm",) and fig.palm_cos > 0.1:
                found = D, fig
                break
        if found:
            break
    assert found is not None, "no turn of the object leaves only the palm cone broken"
    D, fig = found
    turned = zeta.copy()
    turned[:, 3:7] = matrix_to_quat(torch.from_numpy(D @ Rq)).numpy()
    q_at = catcher.kin.dls_step(catcher.home, eta[:3].numpy(), R_t.numpy(), iters=300)
    for follow_palm_d, moved in ((None, False), (fig.palm_cos + 0.05, False), (fig.palm_cos - 0.05, True)):
        c = Catcher(chain, planner, BallisticModel(), seds, seds, cds,
                    CatcherConfig(follow_object=True, follow_palm_d=follow_palm_d))  # fmt: skip
        c.reset(c.home)
        c.q_cmd = q_at.copy()  # the arm at the target: the turn is in time (0.4 s and more left)
        c.target = Target(p=eta[:3].clone(), R=R_t.clone(), t=float(ts[k]), plan=plan,
                          object_p=ps[k].numpy().copy(), object_R=Rs[k].numpy().copy())  # fmt: skip
        assert c._follow_object(times, turned, 0.0) == moved, (follow_palm_d, c._follow_outcome)
        assert c._follow_outcome == ("moved" if moved else "infeasible")
        if moved:  # the grasp kept, turned with the object
            np.testing.assert_allclose(c.target.R.numpy(), D @ R_t.numpy(), atol=1e-9)
    for bad in (1.5, -1.01, float("nan")):
        with pytest.raises(
            ConfigError, match="key 'follow_palm_d': expected null or a cosine in \\[-1, 1\\]"
        ):
            CatcherConfig(follow_palm_d=bad)


def test_loop_trace_records_each_decision_and_tick_and_changes_nothing(parts, seds):
    """With a LoopTrace the loop records what it decided at each measurement (the target after it, the object
    pose at t* it was set on and this measurement's forecast of it) and the commanded palm's offset from the
    target at each tick; the joint commands are those of the loop without it, and reset starts a new trace."""
    from torchcatch.catching.online import DECISIONS, FOLLOW_OUTCOMES, Catcher, JointReachConfig, LoopTrace
    from torchcatch.flight import BallisticModel
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    cfg = CatcherConfig(forecast_source="truth", forecast_dt=0.01, forecast_horizon=0.8,
                        joint_reach=JointReachConfig(first_target_excess=1.0))  # fmt: skip
    steps, runs = 300, {}
    for traced in (False, True):
        c = Catcher(chain, planner, BallisticModel(), seds, seds, cds, cfg, seed=0)
        c.trace = LoopTrace() if traced else None
        c.reset(c.home, seed=0)
        c.set_true_flight(flight)
        qs, with_target = [], 0
        for i in range(steps):
            t = i * cfg.control_dt
            k = int(round(t / flight.timestep))
            qs.append(c.tick(t, flight.pos[k], flight.quat[k]).q.copy())
            with_target += c.target is not None
        runs[traced] = (c, np.asarray(qs), with_target)
    np.testing.assert_array_equal(runs[False][1], runs[True][1])
    c, _, with_target = runs[True]
    decisions = c.trace.decisions
    kinds = {d["kind"] for d in decisions}
    assert (
        {"set", "no_slices", "frozen"} <= kinds <= set(DECISIONS)
    )  # a target, then no slice in time, then frozen
    assert all(a["t"] < b["t"] for a, b in zip(decisions, decisions[1:], strict=False))
    sets = [d for d in decisions if d["kind"] == "set"]
    assert sets and all("excess" in d for d in sets)
    # a refused plan's least late candidate is late (else it would have been taken)
    assert all(d["excess"] > 0 for d in decisions if d["kind"] == "not_in_time" and "excess" in d)
    assert all(d["follow"] in FOLLOW_OUTCOMES for d in decisions if "follow" in d)
    assert all(("follow_failed" in d) == (d.get("follow") == "infeasible") for d in decisions)
    last = [d for d in decisions if d["kind"] in ("set", "followed")][-1]
    assert last["t_star"] == c.target.t
    np.testing.assert_array_equal(last["palm_p"], c.target.p.numpy())
    # Told the true flight, the forecast object pose at t* (the target's and each measurement's) is the flight's.
    n_newest = 0
    for d in decisions[decisions.index(sets[0]) :]:
        k = int(round(d["t_star"] / flight.timestep))
        np.testing.assert_allclose(d["object_p"], flight.pos[k], atol=1e-9)
        np.testing.assert_allclose(d["object_R"], _quat_matrices(flight.quat[k : k + 1])[0], atol=1e-9)
        if d["newest_p"] is not None:
            n_newest += 1
            assert abs(d["newest_t"] - d["t_star"]) <= 0.5 * cfg.forecast_dt + 1e-9
            np.testing.assert_allclose(
                d["newest_p"], flight.pos[int(round(d["newest_t"] / flight.timestep))], atol=1e-9
            )
    assert n_newest > 0
    assert len(c.trace.ticks) == with_target
    t, dist, angle = np.asarray(c.trace.ticks).T
    assert np.all(np.diff(t) > 0) and np.all(dist >= 0) and np.all((angle >= 0) & (angle <= 180))
    c.reset(c.home)
    assert c.trace.decisions == [] and c.trace.ticks == []


class _StartSpy:
    """The real planner, with the hand pose each ``plan`` call started from kept (a spy, not a stand-in)."""

    def __init__(self, planner):
        self._planner, self.hands = planner, []

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def plan(self, forecast_t, obj_p, obj_R, obj_v, hand_eta):
        self.hands.append(np.array(hand_eta, dtype=np.float64))
        return self._planner.plan(forecast_t, obj_p, obj_R, obj_v, hand_eta)


def test_restart_search_plans_again_from_the_next_reach_mean_while_there_is_no_target(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig, Target
    from torchcatch.flight import BallisticModel
    from torchcatch.robot import JointLimits
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    z = np.concatenate([flight.pos[0], flight.quat[0]])

    def run(spy, restart, times):
        cfg = CatcherConfig(forecast_source="truth", restart_search=restart)
        c = Catcher(chain, spy, BallisticModel(), seds, seds, cds, cfg, seed=0)
        c.set_true_flight(flight)
        calls = []
        for t in times:
            before = len(spy.hands)
            assert c.on_measurement(t, z)
            calls.append(len(spy.hands) - before)
        return c, calls

    # a palm cone of 4 deg: nothing is feasible from any start, so each measurement restarts once
    spy = _StartSpy(planner.with_search_options(palm_d=0.9975))
    times = [0.1, 0.104, 0.108, 0.112]
    c, calls = run(spy, True, times)
    assert calls == [2, 2, 2, 2] and c.n_restarted == 0 and not c.ever_feasible
    p, R, _ = c.kin.fk_jacobian(c.home)
    home = np.concatenate((p, R[:, 0], R[:, 1]))
    means = planner.reach.means.to(torch.float64).numpy()
    # the reach components' means, nearest the ready palm first, one after the other
    order = np.argsort(((means - home) ** 2).sum(axis=1), kind="stable")
    np.testing.assert_array_equal(np.stack(spy.hands[1::2]), means[order[: len(times)]])
    np.testing.assert_allclose(spy.hands[0], home, atol=1e-12)  # the first start: the arm's palm
    # off: one plan a measurement
    _, calls = run(_StartSpy(planner.with_search_options(palm_d=0.9975)), False, times)
    assert calls == [1] * len(times)
    # with a target the arm keeps it (follow_object corrects it): no restart
    spy = _StartSpy(planner.with_search_options(palm_d=0.9975))
    cfg = CatcherConfig(forecast_source="truth", restart_search=True, palm_speed=None)  # plan on every slice
    c = Catcher(chain, spy, BallisticModel(), seds, seds, cds, cfg, seed=0)
    c.set_true_flight(flight)
    eye = torch.eye(3, dtype=torch.float64)
    c.target = Target(p=torch.from_numpy(home[:3].copy()), R=eye, t=0.6, plan=None)
    assert c.on_measurement(0.1, z) and len(spy.hands) == 1
    # a feasible plan from the arm's palm that the arm gets to in time (fast joints): none either
    spy = _StartSpy(planner)
    cfg = CatcherConfig(forecast_source="truth", restart_search=True, limits=JointLimits(velocity=[20.0] * 7))
    c = Catcher(chain, spy, BallisticModel(), seds, seds, cds, cfg, seed=0)
    c.set_true_flight(flight)
    assert c.on_measurement(0.1, z) and len(spy.hands) == 1
    assert c.target is not None and c.n_restarted == 0


def test_restart_search_plans_again_when_no_feasible_slice_is_in_time(parts, seds):
    from torchcatch.catching.online import Catcher, CatcherConfig
    from torchcatch.flight import BallisticModel
    from torchcatch.robot import JointLimits
    from torchcatch.sim.throws import simulate_throw

    chain, planner, cds = parts
    flight = simulate_throw("hammer", np.array([-2.0, 0.0, 0.9]), np.array([4.5, 0.0, 2.5]), np.zeros(3),
                            density=0.0, viscosity=0.0, max_time=0.8)  # fmt: skip
    z = np.concatenate([flight.pos[0], flight.quat[0]])
    slow = JointLimits(velocity=[0.05] * 7)  # every feasible pose is seconds away for these joints
    for restart, per_measurement in ((True, 2), (False, 1)):
        spy = _StartSpy(planner)
        cfg = CatcherConfig(forecast_source="truth", restart_search=restart, limits=slow)
        c = Catcher(chain, spy, BallisticModel(), seds, seds, cds, cfg, seed=0)
        c.set_true_flight(flight)
        for t in (0.1, 0.104, 0.108):
            before = len(spy.hands)
            assert c.on_measurement(t, z)
            assert len(spy.hands) - before == per_measurement  # the palm's plan is feasible: one restart
        assert c.ever_feasible and c.target is None and c.n_not_in_time == 3 and c.n_restarted == 0
        if restart:
            np.testing.assert_array_equal(np.stack(spy.hands[1::2]), c._reach_starts()[1:4])
