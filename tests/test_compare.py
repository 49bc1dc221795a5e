"""``mi-claygs-compare``: methods over scenes and seeds, from the files runs write (``metrics.json``,
``config.toml``), with the means, spreads, paired changes and floor counts worked out by hand."""

from __future__ import annotations

import json

import pytest

from mi_claygs.compare import CompareError, change, main, mean_spread, parse_method, report
from mi_claygs.train.config import Config
from mi_claygs.train.config_io import to_toml

FLOOR = {"hull_chamfer": 0.0050, "hull_smooth_chamfer": 0.0042,
         "hull_normal_mae_deg": 6.4, "hull_smooth_normal_mae_deg": 7.0, "truth_facets_normal_mae_deg": 5.5}


def write_run(folder, seed: int, **metrics) -> None:
    """A run folder as the optimiser leaves it: its configuration and its metrics."""
    folder.mkdir(parents=True)
    c = Config()
    c.run.seed = seed
    (folder / "config.toml").write_text(to_toml(c))
    (folder / "metrics.json").write_text(json.dumps({**FLOOR, "wall_seconds": 100.0 + 2 * seed, **metrics}))


@pytest.fixture
def runs(tmp_path):
    """Two methods, two seeds each, as batch folders (one per seed), over scenes A and B."""
    values = {("ours", 0): {"A": (0.0040, 7.5, 30.0), "B": (0.0100, 9.0, 20.0)},
              ("ours", 1): {"A": (0.0044, 6.5, 31.0), "B": (0.0080, 9.4, 21.0)},
              ("base", 0): {"A": (0.0050, 8.0, 29.0), "B": (0.0100, 10.0, 20.0)},
              ("base", 1): {"A": (0.0040, 7.0, 30.0), "B": (0.0100, 10.0, 20.0)}}
    for (method, seed), scenes in values.items():
        for scene, (cd, mn, psnr) in scenes.items():
            write_run(tmp_path / f"{method}-s{seed}" / scene, seed,
                      chamfer=cd, mesh_normal_mae_deg=mn, psnr=psnr)
    return tmp_path


def test_the_report_holds_means_spreads_paired_changes_and_floor_counts(runs):
    ours = parse_method(f"ours={runs / 'ours-s0'},{runs / 'ours-s1'}")
    base = parse_method(f"base={runs / 'base-s0'},{runs / 'base-s1'}")
    assert sorted(ours.runs) == [("A", 0), ("A", 1), ("B", 0), ("B", 1)]
    text = report([ours, base], baseline="base", metrics=["chamfer", "mesh_normal_mae_deg", "psnr"])
    lines = text.splitlines()
    # Mean +- half the range: A's Chamfer (0.0040, 0.0044) -> 0.00420 +- 0.00020.
    assert "| A | ours | 0, 1 | 0.00420 ± 0.00020 | 7.00° ± 0.50 | 30.50 dB ± 0.50 | 101 s ± 1 |" in lines
    assert "| A | floor: hull; smoothed |  | 0.00500; 0.00420 | 6.40°; 7.00° |  |  |" in lines
    # What the true geometry itself scores, in the mesh-normal column only.
    assert "| A | true mesh, flat-shaded |  |  | 5.50° |  |  |" in lines
    # Paired by seed: seed 0 0.0040 vs 0.0050 = -20%, seed 1 0.0044 vs 0.0040 = +10%; PSNR higher
    # is better, so a higher PSNR is a negative change.
    row = next(ln for ln in lines if ln.startswith("| A | ours (seeds 0, 1)"))
    assert "-20.0%, +10.0% (mean -5.0%)" in row
    assert "-6.2%, -7.1% (mean -6.7%)" in row   # normals: 7.5/8 - 1, 6.5/7 - 1
    assert "-3.4%, -3.3%" in row   # PSNR: -(30/29 - 1), -(31/30 - 1)
    # The floor: the better hull of each metric: the smoothed one's Chamfer (0.0042), the raw one's
    # normals (6.4).
    assert "| A | ours | 1 of 2 | 0 of 2 |" in lines
    assert "Seeds that beat the floor (each metric: the better of the two hulls):" in lines
    assert "| B | ours | 0 of 2 | 0 of 2 |" in lines
    assert "| B | base | 0 of 2 | 0 of 2 |" in lines


def test_the_numbers_helpers():
    assert mean_spread("chamfer", []) == "—"
    assert mean_spread("chamfer", [0.005]) == "0.00500"
    assert mean_spread("psnr", [30.0, 31.0, 32.0]) == "31.00 dB ± 1.00"
    assert change("chamfer", 0.9, 1.0) == pytest.approx(-0.1)
    assert change("psnr", 33.0, 30.0) == pytest.approx(-0.1)


def test_a_run_folder_counts_as_one_run_and_methods_need_not_share_every_seed(runs, tmp_path):
    one = parse_method(f"one={runs / 'ours-s1' / 'A'}")
    assert list(one.runs) == [("A", 1)]
    base = parse_method(f"base={runs / 'base-s0'}")
    text = report([one, base], baseline="base", metrics=["chamfer"])
    assert "(seeds" not in text   # no seed in common: no paired change


def test_bad_arguments_are_one_line_errors_naming_the_fix(runs, tmp_path, capsys):
    cases = [
        (["ours"], "expected NAME=ROOT"),
        ([f"ours={tmp_path / 'missing'}"], "is not a folder"),
        ([f"ours={tmp_path}"], "holds no run"),
        ([f"ours={runs / 'ours-s0'},{runs / 'ours-s0'}"], "is given twice"),
        ([f"ours={runs / 'ours-s0'}", "--baseline", "rgs"], "--baseline 'rgs' is not one of the methods"),
        ([f"ours={runs / 'ours-s0'}", "--metrics", "chamfer,colour"], "--metrics: colour is a number in no"),
        ([f"a={runs / 'ours-s0'}", f"a={runs / 'base-s0'}"], "method names repeat"),
    ]
    (tmp_path / "empty").mkdir()
    cases[2] = ([f"ours={tmp_path / 'empty'}"], "holds no run")
    for argv, message in cases:
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (argv, err)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metrics.json").write_text("{not json")
    with pytest.raises(CompareError, match="cannot be read"):
        parse_method(f"x={broken}")


def test_the_command_writes_the_report_it_prints(runs, tmp_path, capsys):
    out = tmp_path / "tables" / "compare.md"
    assert main([f"ours={runs / 'ours-s0'},{runs / 'ours-s1'}", f"base={runs / 'base-s0'}",
                 "--baseline", "base", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert out.read_text() == printed and "| B | base | 0 | 0.01000 |" in printed
    assert main([f"ours={runs / 'ours-s0'}", "-q", "--out", str(out)]) == 0
    assert capsys.readouterr().out == "" and "| A | ours | 0 |" in out.read_text()
    assert [p.name for p in out.parent.iterdir()] == ["compare.md"]   # no temporary left
