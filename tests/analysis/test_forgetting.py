"""Forgetting and backward transfer on hand-made accuracy matrices, answers worked out by hand."""

import math

import numpy as np
import pytest

from vlmvac.analysis.forgetting import (
    average_accuracy,
    backward_transfer,
    first_learned,
    forgetting,
    per_task_forgetting,
    summarize,
)

NAN = float("nan")

# Square case: task j learned at step j. Task 0 improves after step 1 (0.9 -> 0.95), then drops.
SQUARE = [
    [0.90, NAN, NAN],
    [0.95, 0.80, NAN],
    [0.70, 0.50, 0.90],
]


def test_square_matrix_by_hand():
    # forgetting: task 0: max(0.90, 0.95) - 0.70 = 0.25; task 1: 0.80 - 0.50 = 0.30 -> 0.275
    assert per_task_forgetting(SQUARE)[:2] == pytest.approx([0.25, 0.30])
    assert math.isnan(per_task_forgetting(SQUARE)[2])  # learned at the last step: not counted
    assert forgetting(SQUARE) == pytest.approx(0.275)
    # BWT: task 0: 0.70 - 0.90 = -0.20; task 1: 0.50 - 0.80 = -0.30 -> -0.25 (max is not used)
    assert backward_transfer(SQUARE) == pytest.approx(-0.25)
    assert average_accuracy(SQUARE) == pytest.approx(0.7)
    assert summarize(SQUARE) == pytest.approx(
        {"average_accuracy": 0.7, "forgetting": 0.275, "bwt": -0.25}
    )


def test_rectangular_rooms_revisited():
    # 4 days, 2 rooms; room 1 first evaluated on day index 1, room 0 revisited on day 2.
    a = np.array([[0.5, NAN], [0.4, 0.6], [0.8, 0.3], [0.7, 0.5]])
    assert first_learned(a).tolist() == [0, 1]
    # f0 = max(0.5, 0.4, 0.8) - 0.7 = 0.1; f1 = max(0.6, 0.3) - 0.5 = 0.1
    assert forgetting(a) == pytest.approx(0.1)
    # BWT = ((0.7 - 0.5) + (0.5 - 0.6)) / 2 = 0.05: positive overall
    assert backward_transfer(a) == pytest.approx(0.05)


def test_no_forgetting_and_edge_cases():
    steady = [[0.8, NAN], [0.8, 0.9]]
    assert forgetting(steady) == pytest.approx(0.0)
    assert backward_transfer(steady) == pytest.approx(0.0)
    assert math.isnan(forgetting([[0.5, NAN]]))  # one step: nothing could be forgotten
    assert math.isnan(backward_transfer([[0.5, NAN]]))
    never = [[0.5, NAN], [0.4, NAN]]  # task 1 never seen: ignored
    assert forgetting(never) == pytest.approx(0.1)
    assert first_learned(never).tolist() == [0, -1]


def test_missing_final_value_is_an_error():
    with pytest.raises(ValueError, match="task"):
        forgetting([[0.5, NAN], [NAN, 0.6]])
    with pytest.raises(ValueError, match="2-D"):
        backward_transfer([0.1, 0.2])
