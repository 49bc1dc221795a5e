"""How good and how fast the compact image-to-clay translator is.

    python bench/bench_translator.py --pairs PAIRS_DIR [--datasets DATASET ...] [--model MODEL]
        [--json OUT.json]

* **Fidelity** on a ``mi-claygs-pairs`` folder (make it from meshes and lights the model never
  saw): PSNR/SSIM of the translated clay against the exact clay, whole image (the paper's
  variant: the clay pasted over the photo, whose background the exact clay shares) and on the
  object only, beside the greyscale baseline (the photo's luminance), with and without the
  test-time mirror averaging.
* **Multi-view consistency** on datasets with a ground-truth mesh
  (:func:`mi_claygs.fidelity.dataset_consistency`: the spread of a surface point's clay over
  the views that see it): translated, exact and greyscale clay.
* **Time** per image at 256² and 512² on this machine's cores (OpenCV's threads).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def fidelity(translator, pairs: Path) -> dict:
    from mi_claygs.clay.baselines import _grey
    from mi_claygs.fidelity import pair_fidelity
    from mi_claygs.imageio import read_image

    rows = {"model": [], "model_noflip": [], "grey": []}
    flip = translator.flip
    for photo_file in sorted((pairs / "photo").glob("*.png")):
        photo = read_image(photo_file, channels=3)
        clay = read_image(pairs / "clay" / photo_file.name, channels=3)
        mask = read_image(pairs / "mask" / photo_file.name, channels=1)[..., 0]
        m = mask > 0.5
        translator.flip = True
        rows["model"].append(pair_fidelity(translator.translate(photo, mask), clay, m))
        translator.flip = False
        rows["model_noflip"].append(pair_fidelity(translator.translate(photo, mask), clay, m))
        g = _grey(photo)
        rows["grey"].append(pair_fidelity(g * mask[..., None] + photo * (1 - mask[..., None]), clay, m))
    translator.flip = flip
    out = {}
    for name, r in rows.items():
        out[name] = {k: float(np.mean([x[k] for x in r if x[k] is not None]))
                     for k in ("psnr", "ssim", "psnr_masked", "ssim_masked")}
        out[name]["spread_psnr_masked"] = float(np.std([x["psnr_masked"] for x in r if x["psnr_masked"]]))
    out["pairs"] = len(rows["model"])
    return out


def consistency(translator, dataset_dir: Path) -> dict:
    from mi_claygs.clay.baselines import _grey
    from mi_claygs.data import load_dataset
    from mi_claygs.fidelity import dataset_consistency
    from mi_claygs.imageio import write_png

    ds = load_dataset(dataset_dir)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("model", "model_noflip", "grey"):
            folder = Path(tmp) / name
            for v in ds.train:
                photo = v.rgb(linear=False, background=ds.background)
                mask = v.mask()
                if name == "grey":
                    img = _grey(photo) * mask[..., None] + photo * (1 - mask[..., None])
                else:
                    translator.flip = name == "model"
                    img = translator.translate(photo, mask)
                write_png(folder / "train" / f"{v.name}.png", img)
            out[name] = dataset_consistency(folder, ds)
        out["exact"] = dataset_consistency(Path(dataset_dir) / "clay", ds)
    return {k: {kk: vv for kk, vv in v.items() if isinstance(vv, (int, float))} for k, v in out.items()}


def timing(translator, photo: np.ndarray, mask: np.ndarray) -> dict:
    import cv2

    out = {"threads": cv2.getNumThreads()}
    for side in (256, 512):
        p = cv2.resize(photo, (side, side))
        m = cv2.resize(mask, (side, side))
        translator.translate(p, m)
        t = []
        for _ in range(5):
            t0 = time.perf_counter()
            translator.translate(p, m)
            t.append(time.perf_counter() - t0)
        out[f"{side}"] = {"median_ms": 1e3 * float(np.median(t)), "min_ms": 1e3 * float(min(t))}
    return out


def figure(translator, pairs: Path, path: Path, count: int = 6) -> None:
    """Rows photo / translated / exact clay for the first ``count`` pairs, as one PNG."""
    from mi_claygs.imageio import read_image, write_png

    cols = []
    for photo_file in sorted((pairs / "photo").glob("*.png"))[:count]:
        photo = read_image(photo_file, channels=3)
        mask = read_image(pairs / "mask" / photo_file.name, channels=1)[..., 0]
        clay = read_image(pairs / "clay" / photo_file.name, channels=3)
        cols.append(np.concatenate([photo, translator.translate(photo, mask), clay], axis=0))
    write_png(path, np.concatenate(cols, axis=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=Path, required=True)
    ap.add_argument("--datasets", type=Path, nargs="*", default=[])
    ap.add_argument("--model", default=None)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None, help="also draw photo / translated / exact rows")
    ap.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba variant of the consistency ray casts")
    args = ap.parse_args(argv)
    import mi_claygs

    mi_claygs.set_variant(args.variant)
    from mi_claygs.clay.compact import CompactTranslator
    from mi_claygs.imageio import read_image

    tr = CompactTranslator(args.model)
    if args.figure:
        figure(tr, args.pairs, args.figure)
    report = {"model": str(tr.path), "fidelity": fidelity(tr, args.pairs),
              "consistency": {d.name: consistency(tr, d) for d in args.datasets}}
    first = sorted((args.pairs / "photo").glob("*.png"))[0]
    tr.flip = True
    report["time"] = timing(tr, read_image(first, channels=3),
                            read_image(args.pairs / "mask" / first.name, channels=1)[..., 0])
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
