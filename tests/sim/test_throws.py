"""Throw simulator: ballistic ground truth in vacuum, measurable aerodynamics in air, moving water."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import torch

from torchcatch.config import from_dict
from torchcatch.exceptions import ConfigError, ShapeError, UnknownNameError
from torchcatch.geometry import quat_to_matrix
from torchcatch.sim.objects import get_object, object_names
from torchcatch.sim.throws import (
    PAPER_SIM,
    TABLE1,
    Range3,
    ThrowAim,
    ThrowConfig,
    aim_throw,
    ballistic_deviation,
    resolve_ranges,
    sample_throw,
    simulate_throw,
)

G = np.array([0.0, 0.0, -9.81])
X0, V0, W0 = np.array([-2.5, 0.15, 0.8]), np.array([5.0, 0.1, 3.0]), np.array([4.0, -7.0, 9.0])


def _com_parabola_error(name: str, timestep: float) -> float:
    f = simulate_throw(name, X0, V0, W0, density=0.0, viscosity=0.0, max_time=0.6, stop_below_z=None,
                       timestep=timestep)  # fmt: skip
    com0 = f.com[0]
    vcom0 = V0 + np.cross(W0, com0 - X0)  # rigid at release, the water included
    expected = com0 + np.outer(f.t, vcom0) + 0.5 * np.outer(f.t**2, G)
    return float(np.abs(f.com - expected).max())


@pytest.mark.parametrize("name", object_names())
def test_in_vacuum_the_centre_of_mass_follows_the_parabola(name: str) -> None:
    # MuJoCo's RK4 converges at second order on a spinning free body (its quaternion update); the
    # error is tens of micrometres at 2 ms over 0.6 s, far below mocap noise, and shrinks 4x per halving.
    e1, e2 = _com_parabola_error(name, 0.001), _com_parabola_error(name, 0.0005)
    assert e2 < 1e-5
    assert e1 / e2 > 3.0


@pytest.mark.parametrize("name", ["hammer", "racket", "box"])
def test_in_vacuum_angular_momentum_about_the_com_is_conserved(name: str) -> None:
    spec = get_object(name)
    f = simulate_throw(name, X0, V0, W0, density=0.0, viscosity=0.0, max_time=0.6, stop_below_z=None,
                       timestep=0.0005)  # fmt: skip
    R = quat_to_matrix(torch.as_tensor(f.quat)).numpy()
    inertia = spec.inertia.numpy()  # about the COM, measurement-frame axes
    L = np.einsum("tij,jk,tlk,tl->ti", R, inertia, R, f.omega)
    assert np.abs(L - L[0]).max() < 1e-4 * np.abs(L[0]).max()


def test_initial_state_is_that_of_the_measurement_frame() -> None:
    q0 = np.array([0.9, 0.1, -0.3, 0.2])
    q0 /= np.linalg.norm(q0)
    f = simulate_throw("racket", X0, V0, W0, q0=q0)
    assert np.allclose(f.pos[0], X0) and np.allclose(f.vel[0], V0)
    assert np.allclose(f.omega[0], W0) and np.allclose(f.quat[0], q0)
    assert f.t[0] == 0.0


@pytest.mark.parametrize("name", ["hammer", "bottle", "box"])
def test_true_derivatives_match_finite_differences(name: str) -> None:
    f = simulate_throw(name, X0, V0, W0, timestep=0.001, max_time=0.5)

    def fd(x: np.ndarray) -> np.ndarray:
        return (x[2:] - x[:-2]) / (2 * f.timestep)

    # Central differences are exact to O(dt^2 * third derivative); these bounds are ~10x what is seen.
    assert np.abs(fd(f.pos) - f.vel[1:-1]).max() < 1e-4
    assert np.abs(fd(f.vel) - f.acc[1:-1]).max() < 1e-3
    assert np.abs(fd(f.quat) - f.quat_dot[1:-1]).max() < 1e-3
    assert np.abs(fd(f.quat_dot) - f.quat_ddot[1:-1]).max() < 1e-2
    assert f.xi.shape == f.xi_dot.shape == f.xi_ddot.shape == (len(f), 7)


def test_flight_ends_before_the_measurement_frame_goes_below_ground() -> None:
    f = simulate_throw("hammer", X0, V0, W0, max_time=3.0)
    assert f.pos[-1, 2] >= 0.0
    nxt = f.pos[-1] + f.vel[-1] * f.timestep  # the next step is below
    assert nxt[2] < 0.05
    assert f.t[-1] < 3.0
    g = simulate_throw("hammer", X0, V0, W0, max_time=0.2)
    assert g.t[-1] == pytest.approx(0.2)


@pytest.mark.parametrize("name", ["bottle", "racket", "box"])
def test_in_air_bottle_racket_and_box_fly_off_the_ballistic_path(name: str) -> None:
    rng = np.random.default_rng(7)
    cfg = ThrowConfig()
    devs = [ballistic_deviation(name, sample_throw(name, cfg, rng)) for _ in range(3)]
    assert min(devs) >= 0.03


def test_fluid_off_gives_no_deviation() -> None:
    init = sample_throw("bottle", ThrowConfig(), np.random.default_rng(0))
    assert ballistic_deviation("bottle", init, density=0.0, viscosity=0.0) == 0.0


def test_the_water_moves_and_changes_the_mass_distribution() -> None:
    f = simulate_throw(
        "water_bottle", X0, V0, W0, density=0.0, viscosity=0.0, max_time=0.6, stop_below_z=None
    )
    assert np.ptp(f.internal_qpos, axis=0).max() > 0.02  # centimetres inside the bottle
    # The centre of mass moves relative to the bottle: the mass distribution changes in flight.
    R = quat_to_matrix(torch.as_tensor(f.quat)).numpy()
    com_local = np.einsum("tji,tj->ti", R, f.com - f.pos)
    assert np.ptp(com_local, axis=0).max() > 0.01
    # Without spin or drag the bottle is in free fall and the weightless water stays where it was.
    still = simulate_throw("water_bottle", X0, V0, np.zeros(3), density=0.0, viscosity=0.0, max_time=0.6,
                           stop_below_z=None)  # fmt: skip
    assert np.ptp(still.internal_qpos, axis=0).max() < 1e-9


def test_water_sloshing_changes_the_measured_rotation() -> None:
    # Two throws that differ only in where the water starts: different rotations after 0.5 s.
    a = simulate_throw("water_bottle", X0, V0, W0, internal_qpos=[0, 0, -0.08], max_time=0.5)
    b = simulate_throw("water_bottle", X0, V0, W0, internal_qpos=[0, 0, 0.08], max_time=0.5)
    angle = 2 * np.arccos(min(1.0, abs(float(a.quat[-1] @ b.quat[-1]))))
    assert angle > np.radians(5)


def test_sampling_is_seeded_and_within_the_ranges() -> None:
    cfg = ThrowConfig(preset="table1", velocity_of="measurement")
    a = [sample_throw("box", cfg, np.random.default_rng(3)) for _ in range(2)]
    assert np.array_equal(a[0].x0, a[1].x0) and np.array_equal(a[0].q0, a[1].q0)
    rng = np.random.default_rng(4)
    for _ in range(50):
        init = sample_throw("box", cfg, rng)
        for vec, rg in ((init.x0, TABLE1["box"].position), (init.v0, TABLE1["box"].velocity),
                        (init.w0, TABLE1["box"].angular_velocity)):  # fmt: skip
            assert (vec >= np.array(rg.low)).all() and (vec <= np.array(rg.high)).all()
        angle = 2 * np.degrees(np.arccos(np.clip(init.q0[0], -1, 1)))
        assert angle <= cfg.orientation_spread_deg + 1e-9


@pytest.mark.parametrize("name", ["hammer", "water_bottle"])
def test_velocity_range_of_the_centre_of_mass(name: str) -> None:
    # A degenerate range fixes the drawn velocity: the simulated centre of mass starts with it, whatever the spin.
    v_com = (5.0, 0.1, 3.0)
    cfg = ThrowConfig(velocity=Range3(v_com, v_com), angular_velocity=Range3((9, -8, 7), (9, -8, 7)))
    init = sample_throw(name, cfg, np.random.default_rng(0))
    f = simulate_throw(name, init.x0, init.v0, init.w0, q0=init.q0, internal_qpos=init.internal_qpos,
                       timestep=0.0005, max_time=0.01)  # fmt: skip
    com_velocity = (f.com[1] - f.com[0]) / f.timestep - 0.5 * G * f.timestep
    assert np.allclose(com_velocity, v_com, atol=0.02)
    assert (
        np.linalg.norm(init.v0 - np.array(v_com)) > 0.5
    )  # the origin's velocity differs: the frame is off the COM


def test_velocity_of_is_checked() -> None:
    with pytest.raises(ConfigError, match="velocity_of"):
        ThrowConfig(velocity_of="origin")  # type: ignore[arg-type]


def test_paper_simulation_ranges() -> None:
    assert PAPER_SIM.position.low == pytest.approx((-3.0, -0.15, 0.5))
    assert PAPER_SIM.position.high == pytest.approx((-2.0, 0.45, 1.1))
    assert PAPER_SIM.velocity.low == pytest.approx((3.0, -0.3, 2.5))
    assert PAPER_SIM.angular_velocity.high == pytest.approx((10.0, 10.0, 10.0))


def test_ranges_set_in_the_config_override_the_preset() -> None:
    cfg = from_dict(ThrowConfig, {"preset": "table1", "velocity": {"low": [1, 0, 0], "high": [2, 0, 0]}})
    r = resolve_ranges(cfg, "bottle")
    assert r.velocity.low == (1.0, 0.0, 0.0) and r.position == TABLE1["bottle"].position


def test_table1_has_no_hammer() -> None:
    with pytest.raises(ConfigError, match="preset 'table1' has no ranges for object 'hammer'.*paper_sim"):
        resolve_ranges(ThrowConfig(preset="table1"), "hammer")


def test_bad_inputs() -> None:
    with pytest.raises(ShapeError, match=r"x0 must have shape \(3,\), got \(2,\)"):
        simulate_throw("bottle", [0.0, 1.0], V0, W0)
    with pytest.raises(ShapeError, match="w0 must be finite"):
        simulate_throw("bottle", X0, V0, [np.nan, 0, 0])
    with pytest.raises(ShapeError, match=r"internal_qpos must have shape \(3,\)"):
        simulate_throw("water_bottle", X0, V0, W0, internal_qpos=[0.0])
    with pytest.raises(UnknownNameError, match="unknown object 'botle'"):
        simulate_throw("botle", X0, V0, W0)
    with pytest.raises(ConfigError, match="range low .* exceeds high"):
        Range3((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="unknown choice 'table2'; valid choices: 'paper_sim', 'table1'"):
        from_dict(ThrowConfig, {"preset": "table2"})


def _crossing(flight, plane_x: float) -> np.ndarray:
    x = flight.com[:, 0]
    k = int(np.nonzero((x[:-1] < plane_x) & (x[1:] >= plane_x))[0][0])
    w = (plane_x - x[k]) / (x[k + 1] - x[k])
    return (1 - w) * flight.com[k] + w * flight.com[k + 1]


@pytest.mark.parametrize("name", ["box", "water_bottle"])
def test_an_aimed_throw_crosses_the_window_in_air(name: str) -> None:
    # The box loses much of its speed to the air and the water moves: the aim is the simulated flight's.
    cfg = ThrowConfig(preset="table1")
    aim = ThrowAim(plane_x=-0.5, y=(-0.2, 0.2), z=(0.6, 1.0), release_z=(-50.0, 50.0))  # no clamping here
    rng = np.random.default_rng(3)
    for _ in range(3):
        init = sample_throw(name, cfg, rng)
        aimed = aim_throw(name, init, aim, rng, cfg)
        # velocity, spin, orientation, water and release distance are the drawn throw's
        for field in ("v0", "w0", "q0", "internal_qpos"):
            np.testing.assert_array_equal(getattr(aimed, field), getattr(init, field))
        assert aimed.x0[0] == init.x0[0]
        flight = simulate_throw(name, aimed.x0, aimed.v0, aimed.w0, aimed.q0, aimed.internal_qpos,
                                timestep=cfg.timestep, stop_below_z=None)  # fmt: skip
        at = _crossing(flight, aim.plane_x)
        assert -0.2 - 1e-6 <= at[1] <= 0.2 + 1e-6 and 0.6 - 1e-6 <= at[2] <= 1.0 + 1e-6, at


def test_aim_keeps_throws_that_never_reach_the_plane_and_clamps_the_release_height() -> None:
    rng = np.random.default_rng(0)
    init = sample_throw("bottle", ThrowConfig(preset="table1"), rng)
    away = dataclasses.replace(init, v0=-init.v0, w0=np.zeros(3))
    assert aim_throw("bottle", away, ThrowAim(), rng) is away
    # a window 5 m up needs a release above the allowed heights: released at the bound
    high = aim_throw("bottle", init, ThrowAim(z=(5.0, 5.5), release_z=(0.5, 2.0)), rng)
    assert high.x0[2] == 2.0
    with pytest.raises(ConfigError, match=r"aim 'z' must be \(low, high\) with low <= high"):
        ThrowAim(z=(1.0, 0.5))
    with pytest.raises(ConfigError, match="aim 'plane_x' must be a finite x"):
        ThrowAim(plane_x=float("nan"))


@pytest.mark.slow
@pytest.mark.parametrize("name", object_names())
def test_twenty_throws_take_under_ten_seconds(name: str) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    inits = [sample_throw(name, ThrowConfig(), rng) for _ in range(20)]
    t0 = time.perf_counter()
    for i in inits:
        simulate_throw(name, i.x0, i.v0, i.w0, q0=i.q0, internal_qpos=i.internal_qpos)
    assert time.perf_counter() - t0 < 10.0
