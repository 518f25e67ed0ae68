"""ControlEnergyGuidance in a hand-written diffusers loop: a panorama whose left is one class, its right another.

A tiny class-conditional DiT is built from a config (random weights, no download) and denoises square
latent tiles. The wide latent (C, H, W) is cut along its width into K overlapping tiles; the tiles are
held as segments (B, K, W_tile, C, H), the width being the sequence axis, and ``denoise_segments`` moves the
width back to the last axis for the DiT. It takes the whole (B, K, L, *F) latents, unlike the sampler's
``model_fn(x, t, cond)`` on flattened (N, L, *F) segments (``dpa_guidance.sampling``). The guider is driven
the way diffusers' modular pipelines drive guiders (``set_state``, ``prepare_inputs``, ``prepare_models``,
``guider(batches)``), plus the extension that gives it the scheduler, the tile layout and the latents.
Runs in seconds on a CPU::

    PYTHONPATH=. python examples/diffusers_guider.py
"""

from __future__ import annotations

import torch
from diffusers import DDIMScheduler, DiTTransformer2DModel

from dpa_guidance import ControlEnergyGuidance, assemble_segments, slice_windows

NUM_CLASSES = 2
NULL_CLASS = NUM_CLASSES  # DiT's label table has one extra row: the dropped ("null") label
CHANNELS, TILE, OVERLAP, NUM_TILES, STEPS = 4, 8, 4, 4, 10
WIDTH = TILE + (NUM_TILES - 1) * (TILE - OVERLAP)


def tiny_dit(seed: int = 0) -> DiTTransformer2DModel:
    """A 10k-parameter DiT on (C, TILE, TILE) latents conditioned on NUM_CLASSES labels plus the null."""
    torch.manual_seed(seed)
    model = DiTTransformer2DModel(num_attention_heads=2, attention_head_dim=8, in_channels=CHANNELS,
                                  out_channels=CHANNELS, num_layers=1, sample_size=TILE, patch_size=2,
                                  num_embeds_ada_norm=NUM_CLASSES, norm_num_groups=1)
    return model.eval()


def denoise_segments(model: DiTTransformer2DModel, x: torch.Tensor, t: torch.Tensor,
                     label: torch.Tensor) -> torch.Tensor:
    """Segments (B, K, W, C, H) -> DiT on tiles (B*K, C, H, W) -> the eps prediction as (B, K, W, C, H)."""
    n = x.shape[0] * x.shape[1]
    tiles = x.flatten(0, 1).movedim(1, -1)  # width from dim 1 to the last axis
    eps = model(tiles, timestep=t.expand(n), class_labels=label.expand(n)).sample
    return eps.movedim(-1, 1).reshape(x.shape)


@torch.no_grad()
def main(seed: int = 0) -> torch.Tensor:
    """Sample one panorama (1, C, H, WIDTH) and print the tile weights of every step."""
    model = tiny_dit()
    scheduler = DDIMScheduler(prediction_type="epsilon", clip_sample=False)
    guider = ControlEnergyGuidance(guidance_scale=2.0, lam=1.0)
    guider.set_scheduler(scheduler, prediction_type="epsilon", eta=0.0)
    guider.set_layout(num_segments=NUM_TILES, segment_length=TILE, overlap=OVERLAP)
    scheduler.set_timesteps(STEPS)

    wide = torch.randn(1, CHANNELS, TILE, WIDTH, generator=torch.Generator().manual_seed(seed))
    x = slice_windows(wide.movedim(-1, 1), TILE, TILE - OVERLAP)  # (1, K, W_tile, C, H), overlaps shared
    labels = {"class_labels": (torch.tensor(0), torch.tensor(1), torch.tensor(NULL_CLASS))}  # source, target, null
    for i, t in enumerate(scheduler.timesteps):
        guider.set_state(i, STEPS, t, latents=x)
        batches = guider.prepare_inputs(labels)
        for batch in batches:
            guider.prepare_models(model)
            batch.noise_pred = denoise_segments(model, x, t, batch.class_labels)
            guider.cleanup_models(model)
        pred = guider(batches).pred  # the stitched mixed prediction
        x = guider.stitch(scheduler.step(pred, t, x).prev_sample)  # hard continuity constraint on the state
        record = guider.history[-1]
        weights = " ".join(f"{w:.3f}" for w in record.weights[0].tolist())
        print(f"step {i:2d}  t={int(t):4d}  weights [{weights}]  energy {record.energy.item():.4f}")

    for k in range(NUM_TILES - 1):
        if not torch.equal(x[:, k + 1, :OVERLAP], x[:, k, TILE - OVERLAP :]):
            raise AssertionError(f"tiles {k} and {k + 1} disagree on their overlap")
    panorama = assemble_segments(x, OVERLAP).movedim(1, -1)  # (1, C, H, WIDTH)
    print(f"overlaps agree; panorama {tuple(panorama.shape)}")
    return panorama


if __name__ == "__main__":
    main()
