"""A calibration: the measured responses of a model's class pairs, saved as JSON, and their schedules."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dpa_guidance.pace.profiles import DEFAULT_PROFILE, Profile, check_profile, get_profile
from dpa_guidance.pace.response import (
    MIN_RESPONSE_SPAN,
    CalibratedSchedule,
    check_response_grid,
    isotonic_regression,
    perceived_progress,
)

__all__ = [
    "CALIBRATION_FORMAT",
    "Calibration",
    "calibrated_schedule",
]

CALIBRATION_FORMAT = "dpa-guidance/calibration"
CALIBRATION_VERSION = 1
_NUMBER = r"-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?"
_NUMBER_LIST = re.compile(rf"\[\s*({_NUMBER}(?:,\s*{_NUMBER})*)\s*\]")
"""A JSON list of numbers, which `Calibration.save` writes on one line."""


@dataclass(frozen=True)
class Calibration:
    """A model's measured response per class pair, with what it was measured with (read and written as JSON).

    Attributes:
        weights: (G,) the grid of fixed weights, from 0 to 1 (`check_response_grid`).
        probabilities: ``{(source, target): (G,) mean target probability}``, as measured (not monotone-ised).
        standard_errors: the same keys, the standard error of each mean (empty: not recorded).
        metadata: what a reader needs to trust it: the instrument, the sampler, samples and seeds, the model's
            identity, the cost (free-form JSON values; the adapter's `dpa_edge.evaluation.calibration` says which).

    Raises:
        ValueError: a bad grid, a pair with its source as its target, a response of another length or outside
            [0, 1], standard errors for other pairs or of another length.
    """

    weights: tuple[float, ...]
    probabilities: Mapping[tuple[str, str], tuple[float, ...]]
    standard_errors: Mapping[tuple[str, str], tuple[float, ...]] = field(default_factory=dict)
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        grid = check_response_grid(self.weights)
        object.__setattr__(self, "weights", grid)
        probabilities = {}
        for pair, values in self.probabilities.items():
            source, target = _pair(pair)
            p = tuple(float(v) for v in values)
            if len(p) != len(grid) or not all(0.0 <= v <= 1.0 for v in p):  # NaN fails both comparisons
                raise ValueError(f"the response of {source} -> {target} must be {len(grid)} probabilities in "
                                 f"[0, 1] (one per grid weight), got {list(p)}.")
            probabilities[(source, target)] = p
        if not probabilities:
            raise ValueError("a calibration needs the response of at least one class pair.")
        errors = {}
        for pair, values in self.standard_errors.items():
            pair = _pair(pair)
            e = tuple(float(v) for v in values)
            if pair not in probabilities or len(e) != len(grid) or not all(v >= 0 for v in e):
                raise ValueError(f"standard errors of {pair[0]} -> {pair[1]} must be {len(grid)} numbers >= 0 for "
                                 "a pair with a response.")
            errors[pair] = e
        object.__setattr__(self, "probabilities", probabilities)
        object.__setattr__(self, "standard_errors", errors)
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        """The calibrated (source, target) pairs, in the order measured."""
        return tuple(self.probabilities)

    def _probabilities(self, source: str, target: str) -> tuple[float, ...]:
        pair = (source, target)
        if pair not in self.probabilities:
            held = ", ".join(f"{s} -> {t}" for s, t in self.pairs)
            raise ValueError(f"the calibration has no response for {source} -> {target}; it holds: {held}.")
        return self.probabilities[pair]

    def response(self, source: str, target: str) -> torch.Tensor:
        """(G,) the pair's monotone-ised response ``p(w)`` (isotonic regression of the measured means)."""
        return isotonic_regression(self._probabilities(source, target))

    def progress(self, source: str, target: str, min_span: float = MIN_RESPONSE_SPAN) -> torch.Tensor:
        """(G,) the pair's perceived progress r at the grid (`perceived_progress`)."""
        return perceived_progress(self._probabilities(source, target), min_span, f"the response of {source} -> "
                                                                                  f"{target}")  # fmt: skip

    def schedule(self, source: str, target: str, profile: Profile = DEFAULT_PROFILE) -> CalibratedSchedule:
        """The calibrated schedule of the pair for the requested profile."""
        return CalibratedSchedule(self.weights, tuple(self.progress(source, target).tolist()), _profile(profile))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of `save` (``format``, ``version``, ``weights``, ``pairs``, ``metadata``)."""
        pairs = []
        for (source, target), p in self.probabilities.items():
            entry: dict[str, Any] = {"source": source, "target": target, "target_probability": list(p)}
            if (source, target) in self.standard_errors:
                entry["standard_error"] = list(self.standard_errors[(source, target)])
            pairs.append(entry)
        return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "weights": list(self.weights),
                "pairs": pairs, "metadata": dict(self.metadata)}  # fmt: skip

    @classmethod
    def from_dict(cls, data: Any, origin: str = "the calibration") -> Calibration:
        """A calibration from the JSON object of `to_dict`; `origin` (e.g. the file) names it in errors.

        Raises:
            ValueError: naming `origin` and the problem (not this format or version, missing or malformed keys,
                the checks of the class).
        """
        if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
            raise ValueError(f"{origin} is not a calibration: a JSON object with \"format\": "
                             f"{CALIBRATION_FORMAT!r} is expected.")
        if data.get("version") != CALIBRATION_VERSION:
            raise ValueError(f"{origin} has calibration version {data.get('version')!r}; this dpa-guidance reads "
                             f"version {CALIBRATION_VERSION}: calibrate again.")
        try:
            pairs = data["pairs"]
            if not isinstance(pairs, list) or not all(isinstance(entry, dict) for entry in pairs):
                raise ValueError("\"pairs\" must be a list of objects")
            probabilities = {(e["source"], e["target"]): e["target_probability"] for e in pairs}
            if len(probabilities) != len(pairs):
                raise ValueError("a (source, target) pair is listed twice")
            errors = {(e["source"], e["target"]): e["standard_error"] for e in pairs if "standard_error" in e}
            metadata = data.get("metadata", {})
            if not isinstance(metadata, dict):
                raise ValueError("\"metadata\" must be an object")
            return cls(data["weights"], probabilities, errors, metadata)
        except KeyError as error:
            raise ValueError(f"{origin} is incomplete: missing {error}.") from None
        except (TypeError, ValueError) as error:
            raise ValueError(f"{origin} is malformed: {error}") from None

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON to `path` (its folder must exist); returns the path."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1)
        path.write_text(_NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration that `save` wrote.

        Raises:
            FileNotFoundError: no such file.
            ValueError: naming the file: not JSON, or not a valid calibration (`from_dict`).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no calibration file {str(path)!r}")
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not valid JSON ({error}): it cannot be a calibration.") from None
        return cls.from_dict(data, str(path))


def calibrated_schedule(calibration: Calibration, source: str, target: str,
                        profile: Profile = DEFAULT_PROFILE) -> CalibratedSchedule:  # fmt: skip
    """The calibrated schedule ``w(u) = r^-1(tau(u))`` of (source, target) (`Calibration.schedule`)."""
    return calibration.schedule(source, target, profile)


def _pair(pair: Any) -> tuple[str, str]:
    """A (source, target) pair of distinct class names."""
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and all(isinstance(c, str) and c for c in pair)):
        raise ValueError(f"a calibrated pair must be two class names (source, target), got {pair!r}.")
    if pair[0] == pair[1]:
        raise ValueError(f"a calibrated pair must have two different classes, got {pair[0]} -> {pair[1]}.")
    return str(pair[0]), str(pair[1])


def _profile(profile: Profile) -> str | tuple[float, ...]:
    """A profile in its stored form: a known name, or checked values."""
    if isinstance(profile, str):
        get_profile(profile)
        return profile
    return check_profile(profile)
