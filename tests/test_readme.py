"""The README is a guide that stays true: short, its links resolve, its Python runs, its commands
exist, and the measurements live in docs/ (each results table with the command behind it)."""

from __future__ import annotations

import inspect
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = [ROOT / "README.md", ROOT / "bench" / "README.md", ROOT / "bench" / "optimiser.md",
        *sorted((ROOT / "docs").rglob("*.md"))]


def test_the_readme_is_a_guide_of_about_two_hundred_lines():
    lines = README.splitlines()
    assert 180 <= len(lines) <= 250, len(lines)
    for section in ("## Install", "## Reconstruct the default scene", "## Your own photos",
                    "## What a run writes", "## The plugins", "## Python", "## Troubleshooting",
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


def test_the_readmes_rendering_snippet_runs(variant):
    code = re.findall(r"```python\n(.*?)```", README, re.S)[0]
    assert "mi_claygs.set_variant" in code
    scope: dict = {}
    exec(compile(code.replace("res=64", "res=16"), "README.md", "exec"), scope)
    assert scope["image"].shape[:2] == (16, 16)


def test_the_readmes_training_snippet_names_the_public_api():
    """The training snippet (too long to run here) uses names mi_claygs.train exports, with
    the arguments they take."""
    import mi_claygs.train as train

    code = re.findall(r"```python\n(.*?)```", README, re.S)[1]
    assert "from mi_claygs.train import Trainer, load_data, preset, write_outputs" in code
    for name in ("Trainer", "load_data", "preset", "write_outputs", "load_toml"):
        assert name in train.__all__, name
    params = inspect.signature(train.write_outputs).parameters
    assert {"wall_seconds", "progress"} <= set(params)
    config = train.preset("fast")
    config.data.dataset = "data/default"   # the field the snippet sets exists


def test_the_readme_lists_every_plugin_parameter():
    """Each property in the plugins' pluginparameters tables is named in the README's."""
    import mi_claygs.render.base as base
    import mi_claygs.render.clay as clay
    import mi_claygs.render.reflective as reflective
    import mi_claygs.shape as shape

    plugins = README[README.index("## The plugins"):README.index("## Python")]
    for module in (shape, reflective, clay):
        names = re.findall(r"^ \* - (\w+)$", module._DOC, re.MULTILINE)
        assert names, module.__name__
        missing = [n for n in names if f"`{n}`" not in plugins]
        assert not missing, f"{module.__name__}: {missing}"
    for name in ("max_hits", "min_transmittance", "alpha_max"):
        assert f"`{name}`" in plugins and name in inspect.getsource(base)
