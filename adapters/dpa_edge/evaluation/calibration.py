"""A model's calibrated response (`dpa_guidance.pace`): measured once, saved in its folder, read for a pace.

``dpa-motion calibrate [--model DIR]`` (`calibrate_model`) samples, for every ordered pair of the model's classes
(source, target), single segments at fixed weights w on a grid (default 0, 0.1, ..., 1) and records the
instrument's mean target probability and its standard error. The segments are sampled the way ``dpa-motion
transition`` samples (EDGE's DDIM, 50 steps, eta 1, eps re-derived from the clipped x0, guidance scale 2), one
batched call per pair without overlap (`dpa_guidance.pace.measure_response`). The instrument is the full-window
transition classifier shipped beside the default model (`DEFAULT_CLASSIFIER_DIR`, 30-frame
windows: one window per segment); the pace is scored later by the separately trained fine one
(`dpa_edge.evaluation.instruments.DEFAULT_FINE_CLASSIFIER_DIR`, 10-frame windows), so calibration and scoring differ.

The file is ``calibration.json`` in the model folder (`CALIBRATION_FILE`, `dpa_guidance.pace.Calibration`'s JSON):
the grid, each pair's means and standard errors, and in ``metadata`` the instrument (its folder, window and
weights' SHA-256), the sampler, the samples per point and the seeds, the model's identity (its weights' SHA-256),
the cost and the command. `load_calibration` refuses a folder without one (saying how to make one) and a file
made for other weights; `calibrated_pace` gives the calibrated schedule of a pair for a requested profile.
"""

from __future__ import annotations

import hashlib
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.evaluation.instruments import DEFAULT_CLASSIFIER_DIR, load_classifier
from dpa_edge.generation.preset import edge_scheduler
from dpa_edge.generation.sampler import make_model_fn, null_condition
from dpa_edge.model.folder import CALIBRATION_FILE, DEFAULT_MODEL_DIR, WEIGHTS_FILE
from dpa_edge.model.pretrained import PretrainedModel
from dpa_edge.model.representation import rotation_projection, sampler_root_channels
from dpa_guidance import LongRangeSampler
from dpa_guidance.pace import (
    DEFAULT_PROFILE,
    CalibratedSchedule,
    Calibration,
    Profile,
    check_profile,
    get_profile,
    measure_response,
)

__all__ = [
    "CALIBRATION_FILE",
    "DEFAULT_GRID",
    "DEFAULT_SAMPLES",
    "calibrate_model",
    "calibrated_pace",
    "calibration_path",
    "load_calibration",
    "pair_seed",
]

"""The calibration's file name in a model folder."""
DEFAULT_GRID = tuple(i / 10 for i in range(11))
"""The fixed weights of `calibrate_model`: 0, 0.1, ..., 1."""
DEFAULT_SAMPLES = 8
"""Segments sampled per pair and weight."""
DEFAULT_STEPS, DEFAULT_ETA, DEFAULT_GUIDANCE_SCALE = 50, 1.0, 2.0
"""The sampler of ``dpa-motion transition``: EDGE's 50 DDIM steps with eta 1, guidance scale 2."""
DIGITS = 6
"""Decimals of the recorded probabilities (far below their sampling error)."""
SEED_RULE = "pair (s, t) is sampled with torch.Generator().manual_seed(seed + C * id(s) + id(t)), C classes"

Say = Callable[[str], None]


def calibration_path(directory: str | Path | None = None) -> Path:
    """The calibration file of a model folder (None: the shipped default's)."""
    return Path(DEFAULT_MODEL_DIR if directory is None else directory) / CALIBRATION_FILE


def pair_seed(seed: int, source_id: int, target_id: int, num_classes: int) -> int:
    """The seed of a pair's sampler call (`SEED_RULE`): the same whichever classes a run covers."""
    return int(seed) + int(num_classes) * int(source_id) + int(target_id)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _shown(directory: Path) -> str:
    """A folder as the JSON records it: relative to the installed `dpa_edge` package when inside it."""
    package = Path(__file__).resolve().parents[1]
    try:
        return str(Path("dpa_edge") / Path(directory).resolve().relative_to(package))
    except ValueError:
        return str(Path(directory).resolve())


def _model_identity(motion_model: PretrainedModel) -> dict[str, Any]:
    """What identifies the calibrated model: its folder, the SHA-256 of its weights, classes, length, steps."""
    directory = Path(motion_model.directory)
    return {"directory": _shown(directory), "weights_sha256": _sha256(directory / WEIGHTS_FILE),
            "classes": list(motion_model.classes), "segment_length": int(motion_model.model.config.seq_len),
            "training_steps": motion_model.metadata.get("steps")}  # fmt: skip


def _perceive(classifier: MotionClassifier, motion_model: PretrainedModel, target: str) -> Callable:
    """The instrument: normalised segments (N, L, F) -> the classifier's probability of `target` (N,)."""
    index = classifier.class_index(target)

    def perceive(segments: torch.Tensor) -> torch.Tensor:
        probabilities = classifier.predict_proba(segments.to(torch.float32), motion_model.normalizer)
        return probabilities[:, index].to(torch.float64)

    return perceive


def calibrate_model(
    motion_model: PretrainedModel,
    classifier: MotionClassifier | None = None,
    classifier_dir: str | Path = DEFAULT_CLASSIFIER_DIR,
    weights: Sequence[float] = DEFAULT_GRID,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    num_inference_steps: int = DEFAULT_STEPS,
    guidance_scale: float = DEFAULT_GUIDANCE_SCALE,
    classes: Sequence[str] | None = None,
    command: str | None = None,
    say: Say | None = None,
) -> Calibration:
    """Measure the model's response for every ordered pair of `classes` (module docstring).

    Args:
        motion_model: the loaded model folder (`dpa_edge.model.pretrained.load_pretrained`).
        classifier: the instrument; None loads the one in `classifier_dir`.
        classifier_dir: the instrument's folder (default the shipped full-window classifier), recorded.
        weights: the grid of fixed weights, from 0 to 1 (`dpa_guidance.pace.check_response_grid`).
        samples: segments per pair and weight.
        seed: the base seed of `pair_seed`.
        num_inference_steps: DDIM steps (``dpa-motion transition``'s 50).
        guidance_scale: the CFG weight (``dpa-motion transition``'s 2).
        classes: the classes whose ordered pairs are calibrated (default all the model's).
        command: the command line, recorded.
        say: prints progress (None: silent).

    Returns:
        The `Calibration` (not yet saved).

    Raises:
        ValueError: fewer than 2 classes, a class the model or the instrument does not know, a bad grid, fewer
            than 1 sample or step.
    """
    say = say or (lambda _: None)
    classes = list(motion_model.classes if classes is None else classes)
    unknown = [c for c in classes if c not in motion_model.classes]
    if unknown or len(set(classes)) < 2:
        raise ValueError(f"calibrate at least 2 distinct classes of the model ({', '.join(motion_model.classes)}), "
                         f"got {classes}")
    if int(samples) < 1 or int(num_inference_steps) < 1:
        raise ValueError(f"`samples` and `num_inference_steps` must be >= 1, got {samples} and {num_inference_steps}")
    classifier = load_classifier(classifier_dir) if classifier is None else classifier
    missing = [c for c in classes if c not in classifier.classes]
    if missing:
        raise ValueError(f"the instrument in {classifier_dir} does not know the classes {missing} (it knows "
                         f"{list(classifier.classes)})")
    model = motion_model.model.eval()
    length = int(model.config.seq_len)
    sampler = LongRangeSampler(make_model_fn(model), edge_scheduler(), prediction_type="sample", segment_length=length,
                               overlap=0, root_channels=sampler_root_channels(motion_model.normalizer),
                               use_clipped_model_output=True,
                               denoised_fn=rotation_projection(motion_model.normalizer))  # as `dpa-motion` samples
    pairs = [(s, t) for s in classes for t in classes if s != t]
    probabilities, errors = {}, {}
    start = time.perf_counter()
    for number, (source, target) in enumerate(pairs, 1):
        pair_start = time.perf_counter()
        source_id, target_id = motion_model.classes.index(source), motion_model.classes.index(target)
        generator = torch.Generator().manual_seed(pair_seed(seed, source_id, target_id, len(motion_model.classes)))
        mean, error = measure_response(
            sampler, _perceive(classifier, motion_model, target), weights, samples,
            source=torch.tensor(source_id), target=torch.tensor(target_id), null=null_condition(model),
            feature_dim=model.config.nfeats, guidance_scale=guidance_scale, num_inference_steps=num_inference_steps,
            eta=DEFAULT_ETA, generator=generator,
        )  # fmt: skip
        probabilities[(source, target)] = [round(v, DIGITS) for v in mean.tolist()]
        errors[(source, target)] = [round(v, DIGITS) for v in error.tolist()]
        say(f"[{number}/{len(pairs)}] {source} -> {target}: p(target) " + " ".join(f"{p:.2f}" for p in mean.tolist())
            + f" ({time.perf_counter() - pair_start:.1f} s)")  # fmt: skip
    wall_time = time.perf_counter() - start
    metadata = {
        "response": "the instrument's mean probability of the target class on single segments sampled at each "
                    "fixed weight w (every step's mix U + s((1 - w)(A - U) + w(B - U))), per (source, target)",
        "instrument": {"role": "calibration (the full-window transition classifier); the pace is scored by "
                               "the separately trained fine instrument, dpa_edge/pretrained/classifier_10f",
                       "folder": _shown(Path(classifier_dir)), "window_frames": int(classifier.config.window),
                       "classes": list(classifier.classes),
                       "weights_sha256": _weights_sha256(Path(classifier_dir))},
        "sampler": {"scheduler": "EDGE's DDIM (dpa_edge.edge_scheduler)", "num_inference_steps":
                    int(num_inference_steps), "eta": DEFAULT_ETA, "guidance_scale": float(guidance_scale),
                    "segment_length": length, "overlap": 0, "use_clipped_model_output": True,
                    "rotation_projection": True},
        "samples_per_point": int(samples),
        "seeds": {"seed": int(seed), "rule": SEED_RULE},
        "model": _model_identity(motion_model),
        "cost": {"wall_time_s": round(wall_time, 1), "device": str(model.device),
                 "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                 "segments_sampled": len(pairs) * len(weights) * int(samples)},
        "command": command,
    }  # fmt: skip
    return Calibration(tuple(weights), probabilities, errors, metadata)


def _weights_sha256(directory: Path) -> str | None:
    path = directory / WEIGHTS_FILE
    return _sha256(path) if path.is_file() else None


def load_calibration(motion_model: PretrainedModel) -> Calibration:
    """The calibration of a loaded model folder, checked to be made for its weights.

    Raises:
        FileNotFoundError: the folder has no ``calibration.json``; the message says how to make one.
        ValueError: naming the file: malformed (`dpa_guidance.pace.Calibration.load`), or made for other weights
            (the message says how to calibrate again).
    """
    directory = Path(motion_model.directory)
    path = calibration_path(directory)
    remake = f"dpa-motion calibrate --model {directory}"
    if not path.is_file():
        raise FileNotFoundError(f"the model in {str(directory)!r} has no calibration ({path} is missing): a pace "
                                f"needs the model's measured response; make one with `{remake}` (a few minutes on a "
                                "CPU for the shipped model)")
    calibration = Calibration.load(path)
    recorded = calibration.metadata.get("model", {}).get("weights_sha256")
    current = _sha256(directory / WEIGHTS_FILE)
    if recorded != current:
        raise ValueError(f"{path} was made for other weights (SHA-256 {str(recorded)[:12]}..., the folder's are "
                         f"{current[:12]}...): calibrate again with `{remake}`")
    return calibration


def calibrated_pace(motion_model: PretrainedModel, source: str, target: str, profile: Profile = DEFAULT_PROFILE,
                    guidance_scale: float | str | None = None) -> CalibratedSchedule:  # fmt: skip
    """The calibrated schedule of source -> target for the requested profile, from the model folder's calibration.

    Args:
        motion_model: the loaded model folder.
        source: the pair's source class.
        target: the pair's target class.
        profile: the requested progress profile (`dpa_guidance.pace.PROFILES` or values from 0 to 1).
        guidance_scale: the transition's CFG weight: a warning says so when the response was measured at another.

    Raises:
        ValueError: a bad profile (checked before the file is read).
        FileNotFoundError, ValueError: as `load_calibration`; a pair the file does not hold or cannot pace (the
            file named).
    """
    get_profile(profile if isinstance(profile, str) else check_profile(profile))  # the request first, then the file
    calibration = load_calibration(motion_model)
    path = calibration_path(motion_model.directory)
    measured = calibration.metadata.get("sampler", {}).get("guidance_scale")
    if guidance_scale is not None and measured is not None and guidance_scale != measured:
        warnings.warn(f"{path} measured the response at guidance scale {measured}, the transition uses "
                      f"{guidance_scale}: its pace may differ from the requested one", stacklevel=2)
    try:
        return calibration.schedule(source, target, profile)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
