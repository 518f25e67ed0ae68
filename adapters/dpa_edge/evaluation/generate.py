"""The evaluation's generation (`dpa_edge.evaluation.compare.compare`): every row's sequences, sampled the same way.

One sampler (EDGE's DDIM, overlap L/2, `make_sampler`), one guider per method (`make_guidance`)
with the same guidance scale, knobs and stitching. Generation shards the sequences over `accelerate` processes
(``accelerate launch -m dpa_edge.evaluate`` on GPUs, ``torchrun --nproc_per_node P -m dpa_edge.evaluate`` on CPUs);
each process runs a slice of the sequences and every process gathers them (`generate`); the processes score the rows
in turns (`in_turns`). Every sequence has its own initial-noise seed; the step noise (eta = 1) of a ``sample()`` call
is seeded by the call's first sequence, so the results depend on the process count and `CompareConfig.batch_size`
(how sequences are grouped into calls), and on nothing else (the model calls' chunks change them by float rounding
at most).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from accelerate import PartialState
from accelerate.utils import gather_object

from dpa_edge.generation.methods import make_guidance
from dpa_edge.generation.preset import edge_scheduler
from dpa_edge.generation.sampler import default_max_batch_size, make_model_fn
from dpa_edge.model.compile import resolve_dtype
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.representation import ROOT_CHANNELS, MinMaxNormalizer, rotation_projection, sampler_root_channels
from dpa_guidance import LongRangeSampler

if TYPE_CHECKING:
    from dpa_edge.data.windows import WindowSet
    from dpa_edge.evaluation.config import CompareConfig

__all__ = ["NOISE_SEED_OFFSET", "Conditions", "Generation", "GuidanceOf", "check_inputs", "generate", "make_sampler",
           "pair_conditions", "process_state"]

NOISE_SEED_OFFSET = 10_000_019
"""Per-call step-noise generators are seeded ``seed + NOISE_SEED_OFFSET + first sequence id``."""


@dataclass(frozen=True)
class Generation:
    """What every method's generation shares: the sampler, conditions and sizes."""

    sampler: LongRangeSampler
    class_ids: dict
    null: torch.Tensor
    feature_dim: int
    config: CompareConfig
    device: torch.device


def check_inputs(model: DanceDecoder, classes: Sequence[str], windows: WindowSet) -> None:
    """Refuse a model whose classes or segment length do not match the classes and the data windows."""
    if not model.is_class_conditional or model.config.num_classes != len(classes):
        raise ValueError(f"`model` must be class-conditioned on {len(classes)} classes ({list(classes)}), got "
                         f"num_classes={model.config.num_classes}")
    if windows.local_rotations.shape[1] != model.config.seq_len:
        raise ValueError(f"the data windows have {windows.local_rotations.shape[1]} frames, the model's segments "
                         f"{model.config.seq_len}")


def _latents(ids: Sequence[int], seed: int, shape: tuple[int, ...]) -> torch.Tensor:
    """Initial noise (len(ids), *shape), sequence i drawn from its own generator seeded ``seed + i``."""
    return torch.stack([torch.randn(shape, generator=torch.Generator().manual_seed(seed + i)) for i in ids])


Conditions = Callable[[list[int], tuple[str, str]], dict]
"""``(sequence ids, pair) -> sample() keyword arguments`` replacing source/target (a timeline, known frames)."""
GuidanceOf = Callable[[tuple[str, str]], Any]
"""``pair -> guider``: a guider per transition pair (`generate`'s ``guidance_of``)."""


def pair_conditions(setup: Generation, pair: tuple[str, str]) -> dict:
    """``sample()``'s source and target conditions of a transition pair."""
    return {"source": torch.tensor(setup.class_ids[pair[0]]), "target": torch.tensor(setup.class_ids[pair[1]])}


def _generate_chunk(setup: Generation, guidance, pair: tuple[str, str], ids: list[int],
                    conditions: Conditions | None = None) -> list[dict]:
    """One batched ``sample()`` call for sequences `ids` of one transition pair -> per-sequence records."""
    config, sampler = setup.config, setup.sampler
    shape = (config.num_segments, sampler.segment_length, setup.feature_dim)
    inputs = pair_conditions(setup, pair) if conditions is None else conditions(ids, pair)
    result = sampler.sample(
        **inputs, null=setup.null, num_segments=config.num_segments, batch_size=len(ids), feature_dim=setup.feature_dim,
        guidance=guidance, num_inference_steps=config.num_inference_steps, eta=config.eta,
        generator=torch.Generator().manual_seed(config.seed + NOISE_SEED_OFFSET + ids[0]),
        latents=_latents(ids, config.seed, shape).to(setup.device), progress=False,
    )
    keys = ("energy", "overlap_cost", "objective")
    return [
        {"id": i, "pair": list(pair), "sequence": result.sequence[b].float().cpu().numpy(),
         "weights": result.weights[:, b].float().cpu().numpy(),
         **{k: getattr(result, k)[:, b].float().cpu().numpy() for k in keys}}
        for b, i in enumerate(ids)
    ]


def generate(setup: Generation, method: str, jobs: list[tuple[int, tuple[str, str]]],
              conditions: Conditions | None = None, guidance_of: GuidanceOf | None = None) -> list[dict]:
    """Every sequence of `jobs` ((id, pair) pairs) under `method`, sharded over processes, sorted by id.

    `guidance_of` gives each pair its own guider instead (the paced rows: the pair's calibrated pace).
    """
    guidance = None if guidance_of is not None else make_guidance(method, setup.config.guidance_scale,
                                                                  setup.config.mdpa, setup.config.stitching)
    state = process_state()
    local: list[dict] = []
    with state.split_between_processes(jobs) as mine, torch.no_grad():
        for pair in dict.fromkeys(p for _, p in mine):
            ids = [i for i, p in mine if p == pair]
            pair_guidance = guidance if guidance_of is None else guidance_of(pair)
            for start in range(0, len(ids), setup.config.batch_size):
                local += _generate_chunk(setup, pair_guidance, pair, ids[start : start + setup.config.batch_size],
                                         conditions)
    return sorted(gather_object(local), key=lambda record: record["id"])


def in_turns(tasks: dict[str, Callable[[], Any]]) -> dict[str, tuple[Any, float]]:
    """Every task run once, task i on process i mod P: ``{name: (result, seconds)}`` on every process, in order.

    The scoring of the comparison's rows, shared out instead of queued on the main process while the others wait.
    """
    state = process_state()
    mine = {}
    for i, (name, task) in enumerate(tasks.items()):
        if i % state.num_processes == state.process_index:
            start = time.perf_counter()
            mine[name] = (task(), time.perf_counter() - start)
    done = {name: value for part in gather_object([mine]) for name, value in part.items()}
    return {name: done[name] for name in tasks}


def process_state() -> PartialState:
    """The `accelerate` process state; on a machine without CUDA, CPU processes (``torchrun``)."""
    return PartialState(cpu=not torch.cuda.is_available())


def make_sampler(model: DanceDecoder, normalizer: MinMaxNormalizer | None, config: CompareConfig) -> LongRangeSampler:
    """EDGE's DDIM sampler for `model`: overlap L/2, eps re-derived from the clipped x0 (stitching: the guidance's).

    With a normaliser and ``config.rotation_projection``, the x0 estimates' rotations are projected onto proper ones
    (`rotation_projection`), as in `dpa-motion`.
    """
    length = model.config.seq_len
    root_channels = ROOT_CHANNELS if normalizer is None else sampler_root_channels(normalizer)
    max_batch_size = default_max_batch_size(model) if config.max_batch_size is None else config.max_batch_size
    model_fn = make_model_fn(model, resolve_dtype(config.dtype, model.device))
    return LongRangeSampler(model_fn, edge_scheduler(), prediction_type="sample", segment_length=length,
                            overlap=length // 2, root_channels=root_channels,
                            max_batch_size=max_batch_size,
                            use_clipped_model_output=True,
                            denoised_fn=rotation_projection(normalizer)
                            if normalizer is not None and config.rotation_projection else None)
