"""Aggregate statistics with rliable (Agarwal et al., 2021): no mean-only tables.

A score matrix is ``[runs, tasks]``, and rliable's runs are independent training runs: a
method's matrix is ``[training seeds, tasks]``, each entry that seed's policy averaged over
its evaluation seeds and episodes (``EvalResult.matrix``). The point estimate is the
interquartile mean over all its entries, the interval a stratified bootstrap (tasks are the
strata) at 95%; the probability of improvement P(X > Y) compares two entries task by task.
All three are rliable's own functions; this module only shapes the input and names the
output. Beside them, :func:`mean_sd` gives the mean and standard deviation over training
seeds, as papers (ARM-FM among them) print them.

One trained policy is an evaluation, not a method's result: :func:`estimate` gives it an
interval over its evaluation seeds (``EvalResult.evaluation_matrix``), says so in ``over``
(``"evaluation"`` against ``"training-seeds"``), and never passes it off as a method's
interval (:func:`method_comparison`).

Example:
    >>> import numpy as np
    >>> est = iqm([[0.0, 1.0, 0.5, 0.5], [1.0, 1.0, 0.5, 0.0]], reps=500, seed=0)
    >>> round(est.point, 3), est.low <= est.point <= est.high
    (0.625, True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.errors import HarnessError

REPS = 2000  # bootstrap resamples (rliable's papers use 50k; 2k keeps a board fast)
#: What an interval is over: independent training runs (a method's result), or the evaluation
#: seeds of one fixed policy (an evaluation's).
TRAINING_SEEDS, EVALUATION = "training-seeds", "evaluation"
#: What a run of one training seed says beside its intervals.
ONE_POLICY = ("one training seed: its intervals are one policy's evaluation, not the "
              "method's, and no P(X > Y) between methods is given (run --train-seeds 0,1,2)")


class StatsError(HarnessError, ValueError):
    pass


@dataclass(frozen=True)
class Estimate:
    """A point and its 95% interval; ``over`` and ``runs`` say what the interval is over
    (:data:`TRAINING_SEEDS` or :data:`EVALUATION`, and how many rows), where known."""

    point: float
    low: float
    high: float
    over: str = ""
    runs: int = 0

    def __str__(self) -> str:
        return f"{self.point:.3f} [{self.low:.3f}, {self.high:.3f}]"

    @property
    def label(self) -> str:
        """What the interval is over, for a table (:func:`over_label`)."""
        return over_label(self.over, self.runs)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"point": self.point, "low": self.low, "high": self.high}
        if self.over:
            out.update(over=self.over, runs=self.runs)
        return out


def over_label(over: str, runs: int) -> str:
    """What an interval is over, short enough for a table column: ``3 train seeds``, ``1
    policy, 5 eval seeds``; for an estimate recorded before intervals said what they were
    over, what they were over then."""
    if over == TRAINING_SEEDS:
        return f"{runs} train seed{'s' * (runs != 1)}"
    if over == EVALUATION:
        return f"1 policy, {runs} eval seed{'s' * (runs != 1)}"
    return "train x eval seeds (old)"


def interval_text(e: dict[str, Any]) -> str:
    """A stored interval (``Estimate.to_json``) as a table cell: ``0.420 [0.310, 0.530]``."""
    return f"{e['point']:.3f} [{e['low']:.3f}, {e['high']:.3f}]"


def mean_sd_text(m: dict[str, Any] | None) -> str:
    """A stored mean ± sd (``MeanSD.to_json``) as a table cell, ``-`` where there is none."""
    return f"{m['mean']:.3f} ± {m['sd']:.3f} ({m['n']})" if m else "-"


def comparison_text(p: dict[str, Any]) -> str:
    """A stored P(X > Y) over training seeds as text, or the note saying why there is none."""
    return p["note"] if "note" in p else f"{p['point']:.2f} [{p['low']:.2f}, {p['high']:.2f}]"


@dataclass(frozen=True)
class MeanSD:
    """Mean and sample standard deviation (ddof 1; 0 for one seed) over ``n`` seeds."""

    mean: float
    sd: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean:.3f} ± {self.sd:.3f} (n={self.n})"

    def to_json(self) -> dict[str, float]:
        return {"mean": self.mean, "sd": self.sd, "n": self.n}


def mean_sd(per_seed) -> MeanSD:
    """Mean ± sd of one score per seed (e.g. each training seed's mean success).

    >>> str(mean_sd([0.5, 0.7, 0.9]))
    '0.700 ± 0.200 (n=3)'
    """
    x = np.asarray(per_seed, dtype=float).ravel()
    if x.size == 0 or not np.isfinite(x).all():
        raise StatsError(f"mean ± sd needs one finite score per seed; got {x.tolist()}")
    return MeanSD(float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0, int(x.size))


def _matrix(scores) -> np.ndarray:
    m = np.asarray(scores, dtype=float)
    if m.ndim == 1:
        m = m[None, :]
    if m.ndim != 2 or m.size == 0:
        raise StatsError(f"a score matrix is [runs, tasks]; got shape {list(m.shape)}")
    if not np.isfinite(m).all():
        raise StatsError("the score matrix has missing (NaN) or infinite entries")
    return m


def _interval(scores: dict, fn, reps: int, seed: int):
    """rliable's stratified-bootstrap interval estimates (percentile, 95%), seeded.

    rliable draws its resamples from numpy's global generator (``np.random.choice``), not
    from the ``random_state`` it takes, so the seed is set there and the caller's state is
    put back afterwards."""
    from rliable import library as rly

    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        return rly.get_interval_estimates(scores, fn, reps=reps, confidence_interval_size=0.95)
    finally:
        np.random.set_state(saved)


def iqm(scores, reps: int = REPS, seed: int = 0, over: str = "") -> Estimate:
    """Interquartile mean of ``scores`` ([runs, tasks]) with a 95% stratified-bootstrap
    interval; ``over`` names what the rows are (:data:`TRAINING_SEEDS`, :data:`EVALUATION`)."""
    from rliable import metrics

    m = _matrix(scores)
    point, ci = _interval({"x": m}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps, seed)
    return Estimate(float(point["x"][0]), float(ci["x"][0][0]), float(ci["x"][1][0]),
                    over, m.shape[0] if over else 0)


def estimate(ev, metric: str = "success", reps: int = REPS, seed: int = 0) -> Estimate:
    """The IQM of ``metric`` in ``ev`` (an ``EvalResult``) over the right runs: its training
    seeds where it has two or more (a method's interval), else its one policy's evaluation
    seeds (an evaluation interval, labelled as one).

    >>> from harness.eval.rollout import EvalResult, TaskResult
    >>> one = EvalResult("p", "ts", "train", [TaskResult(t, "train", s, success=[s / 4])
    ...                                       for s in range(3) for t in "ab"])
    >>> e = estimate(one, reps=200)
    >>> e.over, e.runs, e.label
    ('evaluation', 3, '1 policy, 3 eval seeds')
    """
    if ev.train_seeds >= 2:
        return iqm(ev.matrix(metric), reps, seed, over=TRAINING_SEEDS)
    return iqm(ev.evaluation_matrix(metric), reps, seed, over=EVALUATION)


def method_comparison(*train_seeds: int) -> str | None:
    """Why variants trained on ``train_seeds`` seeds each cannot be compared as methods (None
    when they can): a method's interval, and P(X > Y) between methods, need two or more
    independent training runs on every side.

    >>> method_comparison(3, 3) is None, method_comparison(3, 1)[:18]
    (True, 'one training seed:')
    """
    return None if min(train_seeds) >= 2 else ONE_POLICY


def probability_of_improvement(x, y, reps: int = REPS, seed: int = 0) -> Estimate:
    """P(X > Y): the chance that a run of X beats a run of Y on a random task (ties count
    half), averaged over tasks, with a 95% interval. Both matrices need the same tasks in
    the same column order; their run counts may differ."""
    from rliable import metrics

    mx, my = _matrix(x), _matrix(y)
    if mx.shape[1] != my.shape[1]:
        raise StatsError(f"probability of improvement needs the same tasks: {mx.shape[1]} "
                         f"against {my.shape[1]} columns")
    point, ci = _interval({"x,y": [mx, my]}, metrics.probability_of_improvement, reps, seed)
    low, high = np.ravel(ci["x,y"])
    return Estimate(float(np.ravel(point["x,y"])[0]), float(low), float(high))
