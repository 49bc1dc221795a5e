"""``+degrade[=LEVEL]``: clay at about a learned translator's fidelity, from exact clay.

Any clay source takes the option (``rendered+degrade``, ``folder+degrade:PATH``,
``rendered+degrade=0.5``): its images are loaded as they are, then degraded the way a learned
image-to-clay translator errs, each view with its own seeded draw, so a run with degraded clay
is as repeatable as one with exact clay and the clay's robustness can be measured beside it:

* **blur** -- a Gaussian of :data:`BLUR_SIGMA` x LEVEL pixels per 256 pixels of the image side
  (a translator loses fine shading detail), taken inside the mask only (normalised
  convolution), so the background does not bleed into the object;
* **per-view gain** -- the whole object scaled by ``exp(N(0, GAIN_SIGMA x LEVEL))`` (a translator
  does not know the light's strength);
* **low-frequency shading bias** -- a smooth random field of a few cosines, one to two periods
  over the image, of RMS :data:`BIAS_RMS` x LEVEL, added (a translator guesses the light's
  direction wrongly by a different amount in each view);
* **pixel noise** -- :data:`NOISE_SIGMA` x LEVEL per pixel and channel.

Everything is done on the display (sRGB) values the fidelity metrics compare
(:mod:`mi_claygs.fidelity`), inside the view's mask (coverage-weighted: the background stays
as the source gives it), and clipped to [0, 1]. LEVEL 1 (the default) is calibrated to about
23 dB PSNR over the object against the exact clay (docs/protocol.md, "Degraded clay": 22.3-24.9
dB on the four development objects at 256², 24.8 dB on the default scene, 21.2-26.1 dB on three
test objects; over whole images 30-36 dB, where the paper's translator reports 24.3 dB on its own
framing). LEVEL scales every strength linearly (0: the exact clay).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np

from ..data.dataset import Dataset, View
from ..imageio import linear_to_srgb, srgb_to_linear
from .registry import ClayError, ClaySource

#: Blur sigma at LEVEL 1, in pixels per 256 pixels of the image's shorter side.
BLUR_SIGMA = 1.0
#: Standard deviation of the log of the per-view gain at LEVEL 1.
GAIN_SIGMA = 0.06
#: RMS of the low-frequency shading bias at LEVEL 1 (display values, 0-1).
BIAS_RMS = 0.035
#: Per-pixel noise at LEVEL 1 (display values, 0-1).
NOISE_SIGMA = 0.02
#: Cosines summed into the bias field.
BIAS_WAVES = 4
#: The option's name (``+degrade`` or ``+degrade=LEVEL``).
OPTION = "degrade"


def view_seed(key: str, seed: int = 0) -> int:
    """The seed of a view's draw: from its key (``train/r_3``), so the same view gets the same
    degradation in every run and process (Python's ``hash`` is salted per process)."""
    return zlib.crc32(f"{seed}:{key}".encode())


def _blur(img: np.ndarray, weight: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of ``img`` [H, W, C] weighted by ``weight`` [H, W] (normalised
    convolution: pixels of weight 0 contribute nothing)."""
    from scipy.ndimage import gaussian_filter

    if sigma <= 0:
        return img
    w = gaussian_filter(weight, sigma, mode="nearest")
    out = np.stack([gaussian_filter(img[..., c] * weight, sigma, mode="nearest")
                    for c in range(img.shape[-1])], -1)
    return np.where(w[..., None] > 1e-6, out / np.maximum(w[..., None], 1e-6), img)


def bias_field(shape: tuple[int, int], rng: np.random.Generator, rms: float) -> np.ndarray:
    """A smooth random field [H, W] of RMS ``rms``: :data:`BIAS_WAVES` cosines of random
    direction and phase, one to two periods across the image."""
    h, w = shape
    y, x = np.meshgrid(np.linspace(0, 1, h), np.linspace(0, 1, w), indexing="ij")
    field = np.zeros((h, w))
    for _ in range(BIAS_WAVES):
        angle, phase = rng.uniform(0, 2 * np.pi, 2)
        freq = rng.uniform(1.0, 2.0)
        field += np.cos(2 * np.pi * freq * (np.cos(angle) * x + np.sin(angle) * y) + phase)
    return field * (rms / max(float(np.sqrt((field ** 2).mean())), 1e-9))


def degrade(clay: np.ndarray, mask: np.ndarray | None, *, level: float = 1.0,
            seed: int = 0) -> np.ndarray:
    """One clay image [H, W, 3] (display values in [0, 1]) at about a translator's fidelity.

    Args:
        clay: the exact clay, sRGB.
        mask: the object's coverage [H, W] in [0, 1] (``None``: all object); only it is degraded.
        level: strength (1: about 23 dB masked PSNR; 0: ``clay`` unchanged).
        seed: the draw (:func:`view_seed` gives one per view).

    Returns:
        The degraded clay [H, W, 3] float32, clipped to [0, 1].
    """
    clay = np.asarray(clay, np.float64)
    if level <= 0:
        return clay.astype(np.float32)
    h, w = clay.shape[:2]
    m = np.ones((h, w)) if mask is None else np.clip(np.asarray(mask, np.float64), 0, 1)
    rng = np.random.default_rng(seed)
    inside = (m > 0.5).astype(np.float64)
    out = _blur(clay, inside, BLUR_SIGMA * level * min(h, w) / 256)
    out = out * np.exp(rng.normal(0.0, GAIN_SIGMA * level))
    out = out + bias_field((h, w), rng, BIAS_RMS * level)[..., None]
    out = out + rng.normal(0.0, NOISE_SIGMA * level, out.shape)
    out = m[..., None] * np.clip(out, 0, 1) + (1 - m[..., None]) * clay
    return out.astype(np.float32)


@dataclass(frozen=True)
class DegradedClay:
    """Another source's clay, degraded per view (:func:`degrade`).

    Attributes:
        source: the source of the exact clay.
        level: the strength (1: about a translator's fidelity).
        seed: added to each view's seed (:func:`view_seed`).
    """

    source: ClaySource
    level: float = 1.0
    seed: int = 0

    @property
    def name(self) -> str:
        return f"{self.source.name}+{OPTION}={self.level:g}"

    def attach(self, dataset: Dataset) -> Dataset:
        exact = self.source.attach(dataset)

        def degraded(v: View) -> View:
            if v.load_clay is None:
                return v
            load, encoding, seed = v.load_clay, v.clay_encoding, view_seed(v.key, self.seed)

            def load_degraded() -> np.ndarray:
                clay = np.asarray(load(), np.float32)[..., :3]
                srgb = linear_to_srgb(clay) if encoding == "linear" else clay
                out = degrade(srgb, v.mask(), level=self.level, seed=seed)
                return srgb_to_linear(out) if encoding == "linear" else out
            return replace(v, load_clay=load_degraded)
        return exact.replace_views(degraded)


def split_option(options: frozenset[str], spec_name: str) -> tuple[float | None, frozenset[str]]:
    """``(level, the other options)``: the level of a ``degrade`` / ``degrade=LEVEL`` option
    (``None`` without one).

    Raises:
        ClayError: a level that is not a number >= 0, or the option twice.
    """
    mine = [o for o in options if o == OPTION or o.startswith(OPTION + "=")]
    if not mine:
        return None, options
    if len(mine) > 1:
        raise ClayError(f"--clay {spec_name}: {OPTION} given twice ({sorted(mine)}); give it once")
    text = mine[0].partition("=")[2]
    try:
        level = float(text) if text else 1.0
    except ValueError:
        level = -1.0
    if not np.isfinite(level) or level < 0:
        raise ClayError(f"--clay {spec_name}+{mine[0]}: the level must be a number >= 0 "
                        f"(1: about a translator's fidelity, 0: exact), e.g. "
                        f"{spec_name}+{OPTION}=0.5")
    return level, options - {mine[0]}


def degradable(name: str, factory):
    """``factory`` (a registered source's) taking the ``degrade`` option for any source."""
    def wrapped(arg: str | None, options: frozenset[str]) -> ClaySource:
        level, rest = split_option(options, name)
        source = factory(arg, rest)
        return source if level is None else DegradedClay(source, level)
    wrapped.__doc__ = factory.__doc__
    return wrapped
