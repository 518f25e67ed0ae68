"""Where a model's training and held-out windows come from: the embedded set, or your own AIST++ / AMASS copies.

`DataSpec` names a data set: ``embedded`` (the shipped clips, under their own rules) or ``aist_amass`` (an AIST++
motions folder, an AMASS folder, optionally HumanML3D's ``index.csv`` selecting AMASS subsequences), the window and
stride, the split's seed and optionally a subset of the classes. `load_split_windows` reads it once and returns both
splits with a `DataSummary`: sequences and windows per class and split, the files read and skipped, the sequences
too short for one window, and what would not work (`DataSummary.warnings`, `check_trainable`).

A model trained by `dpa_edge.training.train` records its `DataSpec` in its ``training.json`` (key ``"data"``, folders as
absolute paths); `model_data_spec` reads it back and `load_model_windows` returns the windows the model was trained
on and those held out from it, with the model's class names, for an evaluation on the model's own data.

Real data follow the paper's rules (`dpa_edge.data.windows`): 150-frame windows (5 s at 30 fps) every 15 frames,
an 80/20 split by sequence per class (seeded), AIST++ genres as classes and AMASS as the one source class.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from dpa_edge.checks import check_choice, from_fields
from dpa_edge.data.loaders import (
    AMASS_MOTION_SUFFIXES,
    find_aist_motions,
    find_amass_motions,
    humanml3d_clips,
    humanml3d_index_rows,
    load_aist_motion,
    load_amass_motion,
    no_aist_motions,
    no_amass_motions,
)
from dpa_edge.data.motion import FPS, MotionClip
from dpa_edge.data.windows import (
    EMBEDDED_STRIDE,
    EMBEDDED_WINDOW,
    TRAIN_FRACTION,
    WindowSet,
    embedded_windows,
    sequence_split,
    stack_clip_windows,
)
from dpa_edge.io.readers import MotionFileError, read_text, reading
from dpa_edge.model.folder import CLASSES_FILE, TRAINING_FILE

__all__ = [
    "DATASETS",
    "DataSpec",
    "DataSummary",
    "SourceFiles",
    "SplitWindows",
    "check_trainable",
    "load_clips",
    "load_model_windows",
    "load_split_windows",
    "model_data_spec",
    "summarize_windows",
]

DATASETS = ("embedded", "aist_amass")
"""The data sets a `DataSpec` names: the shipped clips, or your own AIST++ / AMASS (/ HumanML3D) copies."""

_LISTED = 5  # sequences named in a message before "... N more"


@dataclass(frozen=True, kw_only=True)
class DataSpec:
    """Which data set, cut how: everything needed to cut the same windows again.

    Attributes:
        dataset: one of `DATASETS`.
        aist_dir: AIST++'s ``motions/`` folder (``aist_amass``): its genres are classes.
        amass_dir: an AMASS folder (``aist_amass``), searched recursively: the source class ``everyday``.
        humanml3d_index: HumanML3D's ``index.csv``: read its AMASS subsequences from `amass_dir` instead of whole
            files.
        window, stride: frames per window and between window starts (30 fps).
        seed: seeds the split by sequence (``aist_amass``).
        train_fraction: the share of each class's sequences that trains (``aist_amass``).
        classes: keep only these classes of the data (None: all it has).
    """

    dataset: str = "embedded"
    aist_dir: str | None = None
    amass_dir: str | None = None
    humanml3d_index: str | None = None
    window: int = EMBEDDED_WINDOW
    stride: int = EMBEDDED_STRIDE
    seed: int = 0
    train_fraction: float = TRAIN_FRACTION
    classes: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        check_choice("dataset", self.dataset, DATASETS)
        for name in ("aist_dir", "amass_dir", "humanml3d_index"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, str(getattr(self, name)))
        if self.classes is not None:
            object.__setattr__(self, "classes", tuple(self.classes))
            if not self.classes:
                raise ValueError("`classes` must name at least one class, or be None for all of the data's")
        folders = [n for n in ("aist_dir", "amass_dir", "humanml3d_index") if getattr(self, n) is not None]
        if self.dataset == "embedded" and folders:
            raise ValueError(f"the embedded data set reads no folders, got {folders}: use dataset 'aist_amass' for "
                             "your own data")  # fmt: skip
        if self.humanml3d_index is not None and self.amass_dir is None:
            raise ValueError("`humanml3d_index` selects subsequences of AMASS files: it needs `amass_dir` too "
                             "(--amass-dir, the AMASS folder its source_path column points into)")  # fmt: skip
        if self.dataset == "aist_amass" and not (self.aist_dir or self.amass_dir):
            raise ValueError("dataset 'aist_amass' needs an AIST++ motions folder, an AMASS folder or both "
                             "(`aist_dir`, `amass_dir`; --aist-dir, --amass-dir)")  # fmt: skip
        for name in ("window", "stride"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"`{name}` must be a positive integer, got {value!r}")
        if not 0.0 < self.train_fraction < 1.0:
            raise ValueError(f"`train_fraction` must be in (0, 1), got {self.train_fraction!r}")

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain JSON-able values, its folders as absolute paths (a record that works from anywhere)."""
        data = asdict(self)
        for name in ("aist_dir", "amass_dir", "humanml3d_index"):
            if data[name] is not None:
                data[name] = os.path.abspath(data[name])
        data["classes"] = None if self.classes is None else list(self.classes)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DataSpec:
        """A spec from `to_dict`'s output; unknown keys are refused with the valid ones."""
        return from_fields(cls, data)


@dataclass(frozen=True)
class SourceFiles:
    """What one folder or index gave: how many motion files (or rows) were read and how many other files skipped."""

    source: str
    path: str
    read: int
    skipped: int
    skipped_what: str

    def line(self) -> str:
        """One line for the summary: ``AMASS /data/amass: 120 motion files read, 14 skipped (body shapes ...)``."""
        unit = "rows" if self.source == "HumanML3D" else "motion files"
        skipped = f", {self.skipped} skipped ({self.skipped_what})" if self.skipped else ""
        return f"{self.source} {self.path}: {self.read} {unit} read{skipped}"


@dataclass(frozen=True)
class DataSummary:
    """Sequences and windows per class and split, and what was read to get them.

    Attributes:
        dataset: the data set's name (`DATASETS`), or ``"windows"`` for windows given directly.
        classes: the class names in label order.
        window, stride: frames per window and between window starts.
        counts: ``counts[split][class] = {"sequences": n, "windows": m}``; a sequence counts when it is in the
            split (for the embedded set, split by time, every clip with a window there).
        short: the sequences shorter than one window (they give none): ``{"name", "class", "split", "seconds"}``.
        files: the folders and index read (`SourceFiles`).
    """

    dataset: str
    classes: tuple[str, ...]
    window: int
    stride: int
    counts: dict[str, dict[str, dict[str, int]]]
    short: tuple[dict[str, Any], ...] = ()
    files: tuple[SourceFiles, ...] = ()

    @property
    def splits(self) -> tuple[str, ...]:
        """The splits counted (``train``, and ``test`` unless only training windows were given)."""
        return tuple(self.counts)

    def windows(self, split: str) -> dict[str, int]:
        """Windows per class of one split."""
        return {name: self.counts[split][name]["windows"] for name in self.classes}

    def to_dict(self) -> dict[str, Any]:
        """The summary as plain JSON-able values (``data_summary.json``), with its warnings."""
        return {"dataset": self.dataset, "classes": list(self.classes), "window": self.window, "stride": self.stride,
                "fps": FPS, "counts": self.counts, "short_sequences": list(self.short),
                "files": [asdict(f) for f in self.files], "warnings": self.warnings()}  # fmt: skip

    def table(self) -> str:
        """The summary as text: the files read, then a class x split table of sequences and windows."""
        seconds = self.window / FPS
        lines = [f"data: {self.dataset}, {len(self.classes)} classes; windows of {self.window} frames "
                 f"({seconds:g} s at {FPS} fps) every {self.stride} frames"]  # fmt: skip
        lines += [f"  {f.line()}" for f in self.files]
        width = max([len("class"), len("total")] + [len(c) for c in self.classes])
        head = "".join(f"{f'{split} seq':>12}{f'{split} win':>12}" for split in self.splits)
        lines.append(f"{'class':<{width}}{head}")
        for name in self.classes:
            cells = "".join(f"{self.counts[s][name]['sequences']:>12}{self.counts[s][name]['windows']:>12}"
                            for s in self.splits)  # fmt: skip
            lines.append(f"{name:<{width}}{cells}")
        totals = "".join(f"{sum(c['sequences'] for c in self.counts[s].values()):>12}"
                         f"{sum(c['windows'] for c in self.counts[s].values()):>12}" for s in self.splits)  # fmt: skip
        lines.append(f"{'total':<{width}}{totals}")
        return "\n".join(lines)

    def untrainable(self) -> list[str]:
        """The classes without a single training window."""
        return [name for name in self.classes if self.counts["train"][name]["windows"] == 0]

    def warnings(self) -> list[str]:
        """What will not work later or was left unused: classes without held-out windows, too-short sequences."""
        notes = []
        if self.short:
            listed = ", ".join(f"{s['name']} ({s['class']}, {s['seconds']:.1f} s)" for s in self.short[:_LISTED])
            more = f", ... {len(self.short) - _LISTED} more" if len(self.short) > _LISTED else ""
            count, verb = ("1 sequence is", "gives") if len(self.short) == 1 else (f"{len(self.short)} sequences are",
                                                                                  "give")
            notes.append(f"{count} shorter than one window ({self.window} frames = {self.window / FPS:g} s) and "
                         f"{verb} no window: {listed}{more}")  # fmt: skip
        if "test" in self.counts:
            empty = [name for name in self.classes if self.counts["test"][name]["windows"] == 0]
            if empty and len(empty) == len(self.classes):
                notes.append("the held-out split has no window at all: a comparison on this data "
                             "(dpa-motion compare) has no ground truth")  # fmt: skip
            for name in [] if len(empty) == len(self.classes) else empty:
                test, train = self.counts["test"][name], self.counts["train"][name]
                why = (f"all its {train['sequences']} sequences are in training (a class needs two sequences to "
                       "hold one out)" if test["sequences"] == 0 else
                       f"its {test['sequences']} held-out sequences are shorter than one window")  # fmt: skip
                notes.append(f"class {name!r} has no held-out window ({why}): a comparison on this data cannot "
                             "score it")  # fmt: skip
        return notes


def check_trainable(summary: DataSummary) -> None:
    """Refuse data with a class that has no training window, saying why (too-short sequences, or none at all).

    Raises:
        ValueError: naming each such class, its sequences and what would fix it.
    """
    problems = []
    for name in summary.untrainable():
        short = [s for s in summary.short if s["class"] == name and s["split"] == "train"]
        sequences = summary.counts["train"][name]["sequences"]
        if short:
            listed = ", ".join(f"{s['name']} ({s['seconds']:.1f} s)" for s in short[:_LISTED])
            these = "its training sequence is" if sequences == 1 else f"its {sequences} training sequences are"
            problems.append(f"class {name!r} has no training window: {these} shorter than one window "
                            f"({summary.window} frames = {summary.window / FPS:g} s): {listed}")  # fmt: skip
        else:
            problems.append(f"class {name!r} has no training window ({sequences} training sequences)")
    if problems:
        raise ValueError("; ".join(problems) + ". Add longer sequences of those classes, leave them out "
                         "(--classes), or train with a shorter --window")  # fmt: skip


@dataclass(frozen=True)
class SplitWindows:
    """Both splits of a data set, cut the same way, with their summary and the spec that gave them."""

    train: WindowSet
    test: WindowSet
    summary: DataSummary
    spec: DataSpec | None = None
    clips: tuple[MotionClip, ...] = field(default=(), repr=False)

    @property
    def classes(self) -> tuple[str, ...]:
        """The class names in label order (the same for both splits)."""
        return self.train.classes


def _names(paths: Sequence[Path], count: int = 3) -> str:
    """The file names among `paths`, most frequent first, with how often each occurs: ``shape.npz x12, ...``."""
    frequency = Counter(p.name for p in paths).most_common()
    shown = [f"{name} x{n}" if n > 1 else name for name, n in frequency[:count]]
    return ", ".join(shown) + (f", ... {len(frequency) - count} other names" if len(frequency) > count else "")


def _amass_name(path: Path, folder: Path) -> str:
    return str(path.relative_to(folder).with_suffix(""))


def load_clips(spec: DataSpec, progress: Callable[[str], None] | None = None
               ) -> tuple[list[MotionClip], tuple[SourceFiles, ...]]:
    """The clips of an ``aist_amass`` spec (its folders and index) and what each folder gave.

    `progress`, when given, is called with a line before each folder is read.

    Raises:
        FileNotFoundError: a folder or index that does not exist.
        MotionFileError: a folder without motion files, an index without AMASS rows, or a malformed file (named).
        ValueError: `spec.classes` names a class the data does not have (the message lists those it has).
    """
    if spec.dataset != "aist_amass":
        raise ValueError(f"`load_clips` reads the folders of dataset 'aist_amass', got {spec.dataset!r}")
    clips: list[MotionClip] = []
    files: list[SourceFiles] = []
    say = progress or (lambda line: None)
    if spec.aist_dir is not None:
        folder = Path(spec.aist_dir)
        found = find_aist_motions(folder)
        if not found.motions:
            raise no_aist_motions(folder, found)
        say(f"reading {len(found.motions)} AIST++ motion files in {folder}")
        clips += [load_aist_motion(p) for p in found.motions]
        files.append(SourceFiles("AIST++", str(folder), len(found.motions), len(found.skipped),
                                 "not *.pkl named by a genre code: " + _names(found.skipped)))  # fmt: skip
    if spec.humanml3d_index is not None:
        rows, left_out = humanml3d_index_rows(spec.humanml3d_index)
        if not rows:
            raise MotionFileError(spec.humanml3d_index, "lists no AMASS subsequence (every row is HumanAct12's or "
                                                        "the index has no rows)")  # fmt: skip
        say(f"reading {len(rows)} HumanML3D subsequences of AMASS files in {spec.amass_dir}")
        clips += humanml3d_clips(rows, spec.humanml3d_index, spec.amass_dir)
        files.append(SourceFiles("HumanML3D", spec.humanml3d_index, len(rows), left_out,
                                 "HumanAct12 rows, not in AMASS"))  # fmt: skip
    elif spec.amass_dir is not None:
        folder = Path(spec.amass_dir)
        found = find_amass_motions(folder)
        if not found.motions:
            raise no_amass_motions(folder, found)
        say(f"reading {len(found.motions)} AMASS motion files under {folder}")
        clips += [load_amass_motion(p, name=_amass_name(p, folder)) for p in found.motions]
        motions = " / ".join(f"*{s}" for s in AMASS_MOTION_SUFFIXES)
        files.append(SourceFiles("AMASS", str(folder), len(found.motions), len(found.skipped),
                                 f"not {motions}: " + _names(found.skipped)))  # fmt: skip
    if spec.classes is not None:
        found_classes = sorted({clip.label for clip in clips})
        missing = [name for name in spec.classes if name not in found_classes]
        if missing:
            raise ValueError(f"`classes` names {missing}, which the data does not have; its classes are "
                             f"{found_classes}")  # fmt: skip
        clips = [clip for clip in clips if clip.label in spec.classes]
    return clips, tuple(files)


def _count(windows: WindowSet, clips: Sequence[MotionClip] | None) -> dict[str, dict[str, int]]:
    """``{class: {"sequences", "windows"}}`` of one split: sequences from `clips` if given, else the windows' clips."""
    windows_per_class = windows.counts()
    sequences = dict.fromkeys(windows.classes, 0)
    if clips is None:
        for label, _clip in set(zip(windows.labels.tolist(), windows.clip_names)):
            sequences[windows.classes[label]] += 1
    else:
        for clip in clips:
            sequences[clip.label] += 1
    return {name: {"sequences": sequences[name], "windows": windows_per_class[name]} for name in windows.classes}


def summarize_windows(train: WindowSet, test: WindowSet | None = None, dataset: str = "windows",
                      stride: int | None = None, files: tuple[SourceFiles, ...] = (),
                      split_clips: dict[str, Sequence[MotionClip]] | None = None) -> DataSummary:
    """The `DataSummary` of window sets (training only when `test` is None).

    `split_clips` (the clips of each split) makes the sequence counts include sequences too short for a window
    and lists those; without it a sequence counts when it has a window.
    """
    window = train.local_rotations.shape[1]
    sets = {"train": train} if test is None else {"train": train, "test": test}
    counts = {split: _count(ws, None if split_clips is None else split_clips[split]) for split, ws in sets.items()}
    short = []
    for split, clips in (split_clips or {}).items():
        short += [{"name": c.name, "class": c.label, "split": split, "seconds": round(c.num_frames / c.fps, 2)}
                  for c in clips if c.num_frames < window]  # fmt: skip
    return DataSummary(dataset, tuple(train.classes), window, stride or 0, counts, tuple(short), files)


def load_split_windows(spec: DataSpec, progress: Callable[[str], None] | None = None) -> SplitWindows:
    """Both splits of `spec`'s data set with their summary.

    Nothing is refused here for being unusable: `check_trainable` and `DataSummary.warnings` say what is, and
    callers apply them as they need (training refuses a class without training windows, an evaluation one
    without held-out windows).

    Raises:
        FileNotFoundError, MotionFileError, ValueError: as `load_clips`; for the embedded set, `spec.classes`
            naming a class it does not have.
    """
    if spec.dataset == "embedded":
        train = embedded_windows("train", window=spec.window, stride=spec.stride)
        test = embedded_windows("test", window=spec.window, stride=spec.stride)
        if spec.classes is not None:
            train, test = _keep_classes(train, spec.classes), _keep_classes(test, spec.classes)
        return SplitWindows(train, test, summarize_windows(train, test, spec.dataset, spec.stride), spec)
    clips, files = load_clips(spec, progress)
    train_clips, test_clips = sequence_split(clips, spec.train_fraction, spec.seed)
    classes = sorted({clip.label for clip in clips})
    train = stack_clip_windows(train_clips, classes, spec.window, spec.stride)
    test = stack_clip_windows(test_clips, classes, spec.window, spec.stride)
    summary = summarize_windows(train, test, spec.dataset, spec.stride, files,
                                {"train": train_clips, "test": test_clips})  # fmt: skip
    return SplitWindows(train, test, summary, spec, tuple(clips))


def _keep_classes(windows: WindowSet, classes: Sequence[str]) -> WindowSet:
    """Only the windows of `classes` (in the windows' class order), relabelled."""
    missing = [name for name in classes if name not in windows.classes]
    if missing:
        raise ValueError(f"`classes` names {missing}, which the data does not have; its classes are "
                         f"{list(windows.classes)}")  # fmt: skip
    kept = [name for name in windows.classes if name in classes]
    relabel = torch.full((len(windows.classes),), -1, dtype=torch.long)
    for new, name in enumerate(kept):
        relabel[windows.classes.index(name)] = new
    labels = relabel[windows.labels]
    mask = labels >= 0
    names = tuple(n for n, m in zip(windows.clip_names, mask.tolist()) if m)
    return WindowSet(windows.local_rotations[mask], windows.root_positions[mask], labels[mask], tuple(kept), names)


def _read_json(path: Path, what: str) -> Any:
    text = read_text(path, what)
    with reading(path, f"{what} (JSON)"):
        return json.loads(text)


def model_data_spec(model_dir: str | Path, aist_dir: str | None = None, amass_dir: str | None = None,
                    humanml3d_index: str | None = None) -> DataSpec:
    """The `DataSpec` a model folder was trained on (its ``training.json``), with its folders replaced if given.

    A record without a ``"data"`` entry (models trained before it was written) gives the spec of its config's
    data set, window, stride and seed; its folders must then be given for ``aist_amass``.

    Raises:
        FileNotFoundError: no ``training.json`` in `model_dir`.
        MotionFileError: a ``training.json`` that is not a training record.
        ValueError: an ``aist_amass`` model whose folders are neither recorded nor given.
    """
    path = Path(model_dir) / TRAINING_FILE
    record = _read_json(path, "the training record of dpa_edge.training.train")
    if not isinstance(record, dict) or not isinstance(record.get("config"), dict):
        raise MotionFileError(path, "a training record is a JSON object with the run's 'config'")
    given = {k: v for k, v in (("aist_dir", aist_dir), ("amass_dir", amass_dir),
                               ("humanml3d_index", humanml3d_index)) if v is not None}  # fmt: skip
    data = record.get("data")
    if isinstance(data, dict):
        with reading(path, "a training record with a valid 'data' entry"):
            spec = DataSpec.from_dict(data)
        if given:
            folders = {"aist_dir": None, "amass_dir": None, "humanml3d_index": None, **given}
            spec = replace(spec, dataset="aist_amass", **folders)
        return spec
    config = record["config"]
    dataset = config.get("dataset", "embedded")
    if dataset == "aist_amass" and not given:
        raise ValueError(f"{path} does not record where the model's data is: give its folders (--aist-dir, "
                         "--amass-dir, --humanml3d-index)")  # fmt: skip
    with reading(path, "a training record with a valid 'config'"):
        return DataSpec(dataset="aist_amass" if given else dataset, window=config["window"],
                        stride=config["stride"], seed=config.get("seed", 0), **given)  # fmt: skip


def load_model_windows(model_dir: str | Path, aist_dir: str | None = None, amass_dir: str | None = None,
                       humanml3d_index: str | None = None,
                       progress: Callable[[str], None] | None = None) -> SplitWindows:
    """The training and held-out windows of a trained model's own data (`model_data_spec`).

    The data must give exactly the model's classes (its ``classes.json``), in that order.

    Raises:
        as `model_data_spec` and `load_split_windows`; ValueError when the data's classes are not the model's.
    """
    spec = model_data_spec(model_dir, aist_dir, amass_dir, humanml3d_index)
    classes_path = Path(model_dir) / CLASSES_FILE
    model_classes = _read_json(classes_path, "the class list of a model folder")
    if not (isinstance(model_classes, list) and all(isinstance(c, str) for c in model_classes)):
        raise MotionFileError(classes_path, "a class list is a JSON list of class names")
    split = load_split_windows(spec, progress)
    if list(split.classes) != model_classes:
        raise ValueError(f"the data gives classes {list(split.classes)} but the model in {model_dir} was trained on "
                         f"{model_classes}: point it at the data it was trained on")  # fmt: skip
    return split

