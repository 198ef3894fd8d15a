"""CDS: demonstrations, the coupling constraint (eq. 13-14), and Algorithm 1 rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

torch.set_num_threads(1)  # tiny tensors: extra threads only add overhead on a shared machine
import torch._dynamo  # noqa: E402, F401  (torch.optim imports it on first use; pay it at collection)

from torchcatch.ds import (  # noqa: E402
    CDS,
    SEDS,
    CDSConfig,
    CouplingModel,
    distance_to_target,
    hand_finger_demonstrations,
)
from torchcatch.exceptions import ShapeError  # noqa: E402

CLOSING = 0.1


def hand_ds(x: torch.Tensor) -> torch.Tensor:
    """A stable master for the fast tests (the slow test learns it with SEDS)."""
    return -2.0 * x


@pytest.fixture(scope="module")
def demos():
    return hand_finger_demonstrations(n_demos=5, n_samples=60, closing_distance=CLOSING, seed=3)


@pytest.fixture(scope="module")
def cds(demos):
    model, infos = CDS.fit(
        demos,
        n_inference=4,
        n_slave=2,
        master=hand_ds,
        seds_options={"max_outer": 4, "max_inner": 25},
        inference_iters=60,
    )
    return model


def test_demonstrations_end_closed_at_the_target(demos):
    for h, hd, f, fd in zip(demos.hand, demos.hand_dot, demos.fingers, demos.fingers_dot, strict=True):
        assert h[-1].norm() < 1e-12 and f[-1].abs().max() < 1e-12
        assert f[0].min() > 0.7  # open at the start
        dist = h.norm(dim=-1)
        # fingers are a decreasing function of the distance to the target
        order = torch.argsort(dist)
        assert (torch.diff(f[order, 0]) >= -1e-12).all()
        # velocities are the time derivatives of the positions (central differences)
        dt = float(demos.t[1] - demos.t[0])
        np.testing.assert_allclose(
            ((h[2:] - h[:-2]) / (2 * dt)).numpy(), hd[1:-1].numpy(), atol=5e-3 * float(hd.abs().max())
        )
        np.testing.assert_allclose(
            ((f[2:] - f[:-2]) / (2 * dt)).numpy(), fd[1:-1].numpy(), atol=5e-2 * float(fd.abs().max())
        )


def test_inference_meets_the_limit_constraint_and_fits_the_profile(cds, demos):
    zero = torch.zeros(1, 1, dtype=torch.float64)
    assert cds.inference(zero).abs().max() == 0.0  # eq. (14), exactly
    assert distance_to_target(torch.zeros(2, 3)).abs().max() == 0.0  # eq. (13)
    psi = torch.cat([distance_to_target(h) for h in demos.hand])
    fingers = torch.cat(demos.fingers)
    with torch.no_grad():
        err = (cds.inference(psi) - fingers).abs().mean()
    assert err < 0.1


def test_slave_is_stable(cds):
    assert (cds.slave.check_constraints() < 0).all()


def test_fingers_close_as_the_hand_converges(cds):
    h0 = torch.tensor([0.35, -0.2, 0.25], dtype=torch.float64)
    out = cds.rollout(h0, torch.tensor([1.0], dtype=torch.float64))
    assert out.converged
    dist = out.xi_h.norm(dim=-1)
    fingers = out.xi_f[:, 0]
    far = dist > 3 * CLOSING
    assert fingers[far].min() > 0.6  # still open while the hand is far
    assert fingers[-1].abs() < 2e-2 and dist[-1] < 1e-3  # closed at the target
    near = dist < 0.5 * CLOSING
    assert fingers[near].max() < fingers[far].min()


def test_held_hand_keeps_the_fingers_open(cds):
    # A perturbation that stops the hand halfway: the fingers follow the coupling and stay open.
    h0 = torch.tensor([0.4, 0.0, 0.0], dtype=torch.float64)

    def hold(step, xi_h):
        return torch.zeros_like(xi_h) if step >= 20 else None

    out = cds.rollout(h0, torch.tensor([1.0], dtype=torch.float64), max_steps=300, hand_velocity=hold)
    held = out.xi_h[-1].norm()
    np.testing.assert_allclose(out.xi_h[-1].numpy(), out.xi_h[21].numpy())
    assert held > 2 * CLOSING
    assert out.xi_f[-1, 0] > 0.6
    np.testing.assert_allclose(out.xi_f[-1].numpy(), out.xi_f_desired[-1].numpy(), atol=5e-2)


def test_step_is_batched(cds, rng):
    h = torch.as_tensor(rng.uniform(-0.4, 0.4, size=(5, 3)))
    f = torch.as_tensor(rng.uniform(0.0, 1.0, size=(5, 1)))
    with torch.no_grad():
        batch = cds.step(h, f)
        rows = [cds.step(h[i], f[i]) for i in range(5)]
    np.testing.assert_allclose(batch.xi_h.numpy(), torch.stack([r.xi_h for r in rows]).numpy(), rtol=1e-12)
    np.testing.assert_allclose(
        batch.xi_f.numpy(), torch.stack([r.xi_f for r in rows]).numpy(), rtol=1e-12, atol=1e-15
    )


def test_algorithm_one_update(cds):
    """One tick follows Algorithm 1 literally."""
    cfg = CDSConfig(alpha=2.0, beta=3.0, dt=0.02)
    model = CDS(cds.master, cds.inference, cds.slave, cfg)
    h, f = torch.tensor([0.2, 0.1, -0.1], dtype=torch.float64), torch.tensor([0.9], dtype=torch.float64)
    with torch.no_grad():
        out = model.step(h, f)
        h_next = h + hand_ds(h) * cfg.dt
        desired = cds.inference(h_next.norm().reshape(1))
        f_next = f + cfg.alpha * cds.slave(cfg.beta * (f - desired)) * cfg.dt
    np.testing.assert_allclose(out.xi_h.numpy(), h_next.numpy(), rtol=1e-12)
    np.testing.assert_allclose(out.xi_f.numpy(), f_next.numpy(), rtol=1e-12)


def test_bad_input(cds):
    with pytest.raises(ValueError, match="beta must be a finite number > 0"):
        CDSConfig(beta=0.0)
    with pytest.raises(ShapeError, match="must share batch dimensions"):
        cds.step(torch.zeros(4, 3, dtype=torch.float64), torch.zeros(3, 1, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"psi must be \(N, 1\)"):
        CouplingModel(2).fit(torch.zeros(10, 2), torch.zeros(10, 1))


@pytest.mark.slow
def test_learned_master_with_seds(demos):
    cfg = CDSConfig(epsilon=1e-5)  # the learned master slows down near the target: stop later
    model, infos = CDS.fit(demos, n_master=3, config=cfg, seds_options={"max_outer": 10, "max_inner": 50})
    assert isinstance(model.master, SEDS) and infos["master"].max_eigenvalue < 0
    out = model.rollout(
        torch.tensor([-0.3, 0.3, 0.2], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64)
    )
    assert out.converged
    assert out.xi_h[-1].norm() < 1e-3 and out.xi_f[-1].abs().max() < 2e-2
