"""OminiControl-style spatially aligned conditioning on a FLUX transformer (diffusers' classes).

OminiControl (Tan et al. 2025) conditions FLUX on an image by appending the condition image's
latent tokens to the noisy image tokens: one token sequence [X; C_T; C_I] through the
multi-modal attention. For *spatially aligned* tasks (the paper's image-to-clay) the condition
tokens get the same 2-D rotary position ids as the image tokens they lie over. Here:

* :func:`velocity` runs ``FluxTransformer2DModel`` on ``[x; c]`` with ids ``[ids; ids]`` and
  returns the prediction for the ``x`` tokens (the condition tokens' outputs are dropped);
  the condition tokens share the timestep embedding (OminiControl's first release).
* :func:`sample` is the flow-matching Euler sampler of ``FluxPipeline`` (its scheduler, its
  resolution-dependent timestep shift) around :func:`velocity`.
* :func:`encode_image` / :func:`decode_latents`: images in [-1, 1] <-> packed latents.

LoRA adapters (peft, through diffusers' ``load_lora_weights`` / ``add_adapter``) act on every
token; OminiControl's own code can restrict some of them to the condition branch.
"""

from __future__ import annotations

from typing import Any


def encode_image(pipe: Any, image: Any) -> tuple[Any, int, int]:
    """Packed latents ``[B, N, 4C]`` of ``image`` ``[B, 3, H, W]`` in [-1, 1], and the latent
    height and width (the VAE's mean, shifted and scaled as FLUX expects)."""
    vae = pipe.vae
    lat = vae.encode(image.to(vae.device, vae.dtype)).latent_dist.mode()
    lat = (lat - (vae.config.shift_factor or 0.0)) * vae.config.scaling_factor
    b, c, h, w = lat.shape
    return pipe._pack_latents(lat, b, c, h, w), h, w


def decode_latents(pipe: Any, packed: Any, height: int, width: int) -> Any:
    """Images ``[B, 3, height, width]`` in [-1, 1] from packed latents."""
    vae = pipe.vae
    lat = pipe._unpack_latents(packed, height, width, pipe.vae_scale_factor)
    lat = lat / vae.config.scaling_factor + (vae.config.shift_factor or 0.0)
    return vae.decode(lat.to(vae.dtype), return_dict=False)[0].clamp(-1, 1)


def image_ids(pipe: Any, batch: int, lat_h: int, lat_w: int, device: Any, dtype: Any) -> Any:
    """Rotary position ids ``[N, 3]`` of the packed tokens of a ``lat_h x lat_w`` latent."""
    return pipe._prepare_latent_image_ids(batch, lat_h // 2, lat_w // 2, device, dtype)


def text_embeddings(pipe: Any, prompt: str, *, max_sequence_length: int) -> tuple[Any, Any, Any]:
    """``(T5 tokens [1, L, D], pooled CLIP [1, P], text ids [L, 3])`` of ``prompt``."""
    embeds, pooled, ids = pipe.encode_prompt(prompt=prompt, prompt_2=None,
                                             device=pipe.transformer.device,
                                             max_sequence_length=max_sequence_length)
    return embeds, pooled, ids


def velocity(transformer: Any, x: Any, cond: Any, t: Any, ids: Any, text: tuple[Any, Any, Any],
             guidance: float | None) -> Any:
    """The flow velocity for the noisy tokens ``x`` ``[B, N, D]`` given the condition tokens
    ``cond`` ``[B, N, D]`` (same position ``ids``) at times ``t`` ``[B]`` in [0, 1]."""
    import torch

    embeds, pooled, text_ids = text
    b, n = x.shape[:2]
    g = None
    if transformer.config.guidance_embeds:
        g = torch.full((b,), float(guidance if guidance is not None else 3.5), device=x.device,
                       dtype=x.dtype)
    out = transformer(hidden_states=torch.cat([x, cond.to(x.dtype)], 1), timestep=t.to(x.dtype),
                      guidance=g, pooled_projections=pooled.expand(b, -1),
                      encoder_hidden_states=embeds.expand(b, -1, -1), txt_ids=text_ids,
                      img_ids=torch.cat([ids, ids], 0), return_dict=False)[0]
    return out[:, :n]


def sample(pipe: Any, condition: Any, prompt: str, *, steps: int, guidance: float,
           generator: Any, max_sequence_length: int = 512) -> Any:
    """A clay image ``[1, 3, H, W]`` in [-1, 1] for the photo ``condition`` (same shape).

    Args:
        pipe: a loaded ``FluxPipeline`` (with any LoRA already attached).
        condition: the photo in [-1, 1]; H and W multiples of ``2 * pipe.vae_scale_factor``.
        prompt: the instruction.
        steps: Euler steps.
        guidance: FLUX's distilled guidance (used when the transformer embeds it).
        generator: a seeded ``torch.Generator`` (the initial noise).
        max_sequence_length: T5 tokens.
    """
    import numpy as np
    import torch
    from diffusers.pipelines.flux.pipeline_flux import calculate_shift, retrieve_timesteps

    transformer = pipe.transformer
    device, dtype = transformer.device, transformer.dtype
    with torch.no_grad():
        text = text_embeddings(pipe, prompt, max_sequence_length=max_sequence_length)
        cond, lh, lw = encode_image(pipe, condition)
        cond = cond.to(dtype)
        ids = image_ids(pipe, 1, lh, lw, device, dtype)
        c = pipe.vae.config.latent_channels
        noise = torch.randn((1, c, lh, lw), generator=generator, dtype=torch.float32).to(device, dtype)
        x = pipe._pack_latents(noise, 1, c, lh, lw)
        sched = pipe.scheduler.config
        mu = calculate_shift(x.shape[1], sched.get("base_image_seq_len", 256),
                             sched.get("max_image_seq_len", 4096), sched.get("base_shift", 0.5),
                             sched.get("max_shift", 1.15))
        timesteps, _ = retrieve_timesteps(pipe.scheduler, steps, device,
                                          sigmas=np.linspace(1.0, 1.0 / steps, steps), mu=mu)
        for t in timesteps:
            v = velocity(transformer, x, cond, (t / 1000).expand(1), ids, text, guidance)
            x = pipe.scheduler.step(v, t, x, return_dict=False)[0]
        h = lh * pipe.vae_scale_factor
        w = lw * pipe.vae_scale_factor
        return decode_latents(pipe, x, h, w)
