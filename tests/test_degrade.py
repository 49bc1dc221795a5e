"""``--clay SOURCE+degrade[=LEVEL]``: exact clay turned into clay at about a learned translator's
fidelity (blur, per-view gain, low-frequency shading bias, noise), seeded per view; level 1 lands
in a PSNR band around 23 dB against the exact clay."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mi_claygs.clay import ClayError, attach_clay, parse_clay_spec
from mi_claygs.clay.degrade import DegradedClay, degrade, view_seed
from mi_claygs.clay.folder import FolderClay
from mi_claygs.clay.rendered import RenderedClay
from mi_claygs.metrics import psnr


@pytest.fixture(scope="module")
def knot(tmp_path_factory, variant):
    """A chrome knot in the studio, 6 views at 96² with its exact clay."""
    from mi_claygs.data import load_dataset
    from mi_claygs.synth.scene import default_scene_config, render_dataset
    from mi_claygs.synth.materials import resolve_material

    cfg = replace(default_scene_config(), mesh="knot", material=resolve_material("chrome"),
                  material_name="chrome", views=6, test_views=0, width=96, height=96, spp=4,
                  clay_spp=16, max_depth=3)
    folder = tmp_path_factory.mktemp("degrade") / "knot"
    render_dataset(cfg, folder, progress=False)
    return load_dataset(folder)


def _psnrs(exact, degraded) -> tuple[list[float], list[float]]:
    masked, whole = [], []
    for a, b in zip(exact.train, degraded.train):
        ca, cb = a.clay(linear=False), b.clay(linear=False)
        masked.append(psnr(cb, ca, a.mask() > 0.5))
        whole.append(psnr(cb, ca))
    return masked, whole


def test_specs_take_the_option_on_any_exact_source(tmp_path):
    src = parse_clay_spec("rendered+degrade")
    assert isinstance(src, DegradedClay) and src.level == 1.0 and isinstance(src.source, RenderedClay)
    assert src.name == "rendered+degrade=1"
    src = parse_clay_spec(f"folder+paste+degrade=0.5:{tmp_path}")
    assert src.level == 0.5 and isinstance(src.source, FolderClay) and src.source.paste_foreground
    assert isinstance(parse_clay_spec("rendered"), RenderedClay)   # no option: the source as it was
    with pytest.raises(ClayError, match=r"rendered\+degrade=x: the level must be a number >= 0"):
        parse_clay_spec("rendered+degrade=x")
    with pytest.raises(ClayError, match="level must be a number >= 0"):
        parse_clay_spec("rendered+degrade=-1")
    with pytest.raises(ClayError, match="degrade given twice"):
        parse_clay_spec("rendered+degrade+degrade=2")
    with pytest.raises(ClayError, match="unknown options"):
        parse_clay_spec("rendered+degrade+blur")


def test_level_one_lands_near_a_translators_fidelity_and_levels_order(knot):
    exact = attach_clay(knot, "rendered")
    means = {}
    for level in (0.5, 1.0, 2.0):
        masked, whole = _psnrs(exact, attach_clay(knot, f"rendered+degrade={level}"))
        means[level] = float(np.mean(masked))
        assert np.mean(whole) > means[level]   # the untouched background only adds agreement
    # Measured: 24.9 dB masked at level 1 on this scene (docs/protocol.md: 21-26 dB on 256²
    # scenes); exact clay is inf, blur6 (a far blurrier clay) 21.9 dB.
    assert 22.5 < means[1.0] < 27.5, means
    assert means[0.5] > means[1.0] + 3 and means[1.0] > means[2.0] + 3, means
    assert _psnrs(exact, attach_clay(knot, "rendered+degrade=0"))[0] == [np.inf] * len(knot.train)


def test_seeded_per_view_and_only_the_object_changes(knot):
    exact = attach_clay(knot, "rendered")
    one, two = attach_clay(knot, "rendered+degrade"), attach_clay(knot, "rendered+degrade")
    gains = []
    for e, a, b in zip(exact.train, one.train, two.train):
        ca = a.clay(linear=False)
        assert np.array_equal(ca, b.clay(linear=False))   # the same draw every time
        ce, m = e.clay(linear=False), e.mask()
        assert np.array_equal(ca[m == 0], ce[m == 0])    # the background as the source has it
        assert not np.allclose(ca[m > 0.5], ce[m > 0.5])
        gains.append(ca[m > 0.5].mean() / max(ce[m > 0.5].mean(), 1e-6))
    assert np.ptp(gains) > 0.02   # each view its own draw (gain, bias)
    assert len({view_seed(v.key) for v in knot.train}) == len(knot.train)


def test_degrade_on_its_own():
    rng = np.random.default_rng(0)
    clay = np.clip(0.6 + 0.1 * rng.normal(size=(64, 64, 3)), 0, 1).astype(np.float32)
    mask = np.zeros((64, 64), np.float32)
    mask[16:48, 16:48] = 1
    out = degrade(clay, mask, level=1.0, seed=3)
    assert out.dtype == np.float32 and out.shape == clay.shape and 0 <= out.min() <= out.max() <= 1
    assert np.array_equal(out[mask == 0], clay[mask == 0])
    assert np.array_equal(out, degrade(clay, mask, level=1.0, seed=3))
    assert not np.array_equal(out, degrade(clay, mask, level=1.0, seed=4))
    assert np.array_equal(degrade(clay, mask, level=0.0), clay)
    # The blur keeps the background out of the object: a flat object stays flat but for the
    # gain, bias and noise (no dark rim from the black surround).
    big = np.zeros((256, 256), np.float32)   # 256²: the blur's sigma is 1 px
    big[64:192, 64:192] = 1
    flat = np.where(big[..., None] > 0, 0.7, 0.0).astype(np.float32)
    border = np.zeros_like(big, bool)
    border[64:192, 64:192] = True
    border[66:190, 66:190] = False
    inner = np.zeros_like(big, bool)
    inner[96:160, 96:160] = True
    diff = [(lambda o: o[border].mean() - o[inner].mean())(degrade(flat, big, seed=s))
            for s in range(12)]   # the bias averages out over the draws, a dark rim would not
    assert abs(np.mean(diff)) < 0.01, np.mean(diff)   # a plain 1 px blur: -0.13
