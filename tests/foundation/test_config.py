from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import pytest

from torchcatch.config import dump, from_dict, load, parse_cli, to_dict
from torchcatch.exceptions import ConfigError


@dataclasses.dataclass
class Solver:
    C: float = 1.0
    max_iter: int = 100
    kernel: Literal["rbf", "linear"] = "rbf"


@dataclasses.dataclass
class Stage:
    seed: int = 0
    name: str = "bottle"
    out_dir: Path = Path("runs/x")
    enabled: bool = True
    ranges: list[float] = dataclasses.field(default_factory=lambda: [0.5, 1.5])
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    solver: Solver = dataclasses.field(default_factory=Solver)
    note: str | None = None


def test_defaults_and_nested_values():
    cfg = from_dict(Stage, {"seed": 3, "solver": {"C": 10, "kernel": "linear"}})
    assert cfg.seed == 3
    assert cfg.solver.C == 10.0 and isinstance(cfg.solver.C, float)
    assert cfg.solver.kernel == "linear"
    assert cfg.solver.max_iter == 100


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"sed": 1},
            r"unknown key 'sed'; valid keys: center, enabled, name, note, out_dir, ranges, seed, solver",
        ),
        ({"solver": {"lr": 1}}, r"unknown key 'solver.lr'; valid keys: C, kernel, max_iter"),
        ({"seed": "one"}, r"key 'seed': expected int, got 'one'"),
        ({"seed": True}, r"key 'seed': expected int"),
        ({"enabled": "yes"}, r"key 'enabled': expected bool"),
        (
            {"solver": {"kernel": "poly"}},
            r"key 'solver.kernel': unknown choice 'poly'; valid choices: 'rbf', 'linear'",
        ),
        ({"ranges": [1, "a"]}, r"key 'ranges\[1\]': expected float"),
        ({"center": [1, 2]}, r"key 'center': expected 3 values"),
        ({"solver": 3}, r"key 'solver': expected a mapping"),
    ],
)
def test_bad_values_name_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(Stage, data)


def test_exponent_floats_without_a_dot_are_floats(tmp_path):
    # PyYAML (YAML 1.1) reads 1e-5 as the string '1e-5', in a file and on the command line alike
    path = tmp_path / "stage.yaml"
    path.write_text("solver:\n  C: 1e-5\n")
    assert load(Stage, path).solver.C == 1e-5
    assert parse_cli(Stage, ["--config", str(path), "--solver.C", "3E+2"]).solver.C == 300.0
    assert from_dict(Stage, {"ranges": ["-2e3", 1]}).ranges == [-2000.0, 1.0]
    for bad in ("1e", "e5", "1e-5x", "one"):
        with pytest.raises(ConfigError, match="key 'solver.C': expected float"):
            from_dict(Stage, {"solver": {"C": bad}})
    with pytest.raises(ConfigError, match="key 'seed': expected int"):  # only floats take them
        from_dict(Stage, {"seed": "1e3"})


@dataclasses.dataclass
class WithSection:
    solver: Solver | None = dataclasses.field(default_factory=Solver)
    extra: Solver | None = None


def test_cli_reaches_into_optional_sections(tmp_path, capsys):
    # An `X | None` section takes its own keys on the command line, and null switches it off.
    cfg = parse_cli(WithSection, ["--solver.max_iter", "7", "--extra.C", "2.5"])
    assert cfg.solver == Solver(max_iter=7) and cfg.extra == Solver(C=2.5)  # a section off by default is made
    assert parse_cli(WithSection, ["--solver", "null"]).solver is None
    path = tmp_path / "c.yaml"
    path.write_text("solver: null\n")
    assert parse_cli(WithSection, ["--config", str(path)]).solver is None
    assert parse_cli(WithSection, ["--config", str(path), "--solver.C", "3"]).solver == Solver(C=3.0)
    # the key inside the section that was wrong is the one named
    with pytest.raises(ConfigError, match=r"key 'solver.max_iter': expected int, got 'many'"):
        parse_cli(WithSection, ["--solver.max_iter", "many"])
    with pytest.raises(ConfigError, match=r"unknown key 'solver.lr'"):
        from_dict(WithSection, {"solver": {"lr": 1}})
    with pytest.raises(SystemExit):
        parse_cli(WithSection, ["--help"])
    assert "--extra.max_iter" in capsys.readouterr().out


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load(Stage, tmp_path / "nope.yaml")


def test_yaml_round_trip(tmp_path):
    cfg = from_dict(Stage, {"seed": 7, "note": "hi", "out_dir": "a/b"})
    path = tmp_path / "c.yaml"
    path.write_text(dump(cfg))
    again = load(Stage, path)
    assert again == cfg
    assert to_dict(again)["out_dir"] == "a/b"


def test_cli_overrides_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("seed: 5\nsolver:\n  C: 2.0\n")
    cfg = parse_cli(
        Stage, ["--config", str(path), "--solver.C", "20", "--name", "007", "--ranges", "[1, 2, 3]"]
    )
    assert cfg.seed == 5
    assert cfg.solver.C == 20.0
    assert cfg.name == "007"  # str options keep the text as typed
    assert cfg.ranges == [1.0, 2.0, 3.0]
    # and so do those that may be None (a short git revision is all digits), unless the text is YAML's null
    assert parse_cli(Stage, ["--note", "8343216"]).note == "8343216"
    assert parse_cli(Stage, ["--note", "null"]).note is None
    assert parse_cli(Stage, ["--note", "~"]).note is None
    assert parse_cli(Stage, ["--note", "true"]).note == "true"


def test_cli_rejects_bad_choice():
    with pytest.raises(ConfigError, match="valid choices: 'rbf', 'linear'"):
        parse_cli(Stage, ["--solver.kernel", "poly"])


def test_help_lists_every_option_with_default(capsys):
    with pytest.raises(SystemExit):
        parse_cli(Stage, ["--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for key in ["--seed", "--solver.C", "--solver.max_iter", "--solver.kernel", "--ranges", "--out_dir"]:
        assert key in text
    assert "default: 100" in text
    assert "choices: rbf, linear" in text


def test_every_shipped_config_has_a_seed():
    import yaml

    root = Path(__file__).resolve().parents[2] / "configs"
    files = sorted(root.rglob("*.yaml"))
    for f in files:
        data = yaml.safe_load(f.read_text()) or {}
        assert "seed" in data, f"{f.relative_to(root)} has no seed"
