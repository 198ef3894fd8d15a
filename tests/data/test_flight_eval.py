"""``eval.flight`` on a shrunk config: metrics for each object, targets, a figure, JSON as the last line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eval.flight import FlightEvalConfig, run
from torchcatch.config import from_dict


@pytest.mark.slow
def test_flight_eval_writes_metrics_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = from_dict(FlightEvalConfig, {"objects": ["bottle", "hammer"], "n_throws": 3, "n_plot": 2,
                                       "out_dir": str(tmp_path)})  # fmt: skip
    metrics = run(cfg)
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last)["bottle"]["vel_rmse"] == metrics["bottle"]["vel_rmse"]
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    for name in ("bottle", "hammer"):
        m = on_disk[name]
        assert 0.0 < m["vel_rmse"] < 0.2 and 0.0 < m["acc_rmse"] < 20.0
        assert m["throws_per_s"] > 2.0
        assert (tmp_path / f"flight_{name}.png").stat().st_size > 10_000
    assert on_disk["bottle"]["preset"] == "table1" and on_disk["hammer"]["preset"] == "paper_sim"
    assert on_disk["bottle"]["ballistic_dev_m_at_0.5s"] >= 0.03
    assert on_disk["targets"]["ballistic_dev_ok"] is True
