"""The two-sample classifier test: chance on one distribution, near 1 on two far apart, Wilson's interval."""
import numpy as np
import pytest

from dpa_edge.evaluation.c2st import two_sample_test, wilson_interval


def test_one_distribution_is_at_chance_and_two_apart_are_told_apart():
    rng = np.random.default_rng(0)
    same = two_sample_test(rng.normal(size=(400, 6)), rng.normal(size=(500, 6)))
    assert same["n"] == 400 and same["interval"][0] < 0.5 < same["interval"][1]
    shifted = rng.normal(size=(400, 6))
    shifted[:, 2] += 1.5
    apart = two_sample_test(rng.normal(size=(400, 6)), shifted)
    assert apart["accuracy"] > 0.7 and apart["interval"][0] > 0.5


def test_wilson_interval_matches_its_formula_and_bad_inputs_are_refused():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    with pytest.raises(ValueError, match="at least 5 windows a side"):
        two_sample_test(np.zeros((3, 2)), np.zeros((10, 2)))
    with pytest.raises(ValueError, match="one D"):
        two_sample_test(np.zeros((10, 2)), np.zeros((10, 3)))
