"""SurfelSet: construction, validation and PLY I/O (no Mitsuba needed)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mi_claygs.surfels import SH_C0, SurfelFileError, SurfelSet, quat_from_normals, quat_to_matrix


def sample_set(n: int = 50, sh_degree: int = 3, ind_degree: int = 2, seed: int = 0) -> SurfelSet:
    rng = np.random.default_rng(seed)
    s = SurfelSet.create(rng.normal(size=(n, 3)), scales=rng.uniform(0.01, 0.2, (n, 2)),
                         opacities=rng.uniform(0.05, 0.95, n), colors=rng.uniform(0, 1, (n, 3)),
                         albedo=rng.uniform(0, 1, (n, 3)), metallic=rng.uniform(0, 1, n),
                         roughness=rng.uniform(0, 1, n), clay=rng.uniform(0, 1, (n, 3)),
                         sh_degree=sh_degree, ind_degree=ind_degree, seed=seed)
    s.sh[:, 1:] = rng.normal(size=s.sh[:, 1:].shape)
    s.ind_sh[:] = rng.normal(size=s.ind_sh.shape)
    return s


def test_ply_round_trip_is_exact(tmp_path):
    s = sample_set()
    path = s.save_ply(tmp_path / "model.ply")
    t = SurfelSet.load_ply(path)
    for name, arr in s.as_dict().items():
        np.testing.assert_array_equal(arr, getattr(t, name), err_msg=name)
    assert (t.sh_degree, t.ind_degree) == (3, 2)
    assert not list(tmp_path.glob("*.tmp"))


def _write_raw_2dgs_ply(path, cols: dict[str, np.ndarray]) -> None:
    """An independent binary PLY writer (raw NumPy), as the 2DGS trainer lays files out."""
    names = list(cols)
    n = len(next(iter(cols.values())))
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {k}\n" for k in names) + "end_header\n"
    data = np.stack([cols[k].astype("<f4") for k in names], axis=1)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())


def test_reads_a_2dgs_layout_ply_written_independently(tmp_path):
    rng = np.random.default_rng(3)
    n, k = 7, 4  # SH degree 1
    xyz = rng.normal(size=(n, 3))
    f_dc = rng.normal(size=(n, 3))
    f_rest = rng.normal(size=(n, 3, k - 1))          # [N, channel, coeff] as 2DGS transposes
    opacity, scales, rot = rng.normal(size=n), rng.normal(size=(n, 2)), rng.normal(size=(n, 4))
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
            "nx": np.zeros(n), "ny": np.zeros(n), "nz": np.zeros(n)}
    cols.update({f"f_dc_{i}": f_dc[:, i] for i in range(3)})
    flat = f_rest.reshape(n, -1)
    cols.update({f"f_rest_{i}": flat[:, i] for i in range(flat.shape[1])})
    cols["opacity"] = opacity
    cols.update({f"scale_{i}": scales[:, i] for i in range(2)})
    cols.update({f"rot_{i}": rot[:, i] for i in range(4)})
    _write_raw_2dgs_ply(tmp_path / "point_cloud.ply", cols)

    s = SurfelSet.load_ply(tmp_path / "point_cloud.ply")
    f32 = lambda a: a.astype(np.float32)  # noqa: E731
    np.testing.assert_array_equal(s.centers, f32(xyz))
    np.testing.assert_array_equal(s.sh[:, 0, :], f32(f_dc))
    np.testing.assert_array_equal(s.sh[:, 1:, :], f32(f_rest.transpose(0, 2, 1)))
    np.testing.assert_array_equal(s.opacity_logits, f32(opacity))
    np.testing.assert_array_equal(s.log_scales, f32(scales))
    np.testing.assert_array_equal(s.quaternions, f32(rot))
    assert s.sh_degree == 1 and s.ind_degree == 0
    np.testing.assert_array_equal(s.roughness, 0.5)   # defaults for the missing extras
    np.testing.assert_array_equal(s.clay, np.float32(0.8))


def test_written_file_has_the_2dgs_columns_first(tmp_path):
    from plyfile import PlyData

    sample_set(5, sh_degree=1, ind_degree=0).save_ply(tmp_path / "m.ply", flat_scale=True)
    names = list(PlyData.read(str(tmp_path / "m.ply"))["vertex"].data.dtype.names)
    assert names[:6] == ["x", "y", "z", "nx", "ny", "nz"]
    assert names[6:9] == ["f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[9:18] == [f"f_rest_{i}" for i in range(9)]
    assert names[18:25] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2"]
    assert "albedo_0" in names and "clay_2" in names and "ind_2" in names


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(SurfelFileError, match="does not exist"):
        SurfelSet.load_ply(tmp_path / "nope.ply")
    (tmp_path / "junk.ply").write_bytes(b"not a ply at all")
    with pytest.raises(SurfelFileError, match="not a readable PLY"):
        SurfelSet.load_ply(tmp_path / "junk.ply")
    trimesh.creation.box().export(tmp_path / "mesh.ply")
    with pytest.raises(SurfelFileError, match=r"lacks the 2DGS attributes \['f_dc_0'"):
        SurfelSet.load_ply(tmp_path / "mesh.ply")


def test_nan_and_out_of_range_values_in_a_file_are_named(tmp_path):
    s = sample_set(6, sh_degree=0, ind_degree=0)
    s.log_scales[3, 1] = np.nan
    from mi_claygs.surfels import ply_columns
    cols = ply_columns(s)
    _write_raw_2dgs_ply(tmp_path / "nan.ply", cols)
    with pytest.raises(SurfelFileError, match=r"nan.ply.*log_scales has 1 NaN/inf values \(first at surfel 3\)"):
        SurfelSet.load_ply(tmp_path / "nan.ply")
    cols = ply_columns(sample_set(6, sh_degree=0, ind_degree=0))
    cols["roughness"] = cols["roughness"].copy()
    cols["roughness"][2] = 1.7
    _write_raw_2dgs_ply(tmp_path / "rough.ply", cols)
    with pytest.raises(SurfelFileError, match=r"roughness must lie in \[0, 1\], got 1.7 at surfel 2"):
        SurfelSet.load_ply(tmp_path / "rough.ply")


def test_bad_construction_arguments():
    with pytest.raises(ValueError, match=r"scales must be finite and > 0, got \[-1.0, -1.0\] at surfel 1"):
        SurfelSet.create(np.zeros((3, 3)), scales=np.array([0.1, -1.0, 0.2]))
    with pytest.raises(ValueError, match="scales must be finite"):
        SurfelSet.create(np.zeros((2, 3)), scales=np.array([[0.1, np.nan], [0.1, 0.1]]))
    with pytest.raises(ValueError, match=r"centers must be \[N, 3\]"):
        SurfelSet.create(np.zeros((4, 2)), scales=0.1)
    with pytest.raises(ValueError, match="opacities"):
        SurfelSet.create(np.zeros((2, 3)), scales=0.1, opacities=1.0)
    with pytest.raises(ValueError, match="quaternion of surfel 0 is zero"):
        SurfelSet.create(np.zeros((1, 3)), scales=0.1, quaternions=np.zeros((1, 4)))


def test_quaternions_from_normals_and_sh_dc_convention():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(100, 3))
    n[0] = [0, 0, -1]   # the antipodal special case
    q = quat_from_normals(n, rng)
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R[:, :, 2], n / np.linalg.norm(n, axis=1, keepdims=True), atol=1e-6)
    np.testing.assert_allclose(np.einsum("nij,nik->njk", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    s = SurfelSet.create(np.zeros((1, 3)), scales=0.1, colors=np.array([[0.2, 0.5, 0.9]]))
    np.testing.assert_allclose(0.5 + SH_C0 * s.sh[0, 0], [0.2, 0.5, 0.9], atol=1e-6)


def test_initialisers():
    s = SurfelSet.in_sphere(500, radius=2.0, center=(1, 0, 0), seed=1)
    assert len(s) == 500 and (np.linalg.norm(s.centers - [1, 0, 0], axis=1) <= 2.0 + 1e-6).all()
    mesh = trimesh.creation.icosphere(subdivisions=3)
    m = SurfelSet.on_mesh(mesh, 400, seed=2)
    r = np.linalg.norm(m.centers, axis=1)
    assert np.abs(r - 1).max() < 0.02
    cosang = np.abs((m.normals * (m.centers / r[:, None])).sum(1))
    assert cosang.min() > 0.99      # tangent to the surface
    p = SurfelSet.from_points(m.centers, normals=m.normals, colors=np.full((400, 3), 255, np.uint8))
    assert np.allclose(0.5 + SH_C0 * p.sh[:, 0], 1.0, atol=1e-5)
    assert 0.01 < np.median(p.scales) < 0.2
    with pytest.raises(FileNotFoundError, match="nope.obj"):
        SurfelSet.on_mesh("nope.obj", 10)
