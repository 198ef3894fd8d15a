"""Reachable-space samples (filters, FK consistency, grid), the wrist shell and the ReachableSpace model file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from torchcatch.catching.reachable import (
    ReachableSpace,
    ReachFilter,
    WristShell,
    iter_reachable,
    reach_mask,
    reachable_samples,
)
from torchcatch.exceptions import (
    ConfigError,
    DataError,
    ModelFileError,
    NotFittedError,
    ShapeError,
    UnknownNameError,
)
from torchcatch.geometry import axis_angle_to_matrix, pose9_from_pR, pose9_to_pR
from torchcatch.mixtures import GaussianMixture
from torchcatch.robot.chain import RobotChain
from torchcatch.robot.ik import DLSIK, IKConfig
from torchcatch.robot.limits import JointLimits

# The bare arm's palm site sits on the flange, whose +z axis points out of the last link.
BARE = ReachFilter(z_min=0.1, palm_down_cone_deg=90.0, palm_normal="+z")


@pytest.fixture(scope="module")
def chain() -> RobotChain:
    return RobotChain.from_name("iiwa", hand="bare")


@pytest.fixture(scope="module")
def limits() -> JointLimits:
    return JointLimits()


@pytest.fixture(scope="module")
def samples(chain, limits):
    gen = torch.Generator().manual_seed(0)
    return reachable_samples(chain, limits, n_samples=3000, filt=BARE, generator=gen, chunk_size=2000)


def test_samples_respect_z_and_palm_filter(samples, limits):
    eta = samples.eta
    assert eta.shape == (3000, 9) and samples.q.shape == (3000, 7)
    assert (eta[:, 2] >= 0.1).all()
    # +z palm normal = third column of R; eta holds the first two columns, so rebuild it.
    normal = torch.linalg.cross(eta[:, 3:6], eta[:, 6:9])
    assert (normal[:, 2] >= 0).all()
    lower, upper = limits.tensors(eta.dtype)
    assert (samples.q >= lower).all() and (samples.q <= upper).all()
    # The filter does discard something: about half the palms face down, some are below the table.
    assert 0.2 < samples.keep_fraction < 0.8
    assert samples.n_passed >= 3000


def test_filter_discards_exactly_what_it_should(chain, limits):
    """The kept set equals an independent check on the same draw (same seed, all configurations)."""
    gen = torch.Generator().manual_seed(5)
    q = torch.rand(2000, 7, generator=gen, dtype=torch.float64)
    lower, upper = limits.tensors()
    q = (lower + (upper - lower) * q).to(torch.float32)
    p, R = chain.fk(q)
    expected = (p[:, 2] >= 0.1) & (R[:, 2, 2] >= 0)
    gen = torch.Generator().manual_seed(5)
    kept = list(iter_reachable(chain, limits, 2000, BARE, gen, chunk_size=2000))
    ((eta, q_kept, drawn),) = kept
    assert drawn == 2000
    assert eta.shape[0] == int(expected.sum())
    torch.testing.assert_close(q_kept, q[expected])


def test_fk_of_returned_configurations_reproduces_eta(chain, samples):
    eta64 = chain.fk_pose9(samples.q[:500].double())
    torch.testing.assert_close(eta64, samples.eta[:500].double(), atol=2e-6, rtol=0)


def test_grid_mode_covers_the_grid(chain, limits):
    s = reachable_samples(chain, limits, n_samples=None, slices=2, filt=BARE)
    assert s.n_drawn == 2**7
    lower, upper = limits.tensors(torch.float32)
    at_a_limit = torch.isclose(s.q, lower.expand_as(s.q)) | torch.isclose(s.q, upper.expand_as(s.q))
    assert at_a_limit.all()
    assert 0 < s.eta.shape[0] == s.n_passed < 2**7
    assert len({tuple(row) for row in s.q.tolist()}) == s.eta.shape[0]  # no grid point twice
    sub = reachable_samples(
        chain, limits, n_samples=10, slices=2, filt=BARE, generator=torch.Generator().manual_seed(0)
    )
    assert sub.eta.shape == (10, 9)
    full = {tuple(row) for row in s.q.tolist()}
    assert {tuple(row) for row in sub.q.tolist()} <= full


def _pose_with_normal_z(nz: float, axis: int) -> torch.Tensor:
    """A rotation whose column ``axis`` has z component ``nz``."""
    base = torch.eye(3, dtype=torch.float64)
    # tilt column `axis` towards or away from +z: rotate about an axis orthogonal to it and to z
    col = base[:, axis]
    target = torch.tensor([math.sqrt(max(0.0, 1 - nz * nz)), 0.0, nz], dtype=torch.float64)
    v = torch.linalg.cross(col, target)
    angle = torch.atan2(v.norm(), (col * target).sum())
    R = axis_angle_to_matrix(v / v.norm().clamp_min(1e-12) * angle) if v.norm() > 1e-12 else base
    return R


@pytest.mark.parametrize(
    ("cone", "nz", "kept"),
    [
        (90.0, 0.3, True),
        (90.0, -0.01, False),
        (90.0, 0.0, True),
        (60.0, -0.4, True),  # 66 deg from straight down: outside a 60 deg cone
        (60.0, -0.6, False),  # 53 deg from straight down: inside
        (0.0, -0.999, True),  # an empty cone keeps everything
        (180.0, 0.9, False),  # a full cone keeps only straight up
    ],
)
def test_palm_cone(cone, nz, kept):
    R = _pose_with_normal_z(nz, axis=0)
    assert abs(float(R[2, 0]) - nz) < 1e-9
    filt = ReachFilter(z_min=0.1, palm_down_cone_deg=cone, palm_normal="+x")
    p = torch.tensor([0.3, 0.0, 0.5], dtype=torch.float64)
    assert bool(reach_mask(p, R, filt)) is kept
    # the opposite normal convention flips a strictly up or down palm
    flipped = ReachFilter(z_min=0.1, palm_down_cone_deg=90.0, palm_normal="-x")
    if abs(nz) > 0.05:
        assert bool(reach_mask(p, R, flipped)) is (nz < 0)
    # below the table is always discarded
    assert not bool(reach_mask(torch.tensor([0.3, 0.0, 0.05], dtype=torch.float64), R, filt))


@pytest.mark.slow  # imports robosuite (a few seconds)
def test_default_palm_normal_is_the_hands():
    pytest.importorskip("robosuite")
    from torchcatch.catching.reachable import PALM_NORMALS
    from torchcatch.sim.hand import PALM_NORMAL_AXIS

    assert PALM_NORMALS[ReachFilter().palm_normal] == (PALM_NORMAL_AXIS, 1.0)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"z_min": float("nan")}, ConfigError, "'z_min' must be a finite number"),
        ({"palm_down_cone_deg": 200.0}, ConfigError, r"'palm_down_cone_deg' must be in \[0, 180\]"),
        ({"palm_normal": "x"}, UnknownNameError, "unknown palm normal 'x'; known: "),
    ],
)
def test_bad_filter(kwargs, error, match):
    with pytest.raises(error, match=match):
        ReachFilter(**kwargs)


def test_bad_sampling_requests(chain, limits):
    with pytest.raises(ConfigError, match="needs n_samples .* or slices"):
        reachable_samples(chain, limits, n_samples=None, slices=None)
    with pytest.raises(ConfigError, match="n_samples must be a positive integer, got 0"):
        reachable_samples(chain, limits, n_samples=0)
    with pytest.raises(DataError, match="the reach filter kept 0 of .* loosen it"):
        reachable_samples(
            chain, limits, n_samples=10, filt=ReachFilter(z_min=5.0, palm_normal="+z"), max_draw_factor=2
        )


@pytest.fixture(scope="module")
def space(samples) -> ReachableSpace:
    gmm = GaussianMixture(6, seed=0, max_iter=50)
    gmm.fit(samples.eta.double())
    gmm.fit_threshold(samples.eta.double(), 0.01)
    return ReachableSpace(gmm, "iiwa", "bare", BARE)


def test_space_accepts_its_training_samples(space, samples):
    accepted = space.accepts(samples.eta.double()).double().mean()
    assert 0.985 <= float(accepted) <= 1.0
    far = samples.eta[:10].double().clone()
    far[:, :3] += 5.0  # 5 m away from the arm
    assert not space.accepts(far).any()


def test_space_file_round_trip(space, samples, tmp_path: Path):
    path = space.save(tmp_path / "reach.safetensors", config={"seed": 0}, meta={"note": "test"})
    loaded = ReachableSpace.load(path, robot="iiwa", hand="bare")
    assert loaded.robot == "iiwa" and loaded.hand == "bare" and loaded.filt == BARE
    assert loaded.limits.lower == space.limits.lower
    x = samples.eta[:200].double()
    torch.testing.assert_close(loaded.log_prob(x), space.log_prob(x))
    assert loaded.log_threshold == space.log_threshold
    assert torch.equal(loaded.accepts(x), space.accepts(x))
    with pytest.raises(ModelFileError, match="made for hand 'bare', expected 'torchcatch_hand'"):
        ReachableSpace.load(path, hand="torchcatch_hand")
    with pytest.raises(ModelFileError, match="holds a 'reach_gmm' model, expected 'gmm'"):
        GaussianMixture.load(path)
    space.gmm.save(tmp_path / "plain.safetensors")
    with pytest.raises(ModelFileError, match="holds a 'gmm' model, expected 'reach_gmm'"):
        ReachableSpace.load(tmp_path / "plain.safetensors")


def test_sample_accepted_gives_valid_accepted_poses(space):
    eta = space.sample_accepted(300, torch.Generator().manual_seed(1))
    assert eta.shape == (300, 9)
    assert space.accepts(eta).all()
    r1, r2 = eta[:, 3:6], eta[:, 6:9]
    torch.testing.assert_close(r1.norm(dim=1), torch.ones(300, dtype=eta.dtype))
    torch.testing.assert_close(r2.norm(dim=1), torch.ones(300, dtype=eta.dtype))
    assert (r1 * r2).sum(1).abs().max() < 1e-9


def test_space_needs_a_threshold(samples, tmp_path: Path):
    gmm = GaussianMixture(2, seed=0, max_iter=5)
    gmm.fit(samples.eta[:500].double())
    space = ReachableSpace(gmm, "iiwa", "bare")
    with pytest.raises(NotFittedError, match="no threshold"):
        space.save(tmp_path / "x.safetensors")
    with pytest.raises(NotFittedError, match="no likelihood threshold|no threshold"):
        space.accepts(samples.eta[:5].double())
    with pytest.raises(NotFittedError, match="needs a fitted GaussianMixture"):
        ReachableSpace(GaussianMixture(2, dim=9), "iiwa", "bare")


# ---------------------------------------------------------------------------- the wrist shell
@pytest.fixture(scope="module")
def shell(chain, limits, samples) -> WristShell:
    return WristShell.fit(
        chain, limits, samples.eta, torch.Generator().manual_seed(3), margin=0.002, n_fit=500
    )


def _random_q(limits: JointLimits, n: int, seed: int) -> torch.Tensor:
    lower, upper = limits.tensors()
    u = torch.rand(n, 7, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return lower + (upper - lower) * u


def test_shell_wrist_centre_ignores_the_wrist_joints(chain, limits, shell):
    """On fresh configurations: moving joints 5-7 leaves the learned wrist centre where it is, and its
    distance from the learned shoulder centre follows the elbow alone, d^2 = a + b cos(q4) (two links)."""
    q = _random_q(limits, 300, seed=11)
    q2 = q.clone()
    q2[:, 4:] = _random_q(limits, 300, seed=12)[:, 4:]
    w1, w2 = shell.wrist_center(chain.fk_pose9(q)), shell.wrist_center(chain.fk_pose9(q2))
    torch.testing.assert_close(w1, w2, atol=1e-9, rtol=0)
    q3 = q.clone()
    q3[:, [0, 1, 2]] = _random_q(limits, 300, seed=13)[:, [0, 1, 2]]
    d1, d3 = shell.distance(chain.fk_pose9(q)), shell.distance(chain.fk_pose9(q3))
    torch.testing.assert_close(d1, d3, atol=1e-9, rtol=0)
    # law of cosines: a = l1^2 + l2^2, b = 2 l1 l2 > 0; the fit's residual is rounding only
    A = torch.stack([torch.ones_like(q[:, 3]), torch.cos(q[:, 3])], dim=1)
    coef = torch.linalg.lstsq(A, (d1**2)[:, None]).solution[:, 0]
    assert float((A @ coef - d1**2).abs().max()) < 1e-9
    assert coef[1] > 0.1
    assert shell.residual < 1e-9
    # the stretched arm is the outer radius, the most folded elbow the inner one (within the margin)
    assert shell.r_max == pytest.approx(math.sqrt(coef.sum()) + shell.margin, abs=1e-3)
    folded = math.sqrt(coef[0] + coef[1] * math.cos(limits.upper[3]))
    assert shell.r_min == pytest.approx(folded - shell.margin, abs=2e-3)


def test_shell_contains_every_reachable_pose(chain, limits, shell):
    """Fresh FK poses, the straight and the fully folded elbow included, all lie in the shell."""
    q = _random_q(limits, 2000, seed=21)
    q[:100, 3] = 0.0
    q[100:200, 3] = limits.upper[3]
    q[200:300, 3] = limits.lower[3]
    assert shell.contains(chain.fk_pose9(q)).all()


def test_shell_rejects_poses_the_ik_cannot_reach(chain, limits, shell):
    """Ground truth by IK: a stretched-arm pose pushed 3 cm outward, or a palm turned so that its wrist
    would sit beyond the shoulder's reach, is outside the shell and unreachable."""
    q = _random_q(limits, 6, seed=31)
    q[:, 3] = 0.0  # straight elbow: the wrist centre is on the outer radius
    p, R = chain.fk(q)
    out = p - torch.tensor(shell.center, dtype=p.dtype)
    push = 0.03 * out / out.norm(dim=-1, keepdim=True)
    eta = pose9_from_pR(p + push, R)
    assert not shell.contains(eta).any()
    ik = DLSIK(chain, limits, IKConfig(pos_tol=1e-3, rot_tol=1e-2, restarts=2, max_iters=50))
    _, info = ik.solve(p + push, R, q.clone())
    assert not info.converged.any()
    # ... while the unpushed poses are inside and solved (from a perturbed start)
    assert shell.contains(pose9_from_pR(p, R)).all()
    _, info = ik.solve(p, R, (q + 0.1).clamp(*limits.tensors()))
    assert info.converged.all()


def test_shell_projection(chain, limits, shell):
    """Projected poses lie on the shell's boundary with the same orientation; inside ones stay put."""
    q = _random_q(limits, 50, seed=51)
    inside = chain.fk_pose9(q)
    torch.testing.assert_close(shell.project(inside), inside, atol=1e-12, rtol=0)
    center = torch.tensor(shell.center, dtype=torch.float64)
    out = inside.clone()
    out[:, :3] = center + 3.0 * (out[:, :3] - center)  # far outside
    folded = inside.clone()  # the same orientations with the wrist centre 1 cm above the shoulder centre
    folded[:, :3] += center + torch.tensor([0.0, 0.0, 0.01], dtype=torch.float64) - shell.wrist_center(inside)
    for eta, radius in ((out, shell.r_max), (folded, shell.r_min)):
        assert not shell.contains(eta).any()
        proj = shell.project(eta)
        torch.testing.assert_close(shell.distance(proj), torch.full((50,), radius, dtype=torch.float64))
        torch.testing.assert_close(proj[:, 3:], eta[:, 3:])


def test_space_with_shell_accepts_density_and_feasible(space, shell, samples, tmp_path: Path):
    shelled = ReachableSpace(space.gmm, "iiwa", "bare", BARE, space.limits, shell)
    draws = space.gmm.sample(4000, torch.Generator().manual_seed(4))
    dense = shelled.accepts(draws, density_only=True)
    both = shelled.accepts(draws)
    assert torch.equal(both, dense & shelled.feasible(draws))
    assert torch.equal(dense, space.accepts(draws, density_only=True))
    # the mixture leaks: some density-accepted draws break the shell or the filter
    assert (dense & ~both).any() and both.any()
    assert shelled.feasible(samples.eta).all()  # every training pose is feasible
    eta = shelled.sample_accepted(200, torch.Generator().manual_seed(5))
    assert eta.shape == (200, 9) and shelled.accepts(eta).all() and shell.contains(eta).all()
    path = shelled.save(tmp_path / "shelled.safetensors")
    loaded = ReachableSpace.load(path, robot="iiwa", hand="bare")
    assert loaded.shell == shell
    assert torch.equal(loaded.accepts(draws), both)
    old = ReachableSpace.load(space.save(tmp_path / "plain.safetensors"))
    assert old.shell is None and torch.equal(old.feasible(draws), reach_mask(*pose9_to_pR(draws), BARE))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"r_min": 0.8, "r_max": 0.4}, r"need finite 0 <= r_min < r_max \(m\), got r_min=0.8, r_max=0.4"),
        ({"r_min": float("nan")}, "need finite 0 <= r_min < r_max"),
        ({"offset": (0.0, 1.0)}, "'offset' must be 3 finite numbers"),
        ({"center": (0.0, float("inf"), 0.0)}, "'center' must be 3 finite numbers"),
    ],
)
def test_bad_shell(kwargs, match):
    args = {"offset": (0.0, 0.0, -0.2), "center": (0.0, 0.0, 0.34), "r_min": 0.4, "r_max": 0.8, **kwargs}
    with pytest.raises(ConfigError, match=match):
        WristShell(**args)


def test_bad_shell_fit(chain, limits, samples):
    with pytest.raises(ConfigError, match="'margin' must be a finite number >= 0"):
        WristShell.fit(chain, limits, samples.eta, margin=-0.01)
    with pytest.raises(DataError, match=r"need training poses of shape \(N, 9\)"):
        WristShell.fit(chain, limits, samples.eta[:, :3])
    with pytest.raises(ShapeError, match=r"eta must be \(..., 9\)"):
        ReachableSpace(GaussianMixture.from_parameters(*_tiny_mixture()), "iiwa", "bare").feasible(
            torch.zeros(3, 6)
        )


def _tiny_mixture():
    w = torch.ones(1, dtype=torch.float64)
    m = torch.tensor([[0.3, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]], dtype=torch.float64)
    return w, m, torch.eye(9, dtype=torch.float64)[None] * 0.01


_OFFSET_WRIST_ARM = """
<mujoco>
  <default><geom size="0.02"/></default>
  <worldbody>
    <body name="l1" pos="0 0 0.3"><joint name="j1" axis="0 0 1"/><geom/>
    <body name="l2"><joint name="j2" axis="0 1 0"/><geom/>
    <body name="l3"><joint name="j3" axis="0 0 1"/><geom/>
    <body name="l4" pos="0 0 0.4"><joint name="j4" axis="0 1 0"/><geom/>
    <body name="l5" pos="0 0 0.4"><joint name="j5" axis="0 0 1"/><geom/>
    <body name="l6" pos="0 0.06 0.05"><joint name="j6" axis="0 1 0"/><geom/>
    <body name="l7" pos="0 0 0.08"><joint name="j7" axis="0 0 1"/><geom/>
    <body name="palm" pos="0 0 0.1"><geom/></body>
    </body></body></body></body></body></body></body>
  </worldbody>
</mujoco>
"""


def test_shell_needs_a_spherical_wrist():
    """A real 7-joint chain whose joint 6 axis is offset from joints 5 and 7 has no wrist centre."""
    arm = RobotChain(_OFFSET_WRIST_ARM, end_frame="palm")
    limits = JointLimits(lower=[-2.0] * 7, upper=[2.0] * 7)
    eta = arm.fk_pose9(_random_q(limits, 50, seed=41))
    with pytest.raises(DataError, match="do not meet in a shoulder and a wrist point .* spherical-wrist"):
        WristShell.fit(arm, limits, eta, torch.Generator().manual_seed(0), n_fit=100)
