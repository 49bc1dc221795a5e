"""``diffusion:PATH``: clay images from an image-conditioned diffusion model on this machine.

``PATH`` is a diffusers pipeline folder (``save_pretrained`` layout: ``model_index.json`` and
one folder per component) or a translator folder holding ``translator.json`` (what
``python -m mi_claygs.clay.finetune`` writes: the base pipeline's folder, a LoRA file, the
sampling settings). Two kinds of pipeline:

``omini``
    a ``FluxPipeline`` (FLUX.1) run OminiControl-style (:mod:`.omini`): the photo's latent
    tokens appended to the noisy tokens with the same positions; LoRA from
    ``pytorch_lora_weights.safetensors`` (diffusers' LoRA format, e.g. OminiControl's).
``img2img``
    any diffusers image-to-image pipeline (``AutoPipelineForImage2Image``: Stable Diffusion,
    SDXL, FLUX img2img, ...), called with the photo, the prompt and ``strength``.

Weights are read from local files only (``local_files_only=True``: no hub at run time); CUDA
when present, else the CPU. Each view gets a fixed seed (from the translator's seed and the
view's key); results are cached by image content, model and settings
(``~/.cache/mi_claygs/translations``), and laid out as a ``folder:`` clay folder
(``<split>/<name>.png``), so ``+paste`` keeps the photo's background as ``folder+paste`` does.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .registry import ClayError

TRANSLATOR_FILE = "translator.json"
LORA_FILE = "pytorch_lora_weights.safetensors"
KINDS = ("omini", "img2img")
DEFAULT_CACHE = "~/.cache/mi_claygs/translations"
PROMPT = "the same object as a white matte clay sculpture, same view, same background"
WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".ckpt", ".pth")


@dataclass(frozen=True)
class TranslatorConfig:
    """How a photo is translated (``translator.json``; paths relative to its folder).

    Attributes:
        base: the diffusers pipeline folder.
        kind: ``'omini'`` or ``'img2img'`` (``None``: from ``model_index.json``'s class).
        lora: a LoRA ``.safetensors`` file (diffusers format) or ``None``.
        lora_scale: the LoRA's weight.
        prompt: the instruction.
        steps: sampling steps.
        guidance: FLUX guidance (omini) or classifier-free guidance scale (img2img).
        strength: img2img noise strength (1 = ignore the photo's pixels but its layout).
        resolution: the long side the model sees (multiples of 16; OminiControl: 512).
        seed: base seed; each view's seed derives from it and the view's key.
        max_sequence_length: T5 tokens of the prompt (omini).
    """

    base: str
    kind: str | None = None
    lora: str | None = None
    lora_scale: float = 1.0
    prompt: str = PROMPT
    steps: int = 28
    guidance: float = 3.5
    strength: float = 0.8
    resolution: int = 512
    seed: int = 0
    max_sequence_length: int = 512

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def check_pipeline_folder(base: Path) -> dict[str, Any]:
    """``model_index.json`` of ``base``; a ClayError naming what is missing otherwise."""
    index = base / "model_index.json"
    if not index.is_file():
        raise ClayError(f"--clay diffusion:{base}: no model_index.json there; PATH must be a "
                        f"diffusers pipeline folder (pipe.save_pretrained(PATH), or a downloaded "
                        f"FLUX.1-dev snapshot) or a folder with {TRANSLATOR_FILE}. Nothing is "
                        f"downloaded at run time.")
    spec = json.loads(index.read_text())
    missing = []
    for name, value in spec.items():
        if name.startswith("_") or not isinstance(value, list) or value[0] is None:
            continue
        folder = base / name
        if not folder.is_dir():
            missing.append(f"{name}/")
        elif value[1] not in ("FlowMatchEulerDiscreteScheduler",) and \
                "tokenizer" not in name.lower() and "scheduler" not in name.lower() and \
                not any(p.suffix in WEIGHT_SUFFIXES for p in folder.rglob("*")):
            missing.append(f"{name}/ (no weight file)")
    if missing:
        raise ClayError(f"--clay diffusion:{base}: the pipeline's weights are incomplete, missing "
                        f"{missing}; copy the whole model folder (e.g. every file of FLUX.1-dev)")
    return spec


def load_config(path: str | os.PathLike) -> TranslatorConfig:
    """The translator at ``path`` (a translator folder or a pipeline folder)."""
    path = Path(os.path.expanduser(str(path)))
    if not path.exists():
        raise ClayError(f"--clay diffusion:{path}: no such folder; point it at a diffusers "
                        f"pipeline folder or a translator folder ({TRANSLATOR_FILE})")
    file = path / TRANSLATOR_FILE
    if file.is_file():
        d = json.loads(file.read_text())
        cfg = TranslatorConfig(**{k: v for k, v in d.items()
                                  if k in TranslatorConfig.__dataclass_fields__})
        base = (path / cfg.base).resolve()
        lora = str((path / cfg.lora).resolve()) if cfg.lora else None
        cfg = replace(cfg, base=str(base), lora=lora)
    else:
        lora = path / LORA_FILE
        cfg = TranslatorConfig(base=str(path.resolve()),
                               lora=str(lora.resolve()) if lora.is_file() else None)
    spec = check_pipeline_folder(Path(cfg.base))
    if cfg.kind is None:
        cfg = replace(cfg, kind="omini" if spec.get("_class_name") == "FluxPipeline" else "img2img")
    if cfg.kind not in KINDS:
        raise ClayError(f"{file}: kind {cfg.kind!r} must be one of {list(KINDS)}")
    if cfg.lora and not Path(cfg.lora).is_file():
        raise ClayError(f"--clay diffusion:{path}: LoRA file {cfg.lora!r} does not exist")
    return cfg


def fingerprint(cfg: TranslatorConfig) -> str:
    """A key of the model and its settings: the settings, every base file's name, size and
    modification time (hashing 30 GB of weights would take minutes), the LoRA's bytes."""
    h = hashlib.sha256(json.dumps(cfg.to_json(), sort_keys=True).encode())
    base = Path(cfg.base)
    for p in sorted(base.rglob("*")):
        if p.is_file():
            st = p.stat()
            h.update(f"{p.relative_to(base)}:{st.st_size}:{st.st_mtime_ns}".encode())
    if cfg.lora:
        h.update(Path(cfg.lora).read_bytes())
    return h.hexdigest()[:16]


def view_seed(cfg: TranslatorConfig, key: str) -> int:
    """The fixed seed of the view ``key`` (``train/r_3``)."""
    return int(hashlib.sha256(f"{cfg.seed}:{key}".encode()).hexdigest()[:8], 16)


def model_size(width: int, height: int, resolution: int, multiple: int = 16) -> tuple[int, int]:
    """The size the model sees: the long side ``resolution``, both sides multiples of ``multiple``."""
    s = resolution / max(width, height)
    return (max(multiple, int(round(width * s / multiple)) * multiple),
            max(multiple, int(round(height * s / multiple)) * multiple))


class Translator:
    """A loaded pipeline that turns sRGB photos into sRGB clay images.

    Args:
        cfg: what to load (:func:`load_config`).
        device: ``'cuda'``, ``'cpu'`` or ``None`` (CUDA when available).
    """

    def __init__(self, cfg: TranslatorConfig, *, device: str | None = None) -> None:
        import torch

        self.cfg = cfg
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.dtype = torch.bfloat16 if self.device.startswith("cuda") else torch.float32
        if cfg.kind == "omini":
            from diffusers import FluxPipeline as cls
        else:
            from diffusers import AutoPipelineForImage2Image as cls
        try:
            self.pipe = cls.from_pretrained(cfg.base, local_files_only=True, torch_dtype=self.dtype)
        except (OSError, ValueError) as e:
            raise ClayError(f"--clay diffusion: cannot load the pipeline in {cfg.base!r} from "
                            f"local files ({str(e).splitlines()[0][:200]})") from None
        self.pipe.set_progress_bar_config(disable=True)
        if cfg.lora:
            self.pipe.load_lora_weights(str(Path(cfg.lora).parent), weight_name=Path(cfg.lora).name,
                                        adapter_name="clay")
            self.pipe.set_adapters(["clay"], adapter_weights=[cfg.lora_scale])
        self.pipe.to(self.device)
        self.fingerprint = fingerprint(cfg)

    def translate(self, photo: np.ndarray, seed: int) -> np.ndarray:
        """The clay image ``[H, W, 3]`` (sRGB in [0, 1]) of ``photo`` ``[H, W, 3]`` (sRGB)."""
        import torch

        from ..imageio import resize

        h, w = photo.shape[:2]
        mw, mh = model_size(w, h, self.cfg.resolution)
        x = np.clip(resize(np.asarray(photo[:, :, :3], np.float32), mw, mh), 0, 1)
        gen = torch.Generator("cpu").manual_seed(int(seed))
        if self.cfg.kind == "omini":
            from .omini import sample

            t = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None] * 2 - 1
            out = sample(self.pipe, t.to(self.device, self.dtype), self.cfg.prompt,
                         steps=self.cfg.steps, guidance=self.cfg.guidance, generator=gen,
                         max_sequence_length=self.cfg.max_sequence_length)
            y = ((out[0].float().cpu().numpy().transpose(1, 2, 0) + 1) / 2)
        else:
            from PIL import Image

            img = Image.fromarray((x * 255 + 0.5).astype(np.uint8))
            y = self.pipe(prompt=self.cfg.prompt, image=img, strength=self.cfg.strength,
                          num_inference_steps=self.cfg.steps, guidance_scale=self.cfg.guidance,
                          generator=gen, output_type="np").images[0]
        return np.clip(resize(np.asarray(y, np.float32), w, h), 0, 1)
