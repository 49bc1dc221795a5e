"""Trivial "translators" that show the range of the fidelity metrics
(``python -m mi_claygs.clay.baselines PAIRS_DIR --out DIR``): for every pair of a
``mi-claygs-pairs`` folder it writes ``DIR/<baseline>/<id>.png``:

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


def write_baselines(pairs: str | Path, out: str | Path, names: Sequence[str] = tuple(BASELINES)) -> int:
    """Writes every baseline of ``names`` for every finished pair; returns the pair count."""
    from ..imageio import read_image, write_png

    pairs, out = Path(pairs), Path(out)
    ids = sorted(p.stem for p in (pairs / "records").glob("*.json"))
    if not ids:
        raise ValueError(f"{str(pairs)!r} holds no finished pair (records/*.json); run mi-claygs-pairs")
    for sid in ids:
        for name in names:
            source, fn = BASELINES[name]
            img = read_image(pairs / source / f"{sid}.png", channels=3)
            write_png(out / name / f"{sid}.png", np.clip(fn(img), 0, 1))
    return len(ids)


def main(argv: Sequence[str] | None = None) -> int:
    from ..cli import Parser, fail

    parser = Parser(prog="python -m mi_claygs.clay.baselines",
                    description="Baseline 'translations' of a pairs folder (photo, grey, blurred "
                                "exact clay) for mi-claygs-evaluate clay.")
    parser.add_argument("pairs", metavar="PAIRS_DIR")
    parser.add_argument("--out", required=True, metavar="DIR")
    args = parser.parse_args(argv)
    try:
        n = write_baselines(args.pairs, args.out)
    except (ValueError, OSError) as e:
        fail(parser.prog, str(e))
    print(f"{n} pairs: {', '.join(f'{args.out}/{b}' for b in BASELINES)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
