"""``rendered``: exact clay from a known mesh (the paper's ground-truth clay).

For datasets written by :mod:`mi_claygs.synth` the clay images already exist
(``clay/<split>/<name>.png``, rendered under the same light) and are used as
they are. Otherwise, if the dataset has a ground-truth mesh, clay images are
rendered now with Mitsuba's ``path`` integrator: white Lambertian clay
(:data:`~mi_claygs.parameters.CLAY_REFLECTANCE`) under the dataset's own
environment when ``scene.json`` records one, else under uniform white light.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..data.dataset import Dataset, View
from ..imageio import linear_to_srgb
from ..parameters import CLAY_REFLECTANCE
from .registry import ClayError, registered_clay_sources

CLAY_DIR = "clay"
OPTIONS = ("render",)


def clay_file(dataset: Dataset, view: View) -> Path:
    """Where a synthetic dataset keeps the clay image of ``view``."""
    return Path(dataset.root) / CLAY_DIR / view.split / f"{view.name}.png"


@dataclass(frozen=True)
class RenderedClay:
    """Exact clay images.

    Attributes:
        spp: samples per pixel when rendering.
        force_render: render even where clay files exist (``rendered+render``).
        name: registry name.
    """

    spp: int = 128
    force_render: bool = False
    name: str = "rendered"

    def attach(self, dataset: Dataset) -> Dataset:
        files = {v.key: clay_file(dataset, v) for v in dataset.views()}
        if not self.force_render and all(files[v.key].is_file() for v in dataset.train):
            from ..data.dataset import image_loader

            def from_file(v: View) -> View:
                f = files[v.key]
                if not f.is_file():
                    return v
                return replace(v, clay_path=f, load_clay=image_loader(f, 3),
                               clay_encoding="srgb")
            return dataset.replace_views(from_file)
        if dataset.mesh_path is None or not Path(dataset.mesh_path).is_file():
            missing = [str(files[v.key]) for v in dataset.train if not files[v.key].is_file()]
            raise ClayError(
                f"--clay rendered: dataset {str(dataset.root)!r} has no clay images "
                f"(missing e.g. {missing[:3]}) and no ground-truth mesh to render them from; "
                f"use --clay translate (the package's compact image-to-clay translator), "
                f"--clay folder:PATH with images from another model, or --clay none (no clay "
                f"branch; also --init-carve 0); the clay sources: {registered_clay_sources()}")
        images = self.render(dataset)

        def rendered(v: View) -> View:
            img = images[v.key]
            return replace(v, clay_path=None, load_clay=lambda img=img: img,
                           clay_encoding="srgb")
        return dataset.replace_views(rendered)

    def render(self, dataset: Dataset) -> dict[str, np.ndarray]:
        """Renders sRGB clay ``[H, W, 3]`` for every view, keyed by ``View.key``."""
        import mitsuba as mi

        from ..runtime import check_variant
        from ..synth.materials import clay_bsdf_dict
        from ..synth.scene import render_rgba, scene_dict

        check_variant()
        rec = dataset.metadata.get("scene", {})
        env = clay_environment(dataset)
        max_depth = int(rec.get("config", {}).get("max_depth", 8))
        refl = float(rec.get("config", {}).get("clay_reflectance", CLAY_REFLECTANCE))
        scene = mi.load_dict(scene_dict(Path(dataset.mesh_path), clay_bsdf_dict(refl), env,
                                        max_depth))
        out = {}
        for k, v in enumerate(dataset.views()):
            rgba, _ = render_rgba(scene, v.camera.sensor(far_clip=1e4), self.spp, seed=k)
            out[v.key] = linear_to_srgb(rgba[:, :, :3])
        return out


def clay_environment(dataset: Dataset):
    """The light the clay is rendered under: the environment ``scene.json`` records (its
    file relative to the dataset), else uniform white light."""
    from ..synth.environments import Environment

    env_rec = dataset.metadata.get("scene", {}).get("environment")
    if not env_rec:
        return Environment("constant", "uniform-white")
    env_rec = dict(env_rec)
    if env_rec.get("path"):
        env_rec["path"] = str(Path(dataset.root) / env_rec["path"])
    env_rec["sun_direction"] = tuple(env_rec.get("sun_direction", (0, 0, 1)))
    return Environment(**env_rec)


def factory(arg: str | None, options: frozenset[str]) -> RenderedClay:
    unknown = sorted(options - set(OPTIONS))
    if unknown:
        raise ClayError(f"--clay rendered: unknown options {unknown}; known: {list(OPTIONS)}")
    if arg:
        try:
            spp = int(arg)
        except ValueError:
            raise ClayError(f"--clay rendered:{arg}: the argument is the sample count, e.g. "
                            f"rendered:256") from None
        return RenderedClay(spp=spp, force_render="render" in options)
    return RenderedClay(force_render="render" in options)

