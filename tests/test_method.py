"""``--method default|paper|rgs``: the model in one flag, orthogonal to ``--preset``, recorded
in the run's configuration (no training: these are the configuration's rules)."""

from __future__ import annotations

import pytest

from mi_claygs.optimize import build_parser, resolve_config
from mi_claygs.train.config import Config
from mi_claygs.train.config_io import load_toml, to_toml
from mi_claygs.train.method import METHODS, apply_method, deviations
from mi_claygs.train.presets import PRESETS, preset

#: The paper's model as the optimiser's notes spell it in four options
#: (docs/experiments/optimiser.md, bench/bench_equivalence.py's "paper").
PAPER_FOUR = {"clay_branch": "colour", "lambda_normal": 0.05, "normal_edges": "keep", "init_carve": 0.0}


def _resolve(*argv: str) -> Config:
    return resolve_config(build_parser().parse_args(list(argv)))


def _fields(c: Config, names) -> dict:
    flat = {k: v for _, s in c.sections() for k, v in vars(s).items()}
    return {k: flat[k] for k in names}


def test_method_paper_is_the_four_options_of_the_paper_model():
    one = _resolve("--method", "paper")
    four = _resolve("--clay-branch", "colour", "--lambda-normal", "0.05", "--normal-edges", "keep",
                    "--init-carve", "0")
    assert _fields(one, PAPER_FOUR) == PAPER_FOUR == _fields(four, PAPER_FOUR)
    four.model.method = "paper"
    assert to_toml(one) == to_toml(four)
    assert one.model.method == "paper" and not one.carve and one.clay_enabled
    # The default is ours, and differs from the paper in each of the four.
    ours = _resolve()
    assert ours.model.method == "default"
    assert all(_fields(ours, PAPER_FOUR)[k] != v for k, v in PAPER_FOUR.items())
    rgs = _resolve("--method", "rgs")
    assert not rgs.clay_enabled and not rgs.needs_clay and rgs.loss.clay_branch == "shaded"


def test_method_is_orthogonal_to_the_preset():
    touched = {k for m in METHODS.values() for s in m.values() for k in s}
    for name, sections in PRESETS.items():   # no preset sets what a method sets
        assert not touched & {k for s in sections.values() for k in s}, name
    fast_paper = _resolve("--preset", "fast", "--method", "paper")
    assert fast_paper.schedule.iters == preset("fast").schedule.iters
    assert fast_paper.model.surfels == preset("fast").model.surfels
    assert _fields(fast_paper, PAPER_FOUR) == PAPER_FOUR
    # A second method replaces the first wholly (nothing of paper stays under rgs).
    c = apply_method(apply_method(preset("default"), "paper"), "rgs")
    assert c.loss.clay_branch == "shaded" and c.loss.lambda_normal == 0.5 and c.loss.lambda_clay == 0


def test_single_options_override_the_method_and_the_start_line_says_so():
    c = _resolve("--method", "paper", "--lambda-normal", "0.5")
    assert c.loss.lambda_normal == 0.5 and c.loss.clay_branch == "colour"
    assert deviations(c) == ["lambda_normal 0.5 (paper: 0.05)"]
    assert deviations(_resolve("--method", "paper")) == []


def test_method_is_recorded_and_read_back_from_config_files(tmp_path):
    c = _resolve("--method", "paper", "--preset", "fast")
    (tmp_path / "config.toml").write_text(to_toml(c))
    assert 'method = "paper"' in to_toml(c)
    again = load_toml(tmp_path / "config.toml")
    assert to_toml(again) == to_toml(c)
    # A hand-written file naming only the method gets the method's fields; its own win.
    (tmp_path / "hand.toml").write_text('[model]\nmethod = "paper"\n[loss]\nnormal_edges = "skip"\n')
    hand = load_toml(tmp_path / "hand.toml")
    assert hand.loss.clay_branch == "colour" and hand.model.init_carve == 0.0
    assert hand.loss.normal_edges == "skip"
    # The command line's --method over a file's.
    (tmp_path / "rgs.toml").write_text('method = "rgs"\n')
    c = _resolve("--config", str(tmp_path / "rgs.toml"), "--method", "paper")
    assert c.model.method == "paper" and c.loss.lambda_clay == 1.0


def test_method_in_help_and_bad_values_are_one_line(capsys, tmp_path):
    from mi_claygs.optimize import main

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    flat = " ".join(capsys.readouterr().out.split())
    assert "--method {default,paper,rgs}" in flat and "(default: default)" in flat
    with pytest.raises(SystemExit) as e:
        main(["--method", "nero", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert "invalid choice: 'nero'" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text('method = "nero"\n')
    with pytest.raises(SystemExit) as e:
        main(["--config", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unknown method 'nero'" in err and "default, paper, rgs" in err and len(err.splitlines()) == 1
