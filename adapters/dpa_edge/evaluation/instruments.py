"""The evaluation's instruments: the shipped classifiers, and a model's own trained on its data and cached."""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from dpa_edge.data.windows import WindowSet, cut_windows
from dpa_edge.evaluation.classifier import MotionClassifier, accuracy, train_classifier
from dpa_edge.model.folder import PRETRAINED_DIR

__all__ = [
    "CLASSIFIER_RECORD",
    "DEFAULT_CLASSIFIER_DIR",
    "DEFAULT_FINE_CLASSIFIER_DIR",
    "DEFAULT_FINE_FRAMES",
    "NO_FINE",
    "cache_folders",
    "cached_classifier",
    "classifier_folders",
    "held_out_accuracy",
    "load_classifier",
]

DEFAULT_CLASSIFIER_DIR = PRETRAINED_DIR / "classifier"
"""The shipped motion classifier of the transition metrics (30-frame windows, the embedded data's classes)."""
DEFAULT_FINE_CLASSIFIER_DIR = PRETRAINED_DIR / "classifier_10f"
"""The shipped fine transition instrument (the same classifier trained on 10-frame pieces)."""
DEFAULT_FINE_FRAMES = 10
"""Default window of the fine transition instrument (the evaluation's ``fine_classifier``): a third of a second."""
NO_FINE = "none"
"""``--fine-classifier none``: no fine transition instrument (no ``fine`` scores)."""
CLASSIFIER_RECORD = "accuracy.json"
"""Beside a saved classifier: its held-out accuracy and what it was trained on (`cached_classifier`)."""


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


def _shipped_fits(directory: Path, window: int, classes: Sequence[str]) -> bool:
    """Whether the shipped classifier in `directory` reads `window`-frame windows and knows every class of `classes`."""
    config = json.loads((directory / "config.json").read_text(encoding="utf-8"))
    return config.get("window") == window and set(classes) <= set(config.get("classes", ()))


def classifier_folders(classifier: str | Path | None, fine_classifier: str | Path | None, fine_frames: int,
                       window: int, classes: Sequence[str], cache_dir: str | Path | None = None
                       ) -> tuple[Path | None, Path | None, bool]:
    """The folders of the evaluation's transition instruments: ``(classifier, fine one, whether the fine one is used)``.

    Args:
        classifier: the classifier's folder (``--classifier``), or None for the shipped one.
        fine_classifier: the fine instrument's folder (``--fine-classifier``), None for the shipped one, or
            `NO_FINE` (any case) for none.
        fine_frames: the fine instrument's window (``--fine-frames``).
        window: the model's segment length, the classifier's window.
        classes: the model's classes.
        cache_dir: where classifiers trained for a model are kept (its folder): `cache_folders`.

    Returns:
        Without a folder, the shipped one (`DEFAULT_CLASSIFIER_DIR`, `DEFAULT_FINE_CLASSIFIER_DIR`) when it fits
        (`window` or `fine_frames`, and `classes`), else the one cached in `cache_dir` (``classifier``,
        ``classifier_<fine_frames>f``; `cached_classifier`) or, without `cache_dir`, None (`load_classifier` then
        trains one on the training split without saving it); with `NO_FINE`, no fine folder and False.
    """
    cached = (None, None) if cache_dir is None else cache_folders(cache_dir, fine_frames)
    folder = None if classifier is None else Path(classifier)
    if folder is None:
        folder = DEFAULT_CLASSIFIER_DIR if _shipped_fits(DEFAULT_CLASSIFIER_DIR, window, classes) else cached[0]
    if fine_classifier is not None and str(fine_classifier).lower() == NO_FINE:
        return folder, None, False
    fine = None if fine_classifier is None else Path(fine_classifier)
    if fine is None:
        shipped = _shipped_fits(DEFAULT_FINE_CLASSIFIER_DIR, fine_frames, classes)
        fine = DEFAULT_FINE_CLASSIFIER_DIR if shipped else cached[1]
    return folder, fine, True


def cache_folders(model_dir: str | Path, fine_frames: int) -> tuple[Path, Path]:
    """Where the classifiers trained for a model are kept: ``model_dir/classifier``, ``model_dir/classifier_<n>f``."""
    return Path(model_dir) / "classifier", Path(model_dir) / f"classifier_{int(fine_frames)}f"


def held_out_accuracy(classifier: MotionClassifier, windows: WindowSet) -> dict:
    """`accuracy` on labelled windows whose classes are all the classifier's (in any order, or a subset of them)."""
    unknown = [name for name in windows.classes if name not in classifier.classes]
    if unknown:
        raise ValueError(f"the classifier knows {list(classifier.classes)}, not the windows' classes {unknown}")
    relabel = torch.tensor([classifier.classes.index(name) for name in windows.classes], dtype=torch.long)
    relabelled = WindowSet(windows.local_rotations, windows.root_positions, relabel[windows.labels],
                           classifier.classes, windows.clip_names)  # fmt: skip
    return accuracy(classifier, relabelled)


def _record(directory: Path) -> dict | None:
    """The training record (`CLASSIFIER_RECORD`) of a cached classifier, or None if absent or unreadable."""
    try:
        record = json.loads((directory / CLASSIFIER_RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _stale(directory: Path, wanted: dict) -> str | None:
    """Why the classifier cached in `directory` cannot be reused for `wanted` (None: it can)."""
    if not (directory / "config.json").is_file():
        return "none cached yet"
    record = _record(directory)
    if record is None:
        return f"no readable {CLASSIFIER_RECORD} beside it"
    changed = [key for key, value in wanted.items() if record.get(key) != value]
    return f"it was trained with another {' and '.join(changed)}" if changed else None


def cached_classifier(directory: str | Path | None, train_windows: WindowSet, test_windows: WindowSet, *,
                      data: dict | None = None, frames: int | None = None, seed: int = 0, save: bool = True,
                      report: Callable[[str], None] | None = None) -> tuple[MotionClassifier, dict]:
    """A model's own transition classifier: the one cached in `directory` if it fits, else one trained now.

    A cached one is reused when its `CLASSIFIER_RECORD` says it was trained on the same data (`data`, e.g. the
    model's `DataSpec.to_dict`), classes, window and seed; otherwise one is trained on `train_windows` (cut into
    `frames`-frame pieces for a fine instrument), scored on `test_windows` (cut the same way) and, with `save`,
    written to `directory` with its record (the held-out accuracy, the training time, what it was trained on).
    The files are written to a temporary folder beside it first, so an interrupted run leaves no half classifier.

    Args:
        directory: the cache folder (`cache_folders`), or None to train without saving.
        train_windows: the model's training windows.
        test_windows: its held-out windows (the same classes), for the accuracy.
        data: what identifies the training data in the record (JSON-able).
        frames: the fine instrument's window; None: the windows' own length.
        seed: the training seed.
        save: write the classifier (False on the processes other than the main one).
        report: called with one line: what was loaded or trained, and the held-out accuracy.

    Returns:
        ``(classifier in eval mode, record)``; the record's ``"held_out"`` is `accuracy` on the held-out windows
        and ``"reused"`` says whether it came from the cache.
    """
    say = report or (lambda line: None)
    train = train_windows if frames is None else cut_windows(train_windows, frames)
    test = test_windows if frames is None else cut_windows(test_windows, frames)
    window = train.local_rotations.shape[1]
    wanted = {"classes": list(train.classes), "window": window, "seed": seed, "data": data}
    folder = None if directory is None else Path(directory)
    why = "not saved" if folder is None else _stale(folder, wanted)
    if folder is not None and why is None:
        classifier = MotionClassifier.from_pretrained(folder).eval()
        record = _record(folder) or {}
        say(f"classifier ({window} frames): reusing {folder}; held-out {_accuracy_line(record['held_out'])}")
        return classifier, {**record, "reused": True}
    start = time.perf_counter()
    classifier = train_classifier(train, seed=seed)
    seconds = time.perf_counter() - start
    record = {**wanted, "train_seconds": round(seconds, 2), "train_windows": len(train.labels),
              "trained_on": "the model's training split", "held_out": accuracy(classifier, test),
              "train_balanced_accuracy": accuracy(classifier, train)["balanced_accuracy"]}  # fmt: skip
    where = "not saved"
    if folder is not None and save:
        _save_atomically(classifier, record, folder)
        where = f"saved in {folder}"
    say(f"classifier ({window} frames): trained on {len(train.labels)} training windows in {seconds:.1f} s "
        f"({why}), {where}; held-out {_accuracy_line(record['held_out'])}")  # fmt: skip
    return classifier, {**record, "reused": False}


def _accuracy_line(held_out: dict) -> str:
    """``accuracy 0.93, balanced 0.88 on 120 windows`` of an `accuracy` result."""
    return (f"accuracy {held_out['accuracy']:.3f}, balanced {held_out['balanced_accuracy']:.3f} on "
            f"{sum(held_out['count'].values())} windows")


def _save_atomically(classifier: MotionClassifier, record: dict, folder: Path) -> None:
    """Write the classifier and its record into `folder` by way of a temporary folder beside it."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{folder.name}-", dir=folder.parent) as staging:
        staged = Path(staging)
        classifier.save_pretrained(staged)
        (staged / CLASSIFIER_RECORD).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        folder.mkdir(exist_ok=True)
        (folder / CLASSIFIER_RECORD).unlink(missing_ok=True)  # the record last: a half-written folder is stale
        for path in sorted(staged.iterdir(), key=lambda p: p.name == CLASSIFIER_RECORD):
            os.replace(path, folder / path.name)
