import pytest
import torch

from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.geometry import rotation_angle_between
from torchcatch.robot.chain import IIWA_HOME, RobotChain, sample_joint_uniform
from torchcatch.robot.ik import DLSIK, IKConfig
from torchcatch.robot.limits import JointLimits


@pytest.fixture(scope="module")
def chain() -> RobotChain:
    return RobotChain.from_name(hand="bare")


@pytest.fixture(autouse=True)
def one_thread():
    # Small batched solves run fastest on one thread; the machine's cores are shared.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _targets(chain: RobotChain, n: int, seed: int, dtype=torch.float64):
    q = next(sample_joint_uniform(JointLimits(), n, torch.Generator().manual_seed(seed), dtype=dtype))
    p, R = chain.fk(q)
    return q, p, R


def _home(n: int, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor(IIWA_HOME, dtype=dtype).repeat(n, 1)


def test_ik_recovers_fk_targets_from_home(chain):
    _, p, R = _targets(chain, 40, 0)
    ik = DLSIK(chain, JointLimits(), IKConfig())
    q, info = ik.solve(p, R, _home(40))
    assert info.converged.shape == (40,) and info.pos_err.shape == (40,)
    assert info.success_rate >= 0.95
    # The reported errors are the true ones, recomputed here by FK.
    p_q, R_q = chain.fk(q)
    assert torch.allclose((p_q - p).norm(dim=-1), info.pos_err, atol=1e-12)
    assert torch.allclose(rotation_angle_between(R_q, R), info.rot_err, atol=1e-9)
    ok = info.converged
    assert torch.all(info.pos_err[ok] < 1e-4) and torch.all(info.rot_err[ok] < 1e-3)
    assert torch.all(info.iterations >= 1) and torch.all(info.attempts >= 1)


def test_ik_respects_joint_limits(chain):
    # Narrow limits; targets from configurations inside them, starting outside them.
    lim = JointLimits(
        lower=[-1.0, -0.5, -1.0, -1.5, -1.0, -1.0, -1.0], upper=[1.0, 1.0, 1.0, 1.5, 1.0, 1.0, 1.0]
    )
    q_true = next(sample_joint_uniform(lim, 60, torch.Generator().manual_seed(1), dtype=torch.float64))
    p, R = chain.fk(q_true)
    q0 = torch.full((60, 7), 1.8, dtype=torch.float64)
    q, info = DLSIK(chain, lim, IKConfig(restarts=6)).solve(p, R, q0)
    lower, upper = lim.tensors()
    assert torch.all(q >= lower) and torch.all(q <= upper)
    assert info.success_rate >= 0.9


def test_unreachable_target_reports_failure(chain):
    _, p, R = _targets(chain, 3, 2)
    p_far = p + torch.tensor([5.0, 0.0, 0.0], dtype=torch.float64)  # 5 m away: out of reach
    q, info = DLSIK(chain, JointLimits(), IKConfig(restarts=1, max_iters=30)).solve(p_far, R, _home(3))
    assert not info.converged.any()
    assert torch.all(info.pos_err > 3.0)
    assert torch.all(info.attempts == 2)


def test_float32_solve(chain):
    _, p, R = _targets(chain, 30, 3, torch.float32)
    q, info = DLSIK(chain, JointLimits(), IKConfig()).solve(p, R, _home(30, torch.float32))
    assert q.dtype == torch.float32
    assert info.success_rate >= 0.95


@pytest.mark.slow
def test_restarts_only_help(chain):
    _, p, R = _targets(chain, 100, 4)
    _, info0 = DLSIK(chain, JointLimits(), IKConfig(restarts=0)).solve(p, R, _home(100))
    _, info4 = DLSIK(chain, JointLimits(), IKConfig(restarts=4)).solve(p, R, _home(100))
    assert torch.all(info4.converged[info0.converged])  # a target solved from home stays solved
    assert info4.success_rate >= info0.success_rate
    assert torch.all(info4.attempts[info0.converged] == 1)


def test_dls_step_tracks_a_moving_target(chain):
    # A target moving 1 mm per 2 ms tick (0.5 m/s) from the home pose: two updates per tick keep up.
    ik = DLSIK(chain, JointLimits(), IKConfig())
    q = _home(1)
    p0, R0 = chain.fk(q)
    errs = []
    for k in range(1, 51):
        target = p0 + torch.tensor([[0.0, 1e-3 * k, 0.0]], dtype=torch.float64)
        q = ik.dls_step(q, target, R0, iters=2)
        p, R = chain.fk(q)
        errs.append(((p - target).norm().item(), rotation_angle_between(R, R0).item()))
    assert max(e[0] for e in errs[10:]) < 1e-3
    assert max(e[1] for e in errs[10:]) < 1e-2


def test_null_space_pull_reaches_the_self_motion_point_nearest_rest(chain):
    # With the palm held still, the pull slides the arm along its self-motion manifold until
    # (rest - q) has no null-space component left: the nearest-to-rest posture for that palm pose.
    q0 = _home(1)
    p0, R0 = chain.fk(q0)
    rest = torch.tensor(
        [[0.8, -0.2, 0.8, 1.7, 0.0, 1.5, 0.0]], dtype=torch.float64
    )  # home with joints 1, 3 turned

    def null_part(q):
        J = chain.jacobian(q)[0]
        P = torch.eye(7, dtype=torch.float64) - torch.linalg.pinv(J) @ J
        return (P @ (rest - q)[0]).norm()

    ik = DLSIK(chain, JointLimits(), IKConfig(null_gain=0.5, rest=rest[0].tolist()))
    q = q0
    for _ in range(40):
        q = ik.dls_step(q, p0, R0, iters=2)
    p, R = chain.fk(q)
    assert (p - p0).norm() < 1e-4 and rotation_angle_between(R, R0).item() < 1e-3
    assert null_part(q0) > 0.05
    assert null_part(q) < 1e-3
    q_plain = q0
    for _ in range(20):
        q_plain = DLSIK(chain).dls_step(q_plain, p0, R0)
    assert torch.allclose(q_plain, q0, atol=1e-9)  # without the pull, nothing moves


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (((4, 3), (4, 3, 3), (4, 6)), r"q must have shape \(B, 7\), got \(4, 6\)"),
        (((4, 2), (4, 3, 3), (4, 7)), r"target_p must have shape \(B, 3\) = \(4, 3\), got \(4, 2\)"),
        (((4, 3), (3, 3, 3), (4, 7)), r"target_R must have shape \(B, 3, 3\) = \(4, 3, 3\), got \(3, 3, 3\)"),
    ],
)
def test_wrong_shapes_refused(chain, args, message):
    ik = DLSIK(chain)
    tensors = [torch.zeros(s, dtype=torch.float64) for s in args]
    with pytest.raises(ShapeError, match=message):
        ik.solve(*tensors)


def test_nan_target_refused(chain):
    p = torch.full((1, 3), float("nan"), dtype=torch.float64)
    with pytest.raises(DataError, match="NaN or infinite"):
        DLSIK(chain).solve(p, torch.eye(3, dtype=torch.float64)[None], _home(1))


def test_limits_outside_model_range_refused(chain):
    lower = JointLimits().lower
    lower[0] = -3.5
    with pytest.raises(ConfigError, match=r"joint 'joint_1': lower limit -3\.50000 rad is outside"):
        DLSIK(chain, JointLimits(lower=lower))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"max_iters": 0}, "'max_iters' must be >= 1"),
        ({"damping": 2.0}, "damping_min <= damping <= damping_max"),
        ({"rest": [0.0]}, "'rest' needs 7 values"),
        ({"pos_tol": 0.0}, "'pos_tol' must be positive"),
        ({"limit_damping": 0.0}, "'limit_damping' must be null or positive, got 0.0"),
    ],
)
def test_bad_config_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        IKConfig(**kwargs)
