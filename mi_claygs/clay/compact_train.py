"""Training the compact translator (torch, the ``[translate]`` extra): ``mi-claygs-translate
train --pairs DIR --out MODEL``.

The pairs are a ``mi-claygs-pairs`` folder; its split by mesh is the validation split (no
validation mesh is trained on). Each pair is framed around its mask as at run time
(:mod:`.compact`), so the network learns objects at one scale whatever the image size. The
loss is an L1 of the clay and of its gradients, weighted to the (slightly grown) mask: outside
it the photo is kept at run time. Augmented by mirroring, a common gain of photo and clay, and
a white/black/kept background behind the photo.

``MODEL/checkpoint.pt`` is written atomically after every epoch; ``--resume`` continues it
(same settings, same pairs) and gives the same weights as an uninterrupted run. At the end
``MODEL/model.onnx`` and ``MODEL/model.json`` are written: what :class:`.compact.CompactTranslator`
loads.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..imageio import _tmp_path
from .compact import FORMAT, META_FILE, MODEL_FILE, frame_of, network_input
from .registry import ClayError

CHECKPOINT = "checkpoint.pt"


@dataclass(frozen=True)
class TrainSettings:
    """What a training run is (a resumed run must match it)."""

    epochs: int = 30
    batch: int = 16
    res: int = 128
    crop: int = 96
    lr: float = 2e-3
    widths: tuple[int, ...] = (16, 32, 64, 128)
    margin: float = 0.12
    seed: int = 0
    flip: bool = True

    def check(self) -> None:
        mult = 2 ** (len(self.widths) - 1)
        for name in ("res", "crop"):
            if getattr(self, name) % mult or getattr(self, name) < mult:
                raise ClayError(f"--{name} {getattr(self, name)}: must be a positive multiple "
                                f"of {mult} (the network's {len(self.widths)} levels)")
        if self.crop > self.res:
            raise ClayError(f"--crop {self.crop} is larger than --res {self.res}")
        if self.epochs < 1 or self.batch < 1 or not self.lr > 0:
            raise ClayError("--epochs, --batch and --lr must be positive")


@dataclass
class PairSet:
    """Framed pairs in memory: ``x`` ``[N, 4, S, S]`` (photo, mask), ``y`` ``[N, 3, S, S]``."""

    x: np.ndarray
    y: np.ndarray
    meshes: list[str] = field(default_factory=list)
    envs: list[str] = field(default_factory=list)


def load_pairs(pairs: Path, split: str, res: int, margin: float) -> PairSet:
    """The pairs of ``manifest_<split>.jsonl``, framed to ``res``².

    Raises:
        ClayError: no such folder or manifest, or a pair's files are missing.
    """
    from ..imageio import read_image

    manifest = pairs / f"manifest_{split}.jsonl"
    if not manifest.is_file():
        raise ClayError(f"--pairs {str(pairs)!r}: no {manifest.name}; make the pairs with "
                        f"mi-claygs-pairs --out {pairs} --count N")
    rows = [json.loads(line) for line in manifest.read_text().splitlines() if line.strip()]
    xs, ys, meshes, envs = [], [], [], []
    for r in rows:
        files = [pairs / r[k] for k in ("photo", "clay", "mask")]
        for f in files:
            if not f.is_file():
                raise ClayError(f"--pairs {str(pairs)!r}: {f.name} of pair {r.get('id')} is "
                                f"missing; run the same mi-claygs-pairs command again to finish it")
        photo, clay = read_image(files[0], channels=3), read_image(files[1], channels=3)
        mask = read_image(files[2], channels=1)[..., 0]
        frame = frame_of(mask, margin)
        xs.append(network_input(photo, mask, frame, res))
        ys.append(network_input(clay, mask, frame, res)[:3])
        meshes.append(r.get("mesh", "?"))
        envs.append(r.get("env", "?"))
    if not xs:
        raise ClayError(f"--pairs {str(pairs)!r}: {manifest.name} lists no pairs")
    return PairSet(np.stack(xs), np.stack(ys), meshes, envs)


def _augment(x, y, gen):
    """Mirror, common gain, background swap (behind the photo only) of a batch (torch)."""
    import torch

    n = x.shape[0]
    flip = torch.rand(n, generator=gen) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    y = torch.where(flip[:, None, None, None], y.flip(-1), y)
    gain = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=gen)
    rgb, m = (x[:, :3] * gain).clamp(0, 1), x[:, 3:]
    y = (y * gain).clamp(0, 1)
    pick = torch.rand(n, generator=gen)
    bg = torch.where(pick < 0.2, 1.0, 0.0)[:, None, None, None]
    swap = (pick < 0.4)[:, None, None, None]
    rgb = torch.where(swap, rgb * m + bg * (1 - m), rgb)
    return torch.cat([rgb, m], 1), y


def _loss(pred, y, mask):
    """L1 of the clay and of its x/y gradients, weighted to the grown mask."""
    import torch.nn.functional as F

    w = F.max_pool2d(mask, 7, stride=1, padding=3) + 0.05
    norm = w.sum() * 3
    l1 = ((pred - y).abs() * w).sum() / norm
    dx = lambda t: t[..., :, 1:] - t[..., :, :-1]   # noqa: E731
    dy = lambda t: t[..., 1:, :] - t[..., :-1, :]   # noqa: E731
    g = (((dx(pred) - dx(y)).abs() * w[..., :, 1:]).sum()
         + ((dy(pred) - dy(y)).abs() * w[..., 1:, :]).sum()) / norm
    return l1 + 0.5 * g


def validate(model, val: PairSet, batch: int = 32, flip: bool = False) -> dict[str, float]:
    """Masked PSNR (object pixels) and whole-image PSNR of the pasted clay on ``val``."""
    import torch

    model.eval()
    se_obj = se_all = n_obj = n_all = 0.0
    with torch.no_grad():
        for k in range(0, len(val.x), batch):
            x = torch.from_numpy(val.x[k:k + batch])
            y = torch.from_numpy(val.y[k:k + batch])
            p = model(x)
            if flip:
                p = 0.5 * (p + model(x.flip(-1)).flip(-1))
            m = (x[:, 3:] > 0.5).float()
            paste = p * x[:, 3:] + x[:, :3] * (1 - x[:, 3:])
            truth = y * x[:, 3:] + x[:, :3] * (1 - x[:, 3:])
            se_obj += float((((p - y) ** 2) * m).sum())
            n_obj += float(m.sum()) * 3
            se_all += float(((paste - truth) ** 2).sum())
            n_all += truth.numel()
    model.train()
    psnr = lambda se, n: float(10 * np.log10(1.0 / max(se / max(n, 1), 1e-12)))  # noqa: E731
    return {"psnr_object": psnr(se_obj, n_obj), "psnr_image": psnr(se_all, n_all)}


def _save(obj: Any, path: Path) -> None:
    import torch

    tmp = _tmp_path(path)
    torch.save(obj, tmp)
    os.replace(tmp, path)


def write_model(model, out: Path, settings: TrainSettings, info: dict[str, Any]) -> Path:
    """``out/model.onnx`` and ``out/model.json`` (atomically, the JSON last)."""
    from .unet import export_onnx, parameter_count

    tmp = _tmp_path(out / MODEL_FILE)
    export_onnx(model, tmp, settings.res)
    os.replace(tmp, out / MODEL_FILE)
    meta = {"format": FORMAT, "version": 1, "input_size": settings.res,
            "margin": settings.margin, "flip": settings.flip, "widths": list(settings.widths),
            "parameters": parameter_count(model), **info}
    tmp_json = _tmp_path(out / META_FILE)
    tmp_json.write_text(json.dumps(meta, indent=1) + "\n")
    os.replace(tmp_json, out / META_FILE)
    return out


def train(pairs: str | os.PathLike, out: str | os.PathLike, settings: TrainSettings = TrainSettings(),
          *, resume: bool = False, force: bool = False, progress: bool = True,
          max_steps: int | None = None) -> dict[str, Any]:
    """Trains a compact translator on ``pairs`` into the model folder ``out``.

    Args:
        resume: continue ``out/checkpoint.pt`` (its settings must equal ``settings``).
        force: start afresh in an ``out`` that holds a model or checkpoint.
        max_steps: stop after this many optimiser steps in all (tests; no model is exported
            unless the last epoch ended).

    Returns:
        The model's training record (also in ``model.json``'s ``training``).

    Raises:
        ClayError: bad pairs or settings, an ``out`` in use without ``--resume``/``--force``,
            or a checkpoint of other settings.
    """
    import torch
    from tqdm import tqdm

    from .unet import ClayUNet

    settings.check()
    pairs, out = Path(os.path.expanduser(str(pairs))), Path(os.path.expanduser(str(out)))
    ckpt_file = out / CHECKPOINT
    state = None
    if resume:
        if not ckpt_file.is_file():
            raise ClayError(f"--resume: {str(out)!r} has no {CHECKPOINT}; start without --resume")
        state = torch.load(ckpt_file, weights_only=False)
        if state["settings"] != asdict(settings) or state["pairs"] != str(pairs.resolve()):
            raise ClayError(f"--resume: {str(ckpt_file)!r} was trained with other settings or "
                            f"pairs ({state['settings']}, {state['pairs']}); pass the same "
                            f"options, or --force to start afresh")
    elif out.exists() and any((out / f).exists() for f in (CHECKPOINT, MODEL_FILE, META_FILE)) \
            and not force:
        raise ClayError(f"--out {str(out)!r} already holds a model; --resume continues its "
                        f"training, --force starts afresh")
    out.mkdir(parents=True, exist_ok=True)
    train_set = load_pairs(pairs, "train", settings.res, settings.margin)
    val_set = load_pairs(pairs, "test", settings.res, settings.margin)
    torch.manual_seed(settings.seed)
    model = ClayUNet(settings.widths)
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    per_epoch = max(len(train_set.x) // settings.batch, 1)
    total = per_epoch * settings.epochs
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, settings.lr, total_steps=total,
                                                pct_start=0.1)
    epoch, history, seconds = 0, [], 0.0
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        sched.load_state_dict(state["sched"])
        epoch, history, seconds = state["epoch"], state["history"], state["seconds"]
    X, Y = torch.from_numpy(train_set.x), torch.from_numpy(train_set.y)
    steps = epoch * per_epoch
    bar = tqdm(total=total, initial=steps, desc="train translator", unit="step",
               disable=not progress, dynamic_ncols=True)
    model.train()
    while epoch < settings.epochs:
        t0 = time.time()
        gen = torch.Generator().manual_seed(settings.seed * 100003 + epoch)
        order = torch.randperm(len(X), generator=gen)
        for b in range(per_epoch):
            idx = order[b * settings.batch:(b + 1) * settings.batch]
            x, y = _augment(X[idx], Y[idx], gen)
            if settings.crop < settings.res:
                oy, ox = (int(v) for v in torch.randint(0, settings.res - settings.crop + 1, (2,),
                                                        generator=gen))
                sl = (Ellipsis, slice(oy, oy + settings.crop), slice(ox, ox + settings.crop))
                x, y = x[sl], y[sl]
            loss = _loss(model(x), y, x[:, 3:])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            steps += 1
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4f}", epoch=epoch + 1)
            if max_steps is not None and steps >= max_steps:
                bar.close()
                return {"steps": steps, "stopped": True}
        epoch += 1
        seconds += time.time() - t0
        history.append({"epoch": epoch, "loss": loss.item(), **validate(model, val_set)})
        _save({"settings": asdict(settings), "pairs": str(pairs.resolve()),
               "model": model.state_dict(), "optim": opt.state_dict(),
               "sched": sched.state_dict(), "epoch": epoch, "history": history,
               "seconds": seconds}, ckpt_file)
    bar.close()
    info = {"training": {
        "pairs": str(pairs), "train_pairs": len(train_set.x), "val_pairs": len(val_set.x),
        "train_meshes": sorted(set(train_set.meshes)), "train_envs": sorted(set(train_set.envs)),
        "val_meshes": sorted(set(val_set.meshes)), "epochs": settings.epochs, "steps": steps,
        "batch": settings.batch, "crop": settings.crop, "lr": settings.lr,
        "seconds": round(seconds, 1), "threads": torch.get_num_threads(),
        "validation": {"psnr_object": history[-1]["psnr_object"],
                       "psnr_image": history[-1]["psnr_image"],
                       "with_flip": validate(model, val_set, flip=True)}}}
    write_model(model, out, settings, info)
    return info["training"]


def export(out: str | os.PathLike) -> Path:
    """Re-exports ``out/model.onnx`` + ``model.json`` from ``out/checkpoint.pt``."""
    import torch

    from .unet import ClayUNet

    out = Path(os.path.expanduser(str(out)))
    if not (out / CHECKPOINT).is_file():
        raise ClayError(f"{str(out)!r} has no {CHECKPOINT} to export; train with "
                        f"mi-claygs-translate train --out {out}")
    state = torch.load(out / CHECKPOINT, weights_only=False)
    settings = TrainSettings(**{**state["settings"], "widths": tuple(state["settings"]["widths"])})
    model = ClayUNet(settings.widths)
    model.load_state_dict(state["model"])
    return write_model(model, out, settings, {"training": {
        "pairs": state["pairs"], "epochs_done": state["epoch"], "history": state["history"]}})
