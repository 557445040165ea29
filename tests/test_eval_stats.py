"""The statistics are rliable's: the same numbers as calling rliable directly, and the
properties an interval and a probability of improvement must have."""

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics
from scipy.stats import trim_mean

from harness.eval.rollout import EvalResult, TaskResult
from harness.eval.stats import StatsError, iqm, probability_of_improvement

RNG = np.random.default_rng(7)
X = RNG.random((5, 6))
Y = np.clip(X - 0.3 + 0.1 * RNG.standard_normal((4, 6))[:1], 0, 1)


def test_iqm_point_is_rliables_and_the_25_percent_trimmed_mean():
    est = iqm(X, reps=200)
    assert est.point == pytest.approx(metrics.aggregate_iqm(X))
    assert est.point == pytest.approx(trim_mean(X.ravel(), 0.25))


def test_iqm_interval_is_rliables_stratified_bootstrap_with_the_same_generator():
    est = iqm(X, reps=300, seed=3)
    np.random.seed(3)  # rliable resamples with numpy's global generator
    _, ci = rly.get_interval_estimates({"x": X}, lambda x: np.array([metrics.aggregate_iqm(x)]),
                                       reps=300)
    assert (est.low, est.high) == pytest.approx((ci["x"][0][0], ci["x"][1][0]))
    assert est.low <= est.point <= est.high
    assert iqm(X, reps=300, seed=3) == est  # seeded: the same interval every time


def test_the_callers_global_random_state_is_left_alone():
    np.random.seed(11)
    expected = np.random.random()
    np.random.seed(11)
    iqm(X, reps=50, seed=0)
    assert np.random.random() == expected


def test_more_runs_narrow_the_interval():
    few, many = iqm(X[:2], reps=500), iqm(np.tile(X, (8, 1)), reps=500)
    assert many.high - many.low < few.high - few.low


def test_probability_of_improvement_is_rliables_and_antisymmetric():
    p = probability_of_improvement(X, Y, reps=200)
    assert p.point == pytest.approx(metrics.probability_of_improvement(X, Y))
    q = probability_of_improvement(Y, X, reps=200)
    assert p.point + q.point == pytest.approx(1.0)
    assert p.point > 0.5 and p.low <= p.point <= p.high


def test_a_dominating_entry_improves_with_probability_one():
    assert probability_of_improvement(X + 2, X, reps=100).point == 1.0


def test_bad_matrices_are_refused_with_the_reason():
    with pytest.raises(StatsError, match="NaN"):
        iqm([[0.1, np.nan]])
    with pytest.raises(StatsError, match="same tasks"):
        probability_of_improvement(X, X[:, :3])


def test_an_evaluation_becomes_a_seeds_by_tasks_matrix():
    results = [TaskResult(t, "train", s, success=[float(s == 1), 1.0]) for s in (0, 1)
               for t in ("a", "b", "c")]
    m = EvalResult("p", "ts", "train", results).matrix("success")
    assert m.shape == (2, 3)
    assert m.tolist() == [[0.5, 0.5, 0.5], [1.0, 1.0, 1.0]]
