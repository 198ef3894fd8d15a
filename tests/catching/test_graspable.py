"""Graspable space: candidate hand poses, simulated demonstrations with a resumable cache, the model file."""

import math

import numpy as np
import pytest
import torch

from torchcatch.catching.graspable import (
    GraspableSpace,
    GraspSampling,
    TrialConfig,
    collect_grasps,
    grasp_metrics,
    grasp_point,
    grasp_poses,
    sample_grasp_candidates,
    sample_grasp_parameters,
)
from torchcatch.exceptions import ConfigError, DataError, ModelFileError, ShapeError, UnknownNameError
from torchcatch.geometry import pose9_to_pR
from torchcatch.mixtures import GaussianMixture
from torchcatch.sim.hold import HoldRig, power_grasp_pose
from torchcatch.sim.objects import GraspablePart, get_object, object_names

SAMPLING = GraspSampling(
    along=(0.1, 0.9), roll_deg=(-30, 30), tilt_deg=(-10, 10), gap=(0.002, 0.02), palm_offset=(-0.01, 0.04)
)
EDGE = GraspablePart(
    geoms=("shell",),
    kind="edge",
    start=(0.2, 0.0, 0.1),
    end=(0.2, 0.15, 0.1),
    radius=0.0,
    description="a box edge",
    normals=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
)


def _surface(part: GraspablePart) -> float:
    return part.radius if part.kind == "cylinder" else 0.0


@pytest.mark.parametrize("name", object_names())
def test_candidates_are_valid_poses_around_the_part(name):
    part = get_object(name).graspable_part
    eta = sample_grasp_candidates(name, 500, torch.Generator().manual_seed(0), SAMPLING)
    assert eta.shape == (500, 9) and eta.dtype == torch.float64
    p, R = pose9_to_pR(eta)
    torch.testing.assert_close(
        R.mT @ R, torch.eye(3, dtype=torch.float64).expand(500, 3, 3), atol=1e-12, rtol=0
    )
    assert torch.allclose(torch.linalg.det(R), torch.ones(500, dtype=torch.float64))
    start, end = (torch.tensor(v, dtype=torch.float64) for v in (part.start, part.end))
    axis = (end - start) / (end - start).norm()
    # The grasp centre, at palm coordinates (surface + gap, 0, palm_offset), lies on the part's segment
    # inside the sampled stretch (for an object with symmetries, on one of the part's copies: mapped back
    # by the inverse of the copy it is nearest to, each copy drawn about equally often) ...
    params = sample_grasp_parameters(500, SAMPLING, torch.Generator().manual_seed(0))
    local = torch.stack(
        [_surface(part) + params["gap"], torch.zeros(500, dtype=torch.float64), params["palm_offset"]], -1
    )
    T = torch.as_tensor(get_object(name).symmetry_transforms())
    back = [(T[k, :3, :3].T @ (p - T[k, :3, 3]).unsqueeze(-1)).squeeze(-1) for k in range(len(T))]
    dist = torch.stack(
        [(q + (T[k, :3, :3].T @ R @ local.unsqueeze(-1)).squeeze(-1) - (start + end) / 2).norm(dim=-1)
         for k, q in enumerate(back)]
    )  # fmt: skip
    copy = dist.argmin(0)
    counts = torch.bincount(copy, minlength=len(T))
    assert (counts >= 500 / len(T) - 60).all(), counts
    Rk = T[copy, :3, :3]
    p = (Rk.mT @ (p - T[copy, :3, 3]).unsqueeze(-1)).squeeze(-1)
    R = Rk.mT @ R
    centre = p + (R @ local.unsqueeze(-1)).squeeze(-1)
    rel = centre - start
    along = rel @ axis / (end - start).norm()
    assert torch.allclose(torch.linalg.cross(rel, axis.expand_as(rel)), torch.zeros_like(rel), atol=1e-12)
    assert (along >= 0.1 - 1e-9).all() and (along <= 0.9 + 1e-9).all()
    # ... the palm stands gap + surface off it, and the part runs across the palm within the tilt.
    assert torch.allclose((centre - p).norm(dim=-1), local.norm(dim=-1), atol=1e-12)
    assert (torch.abs(R[:, :, 0] @ axis) <= math.sin(math.radians(10)) + 1e-12).all()
    assert ((centre - p) * R[:, :, 0]).sum(-1).min() > 0  # the part is in front of the palm


@pytest.mark.parametrize(
    "part",
    [get_object("hammer").graspable_part, get_object("box").graspable_part, EDGE],
    ids=["cylinder", "slab", "edge"],
)
def test_batched_poses_match_power_grasp_pose(part):
    params = sample_grasp_parameters(
        20, GraspSampling(around_deg=(-60, 60)), torch.Generator().manual_seed(3)
    )
    eta = grasp_poses(part, params)
    for i in range(20):
        kw = {k: float(params[k][i]) for k in ("along", "around", "roll", "tilt", "gap", "palm_offset")}
        T = power_grasp_pose(part, flip=bool(params["flip"][i]), **kw)
        ref = np.concatenate([T[:3, 3], T[:3, 0], T[:3, 1]])
        np.testing.assert_allclose(eta[i].numpy(), ref, atol=1e-12)


def test_candidates_are_seeded_and_both_hand_sides_occur():
    a = sample_grasp_candidates("racket", 64, torch.Generator().manual_seed(5))
    b = sample_grasp_candidates("racket", 64, torch.Generator().manual_seed(5))
    c = sample_grasp_candidates("racket", 64, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.allclose(a, c)
    axis = get_object("racket").graspable_part.axis
    side = torch.sign(a[:, 6:9] @ axis)  # palm y along +axis or, flipped, -axis
    assert (side > 0).any() and (side < 0).any()


@pytest.mark.parametrize("distribution, central", [("uniform", 0.5), ("normal", 0.6827 / 0.9545)])
def test_parameter_draws_stay_in_range_with_the_chosen_spread(distribution, central):
    s = GraspSampling(gap=(0.01, 0.03), distribution=distribution)
    gap = sample_grasp_parameters(20000, s, torch.Generator().manual_seed(0))["gap"]
    assert gap.min() >= 0.01 and gap.max() <= 0.03
    # Central half of the range: half of uniform draws; for a normal truncated at +-2 sd, +-1 sd of it.
    inner = ((gap - 0.02).abs() <= 0.005).double().mean()
    assert float(inner) == pytest.approx(central, abs=0.015)
    assert float(gap.mean()) == pytest.approx(0.02, abs=2e-4)


def test_sampling_and_trial_config_errors():
    with pytest.raises(ConfigError, match=r"'along' must lie within \[0, 1\]"):
        GraspSampling(along=(0.0, 1.5))
    with pytest.raises(ConfigError, match=r"'gap' must be a finite range \[low, high\]"):
        GraspSampling(gap=(0.02, 0.01))
    with pytest.raises(ConfigError, match="unknown distribution 'gauss'; valid choices: 'uniform', 'normal'"):
        GraspSampling(distribution="gauss")
    with pytest.raises(ConfigError, match="'flip_probability' must be in"):
        GraspSampling(flip_probability=2.0)
    with pytest.raises(ConfigError, match="'duration' must be positive"):
        TrialConfig(duration=0.0)
    with pytest.raises(
        ConfigError, match="unknown 'slip_at' 'centre'; valid choices: 'grasp_point', 'origin'"
    ):
        TrialConfig(slip_at="centre")
    with pytest.raises(ConfigError, match=r"'max_rotation_deg' must be in \(0, 180\] deg or null, got 0.0"):
        TrialConfig(max_rotation_deg=0.0)
    with pytest.raises(ConfigError, match="n must be a positive integer"):
        sample_grasp_candidates("hammer", 0)
    with pytest.raises(UnknownNameError, match="unknown object 'botle'; known: bottle, box"):
        sample_grasp_candidates("botle", 4)


def _space(name: str = "hammer", n: int = 600, seed: int = 0) -> tuple[GraspableSpace, torch.Tensor]:
    X = sample_grasp_candidates(name, n, torch.Generator().manual_seed(seed), SAMPLING)
    gmm = GaussianMixture(3, reg_covar=1e-5, seed=0)
    gmm.fit(X)
    gmm.fit_threshold(X, 0.01)
    return GraspableSpace(gmm, name), X


def test_space_threshold_accepts_99_percent_and_generalizes():
    space, X = _space()
    assert float(space.accepts(X).double().mean()) >= 0.99
    fresh = sample_grasp_candidates("hammer", 600, torch.Generator().manual_seed(1), SAMPLING)
    m = grasp_metrics("hammer", space, fresh, n_false_accept=0)
    assert (
        m["grasp_holdout_accept"] >= 0.95 and m["grasp_false_accept_rate"] is None and m["n_held_out"] == 600
    )
    # A palm 20 cm away from the handle is not a grasp.
    far = X[:5].clone()
    far[:, 0] += 0.2
    assert not space.accepts(far).any()
    drawn = space.sample_accepted(50, torch.Generator().manual_seed(2))
    _, R = pose9_to_pR(drawn)
    torch.testing.assert_close(
        R.mT @ R, torch.eye(3, dtype=torch.float64).expand(50, 3, 3), atol=1e-10, rtol=0
    )
    assert space.accepts(drawn).all()


def test_model_file_round_trip_and_wrong_object(tmp_path):
    space, X = _space()
    path = space.save(tmp_path / "hammer.safetensors", config={"object": "hammer"}, meta={"n_train": 600})
    back = GraspableSpace.load(path, "hammer")
    assert back.object_name == "hammer" and back.n_components == 3
    torch.testing.assert_close(back.log_prob(X), space.log_prob(X), rtol=0, atol=1e-12)
    assert float(back.log_threshold) == float(space.log_threshold)
    assert torch.equal(back.accepts(X), space.accepts(X))
    with pytest.raises(ModelFileError, match="made for object 'hammer', expected 'box'"):
        GraspableSpace.load(path, "box")
    with pytest.raises(ModelFileError, match="made for object 'hammer', expected 'box'"):
        grasp_metrics("box", path, X[:3].numpy(), n_false_accept=0)
    space.gmm.save(tmp_path / "plain.safetensors")
    with pytest.raises(ModelFileError, match="holds a 'gmm' model, expected 'grasp_gmm'"):
        GraspableSpace.load(tmp_path / "plain.safetensors")
    with pytest.raises(ShapeError, match=r"held_out must be \(N, 9\)"):
        grasp_metrics("hammer", space, np.zeros((3, 7)), n_false_accept=0)


def test_model_file_made_on_another_graspable_part_is_refused(tmp_path, monkeypatch):
    import dataclasses

    from torchcatch.sim import objects

    space, _ = _space()
    path = space.save(tmp_path / "hammer.safetensors", config={"object": "hammer"})
    spec = objects.OBJECTS["hammer"]
    assert GraspableSpace.load(path, "hammer").object_name == "hammer"
    moved = dataclasses.replace(spec.graspable_part, start=(0.0, 0.0, 0.1))
    monkeypatch.setitem(objects.OBJECTS, "hammer", dataclasses.replace(spec, graspable_part=moved))
    with pytest.raises(
        ModelFileError, match=r"grasps taken on .*0\.02.*the hammer's graspable part is now .*retrain"
    ):
        GraspableSpace.load(path, "hammer")
    sym = ((((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)), (0.0, 0.0, 0.0)),)
    monkeypatch.setitem(objects.OBJECTS, "hammer", dataclasses.replace(spec, grasp_symmetries=sym))
    with pytest.raises(ModelFileError, match="graspable part is now"):
        GraspableSpace.load(path, "hammer")
    assert GraspableSpace.load(path).object_name == "hammer"  # no object asked for: no check


def test_space_needs_a_9d_fitted_mixture():
    from torchcatch.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="needs a fitted GaussianMixture"):
        GraspableSpace(GaussianMixture(2), "hammer")
    gmm = GaussianMixture(1)
    gmm.fit(torch.randn(50, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64))
    with pytest.raises(ShapeError, match="over 9-D poses; the mixture has dim 3"):
        GraspableSpace(gmm, "hammer")


QUICK = TrialConfig(duration=0.1)


@pytest.mark.slow
def test_collect_caches_resumes_and_rejects_other_settings(tmp_path, monkeypatch):
    import dataclasses

    from torchcatch.sim import objects

    kw = dict(seed=3, cache_dir=tmp_path, sampling=SAMPLING, trial=QUICK, batch_size=4, progress=False)
    first = collect_grasps("hammer", n_accept=3, **kw)
    assert first.n_accepted == 3 and first.outcomes.held[-1]  # stops at the third success
    assert (tmp_path / "hammer.npz").is_file() and (tmp_path / "hammer.json").is_file()
    assert first.accepted.shape == (3, 9)
    again = collect_grasps("hammer", n_accept=3, **kw)  # all from the cache, nothing simulated
    assert again.from_cache == again.n_tried == first.n_tried
    np.testing.assert_array_equal(again.eta, first.eta)
    more = collect_grasps("hammer", n_accept=6, **kw)  # resumes after the cached trials
    assert more.n_accepted == 6 and more.from_cache >= first.n_tried
    np.testing.assert_array_equal(more.eta[: first.n_tried], first.eta)
    np.testing.assert_array_equal(more.outcomes.held[: first.n_tried], first.outcomes.held)
    with pytest.raises(ConfigError, match="other settings \\(differing: sampling\\)"):
        collect_grasps("hammer", n_accept=3, **{**kw, "sampling": GraspSampling()})
    # grasps drawn around another graspable part are not these, though every setting is the same
    spec = objects.OBJECTS["hammer"]
    moved = dataclasses.replace(spec.graspable_part, end=(0.0, 0.0, 0.2))
    monkeypatch.setitem(objects.OBJECTS, "hammer", dataclasses.replace(spec, graspable_part=moved))
    with pytest.raises(ConfigError, match="other settings \\(differing: part\\)"):
        collect_grasps("hammer", n_accept=3, **kw)
    assert collect_grasps("hammer", n_accept=3, **kw, overwrite=True).from_cache == 0


@pytest.mark.slow
def test_false_accepts_are_measured_in_simulation():
    space, X = _space("hammer")
    m = grasp_metrics("hammer", space, X[:10], n_false_accept=4, seed=0, trial=QUICK)
    assert m["n_false_accept"] == 4
    assert 0.0 <= m["grasp_false_accept_rate"] <= 1.0
    assert m["grasp_false_accept_rate"] * 4 == pytest.approx(round(m["grasp_false_accept_rate"] * 4))


@pytest.mark.parametrize("name", ["hammer", "box"])
def test_grasp_point_is_the_grasp_centre_on_the_part(name):
    part = get_object(name).graspable_part
    start, end = np.asarray(part.start), np.asarray(part.end)
    params = sample_grasp_parameters(200, SAMPLING, torch.Generator().manual_seed(1))
    centre = start + params["along"].numpy()[:, None] * (end - start)
    # Square grasps (no roll, no tilt): exactly the centre the hand was placed around.
    square = {
        **params,
        "roll": torch.zeros(200, dtype=torch.float64),
        "tilt": torch.zeros(200, dtype=torch.float64),
    }
    np.testing.assert_allclose(grasp_point(part, grasp_poses(part, square)), centre, atol=1e-12)
    # Turned hands: on the segment, within (surface + gap) sin(tilt) + palm_offset sin(roll) of the centre.
    points = grasp_point(part, grasp_poses(part, params))
    seg = (end - start) / np.linalg.norm(end - start)
    rel = points - start
    np.testing.assert_allclose(np.cross(rel, seg), 0.0, atol=1e-12)
    assert (rel @ seg >= -1e-12).all() and (rel @ seg <= np.linalg.norm(end - start) + 1e-12).all()
    bound = (_surface(part) + 0.02) * np.sin(np.radians(10)) + 0.04 * np.sin(np.radians(30))
    assert np.linalg.norm(points - centre, axis=1).max() <= bound
    # One pose gives one point; beyond the part's end the nearest point is the end.
    one = grasp_poses(part, {k: v[:1] for k, v in params.items()})[0]
    np.testing.assert_allclose(grasp_point(part, one), points[0], atol=1e-12)
    beyond = one.clone()
    beyond[:3] += torch.as_tensor(3.0 * (end - start))
    np.testing.assert_allclose(grasp_point(part, beyond), end, atol=1e-12)
    with pytest.raises(DataError, match="NaN or infinite"):
        grasp_point(part, np.full(9, np.nan))


def test_grasp_point_with_symmetries_is_on_the_copy_the_hand_holds():
    spec = get_object("box")
    part, T = spec.graspable_part, spec.symmetry_transforms()
    assert len(T) == 2
    params = sample_grasp_parameters(50, SAMPLING, torch.Generator().manual_seed(2))
    eta = grasp_poses(part, params)
    # The same grasps moved to the other end by the half turn: their points move with them.
    R, t = torch.as_tensor(T[1, :3, :3]), torch.as_tensor(T[1, :3, 3])
    moved = torch.cat([eta[:, :3] @ R.T + t, eta[:, 3:6] @ R.T, eta[:, 6:9] @ R.T], dim=1)
    here = grasp_point(part, eta, T)
    np.testing.assert_allclose(here, grasp_point(part, eta), atol=1e-12)
    np.testing.assert_allclose(grasp_point(part, moved, T), here @ T[1, :3, :3].T + T[1, :3, 3], atol=1e-12)
    # Without the symmetries the point stays on the part itself, at the far end (0.2 m away).
    assert np.linalg.norm(grasp_point(part, moved) - grasp_point(part, moved, T), axis=1).min() > 0.15


@pytest.mark.slow
def test_slip_at_the_grasp_point_differs_from_the_origin_slip_by_the_rotation_only():
    # The same trial (same pose and seed: same motion) measured at two points of the object: the
    # displacements differ by (R_end - R_start) q, of length <= 2 sin(rotation / 2) |q|.
    rig = HoldRig.for_object("hammer")
    eta = sample_grasp_candidates("hammer", 1, torch.Generator().manual_seed(0))[0].numpy()
    q = grasp_point(get_object("hammer").graspable_part, eta)
    at_origin = rig.trial(eta, seed=2, duration=0.1)
    at_grasp = rig.trial(eta, seed=2, duration=0.1, slip_point=q)
    assert at_origin.held and at_grasp.held and at_grasp.rotation == at_origin.rotation > 0.0
    assert (
        abs(at_grasp.slip - at_origin.slip) <= 2 * math.sin(at_origin.rotation / 2) * np.linalg.norm(q) + 1e-9
    )
    # A rotation bound below the rotation that happened: not held, everything else equal.
    turned = rig.trial(eta, seed=2, duration=0.1, slip_point=q, max_rotation=0.5 * at_grasp.rotation)
    assert not turned.held and turned.slip == at_grasp.slip and turned.in_contact
    with pytest.raises(ShapeError, match=r"'slip_point' must be a \(3,\) point in the object frame"):
        rig.trial(eta, seed=2, duration=0.1, slip_point=[0.0, 0.0])
    with pytest.raises(ConfigError, match="'max_rotation' must be positive"):
        rig.trial(eta, seed=2, duration=0.1, max_rotation=-1.0)
