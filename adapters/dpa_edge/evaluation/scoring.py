"""The evaluation's scores (`compare.compare`): the same functions for every row and the Ground Truth.

- Features from FK joint positions, root-relative, Y-up (`dpa_edge.evaluation.metrics`), frame time 1/fps of the data
  by default (``frame_time="reference"``: the references' 1/60); every FID is printed with its counts.
- Beyond the paper: a classifier's target probability along each sequence (`dpa_edge.evaluation.classifier`: source
  probability at the start, target probability at the end, monotonicity within a tolerance, the 10%-90% rise
  length), the joint-velocity jump at segment seams as a percentile of the data's frame-to-frame
  distribution, and control energy, overlap cost and objective per denoising step.
- Seam shape (`_seam_shape_scores`): FlowMDM's peak jerk ``pj`` and area under the jerk ``auj`` (Barquero et al.,
  CVPR 2024; metres / frame^3, 30-frame windows (L if shorter) centred on the seams, AUJ against the level
  ``config.jerk_level`` of the reference draw), the seam/interior ratio of the root-relative joint acceleration
  ``seam_accel_ratio`` (median over sequences) and its profile ``accel_profile`` (the ``seams.png`` figure). The
  Ground Truth row is measured at the pseudo-seam L // 2 of its windows, where the re-sliced windows hold the seams.
- The JSON's ``config`` (`describe_protocol`): every protocol setting, stated, beside the scores it explains.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import TYPE_CHECKING

import numpy as np
import torch

from dpa_edge.data.windows import WindowSet
from dpa_edge.evaluation import metrics
from dpa_edge.evaluation.classifier import MotionClassifier, window_positions
from dpa_edge.evaluation.curves import MIN_RISE, RISE_LEVELS, sequence_probabilities, transition_metrics
from dpa_edge.evaluation.generate import process_state
from dpa_edge.evaluation.protocol import (
    GRADUAL_FRACTION,
    JERK_WINDOW,
    SEAM_RADIUS,
    acceleration_profile,
    area_under_jerk,
    gradualness,
    ground_truth_draws,
    jerk_curve,
    jerk_level,
    peak_jerk,
    seam_acceleration_ratio,
    seam_frames,
    seam_metrics,
    share_matched_draw,
    velocity_jumps,
)
from dpa_edge.model.representation import FPS, MinMaxNormalizer, features_to_positions
from dpa_guidance import slice_windows

if TYPE_CHECKING:
    from dpa_edge.evaluation.config import CompareConfig

__all__ = ["FINE_KEYS", "add_gradualness", "clip_classes", "describe_protocol", "feature_fps", "ground_truth", "pose",
           "record_clips", "score_method", "window_features"]

def feature_fps(config: CompareConfig) -> float:
    """The kinetic features' frame rate: the data's, or the references' 60."""
    return FPS if config.frame_time == "data" else 1 / metrics.REFERENCE_FRAME_TIME


def _features(clips_z_up: np.ndarray, config: CompareConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(kinetic, geometric, Y-up root-relative positions)`` of (N, L, J, 3) Z-up clips."""
    positions = metrics.to_feature_frame(clips_z_up, up="z")
    kinetic, geometric = metrics.extract_features(positions, config.feature_set, fps=feature_fps(config))
    return kinetic, geometric, positions


def _distribution_scores(features: tuple[np.ndarray, np.ndarray, np.ndarray], reference: tuple[np.ndarray, np.ndarray],
                         config: CompareConfig) -> dict:
    """FID_k, FID_m (with counts), Div_k, Div_m and acceleration/jerk statistics of clips' `_features`."""
    kinetic, geometric, positions = features
    diversity = {"num_pairs": config.diversity_pairs, "seed": config.seed}
    return {
        "fid_k": defined_fid(reference[0], kinetic),
        "fid_m": defined_fid(reference[1], geometric),
        "div_k": metrics.diversity(kinetic, reference[0], **diversity),
        "div_m": metrics.diversity(geometric, reference[1], **diversity),
        "num_gt": len(reference[0]),
        "num_generated": len(kinetic),
        "fid_problems": _fid_problems(reference, (kinetic, geometric)),
        **metrics.acceleration_jerk_stats(positions, fps=FPS),
    }


def defined_fid(gt_features: np.ndarray, pred_features: np.ndarray) -> float:
    """`metrics.fid`, or NaN where it is not defined (`metrics.fid_sample_problem`: a singular covariance)."""
    if metrics.fid_sample_problem(len(gt_features), len(pred_features), np.shape(gt_features)[1]) is not None:
        return float("nan")
    return metrics.fid(gt_features, pred_features)


def _fid_problems(reference: tuple[np.ndarray, np.ndarray], generated: tuple[np.ndarray, np.ndarray]) -> list[str]:
    """Why FID_k or FID_m is not defined at these counts (`metrics.fid_sample_problem`), named by the FID."""
    problems = []
    for name, gt, ours in zip(("FID_k", "FID_m"), reference, generated):
        problem = metrics.fid_sample_problem(len(gt), len(ours), gt.shape[1])
        if problem is not None:
            problems.append(f"{name}: {problem}")
    return problems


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


def score_method(records: list[dict], normalizer: MinMaxNormalizer | None, classifier: MotionClassifier,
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
        **{f"pose_{k}": v for k, v in seam_metrics(pose(positions.numpy()), seams, gt["pose_jumps"], FPS).items()},
        **_seam_shape_scores(positions.numpy(), seams, gt["jerk"]),
        **_control_scores(records),
        **({"fine": _fine_scores(positions, records, fine_classifier, config)} if fine_classifier else {}),
    }


def _fine_scores(positions: torch.Tensor, records: list[dict], classifier: MotionClassifier,
                 config: CompareConfig) -> dict:
    """The transition scores of the short-window instrument (`FINE_KEYS`) and its window length."""
    scores = _transition_scores(positions, records, classifier, config)
    return {"frames": classifier.config.window, **{k: scores[k] for k in FINE_KEYS}}


def add_gradualness(results: dict) -> None:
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
    return {"fid_k_matched": defined_fid(gt["all_features"][0][indices], kinetic),
            "fid_m_matched": defined_fid(gt["all_features"][1][indices], geometric), "matched_draw": info}


def ground_truth(windows: WindowSet, cover: Sequence[str], config: CompareConfig,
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
    pose_jumps = velocity_jumps(pose(positions[reference]), FPS)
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


def record_clips(records: list[dict], normalizer: MinMaxNormalizer | None, segment_length: int,
                 num_clips: int | None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(positions (S, T, J, 3), clips (N, L, J, 3))`` of generated records, Z-up, as `score_method` decodes them.

    The clips are the sequences re-sliced with stride L/2, the first `num_clips` kept (None: all).
    """
    features = torch.from_numpy(np.stack([r["sequence"] for r in records]))
    if normalizer is not None:
        features = normalizer.unnormalize(features)
    positions = features_to_positions(features)
    clips = slice_windows(positions, segment_length, segment_length // 2).flatten(0, 1)
    return positions, clips if num_clips is None else clips[:num_clips]


def window_features(windows: WindowSet, config: CompareConfig) -> tuple[np.ndarray, np.ndarray]:
    """The kinetic and geometric features of every data window (the pool of the share-matched draws)."""
    return _features(window_positions(windows).numpy(), config)[:2]


def pose(positions: np.ndarray) -> np.ndarray:
    """Joint positions relative to each frame's root (..., T, J, 3): the pose without the root's motion."""
    return positions - positions[..., :1, :]


def describe_protocol(config: CompareConfig, length: int, pairs: list, counts: tuple[int, int], gt: dict,
                      fine_classifier: MotionClassifier | None = None) -> dict:
    """The JSON's ``config`` (`compare.compare`): every protocol setting, stated; `length`: L."""
    settings = asdict(config)
    if config.paces is None:  # no scorecard: the record of a comparison without one, as it was
        for key in ("paces", "pace_grid", "pace_tuning_sequences"):
            settings.pop(key)
    return {
        **settings, "mdpa": config.mdpa.as_dict(),
        "pairs": ["->".join(p) for p in pairs], "segment_length": length, "overlap": length // 2,
        "slice_stride": length // 2, "windows_per_sequence": counts[0], "num_sequences": counts[1],
        "sequence_seeds": [config.seed, config.seed + counts[1] - 1],
        "sampler": f"EDGE DDIM (cosine, clip x0, trailing), predictions stitched by {config.stitching}, state and "
                   "noise copied" + (", x0 rotations projected" if config.rotation_projection else "")
                   + "; same for all methods",
        "frame_time_seconds": 1 / feature_fps(config), "fps": FPS, "kinetic_acceleration": "reference",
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
