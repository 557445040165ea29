"""Aggregate statistics with rliable (Agarwal et al., 2021): no mean-only tables.

A score matrix is ``[runs, tasks]`` (runs: training seeds x evaluation seeds); the point
estimate is the interquartile mean over all its entries, the interval a stratified bootstrap
(tasks are the strata) at 95%; the probability of improvement P(X > Y) compares two entries
task by task. All three are rliable's own functions; this module only shapes the input and
names the output. Beside them, :func:`mean_sd` gives the mean and standard deviation over
training seeds, as papers (ARM-FM among them) print them.

Example:
    >>> import numpy as np
    >>> est = iqm([[0.0, 1.0, 0.5, 0.5], [1.0, 1.0, 0.5, 0.0]], reps=500, seed=0)
    >>> round(est.point, 3), est.low <= est.point <= est.high
    (0.625, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.errors import HarnessError

REPS = 2000  # bootstrap resamples (rliable's papers use 50k; 2k keeps a board fast)


class StatsError(HarnessError, ValueError):
    pass


@dataclass(frozen=True)
class Estimate:
    point: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.point:.3f} [{self.low:.3f}, {self.high:.3f}]"

    def to_json(self) -> dict[str, float]:
        return {"point": self.point, "low": self.low, "high": self.high}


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


def iqm(scores, reps: int = REPS, seed: int = 0) -> Estimate:
    """Interquartile mean of ``scores`` ([runs, tasks]) with a 95% stratified-bootstrap
    interval."""
    from rliable import metrics

    m = _matrix(scores)
    point, ci = _interval({"x": m}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps, seed)
    return Estimate(float(point["x"][0]), float(ci["x"][0][0]), float(ci["x"][1][0]))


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
