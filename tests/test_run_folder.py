"""A run's folder never mixes two runs: --out checked before any work, --force clears the earlier
results first, an interrupted output phase is named and --resume completes it, and evaluate
refuses a folder whose outputs are half-written. Unexpected errors are one line (--debug: the
traceback)."""

from __future__ import annotations

from dataclasses import replace

import pytest


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory, variant):
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    out = tmp_path_factory.mktemp("rf") / "s"
    render_dataset(replace(default_scene_config(), views=8, test_views=1, width=24, height=24, spp=4,
                           clay_spp=4, max_depth=2), out, progress=False)
    return out


def tiny(root, out, *extra):
    return [str(root), "--out", str(out), "--preset", "fast", "--res", "1", "--iters", "3",
            "--clay-iters", "2", "--surfels", "400", "--env-height", "8", "--max-hits", "16",
            "--densify-from", "100", "--densify-until", "100", "--mesh-resolution", "32", "-q", *extra]


def test_out_naming_a_file_fails_before_any_work(tmp_path, capsys):
    from mi_claygs.optimize import main

    (tmp_path / "taken").write_text("not a folder")
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "taken"), "-q"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a file; give a folder" in err


def test_an_unexpected_error_is_one_line_and_debug_shows_it(dataset_root, tmp_path, capsys, monkeypatch):
    import mi_claygs.train.trainer as trainer
    from mi_claygs.optimize import main

    def boom(*args, **kwargs):
        raise RuntimeError("something inside broke\nwith a second line")

    monkeypatch.setattr(trainer.Trainer, "__init__", boom)
    with pytest.raises(SystemExit) as e:
        main(tiny(dataset_root, tmp_path / "o"))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "something inside broke" in err and "--debug shows where" in err
    with pytest.raises(RuntimeError, match="something inside broke"):
        main(tiny(dataset_root, tmp_path / "o2", "--debug"))


def test_force_clears_the_earlier_run_and_resume_completes_an_interrupted_output_phase(
        dataset_root, tmp_path, capsys, monkeypatch):
    import mi_claygs.train.outputs as outputs
    from mi_claygs.evaluate import EvaluationError, evaluate
    from mi_claygs.optimize import main
    from mi_claygs.train import run_folder

    out = tmp_path / "run"
    assert main(tiny(dataset_root, out)) == 0
    assert run_folder.read(out)["outputs"] == "complete"
    first = run_folder.read(out)["run"]
    evaluate(out, dataset_root, write=False)   # a finished run evaluates

    # A forced run interrupted in its output phase, after the mesh: nothing of the first run
    # stays beside it, the message names what is missing, and evaluate refuses the folder.
    real = outputs.write_renders

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs, "write_renders", interrupted)
    capsys.readouterr()
    assert main(tiny(dataset_root, out, "--force")) == 130
    err = capsys.readouterr().err
    assert "interrupted while writing the outputs; missing: renders, metrics.json" in err
    assert "--resume" in err
    assert not (out / "renders").exists() and not (out / "metrics.json").exists()
    manifest = run_folder.read(out)
    assert manifest["outputs"] == "pending" and manifest["run"] != first
    with pytest.raises(EvaluationError, match="outputs are incomplete.*missing: renders"):
        evaluate(out, dataset_root, write=False)

    monkeypatch.setattr(outputs, "write_renders", real)
    assert main(tiny(dataset_root, out, "--resume")) == 0
    manifest = run_folder.read(out)
    assert manifest["outputs"] == "complete" and "renders" in manifest["files"]
    evaluate(out, dataset_root, write=False)


def test_check_complete_refuses_files_older_than_their_run(tmp_path):
    import json
    import os
    import time

    from mi_claygs.train import run_folder

    (tmp_path / "mesh.ply").write_text("old")
    os.utime(tmp_path / "mesh.ply", (time.time() - 100, time.time() - 100))
    (tmp_path / run_folder.MANIFEST).write_text(json.dumps(
        {"run": "x", "started": time.time(), "outputs": "complete", "files": ["mesh.ply"]}))
    with pytest.raises(run_folder.RunFolderError, match="mesh.ply predate the run"):
        run_folder.check_complete(tmp_path)


def test_a_killed_run_resumes_to_the_end(dataset_root, tmp_path):
    """Ctrl-C (SIGINT) in a real process: the checkpoint is written, the exit status is 130 with
    the message how to go on, and --resume then runs to the end and writes every output."""
    import signal
    import subprocess
    import sys
    import time

    from mi_claygs.train import run_folder

    out = tmp_path / "killed"
    args = tiny(dataset_root, out, "--checkpoint-every", "2")
    args[args.index("--iters") + 1] = "300"   # long enough not to end before the signal, under load
    cmd = [sys.executable, "-m", "mi_claygs.optimize", *args]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 240
        while not (out / "checkpoint.npz").is_file() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "checkpoint written to" in err and "--resume" in err and "Traceback" not in err
    assert run_folder.read(out)["outputs"] == "pending"
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert run_folder.read(out)["outputs"] == "complete" and not run_folder.missing(out)
