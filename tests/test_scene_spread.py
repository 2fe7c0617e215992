"""Tests of evaluate's scene spread (how the predicted classes spread over the scenes; no ground truth needed)."""

import math

import numpy as np
import pytest

from pointgs_stages.evaluate.scene_spread import (
    ONE_SCENE_PERCENT,
    class_scene_points,
    class_scene_points_reference,
    effective_number,
    scene_spread,
)


def hand_prediction():
    """Scene A: 700 points in class 0, 550 in class 1. Scene B: 250 in class 1, 250 in class 2, 90 in class 3 and
    10 unassigned. Class 4 holds nothing."""
    a = np.repeat([0, 1], [700, 550])
    b = np.repeat([1, 2, 3, -1], [250, 250, 90, 10])
    return {"B": b, "A": a}


def test_hand_prediction():
    spread = scene_spread(hand_prediction(), 5)
    per_class = spread["per_class"]
    expected = {"points": 700, "largest_scene": "A", "largest_scene_share": 100.0, "effective_scenes": 1.0}
    assert per_class["0"] == expected
    share = np.array([550, 250]) / 800
    assert per_class["1"]["points"] == 800 and per_class["1"]["largest_scene"] == "A"
    assert per_class["1"]["largest_scene_share"] == pytest.approx(68.75)
    assert per_class["1"]["effective_scenes"] == pytest.approx(math.exp(-(share * np.log(share)).sum()))
    assert per_class["3"]["largest_scene"] == "B" and per_class["3"]["effective_scenes"] == pytest.approx(1.0)
    # an empty class has no figures; the unassigned points count nowhere
    assert per_class["4"] == {"points": 0, "largest_scene": None, "largest_scene_share": None, "effective_scenes": None}
    # classes 0, 2, 3 lie in one scene; class 1's 68.75 % is below the line
    assert spread["classes_in_one_scene"] == 3
    scenes = np.array([1250, 590]) / 1840
    assert spread["effective_scenes"] == pytest.approx(math.exp(-(scenes * np.log(scenes)).sum()))
    mean = np.mean([1.0, per_class["1"]["effective_scenes"], 1.0, 1.0])
    assert spread["mean_effective_scenes"] == pytest.approx(mean)


def test_a_class_shared_evenly_by_n_scenes_counts_n():
    pred = {f"s{i}": np.zeros(10 * (i + 1), np.int64) for i in range(3)}  # one class, 10 / 20 / 30 points
    even = {f"s{i}": np.zeros(20, np.int64) for i in range(3)}
    assert scene_spread(even, 1)["per_class"]["0"]["effective_scenes"] == pytest.approx(3.0)
    assert 1.0 < scene_spread(pred, 1)["per_class"]["0"]["effective_scenes"] < 3.0
    assert scene_spread(even, 1)["classes_in_one_scene"] == 0


def test_the_line_of_one_scene_is_inclusive():
    at_line = {"A": np.zeros(ONE_SCENE_PERCENT, np.int64), "B": np.zeros(100 - ONE_SCENE_PERCENT, np.int64)}
    assert scene_spread(at_line, 1)["classes_in_one_scene"] == 1


def test_one_scene_leaves_classes_in_one_scene_undefined():
    spread = scene_spread({"only": np.array([0, 0, 1, 2])}, 3)
    assert spread["classes_in_one_scene"] is None
    assert spread["effective_scenes"] == pytest.approx(1.0) and spread["mean_effective_scenes"] == pytest.approx(1.0)
    # nothing assigned anywhere: nothing is defined
    empty = scene_spread({"a": np.full(3, -1), "b": np.zeros(0, np.int64)}, 2)
    assert empty["classes_in_one_scene"] is None and empty["effective_scenes"] is None
    assert empty["mean_effective_scenes"] is None


@pytest.mark.parametrize("scenes", [1, 2, 5])
@pytest.mark.parametrize("num_pred", [1, 4, 13])
@pytest.mark.parametrize("points", [0, 7, 500])
def test_class_scene_points_equal_the_loop_reference(scenes, num_pred, points):
    rng = np.random.default_rng(scenes * 100 + num_pred * 10 + points)
    pred = {f"scene{s}": rng.integers(-1, num_pred, rng.integers(0, points + 1)) for s in range(scenes)}
    names, counts = class_scene_points(pred, num_pred)
    names_ref, counts_ref = class_scene_points_reference(pred, num_pred)
    assert names == names_ref == sorted(pred)
    np.testing.assert_array_equal(counts, counts_ref)


def test_effective_number_of_rows():
    values = effective_number(np.array([[5, 0, 0], [1, 1, 0], [0, 0, 0], [2, 2, 2]]))
    np.testing.assert_allclose(values[[0, 1, 3]], [1.0, 2.0, 3.0])
    assert math.isnan(values[2])


def test_an_id_beyond_the_classes_is_refused():
    with pytest.raises(ValueError, match="scene 'a'"):
        scene_spread({"a": np.array([0, 3])}, 3)
