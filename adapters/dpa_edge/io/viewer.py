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
from dpa_edge.generation.timelines import parse_timeline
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

_JS = r"""
(function () {
  "use strict";
  var startMs = performance.now();
  var payload = JSON.parse(document.getElementById("dpa-data").textContent);
  /* dpa_edge.io.render's colours: WEIGHT_COLORMAP (w = 0 source .. 1 target), right bones lightened by 0.4 */
  var RAMP = [[31, 95, 168], [123, 63, 152], [209, 70, 30]];
  var RIGHT_LIGHTEN = 0.4, GRID = 0.5, GRID_HALF = 7, FOLLOW_SECONDS = 0.5, TRAIL_SECONDS = 2.0;
  /* the light hangs above the camera's left shoulder: shadows fall to the right of the view and away from it */
  var FOV = 38 * Math.PI / 180, NEAR = 0.05, LIGHT_RIGHT = 0.42, LIGHT_AWAY = 0.3;
  var DEFAULT = { el: 13, azOffset: -38, dist: 3.7 };
  var D2R = Math.PI / 180;

  function clamp(v, lo, hi) { return Math.min(hi, Math.max(lo, v)); }
  function rampRgb(w, lighten) {
    w = clamp(isFinite(w) ? w : 0.5, 0, 1);
    var s = w * 2, i = Math.min(1, Math.floor(s)), f = s - i, out = [];
    for (var k = 0; k < 3; k++) {
      var v = RAMP[i][k] + (RAMP[i + 1][k] - RAMP[i][k]) * f;
      out.push(Math.round(v + (255 - v) * lighten));
    }
    return out;
  }
  function css(rgb, a) {
    return "rgba(" + rgb[0] + "," + rgb[1] + "," + rgb[2] + "," + (a === undefined ? 1 : a) + ")";
  }

  function decodeJoints(spec) {
    var bin = atob(spec.data.replace(/-/g, "+").replace(/_/g, "\x2f"));
    var bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    var view = new DataView(bytes.buffer), n = spec.shape[0] * spec.shape[1] * 3, out = new Float32Array(n);
    var wide = spec.dtype !== "uint16";
    for (var j = 0; j < n; j++) {
      var v = wide ? view.getInt32(j * 4, true) : view.getUint16(j * 2, true);
      out[j] = (v + spec.origin[j % 3]) * spec.scale;
    }
    return out;
  }

  function prepare(m) {
    var T = m.frames, J = m.parents.length, P = decodeJoints(m.joints);
    m.P = P; m.J = J;
    m.duration = T / m.fps;
    m.side = m.names.map(function (n) { return n !== "root" && (n[0] === "l" || n[0] === "r") ? n[0] : "c"; });
    m.head = m.names.indexOf("head"); m.neck = m.names.indexOf("neck");
    var lhip = m.names.indexOf("lhip"), rhip = m.names.indexOf("rhip");
    /* the camera's follow point: a moving average of the root over FOLLOW_SECONDS */
    var half = Math.max(0, Math.round(FOLLOW_SECONDS * m.fps / 2));
    var sx = new Float64Array(T + 1), sy = new Float64Array(T + 1), zmid = 0;
    var minX = Infinity, maxX = -Infinity, minY = Infinity, maxY = -Infinity;
    for (var t = 0; t < T; t++) {
      var b = t * J * 3;
      sx[t + 1] = sx[t] + P[b]; sy[t + 1] = sy[t] + P[b + 1];
      var lo = Infinity, hi = -Infinity;
      for (var j = 0; j < J; j++) {
        var z = P[b + j * 3 + 2];
        lo = Math.min(lo, z); hi = Math.max(hi, z);
        minX = Math.min(minX, P[b + j * 3]); maxX = Math.max(maxX, P[b + j * 3]);
        minY = Math.min(minY, P[b + j * 3 + 1]); maxY = Math.max(maxY, P[b + j * 3 + 1]);
      }
      zmid += (Math.max(lo, 0) + hi) / 2;
    }
    m.cx = new Float32Array(T); m.cy = new Float32Array(T);
    for (var u = 0; u < T; u++) {
      var a0 = Math.max(0, u - half), a1 = Math.min(T, u + half + 1);
      m.cx[u] = (sx[a1] - sx[a0]) / (a1 - a0); m.cy[u] = (sy[a1] - sy[a0]) / (a1 - a0);
    }
    m.midZ = zmid / T;
    m.box = [(minX + maxX) / 2, (minY + maxY) / 2, Math.hypot(maxX - minX, maxY - minY) / 2];
    /* facing at the start: forward = left x up, left = lhip - rhip */
    m.facing = 0;
    if (lhip >= 0 && rhip >= 0) {
      var lx = P[lhip * 3] - P[rhip * 3], ly = P[lhip * 3 + 1] - P[rhip * 3 + 1];
      if (Math.hypot(lx, ly) > 1e-6) m.facing = Math.atan2(-lx, ly) / D2R;
    }
    /* segment seams: frame_segments = min(max(f - overlap, 0) div hop, K - 1) */
    m.seams = [];
    var K = m.segmentWeights ? m.segmentWeights.length : 0;
    if (m.segmentLength && m.overlap !== null && m.segmentLength > m.overlap && K > 1) {
      var hop = m.segmentLength - m.overlap;
      for (var k = 1; k < K; k++) m.seams.push(m.overlap + k * hop);
      m.hop = hop; m.K = K;
    }
    return m;
  }

  var motions = payload.motions.map(prepare);
  var maxFrames = payload.frames, ref = motions[0];
  motions.forEach(function (m) { if (m.frames > ref.frames) ref = m; });
  var maxDuration = Math.max.apply(null, motions.map(function (m) { return m.duration; }));

  var state = { time: 0, playing: true, speed: 1, last: null };
  var cam = { az: motions[0].facing + DEFAULT.azOffset, el: DEFAULT.el, dist: DEFAULT.dist, follow: true };
  var initialAz = cam.az;

  function frameOf(m) { return Math.min(m.frames - 1, Math.max(0, Math.floor(state.time * m.fps + 1e-6))); }
  function segmentOf(m, f) { return m.K ? Math.min(Math.floor(Math.max(f - m.overlap, 0) / m.hop), m.K - 1) : -1; }

  /* ------------------------------------------------------------------ DOM */
  function el(tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }
  function swatch(color, label) {
    var s = el("span"), b = el("span", "sw");
    b.style.background = color; s.appendChild(b); s.appendChild(document.createTextNode(label));
    return s;
  }
  var panelsEl = document.getElementById("panels"), panels = [];
  motions.forEach(function (m) {
    var root = el("section", "panel"), head = el("div", "head");
    head.appendChild(el("span", "title", m.title));
    if (m.subtitle) head.appendChild(el("span", "sub", m.subtitle));
    var facts = [m.frames + " frames", (m.duration).toFixed(1) + " s at " + m.fps + " fps"];
    if (m.K) facts.push(m.K + " segments");
    facts = facts.concat(m.notes);
    var info = el("span", "file", (m.file ? m.file + " \u00b7 " : "") + facts.join(" \u00b7 "));
    info.title = info.textContent;
    head.appendChild(info);
    var view = el("canvas", "view"), status = el("div", "status mono"), chart = el("canvas", "chart");
    var legend = el("div", "legend");
    if (m.frameWeights) {
      legend.appendChild(swatch("linear-gradient(90deg," + css(rampRgb(0, 0)) + "," + css(rampRgb(1, 0)) + ")",
        "mixing weight w per frame (0 source, 1 target)"));
    }
    if (m.segmentWeights) legend.appendChild(swatch("#f1f5f9", "segment's final-step weight"));
    if (m.probability) legend.appendChild(swatch("#facc15", m.probabilityLabel + " read by the classifier"));
    if (m.knownFrames) legend.appendChild(swatch("rgba(148,163,184,0.35)", "known frames (continued clip)"));
    legend.appendChild(swatch("#ff4d6d", "current frame"));
    root.appendChild(head); root.appendChild(view); root.appendChild(status);
    root.appendChild(chart); root.appendChild(legend);
    panelsEl.appendChild(root);
    var panel = { m: m, view: view, chart: chart, status: status, vctx: view.getContext("2d"),
                  cctx: chart.getContext("2d") };
    panels.push(panel);
    attachOrbit(view);
    attachSeek(chart);
  });

  var playBtn = document.getElementById("play"), scrub = document.getElementById("scrub");
  var clockEl = document.getElementById("clock"), speedSel = document.getElementById("speed");
  var followBox = document.getElementById("follow");
  scrub.max = String(maxFrames - 1);

  /* ------------------------------------------------------------------ interaction */
  function capture(canvas, e) {
    try { canvas.setPointerCapture(e.pointerId); } catch (error) { /* a synthetic or finished pointer */ }
  }
  function attachOrbit(canvas) {
    var drag = null;
    canvas.addEventListener("pointerdown", function (e) {
      drag = { x: e.clientX, y: e.clientY }; capture(canvas, e);
    });
    canvas.addEventListener("pointermove", function (e) {
      if (!drag) return;
      cam.az -= (e.clientX - drag.x) * 0.35;
      cam.el = clamp(cam.el + (e.clientY - drag.y) * 0.3, 1, 85);
      drag = { x: e.clientX, y: e.clientY };
      requestDraw();
    });
    function end() { drag = null; }
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();
      cam.dist = clamp(cam.dist * Math.exp(e.deltaY * 0.0012), 1.2, 40);
      requestDraw();
    }, { passive: false });
    canvas.addEventListener("dblclick", function () {
      cam.az = initialAz; cam.el = DEFAULT.el; cam.dist = DEFAULT.dist; requestDraw();
    });
  }
  function attachSeek(canvas) {
    var down = false;
    function seek(e) {
      var r = canvas.getBoundingClientRect(), left = 40, right = 14;
      var x = clamp((e.clientX - r.left - left) / Math.max(1, r.width - left - right), 0, 1);
      setTime(x * maxDuration);
    }
    canvas.addEventListener("pointerdown", function (e) {
      down = true; capture(canvas, e); seek(e);
    });
    canvas.addEventListener("pointermove", function (e) { if (down) seek(e); });
    canvas.addEventListener("pointerup", function () { down = false; });
  }
  function setTime(t) {
    state.time = clamp(t, 0, Math.max(0, (maxFrames - 1) / ref.fps));
    requestDraw();
  }
  function setPlaying(p) {
    state.playing = p; state.last = null;
    playBtn.textContent = p ? "Pause" : "Play";
    if (p) requestDraw();
  }
  playBtn.addEventListener("click", function () { setPlaying(!state.playing); });
  scrub.addEventListener("input", function () { setPlaying(false); setTime(Number(scrub.value) / ref.fps); });
  speedSel.addEventListener("change", function () { state.speed = Number(speedSel.value); });
  followBox.addEventListener("change", function () { cam.follow = followBox.checked; requestDraw(); });
  document.getElementById("reset").addEventListener("click", function () {
    cam.az = initialAz; cam.el = DEFAULT.el; cam.dist = DEFAULT.dist; requestDraw();
  });
  document.addEventListener("keydown", function (e) {
    var tag = e.target && e.target.tagName;
    if (tag === "SELECT" || tag === "BUTTON" && e.key === " ") return;
    if (tag === "INPUT" && (e.key !== " " || e.target.type !== "range")) return;  /* the range steps itself */
    if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
    else if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
      e.preventDefault(); setPlaying(false);
      var f = Math.round(state.time * ref.fps) + (e.key === "ArrowRight" ? 1 : -1);
      setTime(((f % maxFrames) + maxFrames) % maxFrames / ref.fps);
    } else if (e.key === "Home") { setTime(0); }
  });

  /* ------------------------------------------------------------------ 3D view */
  function sizeCanvas(c, cssHeight) {
    var dpr = window.devicePixelRatio || 1, w = Math.max(1, c.clientWidth);
    if (cssHeight) c.style.height = cssHeight + "px";
    var h = Math.max(1, cssHeight || c.clientHeight);
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    }
    return dpr;
  }

  function camera(m, f, W, H) {
    var tx, ty;
    if (cam.follow) { tx = m.cx[f]; ty = m.cy[f]; } else { tx = m.box[0]; ty = m.box[1]; }
    var tz = m.midZ, dist = cam.dist + (cam.follow ? 0 : m.box[2]);
    var az = cam.az * D2R, elv = cam.el * D2R;
    var eye = [tx + dist * Math.cos(elv) * Math.cos(az), ty + dist * Math.cos(elv) * Math.sin(az),
               tz + dist * Math.sin(elv)];
    var fw = [tx - eye[0], ty - eye[1], tz - eye[2]], n = Math.hypot(fw[0], fw[1], fw[2]);
    fw = [fw[0] / n, fw[1] / n, fw[2] / n];
    var r = [fw[1], -fw[0], 0], rn = Math.hypot(r[0], r[1]) || 1;
    r = [r[0] / rn, r[1] / rn, 0];
    var up = [r[1] * fw[2] - r[2] * fw[1], r[2] * fw[0] - r[0] * fw[2], r[0] * fw[1] - r[1] * fw[0]];
    var focal = (H / 2) / Math.tan(FOV / 2);
    return {
      target: [tx, ty, tz], eye: eye, focal: focal, W: W, H: H,
      toCam: function (x, y, z) {
        var dx = x - eye[0], dy = y - eye[1], dz = z - eye[2];
        return [dx * r[0] + dy * r[1] + dz * r[2], dx * up[0] + dy * up[1] + dz * up[2],
                dx * fw[0] + dy * fw[1] + dz * fw[2]];
      },
      proj: function (c) { return [W / 2 + focal * c[0] / c[2], H / 2 - focal * c[1] / c[2]]; }
    };
  }
  function clipSegment(a, b) {
    if (a[2] < NEAR && b[2] < NEAR) return null;
    function cut(p, q) {
      var s = (NEAR - p[2]) / (q[2] - p[2]);
      return [p[0] + (q[0] - p[0]) * s, p[1] + (q[1] - p[1]) * s, NEAR];
    }
    if (a[2] < NEAR) a = cut(a, b);
    else if (b[2] < NEAR) b = cut(b, a);
    return [a, b];
  }
  function clipPolygon(pts) {
    var out = [];
    for (var i = 0; i < pts.length; i++) {
      var a = pts[i], b = pts[(i + 1) % pts.length], ina = a[2] >= NEAR, inb = b[2] >= NEAR;
      if (ina) out.push(a);
      if (ina !== inb) {
        var s = (NEAR - a[2]) / (b[2] - a[2]);
        out.push([a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s, NEAR]);
      }
    }
    return out;
  }

  function drawView(p, f) {
    var m = p.m, c = p.vctx, W = p.view.width, H = p.view.height, dpr = p.dpr, J = m.J, P = m.P;
    var cm = camera(m, f, W, H), base = f * J * 3;
    /* sky */
    var sky = c.createLinearGradient(0, 0, 0, H);
    sky.addColorStop(0, "#1b2740"); sky.addColorStop(0.55, "#111a2c"); sky.addColorStop(1, "#0a101d");
    c.fillStyle = sky; c.fillRect(0, 0, W, H);
    /* ground: a square under the follow point, fading out */
    var gx = Math.round(cm.target[0] / GRID) * GRID, gy = Math.round(cm.target[1] / GRID) * GRID, R = GRID_HALF;
    var quad = clipPolygon([[gx - R, gy - R], [gx + R, gy - R], [gx + R, gy + R], [gx - R, gy + R]].map(function (q) {
      return cm.toCam(q[0], q[1], 0);
    }));
    if (quad.length > 2) {
      var centre = cm.toCam(cm.target[0], cm.target[1], 0), cc = centre[2] > NEAR ? cm.proj(centre) : [W / 2, H];
      var floor = c.createRadialGradient(cc[0], cc[1], 0, cc[0], cc[1], Math.max(W, H) * 0.6);
      floor.addColorStop(0, "rgba(58,74,104,0.85)"); floor.addColorStop(1, "rgba(20,28,46,0)");
      c.fillStyle = floor; c.beginPath();
      quad.forEach(function (q, i) { var s = cm.proj(q); if (i) c.lineTo(s[0], s[1]); else c.moveTo(s[0], s[1]); });
      c.closePath(); c.fill();
    }
    /* grid lines, in pieces whose opacity fades with the distance from the follow point */
    var buckets = [];
    for (var k = 0; k <= 8; k++) buckets.push([]);
    for (var line = -R; line <= R + 1e-9; line += GRID) {
      for (var s0 = -R; s0 < R - 1e-9; s0 += GRID) {
        for (var axis = 0; axis < 2; axis++) {
          var ax = axis ? gx + s0 : gx + line, ay = axis ? gy + line : gy + s0;
          var bx = axis ? ax + GRID : ax, by = axis ? ay : ay + GRID;
          var d = Math.hypot((ax + bx) / 2 - cm.target[0], (ay + by) / 2 - cm.target[1]) / R;
          var level = Math.round(8 * Math.pow(clamp(1 - d, 0, 1), 1.3));
          if (level > 0) buckets[level].push([ax, ay, bx, by]);
        }
      }
    }
    c.lineWidth = Math.max(1, dpr);
    buckets.forEach(function (list, level) {
      if (!list.length) return;
      c.strokeStyle = "rgba(148,170,210," + (0.55 * level / 8).toFixed(3) + ")";
      c.beginPath();
      list.forEach(function (g) {
        var seg = clipSegment(cm.toCam(g[0], g[1], 0), cm.toCam(g[2], g[3], 0));
        if (!seg) return;
        var a = cm.proj(seg[0]), b = cm.proj(seg[1]);
        c.moveTo(a[0], a[1]); c.lineTo(b[0], b[1]);
      });
      c.stroke();
    });
    /* root path over the last TRAIL_SECONDS */
    var t0 = Math.max(0, f - Math.round(TRAIL_SECONDS * m.fps));
    if (f > t0) {
      c.beginPath(); var started = false;
      for (var t = t0; t <= f; t++) {
        var q = cm.toCam(P[t * J * 3], P[t * J * 3 + 1], 0);
        if (q[2] < NEAR) { started = false; continue; }
        var sp = cm.proj(q);
        if (started) c.lineTo(sp[0], sp[1]); else { c.moveTo(sp[0], sp[1]); started = true; }
      }
      c.strokeStyle = "rgba(250,204,21,0.45)"; c.lineWidth = 2 * dpr; c.lineCap = "round"; c.stroke();
    }
    /* shadow: the joints projected onto the ground along the light */
    var shadow = [], camPts = [], caz = Math.cos(cam.az * D2R), saz = Math.sin(cam.az * D2R);
    var lx = -saz * LIGHT_RIGHT - caz * LIGHT_AWAY, ly = caz * LIGHT_RIGHT - saz * LIGHT_AWAY;
    for (var j = 0; j < J; j++) {
      var x = P[base + j * 3], y = P[base + j * 3 + 1], z = P[base + j * 3 + 2], h = Math.max(z, 0);
      shadow.push(cm.toCam(x + lx * h, y + ly * h, 0));
      camPts.push(cm.toCam(x, y, z));
    }
    var rootDepth = Math.max(NEAR, shadow[0][2]);
    c.strokeStyle = "rgba(0,0,0,0.42)"; c.lineCap = "round"; c.lineJoin = "round";
    c.lineWidth = Math.max(2 * dpr, cm.focal * 0.07 / rootDepth);
    c.beginPath();
    for (var b1 = 1; b1 < J; b1++) {
      var sh = clipSegment(shadow[m.parents[b1]], shadow[b1]);
      if (!sh) continue;
      var sa = cm.proj(sh[0]), sb = cm.proj(sh[1]);
      c.moveTo(sa[0], sa[1]); c.lineTo(sb[0], sb[1]);
    }
    c.stroke();
    if (m.head >= 0 && shadow[m.head][2] > NEAR) {
      var hs = cm.proj(shadow[m.head]);
      c.fillStyle = "rgba(0,0,0,0.42)"; c.beginPath();
      c.ellipse(hs[0], hs[1], cm.focal * 0.1 / shadow[m.head][2], cm.focal * 0.05 / shadow[m.head][2], 0, 0, 7);
      c.fill();
    }
    /* bones, far to near, coloured by the frame's weight */
    var w = m.frameWeights ? m.frameWeights[f] : NaN, plain = [150, 165, 190];  /* plain: no weights to show */
    var leftRgb = m.frameWeights ? rampRgb(w, 0) : plain, centreRgb = leftRgb;
    var rightRgb = leftRgb.map(function (v) { return Math.round(v + (255 - v) * RIGHT_LIGHTEN); });
    var items = [];
    for (var b2 = 1; b2 < J; b2++) {
      var pa = camPts[m.parents[b2]], pb = camPts[b2];
      items.push({ kind: 0, j: b2, depth: (pa[2] + pb[2]) / 2 });
    }
    if (m.head >= 0) items.push({ kind: 1, j: m.head, depth: camPts[m.head][2] });
    items.sort(function (a, b) { return b.depth - a.depth; });
    items.forEach(function (it) {
      var col = m.side[it.j] === "r" ? rightRgb : m.side[it.j] === "l" ? leftRgb : centreRgb;
      if (it.kind === 1) {
        var hc = camPts[it.j], nk = m.neck >= 0 ? camPts[m.neck] : hc;
        var dx = hc[0] - nk[0], dy = hc[1] - nk[1], dz = hc[2] - nk[2], dn = Math.hypot(dx, dy, dz) || 1;
        var centre3 = [hc[0] + dx / dn * 0.07, hc[1] + dy / dn * 0.07, hc[2] + dz / dn * 0.07];
        if (centre3[2] < NEAR) return;
        var sc = cm.proj(centre3), rad = cm.focal * 0.105 / centre3[2];
        c.beginPath(); c.arc(sc[0], sc[1], rad, 0, 7);
        c.fillStyle = css(col); c.fill();
        c.lineWidth = Math.max(1, 1.5 * dpr); c.strokeStyle = "rgba(8,12,22,0.85)"; c.stroke();
        return;
      }
      var seg = clipSegment(camPts[m.parents[it.j]], camPts[it.j]);
      if (!seg) return;
      var a = cm.proj(seg[0]), bb = cm.proj(seg[1]);
      var width = Math.max(2 * dpr, cm.focal * 0.05 / it.depth);
      c.lineCap = "round";
      c.strokeStyle = "rgba(8,12,22,0.9)"; c.lineWidth = width + 2.5 * dpr;
      c.beginPath(); c.moveTo(a[0], a[1]); c.lineTo(bb[0], bb[1]); c.stroke();
      c.strokeStyle = css(col); c.lineWidth = width;
      c.beginPath(); c.moveTo(a[0], a[1]); c.lineTo(bb[0], bb[1]); c.stroke();
    });
    /* joints */
    c.fillStyle = "rgba(241,245,249,0.9)";
    for (var j2 = 0; j2 < J; j2++) {
      if (j2 === m.head || camPts[j2][2] < NEAR) continue;
      var jp = cm.proj(camPts[j2]);
      c.beginPath(); c.arc(jp[0], jp[1], Math.max(1.2 * dpr, cm.focal * 0.014 / camPts[j2][2]), 0, 7); c.fill();
    }
    /* corner caption: time and weight */
    c.font = Math.round(12 * dpr) + "px DejaVu Sans Mono, monospace";
    c.fillStyle = "rgba(229,233,240,0.85)"; c.textBaseline = "top";
    var ended = Math.floor(state.time * m.fps + 1e-6) > m.frames - 1;
    c.fillText((f / m.fps).toFixed(2) + " s" + (m.frameWeights ? "   w = " + w.toFixed(2) : "") +
               (ended ? "   (ended: last frame)" : ""), 10 * dpr, 8 * dpr);
  }

  /* ------------------------------------------------------------------ strip chart */
  function niceStep(span, count) {
    var raw = span / count, steps = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300];
    for (var i = 0; i < steps.length; i++) if (steps[i] >= raw) return steps[i];
    return steps[steps.length - 1];
  }
  function drawChart(p, f) {
    var m = p.m, c = p.cctx, W = p.chart.width, H = p.chart.height, dpr = p.dpr;
    var L = 40 * dpr, Rm = 14 * dpr, Tp = 8 * dpr, B = 18 * dpr, pw = W - L - Rm, ph = H - Tp - B;
    function X(frame) { return L + (frame / m.fps) / maxDuration * pw; }
    function Y(v) { return Tp + (1 - v) * ph; }
    c.fillStyle = "#0f1729"; c.fillRect(0, 0, W, H);
    c.font = Math.round(10.5 * dpr) + "px DejaVu Sans, sans-serif"; c.textBaseline = "middle";
    c.lineWidth = Math.max(1, dpr);
    [0, 0.5, 1].forEach(function (v) {
      c.strokeStyle = v === 0.5 ? "rgba(148,163,184,0.18)" : "rgba(148,163,184,0.35)";
      c.beginPath(); c.moveTo(L, Y(v)); c.lineTo(L + pw, Y(v)); c.stroke();
      c.fillStyle = "#93a1b8"; c.textAlign = "right"; c.fillText(String(v), L - 6 * dpr, Y(v));
    });
    var step = niceStep(maxDuration, Math.max(2, pw / (70 * dpr)));
    c.textAlign = "center"; c.textBaseline = "top"; c.fillStyle = "#93a1b8";
    for (var s = 0; s <= maxDuration + 1e-9; s += step) {
      var xs = L + s / maxDuration * pw;
      c.strokeStyle = "rgba(148,163,184,0.35)"; c.beginPath(); c.moveTo(xs, Tp + ph); c.lineTo(xs, Tp + ph + 4 * dpr);
      c.stroke();
      var label = (step < 1 ? s.toFixed(1) : String(Math.round(s))) + " s", tw = c.measureText(label).width;
      c.fillText(label, Math.min(xs, W - tw / 2 - 2 * dpr), Tp + ph + 5 * dpr);
    }
    if (m.duration < maxDuration - 1e-9) {
      c.fillStyle = "rgba(148,163,184,0.08)"; c.fillRect(X(m.frames), Tp, L + pw - X(m.frames), ph);
      c.fillStyle = "#93a1b8"; c.textAlign = "left"; c.textBaseline = "middle";
      c.fillText("past its end: holds the last frame", X(m.frames) + 6 * dpr, Tp + ph * 0.5);
    }
    if (m.knownFrames) {
      c.fillStyle = "rgba(148,163,184,0.16)"; c.fillRect(L, Tp, X(m.knownFrames) - L, ph);
    }
    c.strokeStyle = "rgba(148,163,184,0.22)";
    var seamGap = m.hop ? pw * m.hop / m.fps / maxDuration : 0;
    m.seams.forEach(function (sf) {
      if (sf >= m.frames || seamGap < 14 * dpr) return;
      c.beginPath(); c.moveTo(X(sf), Tp); c.lineTo(X(sf), Tp + ph); c.stroke();
    });
    if (m.frameWeights) {
      var fill = c.createLinearGradient(0, Y(0), 0, Y(1));
      fill.addColorStop(0, css(rampRgb(0, 0), 0.55)); fill.addColorStop(0.5, css(rampRgb(0.5, 0), 0.55));
      fill.addColorStop(1, css(rampRgb(1, 0), 0.55));
      c.beginPath(); c.moveTo(X(0), Y(0));
      for (var t = 0; t < m.frames; t++) {
        c.lineTo(X(t), Y(m.frameWeights[t])); c.lineTo(X(t + 1), Y(m.frameWeights[t]));
      }
      c.lineTo(X(m.frames), Y(0)); c.closePath(); c.fillStyle = fill; c.fill();
      c.beginPath();
      for (var t2 = 0; t2 < m.frames; t2++) {
        var yy = Y(m.frameWeights[t2]);
        if (t2) c.lineTo(X(t2), yy); else c.moveTo(X(t2), yy);
        c.lineTo(X(t2 + 1), yy);
      }
      c.strokeStyle = "rgba(226,232,240,0.75)"; c.lineWidth = 1.3 * dpr; c.stroke();
    }
    if (m.segmentWeights && m.K) {
      c.fillStyle = "#f1f5f9"; c.strokeStyle = "#0f1729"; c.lineWidth = dpr;
      var r = Math.max(1.5 * dpr, Math.min(3.5 * dpr, pw / m.frames * m.hop / 5));
      m.segmentWeights.forEach(function (v, k) {
        var a = k === 0 ? 0 : m.overlap + k * m.hop, b = k === m.K - 1 ? m.frames : m.overlap + (k + 1) * m.hop;
        c.beginPath(); c.arc(X((a + Math.min(b, m.frames)) / 2), Y(v), r, 0, 7); c.fill(); c.stroke();
      });
    }
    if (m.probability) {
      c.beginPath();
      for (var t3 = 0; t3 < m.frames; t3++) {
        if (t3) c.lineTo(X(t3 + 0.5), Y(m.probability[t3])); else c.moveTo(X(t3 + 0.5), Y(m.probability[t3]));
      }
      c.strokeStyle = "#facc15"; c.lineWidth = 1.6 * dpr; c.setLineDash([5 * dpr, 3 * dpr]); c.stroke();
      c.setLineDash([]);
    }
    var xc = L + clamp(state.time / maxDuration, 0, 1) * pw;
    c.strokeStyle = "#ff4d6d"; c.lineWidth = 2 * dpr;
    c.beginPath(); c.moveTo(xc, Tp - 2 * dpr); c.lineTo(xc, Tp + ph); c.stroke();
    c.fillStyle = "#ff4d6d"; c.beginPath();
    c.moveTo(xc - 5 * dpr, Tp - 6 * dpr); c.lineTo(xc + 5 * dpr, Tp - 6 * dpr); c.lineTo(xc, Tp); c.fill();
  }

  function statusText(m, f) {
    var parts = ["frame " + String(f + 1).padStart(String(m.frames).length) + " / " + m.frames];
    var seg = segmentOf(m, f);
    if (seg >= 0) parts.push("segment " + (seg + 1) + " / " + m.K);
    if (m.frameWeights) parts.push("w = " + m.frameWeights[f].toFixed(3));
    if (m.probability) parts.push(m.probabilityLabel + " = " + m.probability[f].toFixed(2));
    if (m.reads) parts.push("classifier reads " + m.reads.classes[m.reads.index[f]] + " (" +
                            m.reads.confidence[f].toFixed(2) + ")");
    if (f < m.knownFrames) parts.push("known frame");
    return parts.join("  \u00b7  ");
  }

  /* ------------------------------------------------------------------ loop */
  var drawQueued = false;
  function layout() {
    var h = Math.round(clamp(window.innerHeight * 0.5, 240, 620));
    panels.forEach(function (p) { p.dpr = sizeCanvas(p.view, h); sizeCanvas(p.chart, 0); });
  }
  function render() {
    panels.forEach(function (p) {
      var f = frameOf(p.m);
      drawView(p, f); drawChart(p, f);
      p.status.textContent = statusText(p.m, f);
    });
    var rf = Math.min(maxFrames - 1, Math.floor(state.time * ref.fps + 1e-6));
    scrub.value = String(rf);
    clockEl.textContent = "frame " + String(rf + 1).padStart(String(maxFrames).length) + " / " + maxFrames + "   " +
      (rf / ref.fps).toFixed(2).padStart(6) + " s / " + maxDuration.toFixed(2) + " s";
  }
  function tick(now) {
    drawQueued = false;
    if (state.playing) {
      if (state.last !== null) {
        state.time += Math.min(0.25, (now - state.last) / 1000) * state.speed;
        if (state.time >= maxFrames / ref.fps) state.time = state.time % (maxFrames / ref.fps);
      }
      state.last = now;
    }
    render();
    if (state.playing) requestDraw();
  }
  function requestDraw() {  /* playing: on the next animation frame; paused: now (scrubbing, orbiting) */
    if (!state.playing) render();
    else if (!drawQueued) { drawQueued = true; requestAnimationFrame(tick); }
  }
  window.addEventListener("resize", function () { layout(); render(); });
  /* view.html#t=12.5 starts at 12.5 s; #t=12.5&pause starts paused there */
  var hash = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var i = kv.indexOf("="); if (kv) hash[i < 0 ? kv : kv.slice(0, i)] = i < 0 ? "" : kv.slice(i + 1);
  });
  if (isFinite(parseFloat(hash.t))) setTime(parseFloat(hash.t));
  if ("pause" in hash) setPlaying(false);
  layout();
  render();
  document.body.setAttribute("data-frames", String(maxFrames));
  document.body.setAttribute("data-motions", String(motions.length));
  /* milliseconds since navigation start (parsing included), and in this script (decoding + first drawing) */
  document.body.setAttribute("data-load-ms", performance.now().toFixed(1));
  document.body.setAttribute("data-script-ms", (performance.now() - startMs).toFixed(1));
  requestDraw();
})();
"""
