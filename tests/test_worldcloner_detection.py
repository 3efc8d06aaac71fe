"""The novelty detector's two heuristics, on hand-made outcome sequences."""

import numpy as np
import pytest

from otta_lib.agents.worldcloner.detection import RULE_VIOLATED, STATE_FAILED, NoveltyDetector

S, T, U = np.array([1, 2]), np.array([1, 3]), np.array([5, 5])


def test_a_rule_violated_n_consecutive_times_fires():
    d = NoveltyDetector(n=2)
    assert d.observe(S, 7, predicted=T, next_state=S) is None       # first violation of rule 7
    assert d.observe(U, 7, predicted=T, next_state=U) == RULE_VIOLATED  # second in a row, in another state


def test_a_correct_prediction_resets_the_rule_count():
    d = NoveltyDetector(n=2)
    d.observe(S, 7, predicted=T, next_state=S)
    d.observe(U, 7, predicted=U, next_state=U)                      # rule 7 right again
    assert d.observe(S, 7, predicted=T, next_state=S) is None


def test_a_state_failing_more_than_n_consecutive_visits_fires():
    d = NoveltyDetector(n=2)
    outcomes = [d.observe(S, None, predicted=None, next_state=T) for _ in range(3)]  # no rule covers S
    assert outcomes == [None, None, STATE_FAILED]


def test_a_correct_visit_resets_the_state_count():
    d = NoveltyDetector(n=2)
    d.observe(S, None, None, T)
    d.observe(S, None, None, T)
    d.observe(S, 1, predicted=T, next_state=T)
    assert d.observe(S, None, None, T) is None


def test_correct_predictions_never_fire():
    d = NoveltyDetector(n=1)
    assert all(d.observe(S, 3, predicted=T, next_state=T) is None for _ in range(10))


@pytest.mark.parametrize("n", [0, -1, 1.5, True])
def test_bad_n_is_refused(n):
    with pytest.raises(ValueError, match="n >= 1"):
        NoveltyDetector(n=n)
