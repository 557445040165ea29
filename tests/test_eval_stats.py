"""The statistics are rliable's: the same numbers as calling rliable directly, and the
properties an interval and a probability of improvement must have."""

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics
from scipy.stats import trim_mean

from harness.eval.rollout import EvalResult, TaskResult
from harness.eval.stats import (StatsError, estimate, iqm, method_comparison,
                                probability_of_improvement)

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
    ev = EvalResult("p", "ts", "train", results)
    assert ev.evaluation_matrix("success").tolist() == [[0.5, 0.5, 0.5], [1.0, 1.0, 1.0]]
    # one policy is one training run: its eval seeds are averaged into one row
    assert ev.train_seeds == 1 and ev.matrix("success").tolist() == [[0.75, 0.75, 0.75]]


def _policy(success_by_task: dict[str, float], eval_seeds: int = 5) -> EvalResult:
    """One policy evaluated on ``eval_seeds`` seeds that all give the same success."""
    return EvalResult("p", "ts", "train", [
        TaskResult(t, "train", s, success=[x, x]) for s in range(eval_seeds)
        for t, x in success_by_task.items()])


def test_intervals_are_over_training_seeds_not_their_evaluation_seeds():
    """3 training seeds x 5 identical evaluation seeds give the interval of 3 x 1: repeating
    an evaluation adds no runs."""
    tasks = [{"a": 0.2, "b": 0.9, "c": 0.5}, {"a": 0.4, "b": 0.7, "c": 0.1},
             {"a": 0.9, "b": 0.8, "c": 0.3}]
    five = EvalResult.merge([_policy(t, 5) for t in tasks])
    one = EvalResult.merge([_policy(t, 1) for t in tasks])
    assert five.train_seeds == 3 and five.evaluation_matrix().shape == (15, 3)
    assert five.matrix().shape == (3, 3)
    e5, e1 = estimate(five, reps=300), estimate(one, reps=300)
    assert (e5.over, e5.runs) == (e1.over, e1.runs) == ("training-seeds", 3)
    assert (e5.point, e5.low, e5.high) == pytest.approx((e1.point, e1.low, e1.high))
    # counting the 15 rows as runs (the old statistic) narrows the interval: the flaw fixed
    wrong = iqm(five.evaluation_matrix(), reps=300)
    assert wrong.high - wrong.low < e5.high - e5.low
    assert e5.to_json()["over"] == "training-seeds" and e5.label == "3 train seeds"


def test_one_training_seed_gets_an_evaluation_interval_and_no_method_comparison():
    ev = EvalResult("p", "ts", "train", [TaskResult(t, "train", s, success=[s / 4, 1.0])
                                         for s in range(4) for t in "ab"])
    est = estimate(ev, reps=200)
    assert (est.over, est.runs) == ("evaluation", 4)
    assert est.label == "1 policy, 4 eval seeds"
    assert "one training seed" in method_comparison(1, 3)
    assert method_comparison(2, 3) is None


def test_a_run_compares_its_variants_as_methods_only_over_training_seeds():
    """`harness run`'s comparisons (summary.json): P(full > baseline) over training seeds
    where both have two or more; with one seed each, a note that there is no method
    interval, and no number."""
    from harness.stages import compare_variants

    full = [{"a": 0.9, "b": 0.8}, {"a": 0.7, "b": 0.9}, {"a": 1.0, "b": 0.6}]
    base = [{"a": 0.1, "b": 0.2}, {"a": 0.0, "b": 0.3}, {"a": 0.2, "b": 0.1}]
    three = compare_variants({"full": {"train": EvalResult.merge([_policy(t) for t in full])},
                              "baseline": {"train": EvalResult.merge(
                                  [_policy(t) for t in base])}})
    p = three["full > baseline"]["train"]
    assert p["over"] == "training-seeds" and p["runs"] == [3, 3] and p["point"] == 1.0
    one = compare_variants({"full": {"train": _policy(full[0])},
                            "baseline": {"train": _policy(base[0])}})
    entry = one["full > baseline"]["train"]
    assert "point" not in entry and "no P(X > Y) between methods" in entry["note"]
    assert entry["train_seeds"] == [1, 1]
