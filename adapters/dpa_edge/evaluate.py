"""The paper's evaluation (section 5.3, Table 1, section 6) and what it does not measure.

`compare` runs Ground Truth, Linear, Sigmoid, Sine, M-DPA (exact, the default solver) and M-DPA (Adam, the
paper's solver) with one model, one sampler (EDGE's DDIM, hard stitching, overlap L/2), one guidance scale
and the same seeds, segments and stitching for every method. The protocol:

- N clips = windows after slicing: each long sequence of K segments (overlap L/2) is cross-fade assembled
  and re-sliced into single-segment windows with stride L/2, which gives K windows per sequence (the
  paper's ceil(N / (2K-1)) holds without overlap); ceil(N / K) sequences are drawn and the first N windows
  kept. Sequences cycle over the transition pairs (source class -> each target class).
- Ground truth: windows of the held-out split, balanced over the classes the generated windows cover, each
  class's pool split into two disjoint halves (alternating blocks of consecutive windows); the reference
  draw comes from one half and the Ground Truth row's draw from the other, with replacement when a half is
  smaller than the draw (said in the output).
  The pairs, counts, draws, seam and gradualness rules are `dpa_edge.protocol`'s (re-exported here).
- Features from FK joint positions, root-relative, Y-up (`dpa_edge.metrics`), frame time 1/fps of the data
  by default (``frame_time="reference"``: the references' 1/60); every FID is printed with its counts.
- Beyond the paper: a classifier's target probability along each sequence (`dpa_edge.classifier`: source
  probability at the start, target probability at the end, monotonicity within a tolerance, the 10%-90% rise
  length), the joint-velocity jump at segment seams as a percentile of the data's frame-to-frame
  distribution, and control energy, overlap cost and objective per denoising step.
- Seam shape (`_seam_shape_scores`): FlowMDM's peak jerk ``pj`` and area under the jerk ``auj`` (Barquero et al.,
  CVPR 2024; metres / frame^3, 30-frame windows (L if shorter) centred on the seams, AUJ against the level
  ``config.jerk_level`` of the reference draw), the seam/interior ratio of the root-relative joint acceleration
  ``seam_accel_ratio`` (median over sequences) and its profile ``accel_profile`` (the ``seams.png`` figure). The
  Ground Truth row is measured at the pseudo-seam L // 2 of its windows, where the re-sliced windows hold the seams.

Protocol options for diagnosis (`benchmarks/results/compare_held_target.md`): ``hold_target=2``
(``--hold-target 2``) holds the target over the last two segments for every method, so the whole last window is
the target as the whole first one is the source (hard stitching gives the paper's pinned last segment only its
last L - o frames); the ``step`` row (``--methods ... step``) switches to the target right after the source
segment, the abrupt reference that per-window FID rewards. ``share_matched=True`` (``--share-matched``) also
scores every row against data windows with the class mix the classifier reads in its own windows
(`share_matched_draw`), which separates how data-like the windows are from which classes they show. A second
transition instrument (``fine_classifier``, ``--fine-classifier DIR``): a classifier trained on 10-frame pieces of
the training windows, slid with that window, scores every row's transition again (``fine`` in each row, its own
gradualness against linear's); the 30-frame instrument averages a whole segment, so a hard switch passes its rule.
``stitching="average"`` (``--stitching average``) averages the overlapping predictions of every method instead of
copying segment k's tail into k+1's head (`benchmarks/results/compare_average_stitching.md`).

Generation shards the sequences over `accelerate` processes (``accelerate launch -m dpa_edge.evaluate`` on
GPUs, ``torchrun --nproc_per_node P -m dpa_edge.evaluate`` on CPUs); each process runs a slice of the
sequences, the main process gathers, scores and writes. Every sequence has its own initial-noise seed; the
step noise (eta = 1) of a ``sample()`` call is seeded by the call's first sequence, so the results depend on
the process count and `CompareConfig.batch_size` (how sequences are grouped into calls), and on nothing else.

Two optional rows (issue 9), both M-DPA with the exact solver, the same knobs, sampler, stitching, seeds and N, and
scored by the same functions as every method:

- ``mdpa-timeline`` (`CompareConfig.timeline`, ``--timeline a,b,c``): every sequence travels through three or more
  classes, waypoints evenly spaced (0, K//2, K-1 for three) or given (``--timeline a:0,b:3,c:6``). Its GT is the
  comparison's draw when its classes are among the compared ones, else its own draw balanced over its classes
  (the row's ``gt`` says which). Plus per waypoint the classifier's mean probability of the waypoint's class on
  the waypoint's segment and the fraction of sequences whose argmax there is that class (``waypoints``), also on
  the segment's own last L - o frames (its first o are the previous segment's mix, by hard stitching). Its
  transition metrics take the first -> last class; it has no gradualness (no linear row of that pair).
- ``mdpa-continuation`` (`CompareConfig.continuation`, ``--continuation``): the transition pairs as for the other
  rows, each sequence continuing a real clip: a held-out window of the source class from the GT row's half (disjoint
  from the reference draw), held as known frames (`dpa_guidance.KnownFrames`) over the whole first segment, as
  ``dpa-motion transition --continue-from`` does (its last L frames, the final residual blended into the next
  o = L/2 generated frames), so generation starts at frame L. So one of
  the K re-sliced windows of each sequence is the clip itself. Plus the velocity jump at the clip/generation
  boundary (frame L) as a percentile of the data's distribution (``boundary_*``) and how far the output's known
  frames are from the clip (``known_max_error``: joint positions in metres, frame-0 root at the horizontal origin;
  ``known_max_error_features``: in the model's space; the normaliser clips data outside its training range).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from accelerate import PartialState
from accelerate.utils import gather_object

from dpa_edge import metrics
from dpa_edge.checkpoint import load_model_with_normalizer
from dpa_edge.classifier import (
    MIN_RISE,
    RISE_LEVELS,
    MotionClassifier,
    accuracy,
    sequence_probabilities,
    train_classifier,
    transition_metrics,
    window_positions,
)
from dpa_edge.data.windows import WindowSet, cut_windows
from dpa_edge.export import pad_to_smpl_24
from dpa_edge.model import DanceDecoder
from dpa_edge.protocol import (
    GRADUAL_FRACTION,
    JERK_WINDOW,
    SEAM_RADIUS,
    acceleration_profile,
    area_under_jerk,
    continuation_clips,
    gradualness,
    ground_truth_draws,
    jerk_curve,
    jerk_level,
    peak_jerk,
    protocol_counts,
    seam_acceleration_ratio,
    seam_frames,
    seam_metrics,
    share_matched_draw,
    timeline_waypoints,
    transition_pairs,
    velocity_jumps,
)
from dpa_edge.report import EXTRA_ROWS, LABELS, format_table, plot_figures, plot_seams, write_json
from dpa_edge.representation import (
    FPS,
    ROOT_CHANNELS,
    MinMaxNormalizer,
    features_to_positions,
    motion_to_features,
    num_joints_from_features,
    sampler_root_channels,
)
from dpa_edge.sampling import DEFAULT_STITCHING, make_model_fn, null_condition
from dpa_guidance import (
    ControlEnergyGuidance,
    KnownFrames,
    LongRangeSampler,
    ScheduleGuidance,
    edge_scheduler,
    slice_windows,
)
from dpa_guidance.energy import STITCHINGS, check_stitching

__all__ = [
    "EXTRA_ROWS",
    "FRAME_TIMES",
    "METHODS",
    "DIAGNOSTIC_METHODS",
    "CompareConfig",
    "build_parser",
    "clip_classes",
    "compare",
    "continuation_clips",
    "ground_truth_draws",
    "main",
    "gradualness",
    "make_guidance",
    "parse_timeline_arg",
    "protocol_counts",
    "seam_frames",
    "seam_metrics",
    "share_matched_draw",
    "timeline_waypoints",
    "transition_pairs",
    "velocity_jumps",
    "waypoint_recognition",
]

METHODS = ("linear", "sigmoid", "sine", "mdpa", "mdpa-adam")
DIAGNOSTIC_METHODS = ("step",)
"""Rows run only on request: ``step`` switches to the target right after the source segment (the abrupt
reference that per-window FID rewards; `benchmarks/fid_vs_source_share.py`)."""
FRAME_TIMES = ("data", "reference")
FINE_FRAMES = 10
"""Default window of the fine transition instrument (`compare`'s ``fine_classifier``): a third of a second."""
DEFAULT_MDPA = {"lam": 10.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"}
"""M-DPA's knobs in the evaluation and `dpa-motion`: the validation sweep's choice under crossfade stitching
(`benchmarks/results/sweep_mdpa_crossfade.md`; the junction cost, swept at 1, 10 and 100, did not help FID: 0)."""
"""M-DPA's knobs for the evaluation, chosen by ``benchmarks/sweep_mdpa.py`` on the training split of the shipped
default model (``benchmarks/results/sweep_mdpa.md``): ControlEnergyGuidance's defaults without the trust region
(the global minimiser of each step's objective)."""


@dataclass(frozen=True)
class CompareConfig:
    """Settings of `compare`; ``asdict`` of it goes into the JSON's ``config``.

    Args:
        num_clips: N, windows after slicing per method (and GT clips per draw).
        seed: the first sequence seed (sequence i uses seed + i); also seeds the GT draws.
        num_segments: K segments per long sequence.
        source: the source class (default ``"everyday"`` if the model has it, else its first class).
        targets: target classes (default every other class).
        guidance_scale: the CFG weight of every method (EDGE's 2).
        mdpa: M-DPA's knobs (`DEFAULT_MDPA` keys), for both solvers (the Adam solver ignores trust_region).
        num_inference_steps, eta: EDGE's DDIM (50 steps, eta 1).
        frame_time: ``"data"`` (1/fps of the data) or ``"reference"`` (1/60, the references').
        feature_set: ``"aist"`` (the references') or ``"paper"`` (the reconstruction).
        diversity_pairs: ``None`` for all pairs (Bailando), else the number of sampled pairs.
        batch_size: sequences per ``sample()`` call; max_batch_size: segments per model call.
        gt_block: consecutive data windows per block of the disjoint GT halves.
        monotone_tolerance: largest drop of the mean target-probability curve still counted as monotone.
        methods: the methods to run (a subset of `METHODS` + `DIAGNOSTIC_METHODS`).
        hold_target: the last ``hold_target`` segments are the target for every method. 1 (default) pins the last
            segment only, as the paper does; its first o frames are then the previous segment's mix (hard
            stitching copies tails into heads), so the target holds L - o frames while the source holds L. 2 makes
            the ends symmetric (the whole last window is the target); the schedules then run over the first K - 1
            segments. Not with the optional rows.
        timeline: class names of the ``mdpa-timeline`` row (3 to K of them; None: no such row).
        timeline_segments: their waypoint segments (default evenly spaced, `timeline_waypoints`).
        continuation: add the ``mdpa-continuation`` row (held-out source clips continued).
        share_matched: also score every row against a GT draw with the class mix the classifier reads in its
            windows (``fid_k_matched``, ``fid_m_matched``; `share_matched_draw`).
        stitching: how every method's mixed predictions agree on the overlaps (`dpa_guidance.stitching`):
            ``"crossfade"`` (default, `DEFAULT_STITCHING`), ``"average"`` or ``"copy"`` (EDGE's, the paper's:
            segment k's tail overwrites k+1's head).
    """

    num_clips: int = 1000
    seed: int = 0
    num_segments: int = 5
    source: str | None = None
    targets: tuple[str, ...] | None = None
    guidance_scale: float = 2.0
    mdpa: dict = field(default_factory=lambda: dict(DEFAULT_MDPA))
    num_inference_steps: int = 50
    eta: float = 1.0
    frame_time: str = "data"
    feature_set: str = "aist"
    diversity_pairs: int | None = None
    batch_size: int = 64
    max_batch_size: int | None = 1024
    gt_block: int = 6
    monotone_tolerance: float = 0.1
    methods: tuple[str, ...] = METHODS
    timeline: tuple[str, ...] | None = None
    timeline_segments: tuple[int, ...] | None = None
    continuation: bool = False
    hold_target: int = 1
    share_matched: bool = False
    stitching: str = DEFAULT_STITCHING

    def __post_init__(self) -> None:
        for name in ("num_clips", "num_segments", "num_inference_steps", "batch_size", "gt_block"):
            if int(getattr(self, name)) < (2 if name in ("num_clips", "num_segments") else 1):
                raise ValueError(f"`{name}` is too small, got {getattr(self, name)}")
        if int(self.seed) < 0:  # numpy's generators take seeds >= 0 only
            raise ValueError(f"`seed` must be >= 0, got {self.seed}")
        check_stitching(self.stitching)
        if self.frame_time not in FRAME_TIMES:
            raise ValueError(f"`frame_time` must be one of {FRAME_TIMES}, got {self.frame_time!r}")
        if self.feature_set not in metrics.FEATURE_SETS:
            raise ValueError(f"`feature_set` must be one of {metrics.FEATURE_SETS}, got {self.feature_set!r}")
        unknown = [m for m in self.methods if m not in METHODS + DIAGNOSTIC_METHODS]
        if unknown or not self.methods:
            raise ValueError(f"`methods` must be a non-empty subset of {METHODS + DIAGNOSTIC_METHODS}, "
                             f"got {list(self.methods)}")
        if not 1 <= int(self.hold_target) <= self.num_segments - 2:
            raise ValueError(f"`hold_target` must be 1 .. K - 2 = {self.num_segments - 2} (at least one segment "
                             f"between the source and the held target), got {self.hold_target}")
        if self.hold_target > 1 and (self.timeline is not None or self.continuation):
            raise ValueError("`hold_target` > 1 cannot be combined with the timeline or continuation rows")
        optional = {"warm_start", "prior_weight", "reference_schedule", "energy_weight", "junction_weight"}
        extra = sorted(set(self.mdpa) - set(DEFAULT_MDPA) - optional)
        if extra:
            raise ValueError(f"`mdpa` takes {sorted(DEFAULT_MDPA)} (+ {', '.join(sorted(optional))}), got {extra}")
        if self.timeline is not None:
            timeline_waypoints(self.timeline, self.num_segments, self.timeline_segments)
        elif self.timeline_segments is not None:
            raise ValueError("`timeline_segments` needs `timeline` (the class names of the waypoints)")


# generation

NOISE_SEED_OFFSET = 10_000_019
"""Per-call step-noise generators are seeded ``seed + NOISE_SEED_OFFSET + first sequence id``."""


def make_guidance(method: str, guidance_scale: float = 2.0, mdpa: dict | None = None,
                  stitching: str = DEFAULT_STITCHING) -> ControlEnergyGuidance | ScheduleGuidance:
    """The guider of a method of `METHODS`, all with the same guidance scale.

    Args:
        method: ``"linear"``, ``"sigmoid"``, ``"sine"`` (heuristic schedules), ``"mdpa"`` (exact solver) or
            ``"mdpa-adam"`` (the paper's 20 Adam steps); ``"step"`` (`DIAGNOSTIC_METHODS`).
        guidance_scale: the CFG weight.
        mdpa: M-DPA's knobs (default `DEFAULT_MDPA`); heuristics take its lam and energy_weighting so that
            their recorded objective is the same J.
        stitching: `dpa_guidance.stitching.STITCHINGS`, the same for every method.

    Returns:
        The guider.
    """
    mdpa = dict(DEFAULT_MDPA if mdpa is None else mdpa)
    if method not in METHODS + DIAGNOSTIC_METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS + DIAGNOSTIC_METHODS}")
    if method in ("linear", "sigmoid", "sine", "step"):
        return ScheduleGuidance(method, guidance_scale=guidance_scale, lam=mdpa.get("lam", 1.0),
                                energy_weighting=mdpa.get("energy_weighting", DEFAULT_MDPA["energy_weighting"]),
                                stitching=stitching)
    if method == "mdpa-adam":
        mdpa.pop("trust_region", None)
        return ControlEnergyGuidance(guidance_scale=guidance_scale, solver="adam", stitching=stitching, **mdpa)
    return ControlEnergyGuidance(guidance_scale=guidance_scale, solver="exact", stitching=stitching, **mdpa)


@dataclass(frozen=True)
class _Generation:
    """What every method's generation shares: the sampler, conditions and sizes."""

    sampler: LongRangeSampler
    class_ids: dict
    null: torch.Tensor
    feature_dim: int
    config: CompareConfig
    device: torch.device


def _latents(ids: Sequence[int], seed: int, shape: tuple[int, ...]) -> torch.Tensor:
    """Initial noise (len(ids), *shape), sequence i drawn from its own generator seeded ``seed + i``."""
    return torch.stack([torch.randn(shape, generator=torch.Generator().manual_seed(seed + i)) for i in ids])


Conditions = Callable[[list[int], tuple[str, str]], dict]
"""``(sequence ids, pair) -> sample() keyword arguments`` replacing source/target (a timeline, known frames)."""


def _pair_conditions(setup: _Generation, pair: tuple[str, str]) -> dict:
    """``sample()``'s source and target conditions of a transition pair."""
    return {"source": torch.tensor(setup.class_ids[pair[0]]), "target": torch.tensor(setup.class_ids[pair[1]])}


def _held_target_conditions(setup: _Generation, hold: int) -> Conditions:
    """Conditions that hold the target over the last `hold` segments: the timeline source:0, target:K-h, target:K-1."""
    K = setup.config.num_segments

    def conditions(ids: list[int], pair: tuple[str, str]) -> dict:
        source, target = (torch.tensor(setup.class_ids[c]) for c in pair)
        return {"timeline": [(source, 0), (target, K - hold), (target, K - 1)]}

    return conditions


def _generate_chunk(setup: _Generation, guidance, pair: tuple[str, str], ids: list[int],
                    conditions: Conditions | None = None) -> list[dict]:
    """One batched ``sample()`` call for sequences `ids` of one transition pair -> per-sequence records."""
    config, sampler = setup.config, setup.sampler
    shape = (config.num_segments, sampler.segment_length, setup.feature_dim)
    inputs = _pair_conditions(setup, pair) if conditions is None else conditions(ids, pair)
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


def _generate(setup: _Generation, method: str, jobs: list[tuple[int, tuple[str, str]]],
              conditions: Conditions | None = None) -> list[dict]:
    """Every sequence of `jobs` ((id, pair) pairs) under `method`, sharded over processes, sorted by id."""
    guidance = make_guidance(method, setup.config.guidance_scale, setup.config.mdpa, setup.config.stitching)
    state = process_state()
    local: list[dict] = []
    with state.split_between_processes(jobs) as mine, torch.no_grad():
        for pair in dict.fromkeys(p for _, p in mine):
            ids = [i for i, p in mine if p == pair]
            for start in range(0, len(ids), setup.config.batch_size):
                local += _generate_chunk(setup, guidance, pair, ids[start : start + setup.config.batch_size],
                                         conditions)
    return sorted(gather_object(local), key=lambda record: record["id"])


def process_state() -> PartialState:
    """The `accelerate` process state; on a machine without CUDA, CPU processes (``torchrun``)."""
    return PartialState(cpu=not torch.cuda.is_available())


# scoring


def _feature_fps(config: CompareConfig) -> float:
    """The kinetic features' frame rate: the data's, or the references' 60."""
    return FPS if config.frame_time == "data" else 1 / metrics.REFERENCE_FRAME_TIME


def _features(clips_z_up: np.ndarray, config: CompareConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(kinetic, geometric, Y-up root-relative positions)`` of (N, L, J, 3) Z-up clips."""
    positions = metrics.to_feature_frame(clips_z_up, up="z")
    kinetic, geometric = metrics.extract_features(positions, config.feature_set, fps=_feature_fps(config))
    return kinetic, geometric, positions


def _distribution_scores(features: tuple[np.ndarray, np.ndarray, np.ndarray], reference: tuple[np.ndarray, np.ndarray],
                         config: CompareConfig) -> dict:
    """FID_k, FID_m (with counts), Div_k, Div_m and acceleration/jerk statistics of clips' `_features`."""
    kinetic, geometric, positions = features
    diversity = {"num_pairs": config.diversity_pairs, "seed": config.seed}
    return {
        "fid_k": metrics.fid(reference[0], kinetic),
        "fid_m": metrics.fid(reference[1], geometric),
        "div_k": metrics.diversity(kinetic, reference[0], **diversity),
        "div_m": metrics.diversity(geometric, reference[1], **diversity),
        "num_gt": len(reference[0]),
        "num_generated": len(kinetic),
        **metrics.acceleration_jerk_stats(positions, fps=FPS),
    }


def _control_scores(records: list[dict]) -> dict:
    """Control energy, overlap cost, objective and weights per denoising step (mean over sequences)."""
    out = {}
    for key in ("energy", "overlap_cost", "objective"):
        values = np.stack([r[key] for r in records]).astype(np.float64)
        out[f"{key}_per_step"] = values.mean(axis=0).tolist()
        out[f"{key}_total"] = float(values.sum(axis=1).mean())
    out["energy_peak"] = float(max(out["energy_per_step"]))
    out["weights_per_step"] = np.stack([r["weights"] for r in records]).mean(axis=0).tolist()
    return out


def _transition_scores(positions: torch.Tensor, records: list[dict], classifier: MotionClassifier,
                       config: CompareConfig) -> dict:
    """Transition fidelity from the classifier's probabilities along each sequence (and per pair)."""
    probabilities, centres = sequence_probabilities(classifier, positions)
    rows = torch.arange(len(records))
    source = torch.tensor([classifier.class_index(r["pair"][0]) for r in records])
    target = torch.tensor([classifier.class_index(r["pair"][1]) for r in records])
    curves = probabilities[rows, :, target].numpy()
    sources = probabilities[rows, 0, source].numpy()
    scores = transition_metrics(curves, sources, centres.numpy(), config.monotone_tolerance)
    pairs = [tuple(r["pair"]) for r in records]
    scores["per_pair"] = {}
    for pair in dict.fromkeys(pairs):
        members = np.array([p == pair for p in pairs])
        part = transition_metrics(curves[members], sources[members], centres.numpy(), config.monotone_tolerance)
        keys = ("target_prob_end", "rise_frames", "max_drop", "monotone")
        scores["per_pair"]["->".join(pair)] = {k: part[k] for k in keys}
    rises = [v["rise_frames"] for v in scores["per_pair"].values() if math.isfinite(v["rise_frames"])]
    scores["rise_frames_pooled"] = scores["rise_frames"]
    scores["rise_frames"] = float(np.mean(rises)) if rises else math.nan
    scores["rise_pairs"] = len(rises)
    return scores


def clip_classes(classifier: MotionClassifier, clips: torch.Tensor | np.ndarray) -> dict:
    """The fraction of clips (N, L, J, 3) the classifier assigns to each class (what the FID sets contain)."""
    predicted = classifier.predict_proba(torch.as_tensor(clips, dtype=torch.float32)).argmax(dim=-1)
    counts = torch.bincount(predicted, minlength=len(classifier.classes)).double() / len(predicted)
    return dict(zip(classifier.classes, counts.tolist()))


FINE_KEYS = ("source_prob_start", "target_prob_end", "rise_frames", "rise_frames_median", "max_drop", "monotone",
             "per_pair", "curve", "curve_centres")
"""The transition scores kept under ``fine`` (the short-window instrument, `compare`'s ``fine_classifier``)."""


def _score_method(records: list[dict], normalizer: MinMaxNormalizer | None, classifier: MotionClassifier,
                  gt: dict, config: CompareConfig, segment_length: int,
                  fine_classifier: MotionClassifier | None = None) -> dict:
    """All metrics of one method's sequences (with ``fine``: the transition scores of `fine_classifier`)."""
    features = torch.from_numpy(np.stack([r["sequence"] for r in records]))
    if normalizer is not None:
        features = normalizer.unnormalize(features)
    positions = features_to_positions(features)
    clips = slice_windows(positions, segment_length, segment_length // 2).flatten(0, 1)[: config.num_clips]
    seams = seam_frames(config.num_segments, segment_length, segment_length // 2)
    shares = clip_classes(classifier, clips)
    clip_features = _features(clips.numpy(), config)
    return {
        **_distribution_scores(clip_features, gt["reference_features"], config),
        **(_share_matched_scores(clip_features, shares, gt, config) if config.share_matched else {}),
        "clip_classes": shares,
        **_transition_scores(positions, records, classifier, config),
        **seam_metrics(positions.numpy(), seams, gt["jumps"], FPS),
        **{f"pose_{k}": v for k, v in seam_metrics(_pose(positions.numpy()), seams, gt["pose_jumps"], FPS).items()},
        **_seam_shape_scores(positions.numpy(), seams, gt["jerk"]),
        **_control_scores(records),
        **({"fine": _fine_scores(positions, records, fine_classifier, config)} if fine_classifier else {}),
    }


def _fine_scores(positions: torch.Tensor, records: list[dict], classifier: MotionClassifier,
                 config: CompareConfig) -> dict:
    """The transition scores of the short-window instrument (`FINE_KEYS`) and its window length."""
    scores = _transition_scores(positions, records, classifier, config)
    return {"frames": classifier.config.window, **{k: scores[k] for k in FINE_KEYS}}


def _add_gradualness(results: dict) -> None:
    """Every row's gradualness against the linear row's, with each instrument present (no linear row: none)."""
    if "linear" not in results:
        return
    linear = results["linear"]
    for scores in results.values():
        scores.update(gradualness(scores, linear))
        if "fine" in scores and "fine" in linear:
            scores["fine"].update(gradualness(scores["fine"], linear["fine"]))


def _seam_shape_scores(positions: np.ndarray, seams: Sequence[int], jerk: dict) -> dict:
    """FlowMDM's PJ and AUJ at the seams, the root-relative seam/interior acceleration ratio and the profile.

    ``pj`` and ``auj`` (metres / frame^3, `jerk_curve` in ``jerk["window"]``-frame windows centred on the seams,
    AUJ against the data's level ``jerk["level"]``), ``seam_accel_ratio`` (the median over sequences of
    `seam_acceleration_ratio`, radius `SEAM_RADIUS`), ``seam_accel_ratio_pooled`` (its seam mean over its interior
    mean, both over all sequences) and ``accel_profile`` (`acceleration_profile`, m/s^2, entry t-1 is frame t; the
    seam figure's line).
    """
    curve = jerk_curve(positions, seams, jerk["window"])
    ratio = seam_acceleration_ratio(positions, seams, FPS, SEAM_RADIUS)
    pooled = ratio["seam_accel"] / ratio["interior_accel"] if ratio["interior_accel"] > 0 else math.nan
    return {"pj": peak_jerk(curve), "auj": area_under_jerk(curve, jerk["level"]),
            "seam_accel_ratio": ratio["median"], "seam_accel_ratio_pooled": pooled,
            "accel_profile": acceleration_profile(positions, FPS).tolist()}


def _share_matched_scores(features: tuple[np.ndarray, ...], shares: dict, gt: dict, config: CompareConfig) -> dict:
    """FID_k and FID_m of clips' `_features` against a GT draw with the class mix `shares` (`share_matched_draw`)."""
    kinetic, geometric = features[:2]
    indices, info = share_matched_draw(gt["labels"], gt["classes"], shares, len(kinetic), config.seed,
                                       config.gt_block)
    return {"fid_k_matched": metrics.fid(gt["all_features"][0][indices], kinetic),
            "fid_m_matched": metrics.fid(gt["all_features"][1][indices], geometric), "matched_draw": info}


def _ground_truth(windows: WindowSet, cover: Sequence[str], config: CompareConfig,
                  classifier: MotionClassifier) -> dict:
    """The reference and second GT draws, their features, the GT row and the data's velocity jumps.

    Also the data's jerk level (``jerk``: `jerk_level` of the reference draw, in `JERK_WINDOW` frames or the
    window length L if shorter) and the GT row's seam scores (`_seam_shape_scores`) at the pseudo-seam o = L // 2
    of its own windows: the re-sliced windows the methods' FIDs score (stride L - o) hold their seams exactly
    there, so the real windows are measured at the seams' position in the windows they are compared with, in the
    same window of frames. The level comes from the reference draw, disjoint from the GT row's windows.
    """
    reference, second, info = ground_truth_draws(windows.labels.numpy(), windows.classes, cover, config.num_clips,
                                                 seed=config.seed, block=config.gt_block)
    positions = window_positions(windows).numpy()
    kinetic, geometric, _ = _features(positions[reference], config)
    second_features = _features(positions[second], config)
    row = _distribution_scores(second_features, (kinetic, geometric), config)
    row["clip_classes"] = clip_classes(classifier, positions[second])
    jumps = velocity_jumps(positions[reference], FPS)
    pose_jumps = velocity_jumps(_pose(positions[reference]), FPS)
    length = positions.shape[1]
    window = min(JERK_WINDOW, length)
    jerk = {"level": jerk_level(positions[reference], window), "window": window, "pseudo_seam": length // 2}
    row.update(_seam_shape_scores(positions[second], [length // 2], jerk))
    out = {"reference_features": (kinetic, geometric), "jumps": jumps, "pose_jumps": pose_jumps, "row": row,
           "draw": info, "labels": windows.labels.numpy(), "classes": list(windows.classes), "jerk": jerk}
    if config.share_matched:
        out["all_features"] = _features(positions, config)[:2]
        row.update(_share_matched_scores(second_features, row["clip_classes"], out, config))
    return out


def _pose(positions: np.ndarray) -> np.ndarray:
    """Joint positions relative to each frame's root (..., T, J, 3): the pose without the root's motion."""
    return positions - positions[..., :1, :]


# the comparison


def _sampler(model: DanceDecoder, normalizer: MinMaxNormalizer | None, config: CompareConfig) -> LongRangeSampler:
    """EDGE's DDIM sampler for `model`: overlap L/2, eps re-derived from the clipped x0 (stitching: the guidance's)."""
    length = model.config.seq_len
    root_channels = ROOT_CHANNELS if normalizer is None else sampler_root_channels(normalizer)
    return LongRangeSampler(make_model_fn(model), edge_scheduler(), prediction_type="sample", segment_length=length,
                            overlap=length // 2, root_channels=root_channels, max_batch_size=config.max_batch_size,
                            use_clipped_model_output=True)


def _check_inputs(model: DanceDecoder, classes: Sequence[str], windows: WindowSet) -> None:
    """Refuse a model whose classes or window length do not match the data."""
    if not model.is_class_conditional or model.config.num_classes != len(classes):
        raise ValueError(f"`model` must be class-conditioned on {len(classes)} classes ({list(classes)}), got "
                         f"num_classes={model.config.num_classes}")
    if windows.local_rotations.shape[1] != model.config.seq_len:
        raise ValueError(f"the data windows have {windows.local_rotations.shape[1]} frames, the model's segments "
                         f"{model.config.seq_len}")


def _describe(config: CompareConfig, model: DanceDecoder, pairs: list, counts: tuple[int, int], gt: dict,
              fine_classifier: MotionClassifier | None = None) -> dict:
    """The JSON's ``config``: every protocol setting, stated."""
    length = model.config.seq_len
    return {
        **asdict(config),
        "pairs": ["->".join(p) for p in pairs], "segment_length": length, "overlap": length // 2,
        "slice_stride": length // 2, "windows_per_sequence": counts[0], "num_sequences": counts[1],
        "sequence_seeds": [config.seed, config.seed + counts[1] - 1],
        "sampler": f"EDGE DDIM (cosine, clip x0, trailing), predictions stitched by {config.stitching}, state and "
                   "noise copied; same for all methods",
        "frame_time_seconds": 1 / _feature_fps(config), "fps": FPS, "kinetic_acceleration": "reference",
        "diversity": "all pairs" if config.diversity_pairs is None else f"{config.diversity_pairs} sampled pairs",
        "features": "FK joint positions, root-relative (frame 0), Y-up", "gt_split": "held out (test)",
        "gt_draw": gt["draw"], "gt_with_replacement": any(v["with_replacement"] for v in gt["draw"].values()),
        "gradual_fraction": GRADUAL_FRACTION, "rise_levels": list(RISE_LEVELS), "min_rise": MIN_RISE,
        "num_processes": process_state().num_processes,
        "fine_instrument_frames": None if fine_classifier is None else fine_classifier.config.window,
        "seam_frames": seam_frames(config.num_segments, length, length // 2), "jerk_level": gt["jerk"]["level"],
        "jerk_window": gt["jerk"]["window"],
        "jerk_units": "metres / frame^3 (FlowMDM's PJ and AUJ; the level from the reference draw)",
        "gt_pseudo_seam": gt["jerk"]["pseudo_seam"], "seam_accel_radius": SEAM_RADIUS,
    }


def compare(model: DanceDecoder, normalizer: MinMaxNormalizer | None, classes: Sequence[str], gt_windows: WindowSet,
            classifier: MotionClassifier, config: CompareConfig | None = None,
            fine_classifier: MotionClassifier | None = None) -> dict:
    """Run the protocol (module docstring) for every method of ``config.methods``; scored on the main process.

    Args:
        model: the class-conditioned denoiser, in eval mode.
        normalizer: the model's normaliser (its outputs are normalised features), or None.
        classes: the model's class names (class id = position).
        gt_windows: held-out data windows of the model's segment length.
        classifier: the motion classifier of the transition metrics (its classes include the pairs').
        config: the settings (default `CompareConfig()`).
        fine_classifier: a second instrument for the transition curves, trained on shorter windows and slid
            with them (`load_classifier` with ``frames``); its scores and gradualness go under each row's
            ``fine``. A 30-frame window averages a whole segment, so a hard switch rises over about as many
            frames as a ramp (`benchmarks/results/gradualness_instrument.md`).

    Returns:
        ``{"ground_truth": {...}, "methods": {method: {...}}, "config": {...}}`` (processes other than the
        main one return the same structure with empty ``methods``).
    """
    config = CompareConfig() if config is None else config
    _check_inputs(model, classes, gt_windows)
    pairs = transition_pairs(classes, config.source, config.targets)
    length = model.config.seq_len
    counts = protocol_counts(config.num_clips, config.num_segments, length, length // 2, length // 2)
    jobs = [(i, pairs[i % len(pairs)]) for i in range(counts[1])]
    cover = list(dict.fromkeys([pairs[0][0]] + [t for _, t in pairs]))
    gt = _ground_truth(gt_windows, cover, config, classifier)
    state = process_state()
    model.to(state.device)
    setup = _Generation(_sampler(model, normalizer, config), {c: i for i, c in enumerate(classes)},
                        null_condition(model), model.config.nfeats, config, state.device)
    results, timing = {}, {}
    conditions = _held_target_conditions(setup, config.hold_target) if config.hold_target > 1 else None
    for method in config.methods:
        start = time.perf_counter()
        records = _generate(setup, method, jobs, conditions)
        for record in records:  # the held segments mix (target, target): report them as target weight 1
            record["weights"][:, config.num_segments - config.hold_target :] = 1.0
        if state.is_main_process:
            results[method] = _score_method(records, normalizer, classifier, gt, config, length, fine_classifier)
        timing[method] = time.perf_counter() - start
    context = _RowContext(setup, normalizer, classifier, gt_windows, gt, cover, jobs, length, fine_classifier)
    extra = _extra_rows(context, classes, results, timing)
    _add_gradualness({m: s for m, s in results.items() if m != "mdpa-timeline"})
    described = _describe(config, model, pairs, counts, gt, fine_classifier)
    return {"ground_truth": gt["row"], "methods": results, "config": {**described, **extra, "seconds": timing}}


# the optional rows (issue 9): a timeline through three or more classes, continuation of real clips


@dataclass(frozen=True)
class _RowContext:
    """What the optional rows share with the comparison: generation setup, scorers' inputs, GT and jobs."""

    setup: _Generation
    normalizer: MinMaxNormalizer | None
    classifier: MotionClassifier
    windows: WindowSet
    gt: dict
    cover: list[str]
    jobs: list[tuple[int, tuple[str, str]]]
    length: int
    fine_classifier: MotionClassifier | None = None


def _extra_rows(context: _RowContext, classes: Sequence[str], results: dict, timing: dict) -> dict:
    """Generate and score the enabled optional rows into `results` (main process); their ``config`` entries."""
    config, described = context.setup.config, {}
    main = process_state().is_main_process
    if config.timeline is not None:
        start = time.perf_counter()
        waypoints = timeline_waypoints(config.timeline, config.num_segments, config.timeline_segments, classes)
        scores, described["timeline_row"] = _timeline_row(context, waypoints)
        if main:
            results["mdpa-timeline"] = scores
        timing["mdpa-timeline"] = time.perf_counter() - start
    if config.continuation:
        start = time.perf_counter()
        scores, described["continuation_row"] = _continuation_row(context)
        if main:
            results["mdpa-continuation"] = scores
        timing["mdpa-continuation"] = time.perf_counter() - start
    return described


def _row_ground_truth(context: _RowContext, names: Sequence[str]) -> tuple[dict, str]:
    """The comparison's GT when `names` are among its classes, else an own draw over them; and what it is."""
    cover = list(dict.fromkeys(names))
    if set(cover) <= set(context.cover):
        return context.gt, f"the comparison's GT draw (held-out windows balanced over {', '.join(context.cover)})"
    own = _ground_truth(context.windows, cover, context.setup.config, context.classifier)
    own["jerk"] = context.gt["jerk"]  # AUJ against the comparison's jerk level, the one the JSON reports
    return own, f"its own GT draw (held-out windows balanced over {', '.join(cover)})"


def _timeline_row(context: _RowContext, waypoints: list[tuple[str, int]]) -> tuple[dict, dict]:
    """The ``mdpa-timeline`` row: every sequence through the waypoints; scores (main process) and its config."""
    setup = context.setup
    timeline = [(torch.tensor(setup.class_ids[name]), segment) for name, segment in waypoints]
    pair = (waypoints[0][0], waypoints[-1][0])
    records = _generate(setup, "mdpa", [(i, pair) for i, _ in context.jobs], lambda ids, _: {"timeline": timeline})
    gt, gt_text = _row_ground_truth(context, [name for name, _ in waypoints])
    names = " -> ".join(name for name, _ in waypoints)
    described = {"waypoints": ",".join(f"{n}:{s}" for n, s in waypoints), "gt": gt_text, "gt_draw": gt["draw"]}
    if not process_state().is_main_process:
        return {}, described
    scores = _score_method(records, context.normalizer, context.classifier, gt, setup.config, context.length,
                           context.fine_classifier)
    positions = _record_positions(records, context.normalizer)
    recognition = waypoint_recognition(context.classifier, positions, waypoints, context.length, context.length // 2)
    return {**scores, "title": f"{LABELS['mdpa-timeline']} ({names})", "gt": gt_text, "waypoints": recognition,
            "num_sequences": len(records)}, described


def waypoint_recognition(classifier: MotionClassifier, positions: torch.Tensor, waypoints: Sequence[tuple[str, int]],
                         segment_length: int, overlap: int) -> list[dict]:
    """Per waypoint: the classifier's mean probability of its class on its segment, and the argmax fraction.

    Both on the whole segment and on its own frames (``_own``): the last L - o, which no earlier segment wrote
    (under hard stitching a segment's first o frames are the previous segment's, a mix of two classes).

    Args:
        classifier: the motion classifier (its classes include the waypoints').
        positions: (S, T, J, 3) Z-up joint positions of the assembled sequences.
        waypoints: ``[(class, segment), ...]``.
        segment_length: L, frames per segment.
        overlap: o; segment k holds frames ``k (L - o) .. k (L - o) + L - 1``.

    Returns:
        ``[{"class", "segment", "probability", "argmax_fraction", "probability_own", "argmax_fraction_own"}, ...]``.
    """
    hop, out = segment_length - overlap, []
    for name, segment in waypoints:
        index, start = classifier.class_index(name), segment * hop
        point = {"class": name, "segment": int(segment)}
        for suffix, first in (("", start), ("_own", start + overlap)):
            probabilities = classifier.predict_proba(positions[:, first : start + segment_length])
            point["probability" + suffix] = float(probabilities[:, index].mean())
            point["argmax_fraction" + suffix] = float((probabilities.argmax(dim=-1) == index).double().mean())
        out.append(point)
    return out


def _clip_features(windows: WindowSet, indices: np.ndarray, num_features: int) -> torch.Tensor:
    """Unnormalised features (N, L, C) of data windows on the model's joints (identity hands for 24)."""
    rotations = windows.local_rotations[torch.as_tensor(indices)]
    joints = num_joints_from_features(num_features)
    if rotations.shape[2] < joints:
        rotations = pad_to_smpl_24(rotations)
    return motion_to_features(rotations[:, :, :joints], windows.root_positions[torch.as_tensor(indices)])


def _continuation_row(context: _RowContext) -> tuple[dict, dict]:
    """The ``mdpa-continuation`` row: the transition pairs, each sequence continuing a held-out source clip."""
    setup, config, length = context.setup, context.setup.config, context.length
    source = context.jobs[0][1][0]
    clips = continuation_clips(context.windows, source, len(context.jobs), config.seed, config.gt_block)
    features = _clip_features(context.windows, clips, setup.feature_dim)
    values = features if context.normalizer is None else context.normalizer.normalize(features)

    def conditions(ids: list[int], pair: tuple[str, str]) -> dict:
        known = KnownFrames.from_sequence(values[ids], config.num_segments, length, length // 2,
                                          blend_frames=length // 2)  # the residual blend of --continue-from
        return {**_pair_conditions(setup, pair), "known": known}

    records = _generate(setup, "mdpa", context.jobs, conditions)
    described = {"known_frames": length, "clip_pool": f"held-out windows of {source}, the GT row's half (disjoint "
                 "from the reference draw)", "clips": len(clips), "distinct_clips": len(set(clips.tolist())),
                 "gt": _row_ground_truth(context, context.cover)[1]}
    if not process_state().is_main_process:
        return {}, described
    scores = _score_method(records, context.normalizer, context.classifier, context.gt, config, length,
                           context.fine_classifier)
    positions = _record_positions(records, context.normalizer)
    sequences = torch.from_numpy(np.stack([r["sequence"] for r in records]))
    extra = {
        "title": LABELS["mdpa-continuation"], "gt": described["gt"], "known_frames": length,
        "known_max_error": known_frame_error(positions, features_to_positions(features)),
        "known_max_error_features": float((sequences[:, :length] - values).abs().max()),
        **_boundary_scores(positions.numpy(), length, context.gt),
    }
    return {**scores, **extra}, described


def known_frame_error(positions: torch.Tensor, clip_positions: torch.Tensor) -> float:
    """Max abs difference (metres) of the output's first n frames and the clip's, frame-0 roots at the origin."""
    def centred(p: torch.Tensor) -> torch.Tensor:
        origin = p[:, :1, :1].clone()
        origin[..., 2] = 0.0
        return p - origin

    n = clip_positions.shape[1]
    return float((centred(positions[:, :n].double()) - centred(clip_positions.double())).abs().max())


def _boundary_scores(positions: np.ndarray, boundary: int, gt: dict) -> dict:
    """The velocity jump into the first generated frame against the data's, global and pose-only (`seam_metrics`)."""
    keys = ("seam_jump", "seam_percentile", "seam_percentile_median")
    out = {}
    for prefix, points, jumps in (("boundary_", positions, gt["jumps"]),
                                  ("boundary_pose_", _pose(positions), gt["pose_jumps"])):
        scores = seam_metrics(points, [boundary], jumps, FPS)
        out.update({prefix + key: scores[key] for key in keys})
    return out


def _record_positions(records: list[dict], normalizer: MinMaxNormalizer | None) -> torch.Tensor:
    """Joint positions (S, T, J, 3), Z-up, of the records' sequences, as `_score_method` decodes them."""
    features = torch.from_numpy(np.stack([r["sequence"] for r in records]))
    return features_to_positions(features if normalizer is None else normalizer.unnormalize(features))


# command line


def load_classifier(directory: str | Path | None, train_windows: WindowSet | None = None,
                    seed: int = 0, frames: int | None = None) -> MotionClassifier:
    """The classifier saved in `directory`, else one trained on `train_windows` (saved there when given).

    Args:
        directory: a `MotionClassifier.save_pretrained` folder, or None.
        train_windows: the training split, used when `directory` holds no classifier.
        seed: the training seed.
        frames: train on the windows cut into pieces of this many frames (`cut_windows`; the fine instrument);
            a loaded classifier must have been trained on such windows.

    Returns:
        The classifier, in eval mode.
    """
    if directory is not None and (Path(directory) / "config.json").is_file():
        classifier = MotionClassifier.from_pretrained(directory).eval()
        if frames is not None and classifier.config.window != frames:
            raise ValueError(f"the classifier in {directory} was trained on {classifier.config.window}-frame "
                             f"windows, not {frames}: pass its length or another folder")
        return classifier
    if train_windows is None:
        raise ValueError(f"no classifier in {directory} and no `train_windows` to train one")
    classifier = train_classifier(train_windows if frames is None else cut_windows(train_windows, frames), seed=seed)
    if directory is not None:
        classifier.save_pretrained(directory)
    return classifier


CLASSES_FILE = "classes.json"


def load_model(directory: str | Path | None = None) -> tuple[DanceDecoder, MinMaxNormalizer | None, tuple[str, ...]]:
    """A trained model folder (`dpa_edge.train` layout) or, with None, the shipped default.

    Args:
        directory: a folder with the model (safetensors + config.json), its normaliser and ``classes.json``.

    Returns:
        ``(model in eval mode, normaliser or None, class names)``.
    """
    if directory is None:
        from dpa_edge.pretrained import load_default

        default = load_default()
        return default.model.eval(), default.normalizer, tuple(default.classes)
    classes_path = Path(directory) / CLASSES_FILE
    if not classes_path.is_file():
        raise FileNotFoundError(f"no {CLASSES_FILE} in {directory}: a model folder lists its class names there")
    model, normalizer = load_model_with_normalizer(directory)
    return model, normalizer, tuple(json.loads(classes_path.read_text()))


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m dpa_edge.evaluate`` (``dpa-motion compare``) arguments."""
    parser = argparse.ArgumentParser(prog="dpa-motion compare", description=__doc__.split("\n")[0])
    parser.add_argument("--num-clips", type=int, default=1000, help="N clips per method (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="first sequence seed (default 0)")
    parser.add_argument("--segments", type=int, default=5, help="K segments per long sequence (default 5)")
    parser.add_argument("--source", help="source class (default everyday)")
    parser.add_argument("--target", action="append", help="target class (repeat; default every other class)")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--plots", type=Path, help="write the figures into this folder")
    parser.add_argument("--model", type=Path, help="a trained model folder (default: the shipped default)")
    parser.add_argument("--classifier", type=Path, help="classifier folder: loaded if present, else trained + saved")
    parser.add_argument("--fine-classifier", type=Path,
                        help="a second transition instrument on short windows (--fine-frames): loaded if present, "
                             "else trained on the training split cut to that length + saved; adds the fine columns")
    parser.add_argument("--fine-frames", type=int, default=FINE_FRAMES,
                        help=f"window of the fine instrument in frames (default {FINE_FRAMES})")
    parser.add_argument("--guidance-scale", type=float, default=2.0, help="CFG weight of every method (default 2)")
    parser.add_argument("--steps", type=int, default=50, help="DDIM steps (default 50)")
    parser.add_argument("--frame-time", choices=FRAME_TIMES, default="data",
                        help="kinetic frame time: 1/fps of the data (default) or the references' 1/60")
    parser.add_argument("--feature-set", choices=metrics.FEATURE_SETS, default="aist")
    parser.add_argument("--diversity-pairs", type=int, help="sampled pairs for diversity (default all pairs)")
    parser.add_argument("--methods", nargs="+", choices=METHODS + DIAGNOSTIC_METHODS, default=list(METHODS))
    parser.add_argument("--hold-target", type=int, default=1,
                        help="the last N segments are the target for every method (default 1, the paper's; 2: the "
                             "whole last window, symmetric with the source)")
    parser.add_argument("--batch-size", type=int, default=64, help="sequences per sample() call")
    parser.add_argument("--lam", type=float, default=DEFAULT_MDPA["lam"], help="M-DPA overlap-cost weight")
    parser.add_argument("--energy-weighting", default=DEFAULT_MDPA["energy_weighting"], help="M-DPA c_t")
    parser.add_argument("--trust-region", type=float, default=DEFAULT_MDPA["trust_region"],
                        help="M-DPA exact-solver trust region (default %(default)s; <= 0: none)")
    parser.add_argument("--init", default=DEFAULT_MDPA["init"], help="M-DPA initial weights")
    parser.add_argument("--threads", type=int, help="torch CPU threads (torch.set_num_threads)")
    parser.add_argument("--timeline", type=parse_timeline_arg, metavar="CLASS,CLASS,CLASS[,...]",
                        help="add an M-DPA row through 3 to K classes, e.g. everyday,martial,climb (waypoints evenly "
                             "spaced: 0, K//2, K-1 for three), or with segments: everyday:0,martial:2,climb:4")
    parser.add_argument("--continuation", action="store_true",
                        help="add an M-DPA row continuing real held-out clips of the source class (first segment)")
    parser.add_argument("--stitching", choices=STITCHINGS, default=DEFAULT_STITCHING,
                        help="how the overlapping predictions join, the same for every method (default %(default)s; "
                             "copy: EDGE's, segment k's tail overwrites k+1's head)")
    parser.add_argument("--share-matched", action="store_true",
                        help="also give every row's FIDs against GT windows with the class mix of its own windows")
    return parser


def parse_timeline_arg(text: str) -> tuple[tuple[str, ...], tuple[int, ...] | None]:
    """``--timeline``: ``"a,b,c"`` -> names and None; ``"a:0,b:2,c:4"`` -> names and segments (one form only)."""
    entries = [entry.strip() for entry in text.split(",")]
    pairs = [entry.rpartition(":") for entry in entries]
    with_segments = [bool(colon) for _, colon, _ in pairs]
    if not all(entries) or (any(with_segments) and not all(with_segments)):
        raise argparse.ArgumentTypeError(f"{text!r}: give CLASS,CLASS,CLASS or CLASS:SEGMENT,... (all with segments "
                                         "or none), e.g. everyday,martial,climb")
    if not any(with_segments):
        return tuple(entries), None
    if not all(name.strip() and index.strip().isdigit() for name, _, index in pairs):
        raise argparse.ArgumentTypeError(f"{text!r}: every CLASS:SEGMENT needs a class and a segment number >= 0")
    return tuple(name.strip() for name, _, _ in pairs), tuple(int(index) for _, _, index in pairs)


def _check_timeline_arg(parser: argparse.ArgumentParser, args: argparse.Namespace,
                        classes: Sequence[str] | None = None) -> None:
    """Exit with a usage error (code 2) for a ``--timeline`` that `timeline_waypoints` refuses."""
    if args.timeline is None:
        return
    try:
        timeline_waypoints(args.timeline[0], args.segments, args.timeline[1], classes)
    except ValueError as error:
        parser.error(f"--timeline: {error}")


def _config_from_args(args: argparse.Namespace) -> CompareConfig:
    """The `CompareConfig` of parsed arguments (a ValueError for a NaN or infinite --trust-region)."""
    radius = args.trust_region
    if radius is not None and not math.isfinite(radius):
        raise ValueError(f"--trust-region must be a finite number (<= 0: none), got {radius}")
    mdpa = {"lam": args.lam, "energy_weighting": args.energy_weighting, "init": args.init,
            "trust_region": radius if radius is not None and radius > 0 else None}
    return CompareConfig(num_clips=args.num_clips, seed=args.seed, num_segments=args.segments, source=args.source,
                         targets=tuple(args.target) if args.target else None, guidance_scale=args.guidance_scale,
                         mdpa=mdpa, num_inference_steps=args.steps, frame_time=args.frame_time,
                         feature_set=args.feature_set, diversity_pairs=args.diversity_pairs,
                         batch_size=args.batch_size, methods=tuple(args.methods),
                         timeline=args.timeline[0] if args.timeline else None,
                         timeline_segments=args.timeline[1] if args.timeline else None,
                         continuation=args.continuation, hold_target=args.hold_target,
                         share_matched=args.share_matched, stitching=args.stitching)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison on the shipped default model (or ``--model``) and the embedded data."""
    from dpa_edge.data import embedded_windows

    parser = build_parser()
    args = parser.parse_args(argv)
    _check_timeline_arg(parser, args)
    try:
        config = _config_from_args(args)
    except ValueError as error:
        parser.error(str(error))
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    model, normalizer, classes = load_model(args.model)
    _check_timeline_arg(parser, args, classes)
    gt_windows = embedded_windows("test", window=model.config.seq_len)
    folders = [args.classifier] + ([args.fine_classifier] if args.fine_classifier else [])
    train_windows = None
    if any(folder is None or not (folder / "config.json").is_file() for folder in folders):
        train_windows = embedded_windows("train", window=model.config.seq_len)
    classifier = load_classifier(args.classifier, train_windows)
    fine = None
    if args.fine_classifier:
        try:
            fine = load_classifier(args.fine_classifier, train_windows, frames=args.fine_frames)
        except ValueError as error:
            parser.error(f"--fine-classifier: {error}")
    results = compare(model, normalizer, classes, gt_windows, classifier, config, fine)
    if not process_state().is_main_process:
        return 0
    results["config"]["classifier_held_out"] = accuracy(classifier, gt_windows)
    if fine is not None:
        results["config"]["fine_classifier_held_out"] = accuracy(fine, cut_windows(gt_windows, args.fine_frames))
    print(format_table(results))
    if args.json is not None:
        print(f"wrote {write_json(results, args.json)}")
    if args.plots is not None:
        for path in [*plot_figures(results, args.plots), plot_seams(results, args.plots)]:
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
