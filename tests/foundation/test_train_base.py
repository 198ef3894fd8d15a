"""The unified Lightning loop runs a real iterative solver and logs it to TensorBoard."""

import dataclasses
from pathlib import Path

import torch

from train.base import TrainerConfig, fit_solver, make_logger, scalars


@dataclasses.dataclass
class Info:
    iteration: int
    objective: float
    residual: torch.Tensor
    converged: bool


class Newton(torch.nn.Module):
    """Newton's method on x^2 = a for several a at once: a real solver with a known answer."""

    def __init__(self, a: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("a", a)
        self.register_buffer("x", torch.ones_like(a))
        self.it = 0

    def step(self) -> Info:
        self.x = 0.5 * (self.x + self.a / self.x)
        self.it += 1
        r = (self.x**2 - self.a).abs()
        return Info(self.it, float(r.sum()), r, bool((r < 1e-12).all()))


def test_solver_loop_converges_and_logs(tmp_path: Path):
    cfg = TrainerConfig(max_steps=50, log_dir=tmp_path, progress_bar=False)
    model = Newton(torch.tensor([2.0, 9.0, 16.0], dtype=torch.float64))
    logger = make_logger(cfg, "newton")
    module = fit_solver(model, model.step, cfg, logger, prefix="newton/")
    assert torch.allclose(model.x, torch.tensor([2.0**0.5, 3.0, 4.0], dtype=torch.float64))
    assert module.last_info.converged
    assert 3 <= len(module.history) < 50  # stopped at convergence, not at max_steps
    assert "newton/residual/2" in module.history[0]
    events = list(Path(logger.log_dir).glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0


def test_scalars_flattens_and_skips():
    out = scalars({"a": 1, "b": torch.tensor([1.0, 2.0]), "c": "text", "d": float("nan"), "e": True}, "p/")
    assert out == {"p/a": 1.0, "p/b/0": 1.0, "p/b/1": 2.0, "p/e": 1.0}


def test_max_steps_stops_a_solver_that_never_converges(tmp_path: Path):
    calls = []

    def step() -> dict:
        calls.append(1)
        return {"objective": float(len(calls)), "converged": False}

    cfg = TrainerConfig(max_steps=5, log_dir=tmp_path, progress_bar=False)
    module = fit_solver(torch.nn.Identity(), step, cfg, logger=None)
    assert len(calls) == 5 and len(module.history) == 5
