"""The evaluation's inputs (`compare.main`): the model's own data, its class checks, the instruments.

Any model, its own data: the command line's ground truth is the held-out split of the data the model was trained
on (`dpa_edge.data.load_model_windows`: the folders its ``training.json`` records, or ``--aist-dir``,
``--amass-dir``, ``--humanml3d-index``); every class check runs before the classifiers are trained (`prepare`).

The transition instruments: the command line uses the shipped classifiers by default (`DEFAULT_CLASSIFIER_DIR`,
`DEFAULT_FINE_CLASSIFIER_DIR`, beside the default model; ``--fine-classifier none``: no fine one) when they fit the
model; for another model's classes or segment length it trains both on the model's training split and caches them
in the model folder (``MODEL/classifier``, ``MODEL/classifier_10f``, each with its held-out accuracy in
``accuracy.json``; reused while the data is the same). `model_instrument` gives other commands the same one.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dpa_edge.data.sources import SplitWindows, load_model_windows
from dpa_edge.data.windows import WindowSet, cut_windows
from dpa_edge.evaluation.classifier import MotionClassifier
from dpa_edge.evaluation.generate import process_state
from dpa_edge.evaluation.instruments import (
    DEFAULT_CLASSIFIER_DIR,
    DEFAULT_FINE_CLASSIFIER_DIR,
    DEFAULT_FINE_FRAMES,
    NO_FINE,
    cached_classifier,
    classifier_folders,
    held_out_accuracy,
    load_classifier,
)
from dpa_edge.evaluation.protocol import transition_pairs
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, PretrainedModel

if TYPE_CHECKING:
    from dpa_edge.evaluation.config import CompareConfig

__all__ = ["CompareInputs", "Instrument", "add_instrument_options", "check_compare_classes", "inputs_record",
           "model_instrument", "prepare"]


def add_instrument_options(parser: argparse.ArgumentParser) -> None:
    """`dpa-motion compare`'s instrument options (`prepare` reads them): the classifier folders, the fine window."""
    parser.add_argument("--classifier", type=Path,
                        help="classifier folder: loaded if present, else trained on the training split + saved "
                             "(default: the shipped one, dpa_edge/pretrained/classifier, when it knows the model's "
                             "classes and segment length; else one trained on the model's training split, cached "
                             "in MODEL/classifier)")
    parser.add_argument("--fine-classifier",
                        help="a second transition instrument on short windows (--fine-frames), the fine columns: "
                             "loaded if present, else trained on the training split cut to that length + saved "
                             "(default: the shipped 10-frame one, dpa_edge/pretrained/classifier_10f, when it fits "
                             f"the model, else one cached in MODEL/classifier_<frames>f; '{NO_FINE}': no fine "
                             "instrument)")
    parser.add_argument("--fine-frames", type=int, default=DEFAULT_FINE_FRAMES,
                        help=f"window of the fine instrument in frames (default {DEFAULT_FINE_FRAMES})")


@dataclass(frozen=True)
class Instrument:
    """One transition instrument of the command line: the classifier, where it came from, its held-out accuracy."""

    classifier: MotionClassifier
    folder: Path | None
    held_out: dict | None = None  # known already when trained or cached here (`cached_classifier`)
    reused: bool | None = None  # whether a model's own classifier came from its cache (None: not one of those)


@dataclass(frozen=True)
class CompareInputs:
    """What `compare.main` checked and loaded before the expensive work: the model, its data, instruments."""

    loaded: PretrainedModel
    split: SplitWindows
    classifier: Instrument
    fine: Instrument | None


def check_compare_classes(split: SplitWindows, cover: Sequence[str], model_dir: str | Path,
                          share_matched: bool = False) -> None:
    """Refuse data whose held-out split cannot give the comparison's ground truth, before any generation.

    Every compared class (`cover`: the source and the targets) needs two held-out windows (the two disjoint GT
    draws); with `share_matched`, every class of the model needs one (the matched draws may take any class).

    Raises:
        ValueError: naming each such class, its sequences and windows in both splits and what to do.
    """
    counts = split.summary.counts
    needs = {name: 2 for name in cover}
    if share_matched:
        needs = {**dict.fromkeys(split.classes, 1), **needs}
    problems = []
    for name, need in needs.items():
        test, train = counts["test"][name], counts["train"][name]
        if test["windows"] < need:
            problems.append(f"class {name!r} has {_count(test['windows'], 'held-out window')} (from "
                            f"{_count(test['sequences'], 'held-out sequence')}; training has "
                            f"{_count(train['sequences'], 'sequence')}, {_count(train['windows'], 'window')}) and "
                            f"needs at least {need}")  # fmt: skip
    if problems:
        why = ("the ground truth is two disjoint draws of each compared class's held-out windows"
               + (", and --share-matched draws from every class" if share_matched else ""))
        raise ValueError(f"the data of the model in {model_dir} cannot score this comparison: {'; '.join(problems)} "
                         f"({why}). Leave such a class out (--source, --target), or give it more or longer sequences "
                         "(the split holds out a fifth of each class's sequences, at least one of two) and retrain "
                         "the model on that data")  # fmt: skip


def _count(number: int, noun: str) -> str:
    """``1 window``, ``3 windows``."""
    return f"{number} {noun}{'' if number == 1 else 's'}"


def _check_instrument(classifier: MotionClassifier, needed: Sequence[str], data_classes: Sequence[str],
                      option: str, folder: Path | None, share_matched: bool) -> None:
    """Refuse a loaded classifier that does not know the compared classes (or, for --share-matched, the data's)."""
    unknown = [name for name in needed if name not in classifier.classes]
    if unknown:
        raise ValueError(f"{option}: the classifier in {folder} does not know the class(es) {unknown} (it knows "
                         f"{list(classifier.classes)}): pass one trained on the model's classes, or leave {option} "
                         "out to train one on the model's training split")  # fmt: skip
    foreign = [name for name in classifier.classes if name not in data_classes]
    if share_matched and foreign:
        raise ValueError(f"{option}: --share-matched draws data of every class the classifier in {folder} reads, "
                         f"and the model's data has no {foreign}: pass a classifier of the model's classes")


def prepare(args: argparse.Namespace, config: CompareConfig, loaded: PretrainedModel,
            say: Callable[[str], None]) -> CompareInputs:
    """Everything `compare.compare` needs, every check done before the costly work (training classifiers).

    The ground truth is the held-out split of the model's own data (`dpa_edge.data.load_model_windows`: the data
    its ``training.json`` records, or ``--aist-dir`` / ``--amass-dir`` / ``--humanml3d-index``). The transition
    instruments: ``--classifier`` / ``--fine-classifier`` folders, else the shipped ones when they fit the model,
    else classifiers trained on the model's training split and cached in the model folder
    (`instruments.cache_folders`, `cached_classifier`: reused while the data is the same; the shipped
    model's folder is never written).

    Raises:
        ValueError, OSError: what is wrong (an unknown class, too few held-out windows, the data), named.
    """
    model, classes, directory = loaded.model, loaded.classes, Path(loaded.directory)
    length = model.config.seq_len
    try:
        pairs = transition_pairs(classes, config.source, config.targets)
    except ValueError as error:
        raise ValueError(f"--source / --target: {error} (the model in {directory})") from None
    cover = list(dict.fromkeys([pairs[0][0]] + [t for _, t in pairs]))
    needed = list(dict.fromkeys(cover + list(config.timeline or ())))
    use_fine = args.fine_classifier is None or str(args.fine_classifier).lower() != NO_FINE
    if use_fine and not 1 <= args.fine_frames <= length:
        raise ValueError(f"--fine-frames must be 1 .. the model's segment length {length}, got {args.fine_frames}")
    split = load_model_windows(directory, args.aist_dir, args.amass_dir, args.humanml3d_index, progress=say)
    if split.summary.window != length:
        raise ValueError(f"the model in {directory} has {length}-frame segments but its data record cuts "
                         f"{split.summary.window}-frame windows: its training.json does not belong to it")
    say(split.summary.table())
    for warning in split.summary.warnings():
        say(f"warning: {warning}")
    check_compare_classes(split, cover, directory, config.share_matched)
    shipped_model = directory.resolve() == DEFAULT_MODEL_DIR.resolve()
    folder, fine_folder, use_fine = classifier_folders(args.classifier, args.fine_classifier, args.fine_frames,
                                                       length, classes, None if shipped_model else directory)
    state = process_state()
    data = None if split.spec is None else split.spec.to_dict()
    wanted = [("--classifier", folder, None, args.classifier is not None)]
    if use_fine:
        wanted.append(("--fine-classifier", fine_folder, args.fine_frames, args.fine_classifier is not None))
    instruments: dict[str, Instrument] = {}
    for option, path, frames, given in wanted:  # the saved ones first: checked before any training
        shipped = path in (DEFAULT_CLASSIFIER_DIR, DEFAULT_FINE_CLASSIFIER_DIR)
        if path is not None and (shipped or given) and (path / "config.json").is_file():
            try:
                classifier = load_classifier(path, frames=frames)
            except ValueError as error:
                raise ValueError(f"{option}: {error}") from None
            _check_instrument(classifier, needed, classes, option, path, config.share_matched)
            instruments[option] = Instrument(classifier, path)
    untrained = [n for n in needed if split.summary.counts["train"][n]["windows"] == 0]
    if untrained and len(instruments) < len(wanted):
        raise ValueError(f"class(es) {untrained} have no training window in the model's data (the table above): the "
                         "transition classifier trained on that split cannot learn them; give the data the model was "
                         "trained on, a --classifier that knows them, or leave them out (--source, --target)")
    with state.main_process_first():  # several processes: the others reuse what the main one cached
        for option, path, frames, _ in wanted:  # the model's own: cached in its folder (or trained, not saved)
            if option not in instruments:
                classifier, record = cached_classifier(path, split.train, split.test, data=data, frames=frames,
                                                       save=state.is_main_process, report=say)  # fmt: skip
                instruments[option] = Instrument(classifier, path, record["held_out"], record["reused"])
    return CompareInputs(loaded, split, instruments["--classifier"], instruments.get("--fine-classifier"))


def model_instrument(loaded: PretrainedModel, aist_dir: str | None = None, amass_dir: str | None = None,
                     humanml3d_index: str | None = None, *, frames: int | None = None,
                     report: Callable[[str], None] | None = None) -> Instrument:
    """The transition classifier `compare.main` uses for a model, shared with other commands (``calibrate``).

    The shipped one when it knows the model's classes and window, else the one cached in the model folder
    (``classifier``, ``classifier_<frames>f``), trained there now on the model's own training split if it is
    missing or was trained on other data (`cached_classifier`; the folders replace the recorded ones as in
    `dpa_edge.data.load_model_windows`).

    Args:
        loaded: the model (`dpa_edge.cli.load_motion_model`).
        aist_dir: AIST++'s motions folder, if it moved (default: the model's record).
        amass_dir: the AMASS folder, likewise.
        humanml3d_index: HumanML3D's index.csv, likewise.
        frames: the fine instrument's window; None: the full-window classifier (the model's segment length).
        report: called with a line on what was loaded or trained and its held-out accuracy.
    """
    directory, length = Path(loaded.directory), loaded.model.config.seq_len
    if frames is not None and not 1 <= frames <= length:
        raise ValueError(f"`frames` must be 1 .. the model's segment length {length}, got {frames}")
    shipped_model = directory.resolve() == DEFAULT_MODEL_DIR.resolve()
    folders = classifier_folders(None, None, DEFAULT_FINE_FRAMES if frames is None else frames, length,
                                 loaded.classes, None if shipped_model else directory)  # fmt: skip
    folder = folders[0] if frames is None else folders[1]
    if folder in (DEFAULT_CLASSIFIER_DIR, DEFAULT_FINE_CLASSIFIER_DIR):
        return Instrument(load_classifier(folder, frames=frames), folder)
    split = load_model_windows(directory, aist_dir, amass_dir, humanml3d_index, progress=report)
    data = None if split.spec is None else split.spec.to_dict()
    state = process_state()
    with state.main_process_first():
        classifier, record = cached_classifier(folder, split.train, split.test, data=data, frames=frames,
                                               save=state.is_main_process, report=report)  # fmt: skip
    return Instrument(classifier, folder, record["held_out"], record["reused"])


def _instrument_config(name: str, instrument: Instrument | None, test: WindowSet) -> dict:
    """The JSON's record of one instrument: its folder, whether it was cached, its held-out accuracy."""
    if instrument is None:
        return {}
    classifier = instrument.classifier
    held_out = instrument.held_out
    if held_out is None:
        windows = test if name == "classifier" else cut_windows(test, classifier.config.window)
        held_out = held_out_accuracy(classifier, windows)
    return {f"{name}_held_out": held_out, f"{name}_dir": None if instrument.folder is None else str(instrument.folder),
            f"{name}_reused": instrument.reused}


def inputs_record(inputs: CompareInputs) -> dict:
    """The JSON ``config``'s record of the inputs: the model folder, its data and split, the instruments."""
    split, test = inputs.split, inputs.split.test
    return {
        "model_dir": str(inputs.loaded.directory), "data": None if split.spec is None else split.spec.to_dict(),
        "gt_data": "the held-out split of the model's own data (config.data)",
        "held_out_windows": split.summary.windows("test"),
        "train_windows": split.summary.windows("train"),
        **_instrument_config("classifier", inputs.classifier, test),
        **_instrument_config("fine_classifier", inputs.fine, test),
    }
