"""Reachable-space samples (filters, FK consistency, grid) and the ReachableSpace model file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from torchcatch.catching.reachable import (
    ReachableSpace,
    ReachFilter,
    iter_reachable,
    reach_mask,
    reachable_samples,
)
from torchcatch.exceptions import ConfigError, DataError, ModelFileError, NotFittedError, UnknownNameError
from torchcatch.geometry import axis_angle_to_matrix
from torchcatch.mixtures import GaussianMixture
from torchcatch.robot.chain import RobotChain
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
