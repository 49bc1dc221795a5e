"""``mi-claygs-synth --mesh-up``: a source mesh's up axis is turned to +Z before anything else,
in the one place both renderers take their mesh from (CGAL's armadillo is Y-up: it lies on its
side under the Z-up default and stands with ``--mesh-up +y``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mi_claygs.synth import SceneConfig
from mi_claygs.synth.meshes import UP_ROTATIONS, MeshError, load_mesh, up_rotation


def _synth(args) -> int:
    from mi_claygs.synth.__main__ import main

    return main(args + ["-q"])


@pytest.fixture(scope="module")
def tall_y(tmp_path_factory):
    """A box three times taller along +Y than wide, with a bump at its +Y end (so up and down
    differ): a Y-up file."""
    import trimesh

    box = trimesh.creation.box(extents=(0.5, 1.5, 0.5))
    bump = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    bump.apply_translation((0.0, 0.85, 0.0))
    path = tmp_path_factory.mktemp("mesh") / "tall_y.ply"
    trimesh.util.concatenate([box, bump]).export(path)
    return path


def test_each_axis_turns_to_plus_z_by_a_proper_rotation():
    axes = {"x": 0, "y": 1, "z": 2}
    for up, rot in UP_ROTATIONS.items():
        axis = np.zeros(3)
        axis[axes[up[1]]] = 1.0 if up[0] == "+" else -1.0
        assert np.allclose(rot @ axis, [0, 0, 1]), up
        assert np.allclose(rot @ rot.T, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0), up
    with pytest.raises(MeshError, match=r"--mesh-up 'y\+'.*\+z, -z, \+y"):
        up_rotation("y+")


def test_a_y_up_file_stands_along_z_and_maps_back_to_its_source(tall_y):
    flat, info0 = load_mesh(str(tall_y))
    up, info = load_mesh(str(tall_y), up="+y")
    assert np.argmax(np.ptp(flat.vertices, 0)) == 1 and np.argmax(np.ptp(up.vertices, 0)) == 2
    assert np.allclose(up.vertices[:, 2], flat.vertices[:, 1])
    apex = up.vertices[np.argmax(up.vertices[:, 2])]
    assert np.abs(apex[:2]).max() < 0.05   # the bump is on top, not a corner: +Y became +Z
    assert up.volume > 0 and info["up"] == "+y"   # no mirror: the faces still wind outward
    for mesh, rec in ((flat, info0), (up, info)):   # world_from_source: back to the file's points
        m = np.asarray(rec["world_from_source"])
        src = mesh.vertices @ m[:3, :3].T + m[:3, 3]
        assert np.allclose(src, flat.vertices @ np.asarray(info0["world_from_source"])[:3, :3].T
                           + np.asarray(info0["world_from_source"])[:3, 3])
    down, _ = load_mesh(str(tall_y), up="-y")
    assert np.allclose(down.vertices[:, 2], -flat.vertices[:, 1])


def test_cgal_armadillo_is_y_up_and_stands_with_plus_y():
    try:
        lying, _ = load_mesh("armadillo")
    except MeshError:
        pytest.skip("CGAL's meshes (Debian libcgal-demo) are not installed")
    standing, _ = load_mesh("armadillo", up="+y")
    assert np.argmax(np.ptp(lying.vertices, 0)) == 1     # tallest along Y: lying under Z-up
    assert np.argmax(np.ptp(standing.vertices, 0)) == 2  # tallest along Z
    # Its head and ears are at the file's +Y (checked by eye on a projection): on top now.
    assert np.allclose(standing.vertices[:, 2], lying.vertices[:, 1])


def test_the_scene_record_keeps_old_datasets_and_the_cli_checks_the_axis(tmp_path, capsys):
    assert "mesh_up" not in SceneConfig().to_json()   # records from before the option still match
    c = SceneConfig(mesh="knot", mesh_up="+y")
    assert SceneConfig.from_json(json.loads(json.dumps(c.to_json()))) == c
    with pytest.raises(ValueError, match="--mesh-up 'up'"):
        SceneConfig(mesh_up="up")
    with pytest.raises(SystemExit) as e:
        _synth(["--out", str(tmp_path / "x"), "--mesh-up", "y"])
    assert e.value.code == 2 and "invalid choice: 'y'" in capsys.readouterr().err
    from mi_claygs.synth.__main__ import build_parser

    assert build_parser().parse_args(["--out", "x", "--mesh-up=-y"]).mesh_up == "-y"


def test_mitsuba_and_blender_datasets_get_the_same_turned_mesh(tall_y, tmp_path):
    from test_blender_physics import blender_or_skip

    common = ["--mesh", str(tall_y), "--mesh-up", "+y", "--material", "chrome",
              "--views", "2", "--test-views", "1", "--res", "32", "--spp", "4", "--clay-spp", "4",
              "--max-depth", "2"]
    mitsuba = tmp_path / "mitsuba"
    assert _synth(common + ["--out", str(mitsuba)]) == 0
    blender_or_skip()
    cycles = tmp_path / "cycles"
    assert _synth(common + ["--out", str(cycles), "--renderer", "blender"]) == 0
    import trimesh

    from mi_claygs.data import load_dataset

    a = trimesh.load(mitsuba / "mesh_gt.ply", process=False)
    b = trimesh.load(cycles / "mesh_gt.ply", process=False)
    assert np.allclose(a.vertices, b.vertices) and np.argmax(np.ptp(a.vertices, 0)) == 2
    for rec in (json.loads((d / "scene.json").read_text()) for d in (mitsuba, cycles)):
        assert rec["config"]["mesh_up"] == "+y" and rec["mesh"]["up"] == "+y"
    da, db = load_dataset(mitsuba), load_dataset(cycles)
    for va, vb in zip(da.views(), db.views()):
        ma, mb = va.mask() > 0.5, vb.mask() > 0.5
        assert ma.sum() > 50 and (ma & mb).sum() / (ma | mb).sum() > 0.9, va.key


def test_subdivision_is_recorded_checked_and_maps_back_to_the_subdivided_source(tmp_path, capsys):
    """--subdivide: Loop steps after the turn and the normalisation; the scene record names them
    only where they change the mesh; the map back to the source's frame holds for the
    subdivided surface (Loop subdivision commutes with a similarity); bad counts are refused."""
    import trimesh

    from mi_claygs.synth.meshes import load_mesh

    assert "mesh_subdivide" not in SceneConfig().to_json()
    c = SceneConfig(mesh="knot", mesh_subdivide=2)
    assert c.to_json()["mesh_subdivide"] == 2
    assert SceneConfig.from_json(json.loads(json.dumps(c.to_json()))) == c
    src = tmp_path / "ico.ply"
    trimesh.creation.icosphere(subdivisions=1, radius=3.0).apply_translation([1, 2, 3]).export(src)
    mesh, info = load_mesh(str(src), subdivide=2)
    assert len(mesh.faces) == 80 * 16 and info["subdivide"] == 2
    back = np.asarray(info["world_from_source"])
    source_sub = trimesh.load(src, force="mesh").subdivide_loop(iterations=2)
    mapped = mesh.vertices @ back[:3, :3].T + back[:3, 3]
    assert np.allclose(mapped, source_sub.vertices, atol=1e-6)
    assert "subdivide" not in load_mesh(str(src))[1]
    for bad in (4, -1, True, 1.5):
        with pytest.raises(ValueError, match="--subdivide"):
            SceneConfig(mesh_subdivide=bad)
    assert _synth(["--out", str(tmp_path / "x"), "--subdivide", "7"]) == 2
    assert "--subdivide 7: give 0 to 3" in capsys.readouterr().err and not (tmp_path / "x").exists()
