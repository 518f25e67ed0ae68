"""A self-contained HTML page that plays generated motions side by side (``dpa-motion view``).

`write_viewer` turns one or several generated motions (the ``.npz`` files of ``dpa-motion transition``, or dicts
with the same keys) into ONE HTML file: no network, no external script, style or font; the data, the renderer
(Canvas 2D with its own perspective projection) and the controls are all inline. Each motion gets a 3D view
(skeleton, ground grid, the skeleton's shadow, its recent root path), and under it a strip chart of its mixing
weight along the sequence: ``frame_weights`` per frame, each segment's final-step weight as a dot, the seams,
and, when the file has one, the curve of the classifier's target probability; a moving line marks the frame.
Bones are coloured by the frame's mixing weight with `dpa_edge.io.render`'s colours (blue at the source, orange-red
at the target, right side lighter).

The motions share one clock: the longest sets the scrubber and a shorter motion holds its last frame until the
set loops. The camera is shared too: drag to orbit, wheel to zoom, double-click to reset.

Keys read from a motion (anything else is ignored):

- ``joints`` (T, J, 3), required: Z-up joint positions in metres, J = 22 or 24 (SMPL, `dpa_edge.model.skeleton`).
- ``fps`` (default 30), ``method``, ``source``, ``target``, ``timeline``, ``continued_from``, ``known_frames``,
  ``window_segments``: the labels.
- ``frame_weights`` (T,), ``weights`` (steps, K), ``segment_length``, ``overlap``: the strip chart.
- Optional, what the instrument (the motion classifier, `dpa_edge.evaluation.classifier`) reads: ``target_probability``
  (N,) and/or ``class_probabilities`` (N, C) (columns: ``probability_classes`` or ``class_names``), one row per
  frame, or per ``probability_frames`` (N,) (e.g. window centres), interpolated to every frame.

The joints are embedded as millimetres relative to their minimum, little-endian uint16 (int32 if the motion
spans more than 65 m), base64url-encoded (no ``/`` in the page): a 30 s motion (900 frames, 22 joints) adds
158 kB to the page's 35 kB.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpa_edge.generation.methods import METHOD_TITLES
from dpa_edge.generation.waypoints import parse_timeline
from dpa_edge.io.export import atomic_output
from dpa_edge.model.representation import FPS
from dpa_edge.model.skeleton import skeleton_for_joints

__all__ = [
    "DEFAULT_FPS",
    "JOINT_SCALE",
    "MotionSource",
    "decode_joints",
    "encode_joints",
    "load_motion",
    "viewer_html",
    "viewer_payload",
    "write_viewer",
]

MotionSource = str | Path | Mapping[str, Any]
"""A generated motion: the path of its ``.npz``, or a mapping with the same keys."""

DEFAULT_FPS = FPS
"""Frame rate of a motion without ``fps`` (EDGE's, `dpa_edge.model.representation.FPS`)."""

JOINT_SCALE = 0.001
"""Metres per embedded unit: joints are rounded to millimetres."""

_WEIGHT_DECIMALS, _PROBABILITY_DECIMALS = 4, 3
_OPTIONAL_ARRAYS = ("target_probability", "class_probabilities", "probability_frames", "probability_classes")


def _array(value: Any) -> np.ndarray:
    """`value` as a NumPy array (a torch tensor is detached and moved to the CPU first)."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def _read(source: MotionSource) -> tuple[dict[str, np.ndarray], str, str]:
    """The arrays of a motion, the name to use in messages and its file name ("" for a mapping)."""
    if isinstance(source, Mapping):
        return {str(k): _array(v) for k, v in source.items()}, "the motion", ""
    path = Path(source)
    name = repr(str(path))
    if not path.is_file():
        raise FileNotFoundError(f"motion file {name} does not exist")
    with open(path, "rb") as handle:
        magic = handle.read(4)
    if magic[:2] != b"PK":  # every zip (so every .npz) starts with "PK"
        raise ValueError(f"{name} is not a generated motion: not a NumPy .npz archive (write one with dpa-motion "
                         f"transition --out FILE.npz)")  # fmt: skip
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as error:  # not a zip (BadZipFile), pickled data (ValueError), unreadable (OSError), ...
        raise ValueError(f"{name} is not a generated motion: cannot read it as a NumPy .npz ({error})") from None
    if not hasattr(loaded, "files"):
        raise ValueError(f"{name} is not a generated motion: it holds one array, not a NumPy .npz archive")
    try:
        with loaded:
            arrays = {key: loaded[key] for key in loaded.files}
    except Exception as error:  # a corrupt member, or an object array (pickled)
        raise ValueError(f"{name} is not a generated motion: cannot read its arrays ({error})") from None
    return arrays, name, path.name


def _check_joints(arrays: Mapping[str, np.ndarray], name: str) -> None:
    """A ValueError unless `arrays` has finite ``joints`` (T >= 1, 22 or 24 joints, 3)."""
    if "joints" not in arrays:
        raise ValueError(f"{name} is not a generated motion (no `joints` array; write one with dpa-motion transition)")
    joints = arrays["joints"]
    if joints.ndim != 3 or joints.shape[-1] != 3 or joints.shape[0] < 1:
        raise ValueError(f"{name}: `joints` must be (T, J, 3) with T >= 1, got {tuple(joints.shape)}")
    if not np.issubdtype(joints.dtype, np.number) or not np.isfinite(joints).all():
        raise ValueError(f"{name}: `joints` must be finite numbers")
    try:
        skeleton_for_joints(joints.shape[1])
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None


def load_motion(source: MotionSource) -> dict[str, np.ndarray]:
    """The arrays of a generated motion, from its ``.npz`` path or a mapping with the same keys.

    Raises:
        FileNotFoundError: a path that does not exist.
        ValueError: a file that is not a NumPy archive, or a motion without valid ``joints`` (T, 22 or 24, 3).
    """
    arrays, name, _ = _read(source)
    _check_joints(arrays, name)
    return arrays


def _text(arrays: Mapping[str, np.ndarray], key: str) -> str | None:
    """A string entry (0-d unicode array or scalar), or None when absent."""
    if key not in arrays:
        return None
    value = arrays[key]
    return str(value.item() if value.ndim == 0 else value)


def _number(arrays: Mapping[str, np.ndarray], key: str) -> float | None:
    """A scalar entry as a float, or None when absent or not a finite number."""
    if key not in arrays or arrays[key].size != 1:
        return None
    try:
        value = float(arrays[key].reshape(()))
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def encode_joints(joints: np.ndarray) -> dict[str, Any]:
    """The page's encoding of joints (T, J, 3) metres: millimetres above their per-axis minimum, base64url."""
    units = np.rint(np.asarray(joints, dtype=np.float64) / JOINT_SCALE).astype(np.int64)
    origin = units.reshape(-1, 3).min(axis=0)
    relative = units - origin
    dtype = "uint16" if relative.max(initial=0) <= np.iinfo(np.uint16).max else "int32"
    raw = relative.astype("<u2" if dtype == "uint16" else "<i4").tobytes()
    return {"dtype": dtype, "shape": list(joints.shape), "scale": JOINT_SCALE, "origin": origin.tolist(),
            "data": base64.urlsafe_b64encode(raw).decode("ascii")}  # fmt: skip


def decode_joints(encoded: Mapping[str, Any]) -> np.ndarray:
    """Joints (T, J, 3) metres from `encode_joints`'s dict, as the page decodes them."""
    dtype = "<u2" if encoded["dtype"] == "uint16" else "<i4"
    values = np.frombuffer(base64.urlsafe_b64decode(encoded["data"]), dtype=dtype).astype(np.float64)
    units = values.reshape(encoded["shape"]) + np.asarray(encoded["origin"], dtype=np.float64)
    return units * float(encoded["scale"])


def _rounded(values: np.ndarray, decimals: int) -> list[float]:
    """A float list rounded to `decimals` (NaN and infinities become 0)."""
    return np.round(np.nan_to_num(np.asarray(values, dtype=np.float64)), decimals).tolist()


def _per_frame(values: np.ndarray, arrays: Mapping[str, np.ndarray], frames: int, name: str, key: str) -> np.ndarray:
    """Rows of `values` (N, ...) at every frame: N = T as they are, or interpolated at ``probability_frames``."""
    if "probability_frames" not in arrays:
        if len(values) != frames:
            raise ValueError(f"{name}: `{key}` has {len(values)} rows but the motion {frames} frames "
                             f"(give `probability_frames` for values at other frames)")  # fmt: skip
        return values.astype(np.float64)
    at = arrays["probability_frames"].astype(np.float64).reshape(-1)
    if len(at) != len(values) or len(at) == 0 or np.any(np.diff(at) <= 0):
        raise ValueError(f"{name}: `probability_frames` must be {len(values)} increasing frame numbers, one per row "
                         f"of `{key}`")  # fmt: skip
    grid = np.arange(frames, dtype=np.float64)
    columns = values.reshape(len(values), -1).astype(np.float64)
    curves = np.stack([np.interp(grid, at, column) for column in columns.T], axis=-1)
    return curves.reshape((frames, *values.shape[1:]))


def _instrument(arrays: Mapping[str, np.ndarray], frames: int, name: str, target: str | None) -> dict[str, Any]:
    """The classifier's readings, per frame: the target probability curve and the class it reads, where present."""
    out: dict[str, Any] = {"probability": None, "probabilityLabel": None, "reads": None}
    classes = None
    if "class_probabilities" in arrays:
        table = arrays["class_probabilities"]
        if table.ndim != 2 or table.shape[1] < 1:
            raise ValueError(f"{name}: `class_probabilities` must be (N, C), got {tuple(table.shape)}")
        names = arrays.get("probability_classes", arrays.get("class_names"))
        classes = [str(c) for c in names.reshape(-1)] if names is not None else []
        if len(classes) != table.shape[1]:
            classes = [f"class {i}" for i in range(table.shape[1])]
        table = _per_frame(table, arrays, frames, name, "class_probabilities")
        index = table.argmax(axis=1)
        out["reads"] = {"classes": classes, "index": index.tolist(),
                        "confidence": _rounded(table[np.arange(frames), index], _PROBABILITY_DECIMALS)}  # fmt: skip
        if "target_probability" not in arrays and target in classes:
            out["probability"] = _rounded(table[:, classes.index(target)], _PROBABILITY_DECIMALS)
            out["probabilityLabel"] = f"P({target})"
    if "target_probability" in arrays:
        curve = arrays["target_probability"].reshape(-1)
        out["probability"] = _rounded(_per_frame(curve, arrays, frames, name, "target_probability"),
                                      _PROBABILITY_DECIMALS)  # fmt: skip
        out["probabilityLabel"] = f"P({target})" if target else "P(target)"
    return out


def _method_title(method: str | None) -> str | None:
    """The CLI's display name of a method (``mdpa`` -> ``M-DPA``), or the name itself."""
    if method is None:
        return None
    return METHOD_TITLES.get(method, method)


def _subtitle(arrays: Mapping[str, np.ndarray]) -> str:
    """``source → target``, or the timeline's classes in turn."""
    timeline = _text(arrays, "timeline")
    if timeline:
        try:
            stops = parse_timeline(timeline)  # as `dpa-motion transition` wrote it (`format_timeline`)
        except ValueError:  # not CLASS:SEGMENT,...: shown as written
            return timeline
        return " → ".join(f"{name} (segment {index})" for name, index in stops)
    source, target = _text(arrays, "source"), _text(arrays, "target")
    if source or target:
        return f"{source or '?'} → {target or '?'}"
    return ""


def _motion_payload(arrays: Mapping[str, np.ndarray], name: str, file: str, index: int,
                    title: str | None) -> dict[str, Any]:  # fmt: skip
    """One motion's part of the page's data (`name`: the motion in messages, `file`: its file name or "")."""
    joints = arrays["joints"]
    frames, num_joints = joints.shape[:2]
    skeleton = skeleton_for_joints(num_joints)
    fps = _number(arrays, "fps") or DEFAULT_FPS
    if fps <= 0:
        raise ValueError(f"{name}: `fps` must be positive, got {fps}")
    method = _text(arrays, "method")
    target = _text(arrays, "target")
    headline = title or _method_title(method) or (Path(file).stem if file else f"motion {index + 1}")

    frame_weights = None
    if "frame_weights" in arrays:
        frame_weights = arrays["frame_weights"].reshape(-1)
        if len(frame_weights) != frames:
            raise ValueError(f"{name}: `frame_weights` has {len(frame_weights)} values but the motion {frames} frames")
    segment_weights = None
    if "weights" in arrays and arrays["weights"].ndim >= 1 and arrays["weights"].size:
        weights = arrays["weights"]
        segment_weights = weights.reshape(-1, weights.shape[-1])[-1]
    segment_length, overlap = _number(arrays, "segment_length"), _number(arrays, "overlap")
    notes = []
    if _text(arrays, "continued_from"):
        notes.append(f"continues {_text(arrays, 'continued_from')}")
    if _text(arrays, "stitching"):
        notes.append(f"{_text(arrays, 'stitching')} stitching")
    if _number(arrays, "window_segments"):
        notes.append(f"streamed, windows of {int(_number(arrays, 'window_segments'))} segments")
    return {
        "title": headline,
        "subtitle": _subtitle(arrays),
        "method": method or "",
        "file": file,
        "notes": notes,
        "fps": fps,
        "frames": int(frames),
        "names": list(skeleton.names),
        "parents": list(skeleton.parents),
        "joints": encode_joints(joints),
        "frameWeights": None if frame_weights is None else _rounded(frame_weights, _WEIGHT_DECIMALS),
        "segmentWeights": None if segment_weights is None else _rounded(segment_weights, _WEIGHT_DECIMALS),
        "segmentLength": None if segment_length is None else int(segment_length),
        "overlap": None if overlap is None else int(overlap),
        "knownFrames": int(_number(arrays, "known_frames") or 0),
        **_instrument(arrays, frames, name, target),
    }


def viewer_payload(motions: Sequence[MotionSource], titles: Sequence[str | None] | None = None) -> dict[str, Any]:
    """The data the page embeds (JSON-serialisable): one entry per motion, and the frames the page plays.

    Args:
        motions: ``.npz`` paths or mappings with the same keys (`load_motion`).
        titles: one headline per motion (None or an empty entry: its method's name).
    """
    motions = [motions] if isinstance(motions, (str, Path, Mapping)) else list(motions)
    if not motions:
        raise ValueError("no motions to view: give at least one generated motion (.npz)")
    if titles is not None and len(titles) != len(motions):
        raise ValueError(f"got {len(titles)} title(s) for {len(motions)} motion(s): give one title per motion")
    entries = []
    for index, motion in enumerate(motions):
        arrays, name, file = _read(motion)
        _check_joints(arrays, name)
        entries.append(_motion_payload(arrays, name, file, index, None if titles is None else titles[index]))
    return {"version": 1, "frames": max(e["frames"] for e in entries), "motions": entries}


def _script_json(payload: Mapping[str, Any]) -> str:
    """`payload` as JSON that is safe inside ``<script>``: no ``<``, ``>``, ``&`` or ``/`` unescaped."""
    text = json.dumps(payload, ensure_ascii=True, separators=(",", ":"), allow_nan=False)
    for char, escaped in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026"), ("/", "\\u002f")):
        text = text.replace(char, escaped)
    return text


def viewer_html(motions: Sequence[MotionSource], titles: Sequence[str | None] | None = None) -> str:
    """The self-contained HTML page of the motions (see the module's docstring); arguments as `viewer_payload`."""
    payload = viewer_payload(motions, titles)
    heads = [m["title"] for m in payload["motions"]]
    page_title = "dpa-motion view: " + " | ".join(heads)
    return (_TEMPLATE.replace("__TITLE__", html.escape(page_title)).replace("__CSS__", _CSS)
            .replace("__JS__", _JS).replace("__DATA__", _script_json(payload)))  # fmt: skip


def write_viewer(motions: Sequence[MotionSource], out_path: str | Path,
                 titles: Sequence[str | None] | None = None) -> Path:  # fmt: skip
    """Write the HTML page that plays `motions` side by side to `out_path` (``.html``); nothing on failure.

    Args:
        motions: ``.npz`` paths (as ``dpa-motion transition`` writes them) or mappings with the same keys.
        out_path: the page, ending in ``.html``.
        titles: one headline per motion (default: each motion's method, e.g. ``M-DPA``).

    Returns:
        `out_path`.

    Raises:
        ValueError: an output path not ending in ``.html``, no motions, or a motion that is not a generated one.
        FileNotFoundError: a motion file that does not exist.
    """
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".html":
        raise ValueError(f"the viewer is an HTML page: the output file must end in .html, got {str(out_path)!r}")
    text = viewer_html(motions, titles)  # everything is checked before anything is written
    with atomic_output(out_path) as temporary:
        temporary.write_text(text, encoding="utf-8")
    return out_path


# ------------------------------------------------------------------------------------------------ the page
# Written for this project (no third-party code). The page must not contain a URL nor a double slash.

_TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>__CSS__</style>
</head>
<body>
<header>
  <h1>dpa-motion view</h1>
  <p class="hint">Drag: orbit &middot; wheel: zoom &middot; double-click: reset &middot; space: play / pause &middot;
  &larr; &rarr;: step &middot; click a chart: seek &middot; #t=12&amp;pause after the address: start at 12 s, paused</p>
  <p class="hint">One clock for all: the longest motion sets the scrubber; a shorter one holds its last frame until
  all loop.</p>
</header>
<div id="controls">
  <button id="play" type="button" aria-label="play or pause">Pause</button>
  <input id="scrub" type="range" min="0" max="0" value="0" step="1" aria-label="frame">
  <span id="clock" class="mono"></span>
  <label>speed <select id="speed">
    <option value="0.1">0.1&times;</option><option value="0.25">0.25&times;</option>
    <option value="0.5">0.5&times;</option><option value="1" selected>1&times;</option>
    <option value="1.5">1.5&times;</option><option value="2">2&times;</option><option value="4">4&times;</option>
  </select></label>
  <label title="the camera follows each root (smoothed over half a second)"><input id="follow" type="checkbox"
    checked> follow</label>
  <button id="reset" type="button">Reset view</button>
</div>
<main id="panels"></main>
<script type="application/json" id="dpa-data">__DATA__</script>
<script>__JS__</script>
</body>
</html>
"""

_CSS = """
:root { color-scheme: dark; --bg: #0b1220; --panel: #131c2e; --line: #24324a; --text: #e5e9f0; --dim: #93a1b8; }
* { box-sizing: border-box; }
body { margin: 0; background: var(--bg); color: var(--text);
  font: 14px/1.4 system-ui, -apple-system, "Segoe UI", "DejaVu Sans", sans-serif; }
header { padding: 10px 16px 2px; }
h1 { font-size: 17px; margin: 0 0 2px; font-weight: 600; letter-spacing: 0.02em; }
.hint { margin: 0; color: var(--dim); font-size: 12px; }
#controls { position: sticky; top: 0; z-index: 2; display: flex; flex-wrap: wrap; align-items: center; gap: 8px 14px;
  padding: 8px 16px; background: rgba(11, 18, 32, 0.94); border-bottom: 1px solid var(--line); }
#controls button, #controls select { background: #1d2a42; color: var(--text); border: 1px solid #35476a;
  border-radius: 5px; padding: 4px 10px; font: inherit; cursor: pointer; }
#controls button:hover { background: #263756; }
#play { min-width: 68px; }
#scrub { flex: 1 1 260px; accent-color: #e0873f; }
.mono { font-family: "DejaVu Sans Mono", ui-monospace, monospace; font-size: 12px; white-space: pre; }
#panels { display: flex; flex-wrap: wrap; gap: 12px; padding: 12px 16px 16px; }
.panel { flex: 1 1 380px; min-width: 320px; background: var(--panel); border: 1px solid var(--line);
  border-radius: 8px; overflow: hidden; }
.head { padding: 6px 12px 5px; }
.title { font-size: 16px; font-weight: 650; margin-right: 10px; }
.sub { font-size: 14px; color: #cdd6e4; }
.file { display: block; font-size: 11px; color: var(--dim); white-space: nowrap; overflow: hidden;
  text-overflow: ellipsis; }
.view { display: block; width: 100%; cursor: grab; touch-action: none; }
.view:active { cursor: grabbing; }
.status { padding: 4px 12px; color: #cdd6e4; border-top: 1px solid var(--line); min-height: 1.6em; }
.chart { display: block; width: 100%; height: 118px; cursor: crosshair; touch-action: none; }
.legend { display: flex; flex-wrap: wrap; gap: 4px 14px; padding: 2px 12px 8px; font-size: 11px; color: var(--dim); }
.sw { display: inline-block; width: 14px; height: 8px; margin-right: 5px; border-radius: 2px; vertical-align: 0; }
"""

_JS = "\n" + Path(__file__).with_name("viewer.js").read_text(encoding="utf-8")
"""The page's script (``viewer.js`` beside this module, package data)."""
