"""Dataset loaders on tiny fixtures written here, in each format, by hand.

Every fixture is a few cameras looking at known 3D points; the images have a
bright dot at each point's pixel. The check is a camera round trip: the loaded
camera projects each point to the pixel the fixture computed independently, and
the loaded image is bright there (so images, orientation and cameras agree).
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from mi_claygs import imageio
from mi_claygs.data import DatasetError, load_dataset, detect_format
from mi_claygs.data.colmap import ColmapCamera, ColmapImage, ColmapModel, write_model

W, H = 40, 30  # non-square on purpose
RNG = np.random.default_rng(7)
POINTS = RNG.uniform(-0.6, 0.6, size=(12, 3))


def look_at_cv(origin, target, up=(0, 0, 1)):
    """OpenCV world-to-camera [R|t] written out from first principles."""
    o = np.asarray(origin, float)
    z = np.asarray(target, float) - o
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world
    return R, -R @ o


def origins(n=3):
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n + 0.3
        out.append([3.5 * np.cos(a), 3.5 * np.sin(a), 1.0 + 0.3 * k])
    return out


def pixels_cv(R, t, fx, fy, cx, cy):
    pc = POINTS @ R.T + t
    return np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], 1)


def dot_image(uv, channels=3, alpha=False):
    img = np.zeros((H, W, 4 if alpha else channels), np.float32)
    for u, v in uv:
        img[int(np.floor(v)), int(np.floor(u)), :3] = 1.0
    if alpha:
        img[..., 3] = 1.0
    return img


def check_dataset(ds, expected_uv, world_points=POINTS, tol=1e-6):
    assert len(ds.train) + len(ds.test) == len(expected_uv)
    views = sorted(ds.views(), key=lambda v: v.name)
    for view, uv in zip(views, expected_uv):
        got, z = view.camera.project(world_points)
        assert np.all(z > 0)
        np.testing.assert_allclose(got, uv, atol=tol)
        img = view.rgb(linear=False)
        assert img.shape == (H, W, 3)
        bright = img[np.floor(got[:, 1]).astype(int), np.floor(got[:, 0]).astype(int), 0]
        assert np.all(bright > 0.9), view.key


# ---------------------------------------------------------------- NeRF-synthetic

def write_nerf(root, fov_x=0.9):
    f = 0.5 * W / np.tan(0.5 * fov_x)
    expected = {}
    for split, ids in (("train", [0, 1]), ("test", [2])):
        frames = []
        for i in ids:
            R, t = look_at_cv(origins()[i], [0, 0, 0])
            c2w_gl = np.eye(4)
            c2w_gl[:3, 0] = R[0]           # right
            c2w_gl[:3, 1] = -R[1]          # up = -down
            c2w_gl[:3, 2] = -R[2]          # back = -forward
            c2w_gl[:3, 3] = origins()[i]
            uv = pixels_cv(R, t, f, f, W / 2, H / 2)
            expected[f"r_{i}"] = uv
            imageio.write_png(root / split / f"r_{i}.png", dot_image(uv, alpha=True))
            frames.append({"file_path": f"./{split}/r_{i}", "transform_matrix": c2w_gl.tolist()})
        (root / f"transforms_{split}.json").write_text(json.dumps(
            {"camera_angle_x": fov_x, "frames": frames}))
    return [expected[k] for k in sorted(expected)]


def test_nerf_synthetic(tmp_path):
    expected = write_nerf(tmp_path)
    assert detect_format(tmp_path) == "nerf"
    ds = load_dataset(tmp_path)
    assert [v.name for v in ds.test] == ["r_2"] and ds.background == (1.0, 1.0, 1.0)
    check_dataset(ds, expected)
    assert ds.train[0].mask().min() == 1.0


def test_nerf_missing_image_named(tmp_path):
    write_nerf(tmp_path)
    (tmp_path / "train" / "r_1.png").unlink()
    with pytest.raises(DatasetError, match=r"r_1.*matches no image.*restore the image"):
        load_dataset(tmp_path)


def test_nerf_malformed_json_named(tmp_path):
    write_nerf(tmp_path)
    (tmp_path / "transforms_test.json").write_text("{not json")
    with pytest.raises(DatasetError, match="transforms_test.json.*not valid JSON"):
        load_dataset(tmp_path)


def test_nerf_wrong_image_size_named(tmp_path):
    write_nerf(tmp_path)
    imageio.write_png(tmp_path / "train" / "r_1.png", np.zeros((H + 2, W, 4)))
    ds = load_dataset(tmp_path)
    with pytest.raises(DatasetError, match=r"r_1.png.*is 40x32 but its camera is 40x30"):
        ds.train[1].rgb(linear=True)


# ---------------------------------------------------------------- NeRO

def write_nero(root, n=3):
    K = np.array([[45.0, 0, W / 2], [0, 45.0, H / 2], [0, 0, 1]])
    expected = []
    for i in range(n):
        R, t = look_at_cv(origins(n)[i], [0, 0, 0])
        with open(root / f"{i}-camera.pkl", "wb") as f:
            pickle.dump((np.hstack([R, t[:, None]]).astype(np.float32), K), f)
        uv = pixels_cv(R, t, 45.0, 45.0, W / 2, H / 2)
        expected.append(uv)
        imageio.write_png(root / f"{i}.png", dot_image(uv))
        depth = np.full((H, W), 65535, np.float32)
        depth[H // 4:, :] = 4.0 / 15.0 * 65535   # bottom 3/4 is "object" at 4 m
        imageio.write_png(root / f"{i}-depth.png", depth / 65535, bits=16)
    return expected


def test_nero(tmp_path):
    expected = write_nero(tmp_path)
    assert detect_format(tmp_path) == "nero"
    with pytest.raises(DatasetError, match="has 3 views but NeRO's evaluation split is for 128"):
        load_dataset(tmp_path)
    ds = load_dataset(tmp_path, split="nero-validation")
    assert len(ds.train) == 2 and len(ds.test) == 1
    check_dataset(ds, expected, tol=2e-4)  # poses pickled as float32
    v = ds.train[0]
    assert v.mask()[: H // 4].max() == 0 and v.mask()[H // 4:].min() == 1
    planar = v.depth(kind="planar")
    assert planar[H - 1, 0] == pytest.approx(4.0, abs=1e-3)
    assert v.depth(kind="ray_distance")[H - 1, 0] > 4.0


def test_nero_evaluation_split_has_32_test_views():
    from mi_claygs.data.nero import NERO_TEST_IDS

    assert len(set(NERO_TEST_IDS)) == 32 and max(NERO_TEST_IDS) == 127


def test_nero_missing_depth_named(tmp_path):
    write_nero(tmp_path)
    (tmp_path / "1-depth.png").unlink()
    with pytest.raises(DatasetError, match=r"1-depth.png is missing.*restore it"):
        load_dataset(tmp_path, split="all-train")


# ---------------------------------------------------------------- DTU (IDR/NeuS)

def write_dtu(root, with_masks=True):
    (root / "image").mkdir()
    (root / "mask").mkdir()
    S = np.diag([200.0, 200.0, 200.0, 1.0])      # normalised → world (DTU mm)
    S[:3, 3] = [10.0, -20.0, 500.0]
    world_points = POINTS @ S[:3, :3].T + S[:3, 3]
    K = np.array([[50.0, 0.0, 19.3], [0.0, 50.1, 14.2], [0.0, 0.0, 1.0]])
    arrays, expected = {}, []
    for i in range(3):
        o = np.asarray(origins()[i]) * 200.0 + S[:3, 3]
        R, t = look_at_cv(o, S[:3, 3])
        P = np.eye(4)
        P[:3, :4] = K @ np.hstack([R, t[:, None]])
        arrays[f"world_mat_{i}"] = P * 3.7          # projective scale must not matter
        arrays[f"scale_mat_{i}"] = S
        pc = world_points @ R.T + t
        uv_int = np.stack([K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2],
                           K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]], 1)
        uv = uv_int + 0.5  # DTU puts pixel centres at integers
        expected.append(uv)
        imageio.write_png(root / "image" / f"{i:06d}.png", dot_image(uv))
        if with_masks:
            imageio.write_png(root / "mask" / f"{i:03d}.png", np.ones((H, W, 3)))
    np.savez(root / "cameras.npz", **arrays)
    return expected, S


def test_dtu(tmp_path):
    expected, S = write_dtu(tmp_path)
    assert detect_format(tmp_path) == "dtu"
    ds = load_dataset(tmp_path)
    check_dataset(ds, expected, tol=1e-6)   # POINTS are in the normalised frame
    np.testing.assert_allclose(ds.world_from_data, S)
    assert ds.train[0].mask().min() == 1.0
    ds = load_dataset(tmp_path, test_every=2)
    assert [v.name for v in ds.test] == ["000000", "000002"]


def test_dtu_mask_count_mismatch_named(tmp_path):
    write_dtu(tmp_path)
    (tmp_path / "mask" / "001.png").unlink()
    with pytest.raises(DatasetError, match=r"3 images in image/ but 2 masks in mask/"):
        load_dataset(tmp_path)


def test_dtu_missing_world_mat_named(tmp_path):
    write_dtu(tmp_path)
    imageio.write_png(tmp_path / "image" / "000003.png", np.zeros((H, W, 3)))
    imageio.write_png(tmp_path / "mask" / "003.png", np.zeros((H, W, 3)))
    with pytest.raises(DatasetError, match=r"cameras.npz.*lacks \['world_mat_3'\]"):
        load_dataset(tmp_path)


# ---------------------------------------------------------------- COLMAP

def colmap_fixture(root, model="PINHOLE", binary=True, dist=()):
    (root / "images").mkdir()
    fx, fy, cx, cy = 44.0, 44.5, 20.7, 14.9
    params = {"PINHOLE": [fx, fy, cx, cy], "SIMPLE_PINHOLE": [fx, cx, cy],
              "SIMPLE_RADIAL": [fx, cx, cy, *dist], "OPENCV": [fx, fy, cx, cy, *dist],
              "OPENCV_FISHEYE": [fx, fy, cx, cy, 0, 0, 0, 0]}[model]
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL"):
        fy = fx
    cams = {1: ColmapCamera(1, model, W, H, np.array(params, float))}
    images, expected = {}, []
    for i in range(3):
        R, t = look_at_cv(origins()[i], [0, 0, 0])
        from mi_claygs.data.cameras import rotmat_to_qvec
        images[i + 1] = ColmapImage(i + 1, rotmat_to_qvec(R), t, 1, f"img_{i}.png")
        uv = pixels_cv(R, t, fx, fy, cx, cy)  # COLMAP centres are at +0.5 like ours
        expected.append(uv)
        imageio.write_png(root / "images" / f"img_{i}.png", dot_image(uv))
    colors = RNG.uniform(size=POINTS.shape).astype(np.float32)
    write_model(root / "sparse" / "0", ColmapModel(cams, images, POINTS, colors, root),
                binary=binary)
    return expected, colors


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("model", ["PINHOLE", "SIMPLE_PINHOLE"])
def test_colmap(tmp_path, binary, model):
    expected, colors = colmap_fixture(tmp_path, model=model, binary=binary)
    assert detect_format(tmp_path) == "colmap"
    ds = load_dataset(tmp_path)
    check_dataset(ds, expected, tol=1e-6)
    np.testing.assert_allclose(ds.points, POINTS, atol=1e-9)
    np.testing.assert_allclose(ds.point_colors, colors, atol=0.5 / 255 + 1e-6)


def test_colmap_text_written_by_hand(tmp_path):
    """The text reader on a file typed in COLMAP's own documented layout."""
    sparse = tmp_path / "sparse" / "0"
    sparse.mkdir(parents=True)
    (tmp_path / "images").mkdir()
    (sparse / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"1 SIMPLE_PINHOLE {W} {H} 40 20 15\n")
    (sparse / "images.txt").write_text(
        "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        "# POINTS2D[] as (X, Y, POINT3D_ID)\n"
        "1 1 0 0 0 0 0 5 1 a.png\n"
        "10.0 12.0 1\n")
    (sparse / "points3D.txt").write_text("1 0.5 0.25 0 255 0 0 0.1 1 0\n")
    imageio.write_png(tmp_path / "images" / "a.png", np.zeros((H, W, 3)))
    ds = load_dataset(tmp_path)
    uv, z = ds.train[0].camera.project(ds.points)
    np.testing.assert_allclose(uv, [[20 + 40 * 0.5 / 5, 15 + 40 * 0.25 / 5]])
    assert z[0] == 5.0


def test_colmap_distortion_refused_or_undistorted(tmp_path):
    expected, _ = colmap_fixture(tmp_path, model="OPENCV", dist=(0.05, 0.0, 0.0, 0.0))
    with pytest.raises(DatasetError, match=r"lens distortion.*undistort=True"):
        load_dataset(tmp_path)
    ds = load_dataset(tmp_path, undistort=True)
    # The fixture images were drawn without distortion, so undistorting moves the
    # dots; what must hold is that the pinhole part of the model is the camera.
    np.testing.assert_allclose(ds.train[0].camera.K[0, 0], 44.0)
    assert ds.train[0].rgb(linear=False).shape == (H, W, 3)


def test_colmap_undistortion_geometry(tmp_path):
    """A dot drawn where the distorted model puts a point ends up at the pinhole pixel."""
    import cv2

    k1 = 0.08
    (tmp_path / "images").mkdir()
    R, t = look_at_cv(origins()[0], [0, 0, 0])
    from mi_claygs.data.cameras import rotmat_to_qvec
    K = np.array([[44.0, 0, 20.0], [0, 44.0, 15.0], [0, 0, 1]])
    Kc = K.copy()
    Kc[:2, 2] -= 0.5
    rvec = cv2.Rodrigues(R)[0]
    uv_d = cv2.projectPoints(POINTS, rvec, t, Kc, np.array([k1, 0, 0, 0.0]))[0][:, 0] + 0.5
    img = np.zeros((H, W, 3), np.float32)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    for u, v in uv_d:
        img = np.maximum(img, np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 0.8)[..., None])
    imageio.write_png(tmp_path / "images" / "a.png", img)
    cams = {1: ColmapCamera(1, "SIMPLE_RADIAL", W, H, np.array([44.0, 20.0, 15.0, k1]))}
    ims = {1: ColmapImage(1, rotmat_to_qvec(R), t, 1, "a.png")}
    write_model(tmp_path / "sparse" / "0", ColmapModel(cams, ims, POINTS, POINTS * 0, tmp_path))
    view = load_dataset(tmp_path, undistort=True).train[0]
    uv, _ = view.camera.project(POINTS)
    out = view.rgb(linear=False)[..., 0]
    inside = (uv[:, 0] > 2) & (uv[:, 0] < W - 2) & (uv[:, 1] > 2) & (uv[:, 1] < H - 2)
    vals = out[np.floor(uv[inside, 1]).astype(int), np.floor(uv[inside, 0]).astype(int)]
    assert inside.sum() >= 6 and np.all(vals > 0.3)


def test_colmap_unsupported_model_refused(tmp_path):
    colmap_fixture(tmp_path, model="OPENCV_FISHEYE")
    with pytest.raises(DatasetError, match=r"OPENCV_FISHEYE is not supported.*image_undistorter"):
        load_dataset(tmp_path)


def test_colmap_truncated_binary_named(tmp_path):
    colmap_fixture(tmp_path)
    f = tmp_path / "sparse" / "0" / "images.bin"
    f.write_bytes(f.read_bytes()[:50])
    with pytest.raises(DatasetError, match=r"images.bin.*(ends early|unterminated).*re-export"):
        load_dataset(tmp_path)


# ---------------------------------------------------------------- detection

def test_unknown_folder_says_what_it_looked_for(tmp_path):
    (tmp_path / "something.txt").write_text("hi")
    with pytest.raises(DatasetError, match=r"cannot tell the dataset format.*transforms_train"
                                           r".json.*0-camera.pkl.*cameras.npz.*cameras"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="unknown format 'llff'"):
        load_dataset(tmp_path, format="llff")
