"""The README is a guide that stays true: short, its links resolve, its Python runs, its commands
exist, and the measurements live in docs/ (each results table with the command behind it)."""

from __future__ import annotations

import inspect
import os
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = [ROOT / "README.md", ROOT / "bench" / "README.md", ROOT / "bench" / "optimiser.md",
        *sorted((ROOT / "docs").rglob("*.md"))]


def test_the_readme_is_a_guide_of_about_three_hundred_lines():
    lines = README.splitlines()
    assert 180 <= len(lines) <= 310, len(lines)
    for section in ("## Install", "## Reconstruct the default scene", "## Your own photos",
                    "## What a run writes", "## The plugins", "## Python", "## Notebooks",
                    "## Check against Blender", "## Export a relightable asset",
                    "## Image-to-clay translation", "## Troubleshooting",
                    "## Results", "## Citation", "## Licence"):
        assert section in README, section
    # Dated measurement prose belongs in docs/: no run stems, no "since <date>" in the guide.
    assert not re.search(r"\b(since|stop of) \d+ December", README)
    assert "docs/results.md" in README


@pytest.mark.parametrize("doc", DOCS, ids=[str(p.relative_to(ROOT)) for p in DOCS])
def test_every_relative_link_and_picture_resolves(doc):
    text = doc.read_text()
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target:
            continue
        assert (doc.parent / target).exists(), f"{doc.relative_to(ROOT)}: {target} does not exist"


def test_every_command_the_readme_names_is_a_console_script():
    scripts = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"])
    named = set(re.findall(r"\b(mi-claygs-[a-z]+)\b", README))
    assert named and named <= scripts, named - scripts


def test_every_results_table_has_the_command_that_reproduces_it():
    """docs/results.md: each section with a table also has a command block (or names the test
    or command it comes from)."""
    text = (ROOT / "docs" / "results.md").read_text()
    for section in text.split("\n## ")[1:]:
        title = section.splitlines()[0]
        if "|---" in section:
            assert "```bash" in section or "mi-claygs-optimize" in section, title


#: ``MI_CLAYGS_README_FULL=1`` runs every Python block of the README exactly as written: the
#: training block then builds the bundled scene into ``data/default`` (as ``mi-claygs-optimize``
#: does first) and trains the ``fast`` preset's 300 iterations, about ten minutes on 2 cores.
#: Otherwise each block runs with the substitutions of :data:`SMALLER` that occur in it, and
#: ``data/default`` holds a tiny rendering of the same scene (:func:`_tiny_default_scene`).
FULL = os.environ.get("MI_CLAYGS_README_FULL") == "1"
#: Text -> its test-size stand-in; ``tiny`` (:func:`_tiny`) is in the blocks' scope.
SMALLER = {'preset("fast")': 'tiny(preset("fast"))'}


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README, re.S)


def _tiny(config):
    """The configuration at test size: a few iterations of a few surfels, a coarse mesh."""
    from dataclasses import replace

    config.model.surfels = 400
    config.schedule.iters, config.schedule.clay_iters = 12, 6
    config.densify = replace(config.densify, densify_from=4, densify_until=8, densify_every=4,
                             max_surfels=800)
    config.run.checkpoint_every = 0
    config.run.mesh_resolution = 40
    return config


def _tiny_default_scene(folder: Path) -> None:
    """The bundled default scene (gold, dimpled) at 32 x 32 pixels, 8 + 1 views."""
    from dataclasses import replace

    import mi_claygs
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    mi_claygs.set_variant("llvm_ad_rgb")
    render_dataset(replace(default_scene_config(), views=8, test_views=1, width=32, height=32,
                           spp=4, clay_spp=8, max_depth=2), folder, progress=False)


def test_the_readme_has_python_blocks_and_every_substitution_applies():
    blocks = _python_blocks()
    assert len(blocks) >= 2
    assert "mi_claygs.set_variant" in blocks[0]
    for text in SMALLER:   # a stand-in that matches no block would silently run the full size
        assert any(text in b for b in blocks), f"SMALLER: {text!r} is in no Python block of the README"


@pytest.mark.parametrize("index", range(len(_python_blocks())), ids=lambda i: f"block{i}")
def test_every_python_block_of_the_readme_runs(index, tmp_path, monkeypatch):
    """Each block runs on its own in an empty folder, as a user would paste it (a block that
    names ``data/default`` finds the default scene there, as after ``mi-claygs-optimize``)."""
    code = _python_blocks()[index]
    monkeypatch.chdir(tmp_path)
    if "data/default" in code:
        if FULL:
            import mi_claygs
            from mi_claygs.synth import build_default_dataset

            mi_claygs.set_variant("llvm_ad_rgb")
            build_default_dataset(Path("data/default"), progress=False)
        else:
            _tiny_default_scene(Path("data/default"))
    if not FULL:
        for text, small in SMALLER.items():
            code = code.replace(text, small)
    scope: dict = {"tiny": _tiny}
    exec(compile(code, f"README.md, Python block {index}", "exec"), scope)

    # What the blocks say they produce.
    if "reference = mi.render(scene)" in code:
        assert scope["image"].shape[:2] == (64, 64)
        assert scope["opt"]["surfels.roughness"].shape == scope["params"]["surfels.roughness"].shape
    if "write_outputs(trainer, " in code:
        out = tmp_path / "out" / "nb"
        assert {"metrics.json", "mesh.ply", "surfels.ply", "summary.png"} <= {p.name for p in out.iterdir()}
        assert len(scope["history"]) == scope["config"].schedule.iters
        from mi_claygs.train import run_folder

        run_folder.check_complete(out)   # mi-claygs-evaluate and the export accept the folder


def test_the_readme_lists_every_plugin_parameter():
    """Each property in the plugins' pluginparameters tables is named in the README's."""
    import mi_claygs.render.base as base
    import mi_claygs.render.clay as clay
    import mi_claygs.render.reflective_doc as reflective
    import mi_claygs.shape as shape

    plugins = README[README.index("## The plugins"):README.index("## Python")]
    for module, doc in ((shape, shape._DOC), (reflective, reflective.REFLECTIVE_DOC), (clay, clay._DOC)):
        names = re.findall(r"^ \* - (\w+)$", doc, re.MULTILINE)
        assert names, module.__name__
        missing = [n for n in names if f"`{n}`" not in plugins]
        assert not missing, f"{module.__name__}: {missing}"
    for name in ("max_hits", "min_transmittance", "alpha_max"):
        assert f"`{name}`" in plugins and name in inspect.getsource(base)
