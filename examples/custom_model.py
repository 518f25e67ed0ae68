"""M-DPA on your own model: any ``model_fn(x, t, cond) -> prediction`` plugs into the long-range sampler.

Here the model is an exact Gaussian toy with two classes (means -1 and +1 on channel 0); swap in your own
network (it may return a tensor, a diffusers output with ``.sample`` or a tuple). Runs in a few seconds on a CPU.
"""

import torch
from diffusers import DDIMScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, ScheduleGuidance
from dpa_guidance.testing import GaussianClassModel

L, D, K = 16, 2, 5  # frames per segment, channels, segments
scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=False)
toy = GaussianClassModel(torch.tensor([[-1.0, 0.0], [1.0, 0.5]]), L, prediction_type="epsilon",
                         alphas_cumprod=scheduler.alphas_cumprod)


def model_fn(x, t, cond):
    """x (N, L, D) noisy segments, t (N,) timesteps, cond (N,) class ids with -1 = unconditional."""
    return toy(x, t, cond)  # the model's native prediction (eps here), shaped like x


sampler = LongRangeSampler(model_fn, scheduler, segment_length=L, overlap=L // 2)
for name, guidance in {"M-DPA": ControlEnergyGuidance(guidance_scale=2.0), "Sine": ScheduleGuidance("sine")}.items():
    result = sampler.sample(source=torch.tensor(0), target=torch.tensor(1), null=torch.tensor(-1), num_segments=K,
                            feature_dim=D, guidance=guidance, num_inference_steps=30,
                            generator=torch.Generator().manual_seed(0), progress=False)
    means = result.segments[0, :, :, 0].mean(dim=1)  # channel 0 per segment: travels from -1 to +1
    print(f"{name:6s} final weights {[round(w, 2) for w in result.weights[-1, 0].tolist()]}  "
          f"segment means {[round(m, 2) for m in means.tolist()]}  "
          f"control energy (sum over steps) {result.energy[:, 0].sum():.3f}")

# A batch of different transitions: with per_sample=True every condition has a leading batch axis (1: shared).
result = sampler.sample(source=torch.tensor([0, 1]), target=torch.tensor([1, 0]), null=torch.tensor([-1]),
                        num_segments=K, batch_size=2, feature_dim=D, num_inference_steps=30, per_sample=True,
                        generator=torch.Generator().manual_seed(0), progress=False)
for b, means in enumerate(result.segments[:, :, :, 0].mean(dim=2).tolist()):
    print(f"per-sample {b}: segment means {[round(m, 2) for m in means]}")
