"""``dpa-motion transition --timeline``: classes at segment indices, through the core's timelines, and its errors."""

import numpy as np
import pytest
from test_edge_export import make_tiny_model_dir

from dpa_edge import cli


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return make_tiny_model_dir(tmp_path_factory.mktemp("model"))


def timeline_args(model_dir, out, *options):
    return ["transition", "--quiet", "--steps", "2", "--model", str(model_dir), "--out", str(out), *map(str, options)]


def test_a_timeline_passes_through_every_class(capsys, model_dir, tmp_path):
    out = tmp_path / "t.npz"
    code = cli.main(timeline_args(model_dir, out, "--timeline", "everyday:0,dance:2,martial:4", "--method", "sine"))
    assert code == 0, capsys.readouterr().err
    data = np.load(out)
    assert data["weights"].shape == (2, 5)  # 5 segments: the last index + 1
    assert data["features"].shape[0] == 12 + 4 * 6
    sine = np.sin(np.pi / 4)  # the schedule at the middle of each interval
    np.testing.assert_allclose(data["weights"][-1], [0.0, sine, 0.0, sine, 1.0], atol=1e-6)
    assert str(data["timeline"]) == "everyday:0,dance:2,martial:4"
    assert str(data["source"]) == "everyday" and str(data["target"]) == "martial"


def test_segments_may_repeat_the_timelines_count(capsys, model_dir, tmp_path):
    out = tmp_path / "t.npz"
    code = cli.main(timeline_args(model_dir, out, "--timeline", "dance:0, everyday:2", "--segments", 3))
    assert code == 0, capsys.readouterr().err
    assert np.load(out)["weights"].shape == (2, 3)


def test_a_timeline_of_classes_is_spaced_over_the_segments(capsys, model_dir, tmp_path):
    out = tmp_path / "t.npz"
    code = cli.main(timeline_args(model_dir, out, "--timeline", "everyday,dance,martial", "--segments", 5))
    assert code == 0, capsys.readouterr().err
    assert str(np.load(out)["timeline"]) == "everyday:0,dance:2,martial:4"  # as `dpa-motion compare` spaces them
    assert cli.timeline_arg("everyday,dance,martial") == [("everyday", 0), ("dance", 3), ("martial", 5)]  # K = 6


def test_the_timeline_syntax_and_its_messages_are_the_same_in_compare(capsys):
    from dpa_edge.evaluation import compare as evaluate

    assert evaluate.parse_timeline_arg("everyday, dance,martial") == (("everyday", "dance", "martial"), None)
    assert evaluate.parse_timeline_arg("everyday:0,dance:4") == (("everyday", "dance"), (0, 4))
    for bad in ("everyday0,dance:2", "everyday,,dance", "everyday:0,dance:x", "everyday"):
        with pytest.raises(cli.UsageError) as error:
            cli.timeline_arg(bad)
        with pytest.raises(SystemExit):
            evaluate.build_parser().parse_args(["--timeline", bad])
        message = str(error.value).removeprefix("--timeline ")
        assert f"argument --timeline: {message}" in capsys.readouterr().err
    with pytest.raises(cli.UsageError, match="7 classes for 6 segments"):
        cli.timeline_arg(",".join(["everyday", "dance"] * 3 + ["martial"]))


def test_parse_timeline_reads_class_segment_pairs():
    assert cli.parse_timeline("everyday:0,dance:4,martial:8") == [("everyday", 0), ("dance", 4), ("martial", 8)]
    assert cli.format_timeline(cli.parse_timeline(" a:0 , b:3 ")) == "a:0,b:3"


BAD_TIMELINES = {
    "unknown class": (["--timeline", "everyday:0,tango:2"], ["unknown class 'tango'", "everyday, dance, martial"]),
    "no colon": (["--timeline", "everyday0,dance:2"], ["entry 'everyday0' must be CLASS:SEGMENT", "everyday:0,"]),
    "not a number": (["--timeline", "everyday:0,dance:two"], ["entry 'dance:two' must be CLASS:SEGMENT"]),
    "negative": (["--timeline", "everyday:0,dance:-1"], ["segment number >= 0"]),
    "one waypoint": (["--timeline", "everyday:0"], ["at least 2 waypoints"]),
    "not increasing": (["--timeline", "everyday:0,dance:4,martial:2"], ["strictly increasing", "[0, 4, 2]"]),
    "repeated index": (["--timeline", "everyday:0,dance:2,martial:2"], ["strictly increasing"]),
    "first not 0": (["--timeline", "everyday:1,dance:3"], ["first waypoint", "segment 0, got 1"]),
    "with source": (["--timeline", "everyday:0,dance:2", "--source", "dance"], ["replaces --source and --target"]),
    "neither": ([], ["give --source and --target, or --timeline"]),
    "segments disagree": (["--timeline", "everyday:0,dance:2", "--segments", 5], ["--segments must be 3"]),
}


@pytest.mark.parametrize("case", list(BAD_TIMELINES))
def test_a_bad_timeline_fails_with_a_message_and_no_file(capsys, model_dir, tmp_path, case):
    options, messages = BAD_TIMELINES[case]
    code = cli.main(timeline_args(model_dir, tmp_path / "t.npz", *options))
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("dpa-motion: error: ") and "Traceback" not in err
    for message in messages:
        assert message in err
    assert list(tmp_path.iterdir()) == []
