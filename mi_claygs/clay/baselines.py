"""Trivial "translators" that show the range of the fidelity metrics
(``python -m mi_claygs.clay.baselines PAIRS_DIR --out DIR``): for every pair of a
``mi-claygs-pairs`` folder (or view of a ``mi-claygs-synth`` dataset) it writes
``DIR/<baseline>/<id>.png`` (``DIR/<baseline>/<split>/<name>.png``):

``photo``   the reflective photo itself (no translation at all);
``grey``    the photo's luminance (what a colour-to-grey "translator" gives: reflections stay);
``blur2``   the exact clay blurred with a Gaussian of 2 px (a good translator's soft output);
``blur6``   ... of 6 px.

Then ``mi-claygs-evaluate clay DIR/<baseline> PAIRS_DIR/clay --masks PAIRS_DIR/mask``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

BASELINES: dict[str, tuple[str, Callable[[np.ndarray], np.ndarray]]] = {}


def _blur(sigma: float) -> Callable[[np.ndarray], np.ndarray]:
    def f(img: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.GaussianBlur(img, (0, 0), sigma)
    return f


def _grey(img: np.ndarray) -> np.ndarray:
    from ..imageio import linear_to_srgb, srgb_to_linear

    y = srgb_to_linear(img) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    return np.repeat(linear_to_srgb(y)[:, :, None], 3, 2)


BASELINES.update({"photo": ("photo", lambda x: x), "grey": ("photo", _grey),
                  "blur2": ("clay", _blur(2.0)), "blur6": ("clay", _blur(6.0))})


def _read_over_white(path: Path) -> np.ndarray:
    from ..imageio import read_image

    img = read_image(path)
    if img.ndim == 3 and img.shape[2] == 4:
        return img[:, :, :3] * img[:, :, 3:] + (1.0 - img[:, :, 3:])
    return read_image(path, channels=3)


def write_baselines(root: str | Path, out: str | Path, names: Sequence[str] = tuple(BASELINES)) -> int:
    """Writes every baseline of ``names`` for every clay image of ``root`` (a pairs folder:
    ``clay/<id>.png`` beside ``photo/<id>.png``; or a synthetic dataset: ``clay/<split>/<name>.png``
    beside ``<split>/<name>.png``), RGBA composited over white, to ``out/<baseline>/`` under the
    clay image's relative name; returns the image count."""
    from ..imageio import write_png

    root, out = Path(root), Path(out)
    clays = sorted(p.relative_to(root / "clay") for p in (root / "clay").rglob("*.png"))
    if not clays:
        raise ValueError(f"{str(root)!r} holds no clay/*.png; give a mi-claygs-pairs folder or a "
                         f"mi-claygs-synth dataset")
    photos = root / "photo" if (root / "photo").is_dir() else root
    for rel in clays:
        for name in names:
            source, fn = BASELINES[name]
            img = _read_over_white((photos if source == "photo" else root / "clay") / rel)
            write_png(out / name / rel, np.clip(fn(img.astype(np.float32)), 0, 1))
    return len(clays)


def main(argv: Sequence[str] | None = None) -> int:
    from ..cli import Parser, fail

    parser = Parser(prog="python -m mi_claygs.clay.baselines",
                    description="Baseline 'translations' of a pairs folder (photo, grey, blurred "
                                "exact clay) for mi-claygs-evaluate clay.")
    parser.add_argument("pairs", metavar="PAIRS_DIR", help="a pairs folder or a synthetic dataset")
    parser.add_argument("--out", required=True, metavar="DIR")
    args = parser.parse_args(argv)
    try:
        n = write_baselines(args.pairs, args.out)
    except (ValueError, OSError) as e:
        fail(parser.prog, str(e))
    print(f"{n} images: {', '.join(f'{args.out}/{b}' for b in BASELINES)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
