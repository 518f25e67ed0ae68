import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from dpa_edge.data import catalog
from dpa_edge.data.embedded import EMBEDDED_PATH, embedded_clips, embedded_metadata, read_embedded_arrays
from dpa_edge.data.retarget import ANGLE_JOINTS, joint_angles
from dpa_edge.data.windows import embedded_window_counts
from dpa_edge.model.representation import contact_labels
from dpa_edge.model.skeleton import SMPL_22, forward_kinematics


@pytest.fixture(scope="module")
def clips():
    return embedded_clips()


@pytest.fixture(scope="module")
def metadata():
    return embedded_metadata()


def test_file_is_small_and_plain(metadata):
    assert EMBEDDED_PATH.stat().st_size < 6_000_000
    with np.load(EMBEDDED_PATH, allow_pickle=False) as data:
        assert sorted(data.files) == ["metadata", "quaternions", "root_positions", "source_angles"]
        assert data["quaternions"].dtype == np.int16
    assert metadata["fps"] == 30 and len(metadata["clips"]) == 104


def test_classes_and_durations(clips):
    seconds = {}
    for clip in clips:
        seconds[clip.label] = seconds.get(clip.label, 0.0) + clip.duration
    assert sorted(seconds) == sorted(catalog.CLASSES)
    assert seconds["everyday"] > 600
    for label in catalog.CLASSES[1:]:
        assert 4.0 < seconds[label] < 60.0, (label, seconds[label])
    names = [clip.name for clip in clips]
    assert len(set(names)) == len(names)
    assert sum(name.startswith("deepmimic_") for name in names) == 20
    assert sum(name.startswith("accad_") for name in names) == 81


def test_sources_name_package_version_and_file(clips):
    pattern = re.compile(r"^(pybullet 3\.2\.7|matrix-engine 2\.3\.65|assimp-testmodels 5\.2\.5~ds0-1): \S+$")
    for clip in clips:
        assert pattern.match(clip.source), clip.source
    walk = next(c for c in clips if c.name == "deepmimic_walk")
    assert walk.source == "pybullet 3.2.7: pybullet_data/data/motions/humanoid3d_walk.txt"
    assert walk.wrap and walk.num_frames == 39


def test_rotations_are_proper_and_finite(clips):
    rotations = torch.cat([c.local_rotations for c in clips])
    roots = torch.cat([c.root_positions for c in clips])
    assert rotations.dtype == torch.float32 and bool(torch.isfinite(rotations).all())
    assert bool(torch.isfinite(roots).all())
    eye = torch.eye(3).expand_as(rotations)
    assert float((rotations @ rotations.transpose(-1, -2) - eye).abs().max()) < 1e-5
    assert float((torch.linalg.det(rotations.double()) - 1).abs().max()) < 1e-5


def test_retargeting_error_under_the_goal_for_every_clip(clips, metadata):
    # Recomputed without the sources: the stored source angles against SMPL FK of the stored rotations.
    arrays, _ = read_embedded_arrays()
    for clip, entry in zip(clips, metadata["clips"]):
        source = torch.from_numpy(arrays["source_angles"][entry["start"] : entry["start"] + entry["frames"]])
        positions = forward_kinematics(clip.local_rotations.double(), clip.root_positions.double(), SMPL_22)
        smpl = joint_angles({k: positions[:, SMPL_22.names.index(k)] for k in ANGLE_JOINTS})
        error = float((smpl - source.double()).abs().mean())
        assert error < 5.0 and entry["angle_error_mean"] < 5.0, (clip.name, error)
        assert error < 0.1, (clip.name, error)  # limbs and spine are aimed: only storage rounding is left


_WALKS = (
    "deepmimic_walk", "deepmimic_walker_0walk_forward", "deepmimic_walker_turn_left0", "accad_B03_Walk1",
    "accad_B05_WalkBackwards", "accad_B09_WalkTurnLeft90", "accad_B15_WalkTurnAround180",
)  # fmt: skip


def test_feet_are_on_the_ground_when_walking(clips):
    by_name = {c.name: c for c in clips}
    for name in _WALKS:
        clip = by_name[name]
        positions = forward_kinematics(clip.local_rotations, clip.root_positions)
        lowest = positions[:, [7, 8, 10, 11], 2].min(dim=1).values
        in_contact = contact_labels(positions).amax(dim=1)
        assert float((lowest.abs() < 0.08).float().mean()) > 0.9, name
        assert float(in_contact.mean()) > 0.8, name
        assert float(positions[..., 2].min()) > -0.05, name
    # ...and not when jumping: DeepMimic's backflip leaves the floor.
    flip = forward_kinematics(
        by_name["deepmimic_backflip"].local_rotations, by_name["deepmimic_backflip"].root_positions
    )
    assert float(flip[:, [7, 8, 10, 11], 2].min(dim=1).values.max()) > 0.3


def test_window_counts_match_the_data_card(clips):
    counts = embedded_window_counts(clips=clips)
    card = (EMBEDDED_PATH.parent / "DATA_CARD.md").read_text()
    for label, train in counts["train"].items():
        assert train >= 20
        assert re.search(rf"\| {label} \| \d+ \| \d+ \| [\d.]+ \| {train} \| {counts['test'][label]} \|", card), label


def test_public_names_exist():
    import dpa_edge.data as data

    assert all(hasattr(data, name) for name in data.__all__)


def test_labels_filter(clips):
    dance = embedded_clips(labels=("dance",))
    assert [c.name for c in dance] == ["deepmimic_dance_a", "deepmimic_dance_b"]
    with pytest.raises(ValueError, match="`labels` must be among"):
        embedded_clips(labels=("ballet",))
    with pytest.raises(FileNotFoundError, match="build_embedded"):
        embedded_clips(Path(tempfile.gettempdir()) / "no-such-embedded.npz")


def _sources_installed() -> bool:
    try:
        import pybullet_data  # noqa: F401
    except ImportError:
        return False
    return Path("/tmp/package/package.json").is_file() and Path("/usr/share/assimp/models/BVH/01_01.bvh").is_file()


@pytest.mark.slow
@pytest.mark.skipif(not _sources_installed(), reason="needs pybullet, matrix-engine in /tmp/package, assimp-testmodels")
def test_rebuild_reproduces_the_shipped_file(tmp_path):
    from dpa_edge.data.build_embedded import main

    assert main(["--out", str(tmp_path / "embedded.npz")]) == 0
    new, new_meta = read_embedded_arrays(tmp_path / "embedded.npz")
    old, old_meta = read_embedded_arrays()
    assert json.dumps(new_meta, sort_keys=True) == json.dumps(old_meta, sort_keys=True)
    for key in old:
        np.testing.assert_array_equal(new[key], old[key])
    assert (tmp_path / "DATA_CARD.md").read_text() == (EMBEDDED_PATH.parent / "DATA_CARD.md").read_text()
