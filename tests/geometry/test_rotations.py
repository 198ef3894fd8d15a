"""Rotations against scipy.spatial.transform.Rotation, round trips, edge angles and derivatives."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from torchcatch.exceptions import DataError, ShapeError, UnknownNameError
from torchcatch.geometry import (
    angular_velocity_to_quat_rate,
    axis_angle_to_matrix,
    axis_angle_to_quat,
    matrix_to_axis_angle,
    matrix_to_quat,
    quat_angle_between,
    quat_conj,
    quat_continuity,
    quat_exp,
    quat_log,
    quat_mul,
    quat_normalize,
    quat_rate_to_angular_velocity,
    quat_slerp,
    quat_to_axis_angle,
    quat_to_matrix,
    rotation_angle_between,
)

SHAPES = [(), (5,), (2, 3)]
DTYPES = [torch.float32, torch.float64]
TOL = {torch.float32: 2e-6, torch.float64: 1e-12}


def random_rotation(shape: tuple[int, ...], seed: int) -> Rotation:
    return Rotation.random(max(1, math.prod(shape)), random_state=seed)


def wxyz(r: Rotation, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """scipy's (x, y, z, w) quaternions as (w, x, y, z) tensors of batch shape ``shape``."""
    q = r.as_quat()[:, [3, 0, 1, 2]]
    return torch.tensor(q, dtype=dtype).reshape(shape + (4,))


def as_batch(a: np.ndarray, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    return torch.tensor(a, dtype=dtype).reshape(shape + a.shape[1:])


def to_scipy(q: torch.Tensor) -> Rotation:
    return Rotation.from_quat(q.detach().double().reshape(-1, 4)[:, [1, 2, 3, 0]].numpy())


def same_up_to_sign(a: torch.Tensor, b: torch.Tensor, atol: float) -> bool:
    return bool(torch.minimum((a - b).abs().amax(-1), (a + b).abs().amax(-1)).max() <= atol)


# ----------------------------------------------------------------------------- scipy references


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_quat_to_matrix_matches_scipy(shape, dtype, seed):
    r = random_rotation(shape, seed)
    R = quat_to_matrix(wxyz(r, shape, dtype))
    assert R.shape == shape + (3, 3) and R.dtype == dtype
    torch.testing.assert_close(R, as_batch(r.as_matrix(), shape, dtype), atol=TOL[dtype], rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_matrix_to_quat_matches_scipy_with_w_nonnegative(shape, dtype, seed):
    r = random_rotation(shape, seed)
    q = matrix_to_quat(as_batch(r.as_matrix(), shape, dtype))
    assert q.shape == shape + (4,)
    assert bool((q[..., 0] >= 0).all())
    assert same_up_to_sign(q, wxyz(r, shape, dtype), TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_axis_angle_conversions_match_scipy(shape, dtype, seed):
    r = random_rotation(shape, seed)
    v = as_batch(r.as_rotvec(), shape, dtype)
    torch.testing.assert_close(
        axis_angle_to_matrix(v), as_batch(r.as_matrix(), shape, dtype), atol=TOL[dtype], rtol=0
    )
    assert same_up_to_sign(axis_angle_to_quat(v), wxyz(r, shape, dtype), TOL[dtype])
    tol = 10 * TOL[dtype]
    torch.testing.assert_close(
        matrix_to_axis_angle(as_batch(r.as_matrix(), shape, dtype)), v, atol=tol, rtol=0
    )
    torch.testing.assert_close(quat_to_axis_angle(wxyz(r, shape, dtype)), v, atol=tol, rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_quat_mul_and_conj_match_scipy_composition(shape, dtype, seed):
    r1, r2 = random_rotation(shape, seed), random_rotation(shape, seed + 1)
    q1, q2 = wxyz(r1, shape, dtype), wxyz(r2, shape, dtype)
    # scipy's r1 * r2 applies r2 first, like the Hamilton product q1 (x) q2.
    assert same_up_to_sign(quat_mul(q1, q2), wxyz(r1 * r2, shape, dtype), TOL[dtype])
    assert same_up_to_sign(quat_conj(q1), wxyz(r1.inv(), shape, dtype), TOL[dtype])
    torch.testing.assert_close(
        quat_to_matrix(quat_mul(q1, q2)),
        quat_to_matrix(q1) @ quat_to_matrix(q2),
        atol=10 * TOL[dtype],
        rtol=0,
    )


def test_quat_mul_broadcasts_batch_shapes(seed):
    q1 = wxyz(random_rotation((5,), seed), (5,), torch.float64)
    q2 = wxyz(random_rotation((3, 1), seed + 1), (3, 1), torch.float64)
    out = quat_mul(q1, q2)
    assert out.shape == (3, 5, 4)
    torch.testing.assert_close(out[2, 4], quat_mul(q1[4], q2[2, 0]))


def test_quat_normalize_gives_unit_norm_and_zero_stays_finite():
    q = torch.tensor([[2.0, 0.0, 0.0, 0.0], [1.0, 2.0, -2.0, 4.0], [0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    out = quat_normalize(q)
    torch.testing.assert_close(out[:2].norm(dim=-1), torch.ones(2, dtype=torch.float64))
    torch.testing.assert_close(out[1], q[1] / 5.0)
    assert bool(torch.isfinite(out).all()) and bool((out[2] == 0).all())


def test_quat_to_matrix_of_non_unit_quaternion_is_the_rotation_of_its_direction(seed):
    q = wxyz(random_rotation((4,), seed), (4,), torch.float64)
    torch.testing.assert_close(quat_to_matrix(3.7 * q), quat_to_matrix(q))


# ----------------------------------------------------------------------------- round trips, double cover


@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trips(dtype, seed):
    r = random_rotation((64,), seed)
    q = wxyz(r, (64,), dtype)
    R = quat_to_matrix(q)
    tol = 10 * TOL[dtype]
    assert same_up_to_sign(matrix_to_quat(R), q, tol)
    torch.testing.assert_close(quat_to_matrix(matrix_to_quat(R)), R, atol=tol, rtol=0)
    v = matrix_to_axis_angle(R)
    torch.testing.assert_close(axis_angle_to_matrix(v), R, atol=tol, rtol=0)
    assert same_up_to_sign(axis_angle_to_quat(quat_to_axis_angle(q)), q, tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_log_are_inverse_and_use_half_angle(dtype, seed):
    gen = torch.Generator().manual_seed(seed)
    # |v| < pi covers every unit quaternion once, including w < 0.
    v = torch.randn(100, 3, generator=gen, dtype=dtype)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(100, 1, generator=gen, dtype=dtype) * 3.1
    q = quat_exp(v)
    assert bool((q[:, 0] < 0).any())
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(100, dtype=dtype), atol=TOL[dtype], rtol=0)
    torch.testing.assert_close(quat_log(q), v, atol=20 * TOL[dtype], rtol=0)
    torch.testing.assert_close(quat_exp(quat_log(q)), q, atol=10 * TOL[dtype], rtol=0)
    torch.testing.assert_close(axis_angle_to_quat(2 * v), q, atol=TOL[dtype], rtol=0)


def test_double_cover_gives_same_matrix_axis_angle_and_zero_angle(seed):
    q = wxyz(random_rotation((50,), seed), (50,), torch.float64)
    half_turns = torch.tensor(
        [[0.0, 1.0, 0.0, 0.0], [0.0, 0.6, -0.8, 0.0], [0.0, 0.0, 0.0, -1.0]], dtype=torch.float64
    )
    q = torch.cat((q, half_turns))
    torch.testing.assert_close(quat_to_matrix(-q), quat_to_matrix(q))
    torch.testing.assert_close(quat_to_axis_angle(-q), quat_to_axis_angle(q))
    assert float(quat_angle_between(q, -q).abs().max()) < 1e-15  # rounding of q* (x) q only
    angles = quat_to_axis_angle(q).norm(dim=-1)
    assert bool((angles >= 0).all() and (angles <= math.pi + 1e-12).all())


# ----------------------------------------------------------------------------- edge angles


@pytest.mark.parametrize("dtype", DTYPES)
def test_tiny_rotation_is_recovered_to_relative_precision(dtype, seed):
    axis = torch.nn.functional.normalize(
        torch.randn(6, 3, generator=torch.Generator().manual_seed(seed)), dim=-1
    )
    v = (1e-9 * axis).to(dtype)
    R = axis_angle_to_matrix(v)
    q = axis_angle_to_quat(v)
    ref = torch.tensor(Rotation.from_rotvec(v.double().numpy()).as_matrix(), dtype=dtype)
    torch.testing.assert_close(R, ref, atol=TOL[dtype], rtol=0)
    rel = 1e-5 if dtype == torch.float32 else 1e-6
    for recovered in (matrix_to_axis_angle(R), quat_to_axis_angle(q), 2 * quat_log(q)):
        assert float(((recovered - v).norm(dim=-1) / 1e-9).max()) < rel
    torch.testing.assert_close(
        quat_angle_between(q, torch.tensor([1.0, 0, 0, 0], dtype=dtype)),
        torch.full((6,), 1e-9, dtype=dtype),
        atol=0,
        rtol=rel,
    )


@pytest.mark.parametrize("angle_gap", [1e-7, 0.0])
def test_near_half_turn_is_recovered(angle_gap, seed):
    axis = torch.nn.functional.normalize(
        torch.randn(6, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64), dim=-1
    )
    angle = math.pi - angle_gap
    v = angle * axis
    R = axis_angle_to_matrix(v)
    ref = Rotation.from_rotvec(v.numpy())
    torch.testing.assert_close(R, torch.tensor(ref.as_matrix()), atol=1e-12, rtol=0)
    assert same_up_to_sign(matrix_to_quat(R), wxyz(ref, (6,), torch.float64), 1e-12)
    for recovered in (matrix_to_axis_angle(R), quat_to_axis_angle(axis_angle_to_quat(v))):
        torch.testing.assert_close(
            recovered.norm(dim=-1), torch.full((6,), angle, dtype=torch.float64), atol=1e-13, rtol=0
        )
        # At exactly pi the axis sign is a free choice; both give the same rotation.
        torch.testing.assert_close(axis_angle_to_matrix(recovered), R, atol=1e-12, rtol=0)
    eye = torch.eye(3, dtype=torch.float64)
    torch.testing.assert_close(
        rotation_angle_between(eye, R), torch.full((6,), angle, dtype=torch.float64), atol=1e-13, rtol=0
    )


def test_float32_half_turn_neighbourhood_keeps_accuracy(seed):
    r = Rotation.from_rotvec(np.random.default_rng(seed).normal(size=(20, 3)) * 10).as_rotvec()
    v = r / np.linalg.norm(r, axis=-1, keepdims=True) * (math.pi - 1e-3)
    R = torch.tensor(Rotation.from_rotvec(v).as_matrix(), dtype=torch.float32)
    torch.testing.assert_close(
        matrix_to_axis_angle(R), torch.tensor(v, dtype=torch.float32), atol=2e-5, rtol=0
    )


def test_taylor_branches_match_closed_forms_around_the_switch(seed):
    # Angles on both sides of the small-angle switch (1e-3 rad for exp/log arguments): a wrong
    # series coefficient would show as a relative error of ~angle^2 ~ 1e-7 here.
    axis = np.random.default_rng(seed).normal(size=3)
    axis /= np.linalg.norm(axis)
    for angle in (2e-4, 0.999e-3, 1.001e-3, 1.998e-3, 2.002e-3, 5e-3):
        v = angle * axis
        r = Rotation.from_rotvec(v)
        vt = torch.tensor(v)
        q_ref = np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * axis))
        np.testing.assert_allclose(axis_angle_to_quat(vt).numpy(), q_ref, rtol=0, atol=1e-15)
        np.testing.assert_allclose(quat_log(torch.tensor(q_ref)).numpy(), v / 2, rtol=1e-12, atol=0)
        R, R_ref = axis_angle_to_matrix(vt).numpy(), r.as_matrix()
        np.testing.assert_allclose(R, R_ref, rtol=0, atol=3e-16)
        off = ~np.eye(3, dtype=bool)  # off-diagonals carry the angle without cancellation against 1
        np.testing.assert_allclose(R[off], R_ref[off], rtol=1e-12, atol=0)
        np.testing.assert_allclose(
            matrix_to_axis_angle(torch.tensor(r.as_matrix())).numpy(), v, rtol=1e-9, atol=0
        )


# ----------------------------------------------------------------------------- derivatives


def _generic(seed: int, n: int = 3) -> torch.Tensor:
    v = torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return v / v.norm(dim=-1, keepdim=True) * torch.tensor([[0.3], [1.2], [2.5]], dtype=torch.float64)[:n]


@pytest.mark.parametrize(
    "fn", [quat_exp, axis_angle_to_quat, axis_angle_to_matrix], ids=["quat_exp", "aa_to_quat", "aa_to_matrix"]
)
@pytest.mark.parametrize("where", ["generic", "zero", "tiny"])
def test_gradcheck_from_vectors(fn, where, seed):
    v = {
        "generic": _generic(seed),
        "zero": torch.zeros(1, 3, dtype=torch.float64),
        "tiny": torch.full((1, 3), 1e-8, dtype=torch.float64),
    }[where]
    v = v.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(fn, (v,), eps=1e-7, atol=1e-6)


@pytest.mark.parametrize(
    "fn", [quat_log, quat_to_axis_angle, quat_to_matrix], ids=["quat_log", "quat_to_aa", "quat_to_matrix"]
)
@pytest.mark.parametrize("where", ["generic", "identity"])
def test_gradcheck_from_quaternions(fn, where, seed):
    q = (
        quat_exp(_generic(seed) / 2)
        if where == "generic"
        else torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)
    )
    q = q.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(fn, (q,), eps=1e-7, atol=1e-6)


@pytest.mark.parametrize("fn", [matrix_to_quat, matrix_to_axis_angle], ids=["matrix_to_quat", "matrix_to_aa"])
@pytest.mark.parametrize("where", ["generic", "identity"])
def test_gradcheck_from_matrices(fn, where, seed):
    R = (
        axis_angle_to_matrix(_generic(seed))
        if where == "generic"
        else torch.eye(3, dtype=torch.float64)[None]
    )
    R = R.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(fn, (R,), eps=1e-7, atol=1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_are_finite_at_zero_rotation(dtype):
    zero_v = torch.zeros(2, 3, dtype=dtype, requires_grad=True)
    identity_q = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=dtype, requires_grad=True)
    eye = torch.eye(3, dtype=dtype).expand(2, 3, 3).clone().requires_grad_(True)
    outputs = [
        quat_exp(zero_v),
        axis_angle_to_quat(zero_v),
        axis_angle_to_matrix(zero_v),
        quat_log(identity_q),
        quat_to_axis_angle(identity_q),
        quat_angle_between(identity_q, identity_q.detach()),
        matrix_to_quat(eye),
        matrix_to_axis_angle(eye),
        rotation_angle_between(eye, eye.detach()),
    ]
    grads = torch.autograd.grad(sum(o.sum() for o in outputs), (zero_v, identity_q, eye))
    for g in grads:
        assert bool(torch.isfinite(g).all())
    # d/dv of the matrix's (2, 1) entry at 0 is the skew generator: e_x for R[2, 1] = v_x + O(v^2).
    (g,) = torch.autograd.grad(axis_angle_to_matrix(zero_v)[0, 2, 1], zero_v)
    torch.testing.assert_close(g[0], torch.tensor([1.0, 0, 0], dtype=dtype))


# ----------------------------------------------------------------------------- slerp and continuity


@pytest.mark.parametrize("dtype", DTYPES)
def test_slerp_endpoints_and_scipy(dtype, seed):
    r0, r1 = random_rotation((8,), seed), random_rotation((8,), seed + 1)
    q0, q1 = wxyz(r0, (8,), dtype), wxyz(r1, (8,), dtype)
    tol = 10 * TOL[dtype]
    torch.testing.assert_close(quat_slerp(q0, q1, 0.0), q0, atol=tol, rtol=0)
    assert same_up_to_sign(quat_slerp(q0, q1, 1.0), q1, tol)
    ts = np.linspace(0, 1, 5)
    for i in range(8):
        ref = Slerp([0, 1], Rotation.concatenate([r0[i], r1[i]]))(ts)
        out = quat_slerp(q0[i], q1[i], torch.tensor(ts, dtype=dtype)[:, None].squeeze(-1))
        assert same_up_to_sign(out, wxyz(ref, (5,), dtype), tol)


def test_slerp_has_constant_angular_rate_on_shortest_path(seed):
    q0 = wxyz(random_rotation((4,), seed), (4,), torch.float64)
    q1 = -wxyz(random_rotation((4,), seed + 1), (4,), torch.float64)  # sign must not matter
    t = torch.linspace(0, 1, 11, dtype=torch.float64)[:, None]
    path = quat_slerp(q0, q1, t)
    assert path.shape == (11, 4, 4)
    total = quat_angle_between(q0, q1)
    assert bool((total <= math.pi).all())
    torch.testing.assert_close(quat_angle_between(q0, path), t * total, atol=1e-12, rtol=0)
    steps = quat_angle_between(path[1:], path[:-1])
    torch.testing.assert_close(steps, (total / 10).expand(10, 4), atol=1e-12, rtol=0)


@pytest.mark.parametrize("dim, shape", [(-2, (2, 40, 4)), (0, (40, 3, 4))])
def test_continuity_removes_every_sign_flip(dim, shape, seed):
    gen = torch.Generator().manual_seed(seed)
    T = 40
    batch = math.prod(shape) // (T * 4)
    w = torch.randn(batch, 3, generator=gen, dtype=torch.float64) * 4
    t = torch.linspace(0, 1.5, T, dtype=torch.float64)
    q0 = quat_exp(torch.randn(batch, 3, generator=gen, dtype=torch.float64))
    smooth = quat_mul(quat_exp(t[:, None, None] * w / 2), q0)  # (T, batch, 4)
    flips = torch.where(torch.rand(T, batch, 1, generator=gen) < 0.5, -1.0, 1.0).to(torch.float64)
    noisy = smooth * flips
    if dim == -2:
        smooth, noisy = smooth.transpose(0, 1), noisy.transpose(0, 1)
    out = quat_continuity(noisy, dim=dim)
    assert out.shape == shape
    dots = (out.narrow(dim, 1, T - 1) * out.narrow(dim, 0, T - 1)).sum(-1)
    assert bool((dots >= 0).all())
    assert bool(((noisy.narrow(dim, 1, T - 1) * noisy.narrow(dim, 0, T - 1)).sum(-1) < 0).any())
    # Same rotations; the first sample keeps its sign, so the output is exactly +-smooth per trajectory.
    torch.testing.assert_close(out.narrow(dim, 0, 1), noisy.narrow(dim, 0, 1))
    sign = (out * smooth).sum(-1, keepdim=True).sign()
    torch.testing.assert_close(out, sign * smooth)
    assert bool((sign == sign.narrow(dim, 0, 1)).all())


# ----------------------------------------------------------------------------- angular velocity


@pytest.mark.parametrize("dtype", DTYPES)
def test_world_angular_velocity_matches_finite_differences(dtype, seed):
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(3, 3, generator=gen, dtype=torch.float64) * 3
    q0 = quat_exp(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    t = torch.linspace(0, 1, 9, dtype=torch.float64)[:, None, None]
    h = 1e-5

    def q_of(tt):
        return quat_mul(quat_exp(tt * w / 2), q0)

    q_dot_fd = (q_of(t + h) - q_of(t - h)) / (2 * h)
    q, q_dot_fd = q_of(t).to(dtype), q_dot_fd.to(dtype)
    tol = 1e-5 if dtype == torch.float32 else 1e-8
    omega = quat_rate_to_angular_velocity(q, q_dot_fd, frame="world")
    torch.testing.assert_close(omega, w.to(dtype).expand_as(omega), atol=tol, rtol=0)
    torch.testing.assert_close(
        angular_velocity_to_quat_rate(q, w.to(dtype), frame="world"), q_dot_fd, atol=tol, rtol=0
    )
    # The body-frame velocity of the same motion is R^T omega_world.
    omega_body = quat_rate_to_angular_velocity(q, q_dot_fd, frame="body")
    expected = (quat_to_matrix(q).transpose(-1, -2) @ w.to(dtype)[..., None]).squeeze(-1)
    torch.testing.assert_close(omega_body, expected, atol=tol, rtol=0)


def test_body_angular_velocity_of_right_multiplied_motion_is_constant(seed):
    gen = torch.Generator().manual_seed(seed)
    w_body = torch.randn(4, 3, generator=gen, dtype=torch.float64) * 3
    q0 = quat_exp(torch.randn(4, 3, generator=gen, dtype=torch.float64))
    t = torch.linspace(0, 1, 7, dtype=torch.float64)[:, None, None]
    h = 1e-5

    def q_of(tt):
        return quat_mul(q0, quat_exp(tt * w_body / 2))

    q_dot_fd = (q_of(t + h) - q_of(t - h)) / (2 * h)
    omega = quat_rate_to_angular_velocity(q_of(t), q_dot_fd, frame="body")
    torch.testing.assert_close(omega, w_body.expand_as(omega), atol=1e-8, rtol=0)
    torch.testing.assert_close(
        angular_velocity_to_quat_rate(q_of(t), w_body, frame="body"), q_dot_fd, atol=1e-8, rtol=0
    )


@pytest.mark.parametrize("frame", ["world", "body"])
def test_angular_velocity_round_trip_and_tangency(frame, seed):
    gen = torch.Generator().manual_seed(seed)
    q = quat_exp(torch.randn(2, 3, 3, generator=gen, dtype=torch.float64))
    omega = torch.randn(2, 3, 3, generator=gen, dtype=torch.float64)
    q_dot = angular_velocity_to_quat_rate(q, omega, frame=frame)
    torch.testing.assert_close(
        (q * q_dot).sum(-1), torch.zeros(2, 3, dtype=torch.float64), atol=1e-15, rtol=0
    )
    torch.testing.assert_close(quat_rate_to_angular_velocity(q, q_dot, frame=frame), omega)


# ----------------------------------------------------------------------------- angles between


@pytest.mark.parametrize("dtype", DTYPES)
def test_angles_between_match_scipy(dtype, seed):
    r1, r2 = random_rotation((30,), seed), random_rotation((30,), seed + 1)
    ref = torch.tensor((r1.inv() * r2).magnitude(), dtype=dtype)
    tol = 20 * TOL[dtype]
    torch.testing.assert_close(
        quat_angle_between(wxyz(r1, (30,), dtype), -wxyz(r2, (30,), dtype)), ref, atol=tol, rtol=0
    )
    R1, R2 = as_batch(r1.as_matrix(), (30,), dtype), as_batch(r2.as_matrix(), (30,), dtype)
    torch.testing.assert_close(rotation_angle_between(R1, R2), ref, atol=tol, rtol=0)
    torch.testing.assert_close(rotation_angle_between(R1, R1), torch.zeros(30, dtype=dtype), atol=tol, rtol=0)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: quat_mul(torch.zeros(3), torch.zeros(4)), r"q1 must have shape \(\.\.\., 4\).*got \(3,\)"),
        (lambda: quat_to_matrix(torch.zeros(2, 3)), r"q must have shape \(\.\.\., 4\)"),
        (lambda: quat_exp(torch.zeros(4)), r"v must have shape \(\.\.\., 3\)"),
        (lambda: matrix_to_quat(torch.zeros(3, 4)), r"R must have shape \(\.\.\., 3, 3\).*got \(3, 4\)"),
        (lambda: quat_to_axis_angle(torch.tensor(1.0)), r"got \(\)"),
        (
            lambda: quat_mul(torch.zeros(2, 4), torch.zeros(3, 4)),
            r"batch shapes of q1 and q2 do not broadcast",
        ),
        (lambda: quat_slerp(torch.zeros(2, 4), torch.zeros(2, 4), torch.zeros(3)), r"q0/q1 and t"),
        (lambda: quat_continuity(torch.zeros(4)), r"time dimension"),
        (lambda: quat_continuity(torch.zeros(5, 4), dim=-1), r"not the quaternion dimension"),
        (lambda: quat_continuity(torch.zeros(5, 4), dim=2), r"dim=2 is out of range"),
        (lambda: quat_log([1.0, 0.0, 0.0, 0.0]), r"must be a torch.Tensor"),
    ],
)
def test_bad_shapes_raise_shape_error(call, match):
    with pytest.raises(ShapeError, match=match):
        call()


def test_integer_tensor_raises_data_error():
    with pytest.raises(DataError, match="q must be a floating-point tensor.*torch.int64"):
        quat_to_matrix(torch.tensor([1, 0, 0, 0]))


@pytest.mark.parametrize("fn", [quat_rate_to_angular_velocity, angular_velocity_to_quat_rate])
def test_unknown_frame_lists_known_frames(fn):
    q = torch.tensor([1.0, 0, 0, 0])
    second = torch.zeros(4) if fn is quat_rate_to_angular_velocity else torch.zeros(3)
    with pytest.raises(UnknownNameError, match="unknown frame 'spatial'; known: body, world"):
        fn(q, second, frame="spatial")
