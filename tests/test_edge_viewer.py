"""`dpa_edge.io.viewer` and `dpa-motion view`: a self-contained HTML page, its embedded data, errors, a real browser."""

import base64
import json
import re
import shutil
import subprocess

import numpy as np
import pytest
import torch
from test_edge_export import make_tiny_model_dir

from dpa_edge import cli
from dpa_edge.io.viewer import decode_joints, viewer_payload, write_viewer
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import SMPL_22, SMPL_24, forward_kinematics, y_up_to_z_up

SEGMENT_LENGTH, OVERLAP, FPS = 30, 15, 30
DATA = re.compile(r'<script type="application/json" id="dpa-data">(.*?)</script>', re.S)


def synthetic_motion(segments, method="mdpa", skeleton=SMPL_22, travel=0.4, **extras):
    """A walking-like motion with the keys `dpa-motion transition` writes (Z-up joints by EDGE's FK)."""
    hop = SEGMENT_LENGTH - OVERLAP
    frames = OVERLAP + segments * hop
    t = torch.arange(frames, dtype=torch.float64) / FPS
    swing = torch.sin(2 * torch.pi * t)
    axis_angles = torch.zeros(frames, skeleton.num_joints, 3, dtype=torch.float64)
    axis_angles[:, 1, 0], axis_angles[:, 2, 0] = 0.5 * swing, -0.5 * swing  # hips
    axis_angles[:, 16, 2], axis_angles[:, 17, 2] = -1.2, 1.2  # arms down
    axis_angles[:, 18, 1], axis_angles[:, 19, 1] = 0.4 * swing, 0.4 * swing  # elbows
    root = torch.stack((travel * t, torch.full_like(t, 0.93), torch.zeros_like(t)), dim=-1)
    local, root = y_up_to_z_up(axis_angle_to_matrix(axis_angles), root)
    joints = forward_kinematics(local, root, skeleton).to(torch.float32).numpy()
    weights = np.linspace(0, 1, segments)[None].repeat(3, axis=0).astype(np.float32)
    frame_segments = np.minimum(np.maximum(np.arange(frames) - OVERLAP, 0) // hop, segments - 1)
    return {"joints": joints, "fps": np.asarray(FPS), "weights": weights, "frame_weights": weights[-1][frame_segments],
            "class_names": np.array(["everyday", "dance", "martial"]), "source": np.asarray("everyday"),
            "target": np.asarray("dance"), "method": np.asarray(method), "segment_length": np.asarray(SEGMENT_LENGTH),
            "overlap": np.asarray(OVERLAP), "known_frames": np.asarray(0), **extras}  # fmt: skip


def save(path, motion):
    np.savez_compressed(path, **motion)
    return path


def embedded(page):
    """The page's data, parsed independently of `dpa_edge.io.viewer`."""
    match = DATA.search(page)
    assert match, "no embedded data"
    return json.loads(match.group(1))


def joints_of(entry):
    """Decode an entry's joints as the page's script does: base64url, little-endian, + origin, * scale."""
    spec = entry["joints"]
    raw = base64.b64decode(spec["data"].replace("-", "+").replace("_", "/"))
    values = np.frombuffer(raw, dtype={"uint16": "<u2", "int32": "<i4"}[spec["dtype"]]).astype(np.float64)
    return (values.reshape(spec["shape"]) + np.asarray(spec["origin"])) * spec["scale"]


@pytest.fixture(scope="module")
def two_files(tmp_path_factory):
    """Two motions of different lengths (4 and 6 segments: 75 and 105 frames)."""
    folder = tmp_path_factory.mktemp("motions")
    return [save(folder / "short_mdpa.npz", synthetic_motion(4)),
            save(folder / "long_sine.npz", synthetic_motion(6, method="sine", travel=-0.3))]  # fmt: skip


@pytest.fixture(scope="module")
def page(two_files, tmp_path_factory):
    return write_viewer(two_files, tmp_path_factory.mktemp("page") / "view.html")


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------------------------ the page


def test_the_page_is_self_contained(page):
    text = page.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    assert "http://" not in text and "https://" not in text and "//" not in text
    assert not re.search(r"""\b(src|href|action|srcset)\s*=""", text, re.I)
    assert not re.search(r"<script[^>]*\bsrc\b", text, re.I)
    assert not re.search(r"<(link|iframe|img|object|embed)\b", text, re.I)
    assert "url(" not in text and "@import" not in text and "fetch(" not in text and "XMLHttpRequest" not in text
    assert text.count("<script") == 2  # the data and the renderer, both inline


def test_embedded_data_round_trips_to_the_millimetre(page, two_files):
    data = embedded(page.read_text(encoding="utf-8"))
    assert data["frames"] == 105 and len(data["motions"]) == 2
    for entry, path in zip(data["motions"], two_files):
        original = np.load(path)
        joints = joints_of(entry)
        assert joints.shape == original["joints"].shape
        assert np.abs(joints - original["joints"]).max() <= 0.0005 + 1e-6  # rounded to mm
        np.testing.assert_allclose(decode_joints(entry["joints"]), joints)
        np.testing.assert_allclose(entry["frameWeights"], original["frame_weights"], atol=1e-4)
        np.testing.assert_allclose(entry["segmentWeights"], original["weights"][-1], atol=1e-4)
        assert entry["parents"] == list(SMPL_22.parents) and entry["frames"] == len(original["joints"])
        assert entry["subtitle"] == "everyday → dance" and entry["file"] == path.name
    assert [e["title"] for e in data["motions"]] == ["M-DPA", "Sine"]


def test_the_page_is_compact(page):
    data = embedded(page.read_text(encoding="utf-8"))
    for entry in data["motions"]:
        values = int(np.prod(entry["joints"]["shape"]))
        assert entry["joints"]["dtype"] == "uint16"
        assert len(entry["joints"]["data"]) == 4 * -(-2 * values // 3)  # 2 bytes a value, base64
    assert page.stat().st_size < 60_000 + 1.4 * 2 * 3 * 22 * 180


def test_a_motion_spanning_more_than_65_m_is_stored_wider_and_still_exact(tmp_path):
    motion = synthetic_motion(3, travel=40.0)  # 40 m/s for 1.5 s: 60 m of travel + the body
    motion["joints"][:, :, 1] += 30.0
    entry = viewer_payload([motion])["motions"][0]
    assert entry["joints"]["dtype"] == "int32"
    assert np.abs(joints_of(entry) - motion["joints"]).max() <= 0.0005 + 1e-5


def test_a_generated_npz_from_the_cli_opens(capsys, tmp_path):
    model = make_tiny_model_dir(tmp_path / "model")
    motion = tmp_path / "t.npz"
    code, _, err = run(capsys, "transition", "--quiet", "--source", "everyday", "--target", "dance", "--segments", 2,
                       "--steps", 2, "--model", model, "--out", motion)  # fmt: skip
    assert code == 0, err
    out = tmp_path / "sub" / "view.html"
    code, stdout, err = run(capsys, "view", motion, "--out", out, "--title", "Tiny")
    assert code == 0, err
    assert f"wrote {out}" in stdout and "1 motion," in stdout
    entry = embedded(out.read_text(encoding="utf-8"))["motions"][0]
    original = np.load(motion)
    assert np.abs(joints_of(entry) - original["joints"]).max() <= 0.0005 + 1e-6
    assert entry["title"] == "Tiny" and entry["method"] == "mdpa" and entry["segmentLength"] == 12
    np.testing.assert_allclose(entry["frameWeights"], original["frame_weights"], atol=1e-4)
    assert [p.name for p in out.parent.iterdir()] == ["view.html"]  # no temporary left


def test_dicts_tensors_titles_and_24_joints(tmp_path):
    motion = synthetic_motion(2, skeleton=SMPL_24)
    motion["joints"] = torch.from_numpy(motion["joints"])
    out = write_viewer([motion], tmp_path / "one.html", titles=["Mine"])
    entry = embedded(out.read_text(encoding="utf-8"))["motions"][0]
    assert entry["title"] == "Mine" and entry["file"] == "" and len(entry["parents"]) == 24
    assert entry["probability"] is None and entry["reads"] is None  # no instrument readings: none shown
    with pytest.raises(ValueError, match="2 title.s. for 1 motion"):
        write_viewer([motion], tmp_path / "two.html", titles=["a", "b"])
    assert not (tmp_path / "two.html").exists()


def test_instrument_readings_are_shown_when_present():
    motion = synthetic_motion(4)
    frames = len(motion["joints"])
    curve = np.linspace(0, 1, frames)
    centres = np.array([10.0, 40.0, 70.0])
    table = np.array([[0.8, 0.1, 0.1], [0.3, 0.6, 0.1], [0.1, 0.85, 0.05]])
    entry = viewer_payload([{**motion, "target_probability": curve}])["motions"][0]
    np.testing.assert_allclose(entry["probability"], curve, atol=1e-3)
    assert entry["probabilityLabel"] == "P(dance)"
    entry = viewer_payload([{**motion, "class_probabilities": table, "probability_frames": centres}])["motions"][0]
    reads = entry["reads"]
    assert reads["classes"] == ["everyday", "dance", "martial"] and len(reads["index"]) == frames
    assert reads["index"][0] == 0 and reads["index"][-1] == 1  # everyday at the start, dance at the end
    assert entry["probability"][0] == pytest.approx(0.1) and entry["probability"][40] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="`target_probability` has 5 rows but the motion 75 frames"):
        viewer_payload([{**motion, "target_probability": np.ones(5)}])


def test_timeline_and_continuation_labels(tmp_path):
    motion = synthetic_motion(4, timeline=np.asarray("everyday:0,dance:2,martial:3"), known_frames=np.asarray(15),
                              continued_from=np.asarray("clip.npz"), stitching=np.asarray("crossfade"))  # fmt: skip
    entry = viewer_payload([motion])["motions"][0]
    assert entry["subtitle"] == "everyday (segment 0) → dance (segment 2) → martial (segment 3)"
    assert entry["knownFrames"] == 15
    assert "continues clip.npz" in entry["notes"] and "crossfade stitching" in entry["notes"]


# ------------------------------------------------------------------------------------------ the CLI's errors


def _not_a_motion(folder):
    return save(folder / "other.npz", {"x": np.zeros(3)})


def _not_an_archive(folder):
    path = folder / "text.npz"
    path.write_text("hello")
    return path


BAD = {
    "no input files": (lambda folder, good: [], "view.html", ["give at least one motion to view"]),
    "a missing file": (lambda folder, good: [good, folder / "nope.npz"], "view.html",
                       ["motion file", "nope.npz", "does not exist"]),
    "an npz without joints": (lambda folder, good: [good, _not_a_motion(folder)], "view.html",
                              ["other.npz", "is not a generated motion", "`joints`"]),
    "not an npz at all": (lambda folder, good: [_not_an_archive(folder)], "view.html",
                          ["text.npz", "is not a generated motion"]),
    "output not .html": (lambda folder, good: [good], "view.htm", ["must end in .html", "view.htm"]),
    "joints of another skeleton": (lambda folder, good: [save(folder / "j5.npz", {"joints": np.zeros((4, 5, 3))})],
                                   "view.html", ["j5.npz", "5 joints"]),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_cli_refuses_with_one_line_and_writes_nothing(capsys, tmp_path, two_files, case):
    inputs, out_name, messages = BAD[case]
    folder = tmp_path / "in"
    folder.mkdir()
    files = inputs(folder, two_files[0])
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    code, stdout, err = run(capsys, "view", *files, "--out", out_dir / out_name)
    assert code == 2
    assert err.startswith("dpa-motion: error: ") and err.count("\n") == 1 and "Traceback" not in err
    for message in messages:
        assert message in err
    assert list(out_dir.iterdir()) == [] and stdout == ""


def test_view_is_in_the_help(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "view" in out


# ------------------------------------------------------------------------------------------ a real browser

CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not on PATH (apt-get install chromium)")


def chromium(*args, timeout=120):
    command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--mute-audio",
               "--host-resolver-rules=MAP * ~NOTFOUND", "--no-first-run", "--disable-extensions",
               "--enable-logging=stderr", "--v=0", *map(str, args)]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout)


@needs_chromium
def test_chromium_runs_the_scripts_and_sets_the_counts(page):
    done = chromium("--virtual-time-budget=3000", "--dump-dom", page.as_uri())
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Uncaught" not in done.stderr, done.stderr[-2000:]  # the page's console: no script error while playing
    body = re.search(r"<body[^>]*>", done.stdout)
    assert body, done.stdout[:500]
    assert 'data-frames="105"' in body.group(0) and 'data-motions="2"' in body.group(0)
    assert done.stdout.count('class="panel"') == 2 and "M-DPA" in done.stdout and "everyday → dance" in done.stdout


@needs_chromium
def test_chromium_screenshot_shows_the_skeletons(page, tmp_path):
    from PIL import Image

    shot = tmp_path / "out.png"
    done = chromium("--virtual-time-budget=3000", f"--screenshot={shot}", "--window-size=1280,800", page.as_uri())
    assert done.returncode == 0 and shot.exists(), done.stderr[-2000:]
    assert "Uncaught" not in done.stderr, done.stderr[-2000:]
    image = np.asarray(Image.open(shot).convert("RGB")).astype(np.int32)
    assert image.shape == (800, 1280, 3)
    views = image[170:540, 20:1260]  # the two 3D views
    assert len(np.unique(views.reshape(-1, 3), axis=0)) > 500  # gradients, grid, shadow, bones: not blank
    colourful = (views.max(axis=-1) - views.min(axis=-1)) > 70  # the bones' weight colours; the scene is grey-blue
    assert colourful.sum() > 1000
    for half in (views[:, :600], views[:, 640:]):  # a skeleton in each view
        assert ((half.max(axis=-1) - half.min(axis=-1)) > 70).sum() > 400
    charts = image[560:800]
    assert len(np.unique(charts.reshape(-1, 3), axis=0)) > 100


@needs_chromium
def test_chromium_plays_a_bare_motion(tmp_path):
    """Joints only (24 of them): no weights, segments or labels; the page still plays it."""
    motion = synthetic_motion(3, skeleton=SMPL_24)
    out = write_viewer([{"joints": motion["joints"]}], tmp_path / "bare.html")
    done = chromium("--virtual-time-budget=2000", "--dump-dom", out.as_uri() + "#t=0.5")
    assert done.returncode == 0 and "Uncaught" not in done.stderr, done.stderr[-2000:]
    body = re.search(r"<body[^>]*>", done.stdout).group(0)
    assert f'data-frames="{len(motion["joints"])}"' in body and 'data-motions="1"' in body


HARNESS = """
(function () {
  var out = [], play = document.getElementById("play"), scrub = document.getElementById("scrub");
  var clock = document.getElementById("clock"), speed = document.getElementById("speed");
  var view = document.querySelector(".view"), chart = document.querySelector(".chart");
  function pointer(target, type, x, y) {
    target.dispatchEvent(new PointerEvent(type, { clientX: x, clientY: y, pointerId: 1, bubbles: true }));
  }
  function frame() { return clock.textContent.trim().split(/\\s+/)[1]; }
  var steps = [
    function () { play.click(); },
    function () { out.push(play.textContent); scrub.value = "50"; scrub.dispatchEvent(new Event("input")); },
    function () { out.push(frame()); document.dispatchEvent(new KeyboardEvent("keydown", { key: "ArrowRight" })); },
    function () {
      out.push(frame());
      speed.value = "2"; speed.dispatchEvent(new Event("change"));
      pointer(view, "pointerdown", 100, 100); pointer(view, "pointermove", 160, 120);
      pointer(view, "pointerup", 160, 120);
      view.dispatchEvent(new WheelEvent("wheel", { deltaY: 200, cancelable: true }));
      var r = chart.getBoundingClientRect();
      pointer(chart, "pointerdown", r.left + 40 + (r.width - 54) * 0.25, r.top + 30); pointer(chart, "pointerup", 0, 0);
    },
    function () { out.push(frame()); document.dispatchEvent(new KeyboardEvent("keydown", { key: " " })); },
    function () {  /* playing again (whether frames advance depends on real-time animation frames: not asserted) */
      out.push(play.textContent);
      document.body.setAttribute("data-harness", out.join(","));
    }
  ];
  var i = 0;
  function next() { if (i < steps.length) { steps[i++](); setTimeout(next, 50); } }
  setTimeout(next, 50);
})();
"""


@needs_chromium
def test_chromium_controls_respond(page, tmp_path):
    """Pause, scrub, step, orbit, zoom, seek on the chart and resume at 2x, by script events in the real page."""
    driven = tmp_path / "driven.html"
    driven.write_text(page.read_text(encoding="utf-8").replace("</body>", f"<script>{HARNESS}</script></body>"))
    done = chromium("--virtual-time-budget=10000", "--window-size=1280,800", "--dump-dom", driven.as_uri())
    assert done.returncode == 0 and "Uncaught" not in done.stderr, done.stderr[-2000:]
    result = re.search(r'data-harness="([^"]*)"', done.stdout)
    assert result, done.stdout[:300]
    paused, scrubbed, stepped, seeked, resumed = result.group(1).split(",")
    assert paused == "Play" and resumed == "Pause"  # the button names what a click does
    assert (scrubbed, stepped) == ("51", "52")  # 1-based frame numbers: scrubber at 50, then one step
    assert abs(int(seeked) - 27) <= 2  # a quarter of the 3.5 s chart: 0.875 s, frame 26 (0-based)
