"""Tiny randomly initialised diffusion pipelines, built from diffusers' and transformers' own
classes with tiny configurations and tokenizers made here (no hub), saved with
``save_pretrained`` in the layout real weights have: what the adapter's tests load."""

from __future__ import annotations

import json
from pathlib import Path


def _byte_chars() -> list[str]:
    """GPT-2/CLIP's printable stand-ins for the 256 byte values."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(0xA1, 0xAD)) + list(range(0xAE, 0x100))
    cs, n = bs[:], 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return [chr(c) for _, c in sorted(zip(bs, cs))]


def clip_tokenizer(folder: Path):
    """A byte-level CLIP tokenizer without merges (every byte a token)."""
    from transformers import CLIPTokenizer

    folder.mkdir(parents=True, exist_ok=True)
    chars = _byte_chars()
    vocab = {c: i for i, c in enumerate(chars)}
    vocab.update({c + "</w>": len(chars) + i for i, c in enumerate(chars)})
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n")
    return CLIPTokenizer(str(folder / "vocab.json"), str(folder / "merges.txt"),
                         model_max_length=77)


def t5_tokenizer():
    """A unigram T5 tokenizer over letters and a few words."""
    from transformers import T5Tokenizer

    vocab = [("<pad>", 0.0), ("</s>", 0.0), ("<unk>", 0.0), ("\u2581", -2.0)]
    vocab += [(c, -3.0) for c in "abcdefghijklmnopqrstuvwxyz,"]
    vocab += [("\u2581" + w, -1.0) for w in ("the", "same", "object", "as", "a", "white", "clay")]
    return T5Tokenizer(vocab=vocab, extra_ids=0, model_max_length=512)


def _clip_text(tok):
    from transformers import CLIPTextConfig, CLIPTextModel

    n = len(tok)
    return CLIPTextModel(CLIPTextConfig(vocab_size=n, hidden_size=32, intermediate_size=37,
                                        num_attention_heads=4, num_hidden_layers=2,
                                        max_position_embeddings=77, projection_dim=32,
                                        bos_token_id=n - 2, eos_token_id=n - 1, pad_token_id=n - 1))


def _vae():
    from diffusers import AutoencoderKL

    return AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4,
                         down_block_types=["DownEncoderBlock2D"] * 2,
                         up_block_types=["UpDecoderBlock2D"] * 2, block_out_channels=[8, 16],
                         layers_per_block=1, norm_num_groups=4, scaling_factor=1.5,
                         shift_factor=0.06, use_quant_conv=False, use_post_quant_conv=False)


def build_tiny_flux(path: Path, *, seed: int = 0) -> Path:
    """A ``FluxPipeline`` with one double and one single block (~0.1 M parameters)."""
    import torch
    from diffusers import FlowMatchEulerDiscreteScheduler, FluxPipeline, FluxTransformer2DModel
    from transformers import T5Config, T5EncoderModel

    torch.manual_seed(seed)
    tok, tok2 = clip_tokenizer(Path(path).parent / ".clip_vocab"), t5_tokenizer()
    t5 = T5EncoderModel(T5Config(vocab_size=len(tok2), d_model=32, d_ff=37, d_kv=8, num_layers=2,
                                 num_heads=4))
    transformer = FluxTransformer2DModel(patch_size=1, in_channels=16, num_layers=1,
                                         num_single_layers=1, attention_head_dim=16,
                                         num_attention_heads=2, joint_attention_dim=32,
                                         pooled_projection_dim=32, axes_dims_rope=[4, 4, 8],
                                         guidance_embeds=True)
    scheduler = FlowMatchEulerDiscreteScheduler(use_dynamic_shifting=True, base_shift=0.5,
                                                max_shift=1.15, base_image_seq_len=256,
                                                max_image_seq_len=4096, shift=3.0)
    pipe = FluxPipeline(scheduler=scheduler, vae=_vae(), text_encoder=_clip_text(tok),
                        tokenizer=tok, text_encoder_2=t5, tokenizer_2=tok2,
                        transformer=transformer)
    pipe.save_pretrained(str(path))
    return Path(path)


def build_tiny_img2img(path: Path, *, seed: int = 0) -> Path:
    """A ``StableDiffusionImg2ImgPipeline`` with a two-level UNet."""
    import torch
    from diffusers import EulerDiscreteScheduler, StableDiffusionImg2ImgPipeline, UNet2DConditionModel

    torch.manual_seed(seed)
    tok = clip_tokenizer(Path(path).parent / ".clip_vocab")
    unet = UNet2DConditionModel(sample_size=16, in_channels=4, out_channels=4, layers_per_block=1,
                                block_out_channels=(16, 32), norm_num_groups=8,
                                down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"),
                                up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
                                cross_attention_dim=32, attention_head_dim=4)
    pipe = StableDiffusionImg2ImgPipeline(vae=_vae(), text_encoder=_clip_text(tok), tokenizer=tok,
                                          unet=unet, scheduler=EulerDiscreteScheduler(steps_offset=1),
                                          safety_checker=None, feature_extractor=None,
                                          requires_safety_checker=False)
    pipe.save_pretrained(str(path))
    return Path(path)
