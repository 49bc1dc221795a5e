"""The command lines as a user meets them: ``--help`` is a reference (groups, choices, no RST
markup, no measurements), errors are one line naming the fix, one spelling of "be quiet", and
each console script is the ``python -m`` command with the same flags."""

from __future__ import annotations

import importlib
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mi_claygs.cli import COMMANDS
from mi_claygs.train.config import Config, choices_of
from mi_claygs.train.config_io import field_index

ROOT = Path(__file__).resolve().parents[1]
#: What reStructuredText leaves in a plain-text help.
RST = re.compile(r"``|:(attr|func|class|meth|mod|data|monosp):`|\.\. \w+::")
#: What a measurement looks like in prose: a number with a unit of time, memory or quality.
MEASURED = re.compile(r"\b\d+(\.\d+)?\s*(ms|min|MB|GB|dB)\b|\bmeasured\b", re.IGNORECASE)


def _help(command: str, capsys, monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "100")
    main = importlib.import_module(COMMANDS[command]).main
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_is_plain_text_without_measurements(command, capsys, monkeypatch):
    out = _help(command, capsys, monkeypatch)
    assert out.startswith(f"usage: python -m {COMMANDS[command].removesuffix('.__main__')} ")
    assert not RST.search(out), RST.search(out).group(0)
    assert not MEASURED.search(out), MEASURED.search(out).group(0)
    assert "-q, --quiet" in out   # the one spelling of "be quiet"


def test_optimize_help_groups_the_options_by_section_and_lists_every_choice(capsys, monkeypatch):
    out = _help("optimize", capsys, monkeypatch)
    flat = " ".join(out.split())
    for name, _ in Config().sections():
        assert re.search(rf"^{name}:$", out, re.MULTILINE), f"no argument group {name!r}"
    for name, (sname, f) in field_index(Config()).items():
        section = type(getattr(Config(), sname))
        choices = choices_of(section, name)
        flag = "--" + name.replace("_", "-")
        if choices:
            assert f"{flag} {{{','.join(choices)}}}" in flat, flag
        assert flag in out, flag
    assert "--clay-branch {colour,shaded}" in flat and "STR" not in out
    assert "--learn-clay, --no-learn-clay" in flat
    # The defaults a plain run uses, each shown once.
    assert "initial number of surfels (default: 10000)" in flat
    assert flat.count("(default: 10000)") == 1 and ", the default preset" not in flat
    assert "--no-progress" not in out   # the old spelling of --quiet still works, unlisted


def test_a_config_error_is_one_line_naming_the_field_and_the_fix(tmp_path, capsys):
    from mi_claygs.optimize import main

    with pytest.raises(SystemExit) as e:
        main(["--iters", "100", "--clay-iters", "5000", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "usage:" not in err, err
    assert err.startswith("python -m mi_claygs.optimize: error: config: clay_iters=5000")
    assert "--clay-iters" in err
    with pytest.raises(SystemExit):
        main(["--clay-branch", "glass"])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "usage:" not in err
    assert "invalid choice: 'glass'" in err and "(see python -m mi_claygs.optimize --help)" in err


def test_quiet_has_one_spelling_and_the_old_one_still_works():
    from mi_claygs.optimize import build_parser

    p = build_parser()
    assert p.parse_args(["-q"]).quiet and p.parse_args(["--quiet"]).quiet
    assert p.parse_args(["--no-progress"]).quiet
    assert not p.parse_args([]).quiet
    from mi_claygs.synth.__main__ import build_parser as synth_parser

    assert synth_parser().parse_args(["--out", "x", "-q"]).quiet


def test_each_console_script_is_its_commands_main():
    """pyproject's scripts name every command's main: the same parser, so the same flags."""
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert {f"mi-claygs-{c}" for c in COMMANDS} == set(scripts)
    for command, module in COMMANDS.items():
        mod, func = scripts[f"mi-claygs-{command}"].split(":")
        assert mod == module and func == "main"
        assert callable(getattr(importlib.import_module(mod), func))


def test_a_console_script_names_itself(monkeypatch, capsys):
    from mi_claygs.cli import prog
    from mi_claygs.render.__main__ import build_parser

    monkeypatch.setattr("sys.argv", ["/usr/bin/mi-claygs-render", "--help"])
    assert prog("render") == "mi-claygs-render"
    assert build_parser().format_usage().startswith("usage: mi-claygs-render ")
    monkeypatch.setattr("sys.argv", ["-m"])
    assert prog("synth") == "python -m mi_claygs.synth"


def test_render_takes_an_example_scenes_name_a_resolution_and_a_sensor(tmp_path, capsys, variant):
    from mi_claygs.imageio import read_image
    from mi_claygs.render.__main__ import main

    out = tmp_path / "r"
    assert main(["glossy_torus", "-D", "res=16", "--sensor", "top", "-o", str(out), "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert read_image(out / "rgb.png").shape[:2] == (16, 16)
    for name in ("specular", "diffuse", "visibility", "normal", "alpha", "overview"):
        assert (out / f"{name}.png").is_file(), name
    assert main(["clay_sphere", "-D", "res=16", "-o", str(tmp_path / "s")]) == 0
    assert "clay_sphere.xml: loaded in" in capsys.readouterr().out
    top = read_image(out / "alpha.png")
    assert main(["glossy_torus", "-D", "res=16", "-o", str(out), "--force", "-q"]) == 0
    assert not np.allclose(read_image(out / "alpha.png"), top)   # the first sensor sees it otherwise


def test_render_errors_are_one_line_with_the_fix(tmp_path, capsys, variant):
    from mi_claygs.render.__main__ import main

    assert main(["nope", "-o", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "no example scene has that name (examples: clay_sphere, clay_torus, glossy_torus" in err
    assert main(["metal_sphere", "-D", "res=16", "--sensor", "side", "-o", str(tmp_path / "b")]) == 2
    assert "--sensor 'side': metal_sphere.xml has the sensors 'front'" in capsys.readouterr().err
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><shape type="surfels"><integer name="count" value="$n"/>'
                   '</shape></scene>')
    assert main([str(bad), "-o", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"python -m mi_claygs.render: error: {bad}: "), err
