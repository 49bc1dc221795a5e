"""``mi-claygs-finetune --base FLUX_DIR --manifest pairs/manifest_train.jsonl --out DIR``: LoRA
fine-tuning of an OminiControl-style image-to-clay translator on ``mi-claygs-pairs`` data.

The defaults are the paper's recipe, which is OminiControl's spatially aligned configuration
(``train/config/*_512.yaml`` there): LoRA rank 4, alpha 4, Gaussian init, on FLUX's
``x_embedder`` and the attention, norm and feed-forward projections of every double and single
block (:data:`TARGET_MODULES`); Prodigy (lr 1, weight decay 0.01, bias correction, safeguard
warm-up) when ``prodigyopt`` is installed, else AdamW (lr 1e-4); batch 1, 512², bf16 on a GPU;
the text dropped for 10 % of the steps and the condition image for 10 %; a random crop as
augmentation; the paper trains 100,000 steps (8 GPUs, batch 8 in all).

The objective is FLUX's rectified flow: x_t = (1 - t) x_0 + t ε with t from a logit-normal,
the transformer (photo tokens appended, :func:`mi_claygs.clay.omini.velocity`) predicts ε - x_0.
The output folder is a translator: ``pytorch_lora_weights.safetensors`` (diffusers' LoRA format)
and ``translator.json``, so ``--clay diffusion:DIR`` and ``mi-claygs-translate --model DIR`` use
it as it is; ``train_log.jsonl`` holds the loss of every step.
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .diffusion import LORA_FILE, PROMPT, TRANSLATOR_FILE, TranslatorConfig, check_pipeline_folder

#: OminiControl's LoRA targets on FLUX (a regular expression over module names).
TARGET_MODULES = (
    r"(.*x_embedder|.*(?<!single_)transformer_blocks\.[0-9]+\.norm1\.linear"
    r"|.*(?<!single_)transformer_blocks\.[0-9]+\.attn\.to_[qkv]"
    r"|.*(?<!single_)transformer_blocks\.[0-9]+\.attn\.to_out\.0"
    r"|.*(?<!single_)transformer_blocks\.[0-9]+\.ff\.net\.2"
    r"|.*single_transformer_blocks\.[0-9]+\.norm\.linear"
    r"|.*single_transformer_blocks\.[0-9]+\.proj_mlp|.*single_transformer_blocks\.[0-9]+\.proj_out"
    r"|.*single_transformer_blocks\.[0-9]+\.attn\.to_[qkv]"
    r"|.*single_transformer_blocks\.[0-9]+\.attn\.to_out)")


@dataclass(frozen=True)
class FinetuneConfig:
    """LoRA fine-tuning settings (defaults: the paper's / OminiControl's recipe).

    Attributes:
        steps: optimiser steps (paper: 100,000).
        resolution: training image side (paper: 512).
        rank: LoRA rank.
        alpha: LoRA alpha.
        lr: learning rate (Prodigy: 1; the AdamW fallback uses 1e-4 when this is 1).
        weight_decay: optimiser weight decay.
        drop_text: share of steps with an empty prompt.
        drop_image: share of steps with a blank condition image.
        crop: largest share of the side cut off by the random crop (0: none).
        guidance: FLUX guidance value fed while training.
        seed: seed of the sample order, noise and dropout.
        prompt: the instruction (the pairs' own text when the manifest has one).
        max_sequence_length: T5 tokens.
        split: manifest rows used (``'train'``; ``None``: all).
    """

    steps: int = 100_000
    resolution: int = 512
    rank: int = 4
    alpha: float = 4.0
    lr: float = 1.0
    weight_decay: float = 0.01
    drop_text: float = 0.1
    drop_image: float = 0.1
    crop: float = 0.1
    guidance: float = 1.0
    seed: int = 0
    prompt: str = PROMPT
    max_sequence_length: int = 512
    split: str | None = "train"


def read_manifest(path: str | os.PathLike, split: str | None) -> list[dict[str, Any]]:
    """The rows of a pairs manifest with existing photo and clay files (paths made absolute)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--manifest {str(path)!r} does not exist; run mi-claygs-pairs first")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        r = json.loads(line)
        if split is not None and r.get("split", split) != split:
            continue
        for k in ("conditioning_image", "image"):
            if k not in r:
                raise ValueError(f"{path}:{n}: no {k!r} column (photo: conditioning_image, "
                                 f"clay: image)")
            r[k] = str((path.parent / r[k]).resolve())
        rows.append(r)
    if not rows:
        raise ValueError(f"--manifest {str(path)!r} has no {split or ''} rows")
    return rows


def _pair_tensors(row: dict, res: int, crop: float, rng: np.random.Generator):
    """The photo and clay of ``row`` as ``[1, 3, res, res]`` in [-1, 1], cropped alike."""
    import torch

    from ..imageio import read_image, resize

    photo, clay = (read_image(row[k], channels=3) for k in ("conditioning_image", "image"))
    h, w = photo.shape[:2]
    c = rng.uniform(0, crop)
    ch, cw = int(round(h * (1 - c))), int(round(w * (1 - c)))
    y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    out = []
    for img in (photo, clay):
        img = resize(np.ascontiguousarray(img[y:y + ch, x:x + cw]), res, res)
        out.append(torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None] * 2 - 1)
    return out


def make_optimizer(params: list, cfg: FinetuneConfig) -> tuple[Any, str]:
    """Prodigy as in the recipe when installed, else AdamW; and its name."""
    import torch

    try:
        from prodigyopt import Prodigy
        return Prodigy(params, lr=cfg.lr, weight_decay=cfg.weight_decay, use_bias_correction=True,
                       safeguard_warmup=True), "prodigy"
    except ImportError:
        lr = 1e-4 if cfg.lr == 1.0 else cfg.lr
        return torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay), "adamw"


def finetune(base: str | os.PathLike, manifest: str | os.PathLike, out: str | os.PathLike,
             cfg: FinetuneConfig = FinetuneConfig(), *, device: str | None = None,
             progress: bool = True) -> dict[str, Any]:
    """Trains a LoRA on ``manifest``'s pairs and writes a translator folder to ``out``.

    Returns:
        ``{"steps", "loss_first", "loss_last", "optimizer", "trainable_parameters"}``.
    """
    import torch
    from diffusers import FluxPipeline
    from peft import LoraConfig
    from peft.utils import get_peft_model_state_dict
    from tqdm import tqdm

    from . import omini

    base = Path(base).resolve()
    spec = check_pipeline_folder(base)
    if spec.get("_class_name") != "FluxPipeline":
        raise ValueError(f"--base {str(base)!r} holds a {spec.get('_class_name')}; fine-tuning "
                         f"needs a FluxPipeline folder (FLUX.1-dev)")
    rows = read_manifest(manifest, cfg.split)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    dtype = torch.bfloat16 if device.startswith("cuda") else torch.float32
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    pipe = FluxPipeline.from_pretrained(str(base), local_files_only=True, torch_dtype=dtype).to(device)
    pipe.set_progress_bar_config(disable=True)
    for m in (pipe.vae, pipe.text_encoder, pipe.text_encoder_2, pipe.transformer):
        m.requires_grad_(False)
    tr = pipe.transformer
    tr.add_adapter(LoraConfig(r=cfg.rank, lora_alpha=cfg.alpha, init_lora_weights="gaussian",
                              target_modules=TARGET_MODULES))
    params = [p for p in tr.parameters() if p.requires_grad]
    for p in params:
        p.data = p.data.float()     # LoRA weights in float32 (the recipe's mixed precision)
    opt, opt_name = make_optimizer(params, cfg)
    texts: dict[str, tuple] = {}
    log = open(out / "train_log.jsonl", "w")
    losses = []
    try:
        for step in tqdm(range(cfg.steps), desc="finetune", unit="step", disable=not progress):
            row = rows[int(rng.integers(len(rows)))]
            prompt = "" if rng.random() < cfg.drop_text else row.get("text", cfg.prompt)
            if prompt not in texts:
                with torch.no_grad():
                    texts[prompt] = omini.text_embeddings(pipe, prompt,
                                                          max_sequence_length=cfg.max_sequence_length)
            photo, clay = _pair_tensors(row, cfg.resolution, cfg.crop, rng)
            if rng.random() < cfg.drop_image:
                photo = torch.zeros_like(photo)
            with torch.no_grad():
                x0, lh, lw = omini.encode_image(pipe, clay)
                cond, _, _ = omini.encode_image(pipe, photo)
            ids = omini.image_ids(pipe, 1, lh, lw, device, dtype)
            t = torch.sigmoid(torch.randn(1)).to(device)
            noise = torch.randn_like(x0)
            xt = (1 - t.view(-1, 1, 1)) * x0 + t.view(-1, 1, 1) * noise
            with torch.autocast(device_type="cuda", dtype=dtype, enabled=device.startswith("cuda")):
                v = omini.velocity(tr, xt.to(dtype), cond.to(dtype), t, ids, texts[prompt],
                                   cfg.guidance)
            loss = torch.nn.functional.mse_loss(v.float(), (noise - x0).float())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
            log.write(json.dumps({"step": step, "loss": losses[-1], "t": float(t)}) + "\n")
            if not math.isfinite(losses[-1]):
                raise FloatingPointError(f"finetune: the loss became {losses[-1]} at step {step}")
    finally:
        log.close()
    FluxPipeline.save_lora_weights(str(out), transformer_lora_layers=get_peft_model_state_dict(tr),
                                   weight_name=LORA_FILE)
    tcfg = TranslatorConfig(base=os.path.relpath(base, out.resolve()), kind="omini", lora=LORA_FILE,
                            prompt=cfg.prompt, resolution=cfg.resolution,
                            max_sequence_length=cfg.max_sequence_length)
    (out / TRANSLATOR_FILE).write_text(json.dumps(tcfg.to_json(), indent=1))
    (out / "finetune.json").write_text(json.dumps({**asdict(cfg), "optimizer": opt_name,
                                                   "manifest": str(Path(manifest).resolve()),
                                                   "pairs": len(rows)}, indent=1))
    return {"steps": cfg.steps, "loss_first": losses[0] if losses else None,
            "loss_last": losses[-1] if losses else None, "optimizer": opt_name,
            "trainable_parameters": int(sum(p.numel() for p in params))}


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    from ..cli import Parser, add_debug, add_quiet, fail, prog, unexpected

    d = FinetuneConfig()
    parser = Parser(prog=prog("finetune"), description=(
        "LoRA fine-tuning of FLUX, OminiControl-style, on (photo, clay) pairs from "
        "mi-claygs-pairs; the defaults are the paper's recipe. Writes a translator folder for "
        "--clay diffusion:DIR."))
    parser.add_argument("--base", required=True, metavar="DIR",
                        help="FluxPipeline folder (FLUX.1-dev in diffusers' layout, local)")
    parser.add_argument("--manifest", required=True, metavar="FILE",
                        help="pairs manifest (e.g. pairs/manifest.jsonl; its train rows are used)")
    parser.add_argument("--out", required=True, metavar="DIR", help="translator folder to write")
    for name in ("steps", "resolution", "rank", "seed"):
        parser.add_argument(f"--{name}", type=int, default=getattr(d, name),
                            help=f"(default: {getattr(d, name)})")
    for name in ("alpha", "lr", "drop_text", "drop_image"):
        parser.add_argument(f"--{name.replace('_', '-')}", type=float, default=getattr(d, name),
                            help=f"(default: {getattr(d, name)})")
    parser.add_argument("--max-sequence-length", type=int, default=d.max_sequence_length,
                        help=f"T5 tokens (default: {d.max_sequence_length})")
    parser.add_argument("--device", default=None, help="cuda or cpu (default: cuda when present)")
    parser.add_argument("--force", action="store_true", help="overwrite a translator in --out")
    add_quiet(parser, "no progress bar, no report")
    add_debug(parser)
    args = parser.parse_args(argv)
    if (Path(args.out) / TRANSLATOR_FILE).exists() and not args.force:
        fail(parser.prog, f"--out {args.out!r} already holds a translator; pass --force")
    cfg = FinetuneConfig(steps=args.steps, resolution=args.resolution, rank=args.rank,
                         seed=args.seed, alpha=args.alpha, lr=args.lr, drop_text=args.drop_text,
                         drop_image=args.drop_image, max_sequence_length=args.max_sequence_length)
    from .registry import ClayError

    try:
        res = finetune(args.base, args.manifest, args.out, cfg, device=args.device,
                       progress=not args.quiet)
    except (ClayError, ValueError) as err:
        fail(parser.prog, str(err))
    except ImportError as err:
        fail(parser.prog, f"{err}; install the translate extra: pip install \"mi-claygs[translate]\"")
    except Exception as err:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(parser.prog, err, args.debug)
    if not args.quiet:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
