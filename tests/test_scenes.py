"""The example scenes: every XML in scenes/ loads and renders at a tiny resolution, names its
objects, and the reflective ones hold the materials their recipe says."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mi_claygs import resources

ROOT = Path(__file__).resolve().parents[1]
XMLS = sorted((ROOT / "scenes").glob("*.xml"))


def test_the_checkout_has_the_scenes_it_promises():
    names = {p.stem for p in XMLS}
    assert {"clay_sphere", "clay_torus", "metal_sphere", "glossy_torus"} <= names
    assert resources.scene_names() == sorted(names)
    assert resources.scene_path("metal_sphere") == resources.scenes_dir() / "metal_sphere.xml"
    assert resources.scene_path("metal_sphere.xml") == resources.scene_path("metal_sphere")
    with pytest.raises(FileNotFoundError, match="no example scene 'nope'; the examples are clay_sphere, "):
        resources.scene_path("nope")


@pytest.mark.parametrize("path", XMLS, ids=[p.stem for p in XMLS])
def test_every_scene_loads_and_renders_at_a_tiny_resolution(path, variant):
    """``-D res=16`` works for every scene (a <default name="res"> each), the render is finite
    and covers something, and every object is named: no ``object_<address>`` keys in
    mi.traverse."""
    import mitsuba as mi

    defaults = {d.get("name") for d in ET.parse(path).getroot().iter("default")}
    assert "res" in defaults, f"{path.name}: add <default name=\"res\" value=\"128\"/>"
    scene = mi.load_file(str(path), res=16)
    keys = list(mi.traverse(scene).keys())
    unnamed = [k for k in keys if k.startswith("object_")]
    assert not unnamed, f"{path.name}: give these objects an id: {unnamed[:4]}"
    for sensor in scene.sensors():
        assert sensor.id() and not sensor.id().startswith("object_"), path.name
        assert tuple(sensor.film().size()) == (16, 16)
    image = np.array(mi.render(scene, spp=1))
    assert image.shape[:2] == (16, 16) and np.isfinite(image).all()
    names = [f.name for f in scene.sensors()[0].film().bitmap(raw=False).struct_()]
    alpha = image[..., names.index("alpha")]
    assert 0.02 < alpha.mean() < 0.98, (path.name, alpha.mean())   # the object, and space around it


@pytest.mark.parametrize("name", sorted(resources.REFLECTIVE_EXAMPLES))
def test_reflective_examples_use_claygs_under_an_environment_with_their_recipes_material(name, variant):
    """The metal and the glossy dielectric: the claygs integrator, an envmap emitter, surfels
    whose material is the recipe's (so the shipped PLY and resources.REFLECTIVE_EXAMPLES agree),
    and a specular highlight that differs between them as metal and plastic do."""
    import mitsuba as mi

    from mi_claygs.surfels import SurfelSet

    root = ET.parse(resources.scene_path(name)).getroot()
    assert root.find("integrator").get("type") == "claygs"
    assert root.find("emitter").get("type") == "envmap"
    ex = resources.REFLECTIVE_EXAMPLES[name]
    s = SurfelSet.load_ply(resources.scenes_dir() / "surfels" / f"{name}.ply")
    assert len(s) == ex.count
    np.testing.assert_allclose(s.metallic, ex.metallic, atol=1e-6)
    np.testing.assert_allclose(s.roughness, ex.roughness, atol=1e-6)
    np.testing.assert_allclose(s.albedo, np.broadcast_to(ex.albedo, s.albedo.shape), atol=1e-6)
    scene = mi.load_file(str(resources.scene_path(name)), res=24, spp=1)
    image = np.array(mi.render(scene))
    names = [f.name for f in scene.sensors()[0].film().bitmap(raw=False).struct_()]
    diffuse = image[..., names.index("diffuse.R"):names.index("diffuse.R") + 3]
    if ex.metallic == 1.0:
        assert diffuse.max() < 1e-4   # a metal has no diffuse term
    else:
        assert diffuse.max() > 0.02


def test_the_shipped_example_assets_are_what_the_recipe_writes(tmp_path, variant):
    """resources.write_example_assets() regenerates scenes/surfels and scenes/envs: the files
    in the checkout are its output (same surfels, same environment)."""
    from mi_claygs.surfels import SurfelSet

    written = resources.write_example_assets(tmp_path)
    import mitsuba as mi

    assert sorted(p.relative_to(tmp_path).as_posix() for p in written) == [
        "envs/studio.hdr", "surfels/glossy_torus.ply", "surfels/metal_sphere.ply"]
    for p in written:
        shipped = resources.scenes_dir() / p.relative_to(tmp_path)
        if p.suffix == ".hdr":
            np.testing.assert_array_equal(np.array(mi.Bitmap(str(p))), np.array(mi.Bitmap(str(shipped))))
        else:
            a, b = SurfelSet.load_ply(p), SurfelSet.load_ply(shipped)
            np.testing.assert_allclose(a.centers, b.centers, atol=1e-6)
            np.testing.assert_allclose(a.quaternions, b.quaternions, atol=1e-6)


def test_the_notebook_finds_its_scene_from_any_folder(tmp_path, monkeypatch, variant):
    """notebooks/01_quickstart.ipynb's scene comes from the package, not from a path relative
    to the checkout: its first code cell runs from an unrelated folder."""
    import json

    pytest.importorskip("matplotlib", reason="the notebook plots: pip install 'mi-claygs[notebooks]'")
    nb = json.loads((ROOT / "notebooks" / "01_quickstart.ipynb").read_text())
    cell = next("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    assert "scenes/" not in cell
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(cell.replace("res=128", "res=16"), "notebook", "exec"), scope)
    assert {"alpha", "depth", "normal"} <= set(scope["aovs"])
