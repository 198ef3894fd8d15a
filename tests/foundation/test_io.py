import json
import subprocess
import sys

import pytest
import torch

from torchcatch.exceptions import ModelFileError
from torchcatch.io import atomic_path, load_model, read_json, save_model, write_json


def test_model_file_round_trip(tmp_path):
    path = tmp_path / "m.safetensors"
    tensors = {"a": torch.randn(3, 4, dtype=torch.float64), "b": torch.arange(5)}
    save_model(path, tensors, kind="demo", config={"C": 1.0}, meta={"object": "bottle"})
    loaded, header = load_model(path, kind="demo", expect={"object": "bottle"})
    assert torch.equal(loaded["a"], tensors["a"]) and torch.equal(loaded["b"], tensors["b"])
    assert header["config"] == {"C": 1.0}


def test_model_file_checks(tmp_path):
    path = tmp_path / "m.safetensors"
    save_model(path, {"a": torch.zeros(1)}, kind="demo", meta={"object": "bottle"})
    with pytest.raises(ModelFileError, match="holds a 'demo' model, expected 'gmm'"):
        load_model(path, kind="gmm")
    with pytest.raises(ModelFileError, match="made for object 'bottle', expected 'box'"):
        load_model(path, kind="demo", expect={"object": "box"})
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "missing.safetensors", kind="demo")
    (tmp_path / "junk.safetensors").write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="not a safetensors model file"):
        load_model(tmp_path / "junk.safetensors", kind="demo")


def test_written_files_have_ordinary_permissions(tmp_path):
    import os

    path = write_json(tmp_path / "x.json", {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_failed_write_keeps_old_file(tmp_path):
    path = tmp_path / "metrics.json"
    write_json(path, {"ok": 1})
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert read_json(path) == {"ok": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]  # no temporary left behind


def test_emit_metrics_prints_last_line(tmp_path, capsys):
    from eval.common import emit_metrics

    emit_metrics(tmp_path, {"x": torch.tensor(1.5), "y": [1, 2]})
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last) == {"x": 1.5, "y": [1, 2]}
    assert read_json(tmp_path / "metrics.json") == {"x": 1.5, "y": [1, 2]}


def test_import_torchcatch_does_not_import_lightning():
    code = (
        "import sys, importlib, pkgutil, torchcatch\n"
        "for m in pkgutil.walk_packages(torchcatch.__path__, 'torchcatch.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('lightning', 'pytorch_lightning')]\n"
        "print(len(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "0", out.stdout
