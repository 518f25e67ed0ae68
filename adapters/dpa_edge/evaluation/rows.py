"""The evaluation's optional rows (`dpa_edge.evaluation.compare.compare`) and its held-target protocol option.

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

``hold_target`` > 1 (`held_target_conditions`) holds the target over the last segments for every method; the
``step`` method (`DIAGNOSTIC_METHODS`) is an ordinary row built by `make_guidance`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.evaluation.generate import Conditions, Generation, generate, pair_conditions, process_state
from dpa_edge.evaluation.protocol import continuation_clips, seam_metrics, timeline_waypoints
from dpa_edge.evaluation.scoring import ground_truth, pose, score_method
from dpa_edge.generation.methods import LABELS
from dpa_edge.io.export import pad_to_smpl_24
from dpa_edge.model.representation import (
    FPS,
    MinMaxNormalizer,
    features_to_positions,
    motion_to_features,
    num_joints_from_features,
)
from dpa_guidance import KnownFrames

__all__ = ["RowContext", "extra_rows", "held_target_conditions", "known_frame_error", "waypoint_recognition"]

def held_target_conditions(setup: Generation, hold: int) -> Conditions:
    """Conditions that hold the target over the last `hold` segments: the timeline source:0, target:K-h, target:K-1."""
    K = setup.config.num_segments

    def conditions(ids: list[int], pair: tuple[str, str]) -> dict:
        source, target = (torch.tensor(setup.class_ids[c]) for c in pair)
        return {"timeline": [(source, 0), (target, K - hold), (target, K - 1)]}

    return conditions


@dataclass(frozen=True)
class RowContext:
    """What the optional rows share with the comparison: generation setup, scorers' inputs, GT and jobs."""

    setup: Generation
    normalizer: MinMaxNormalizer | None
    classifier: MotionClassifier
    windows: WindowSet
    gt: dict
    cover: list[str]
    jobs: list[tuple[int, tuple[str, str]]]
    length: int
    fine_classifier: MotionClassifier | None = None


def extra_rows(context: RowContext, classes: Sequence[str], results: dict, timing: dict) -> dict:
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


def _row_ground_truth(context: RowContext, names: Sequence[str]) -> tuple[dict, str]:
    """The comparison's GT when `names` are among its classes, else an own draw over them; and what it is."""
    cover = list(dict.fromkeys(names))
    if set(cover) <= set(context.cover):
        return context.gt, f"the comparison's GT draw (held-out windows balanced over {', '.join(context.cover)})"
    own = ground_truth(context.windows, cover, context.setup.config, context.classifier)
    own["jerk"] = context.gt["jerk"]  # AUJ against the comparison's jerk level, the one the JSON reports
    return own, f"its own GT draw (held-out windows balanced over {', '.join(cover)})"


def _timeline_row(context: RowContext, waypoints: list[tuple[str, int]]) -> tuple[dict, dict]:
    """The ``mdpa-timeline`` row: every sequence through the waypoints; scores (main process) and its config."""
    setup = context.setup
    timeline = [(torch.tensor(setup.class_ids[name]), segment) for name, segment in waypoints]
    pair = (waypoints[0][0], waypoints[-1][0])
    records = generate(setup, "mdpa", [(i, pair) for i, _ in context.jobs], lambda ids, _: {"timeline": timeline})
    gt, gt_text = _row_ground_truth(context, [name for name, _ in waypoints])
    names = " -> ".join(name for name, _ in waypoints)
    described = {"waypoints": ",".join(f"{n}:{s}" for n, s in waypoints), "gt": gt_text, "gt_draw": gt["draw"]}
    if not process_state().is_main_process:
        return {}, described
    scores = score_method(records, context.normalizer, context.classifier, gt, setup.config, context.length,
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


def _continuation_row(context: RowContext) -> tuple[dict, dict]:
    """The ``mdpa-continuation`` row: the transition pairs, each sequence continuing a held-out source clip."""
    setup, config, length = context.setup, context.setup.config, context.length
    source = context.jobs[0][1][0]
    clips = continuation_clips(context.windows, source, len(context.jobs), config.seed, config.gt_block)
    features = _clip_features(context.windows, clips, setup.feature_dim)
    values = features if context.normalizer is None else context.normalizer.normalize(features)

    def conditions(ids: list[int], pair: tuple[str, str]) -> dict:
        known = KnownFrames.from_sequence(values[ids], config.num_segments, length, length // 2,
                                          blend_frames=length // 2)  # the residual blend of --continue-from
        return {**pair_conditions(setup, pair), "known": known}

    records = generate(setup, "mdpa", context.jobs, conditions)
    described = {"known_frames": length, "clip_pool": f"held-out windows of {source}, the GT row's half (disjoint "
                 "from the reference draw)", "clips": len(clips), "distinct_clips": len(set(clips.tolist())),
                 "gt": _row_ground_truth(context, context.cover)[1]}
    if not process_state().is_main_process:
        return {}, described
    scores = score_method(records, context.normalizer, context.classifier, context.gt, config, length,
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
                                  ("boundary_pose_", pose(positions), gt["pose_jumps"])):
        scores = seam_metrics(points, [boundary], jumps, FPS)
        out.update({prefix + key: scores[key] for key in keys})
    return out


def _record_positions(records: list[dict], normalizer: MinMaxNormalizer | None) -> torch.Tensor:
    """Joint positions (S, T, J, 3), Z-up, of the records' sequences, as `score_method` decodes them."""
    features = torch.from_numpy(np.stack([r["sequence"] for r in records]))
    return features_to_positions(features if normalizer is None else normalizer.unnormalize(features))
