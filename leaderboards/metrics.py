"""The names of the metrics a board entry carries: built here and nowhere else.

- policy entries: ``<split>.<metric>.<stat>`` (split ``train`` / ``held-out``; metric
  ``success`` / ``return_env``; stat ``iqm`` / ``low`` / ``high``, and ``mean`` / ``sd`` over
  training seeds; ``runs``: how many rows the interval is over, training seeds where there
  are two or more, else the one policy's evaluation seeds), ``<split>.length.mean``,
  ``<split>.episodes`` and ``<split>.train_seeds``;
  and, for policies the harness trained, ``training_episodes.success.mean|sd``: the success of
  the training episodes in the last tenth of training, over training seeds (the paper's own
  statistic, beside the frozen policy's evaluation; a submission has none);
- correctness entries: ``<check>.rate|low|high`` and ``tasks``, and with a judge
  ``judge.<check>.kappa|agreement``.

A board ranks on the held-out split when any of its entries has one (zero-shot), else on
train (:func:`board_split`).
"""

from __future__ import annotations

from typing import Iterable, Mapping

INTERVAL = ("iqm", "low", "high")
MEAN_SD = ("mean", "sd")  # over training seeds (each seed's mean), as papers print them


def policy(split: str, metric: str, stat: str = "iqm") -> str:
    return f"{split}.{metric}.{stat}"


def length(split: str) -> str:
    return f"{split}.length.mean"


def episodes(split: str) -> str:
    return f"{split}.episodes"


def train_seeds(split: str) -> str:
    return f"{split}.train_seeds"


def training_success(stat: str = "mean") -> str:
    """The success of the training episodes in the last tenth of training (mean / sd over
    training seeds): what the paper's curves end at, not an evaluation."""
    return f"training_episodes.success.{stat}"


def check(name: str, stat: str = "rate") -> str:
    return f"{name}.{stat}"


def judge(name: str, stat: str) -> str:
    return f"judge.{name}.{stat}"


def board_split(metric_sets: Iterable[Mapping[str, float]]) -> str:
    return "held-out" if any(policy("held-out", "success") in m for m in metric_sets) \
        else "train"


def success_interval(metrics: Mapping[str, float], split: str) -> tuple[float, float, float]:
    """(IQM, low, high) of success on ``split``."""
    return tuple(metrics[policy(split, "success", stat)] for stat in INTERVAL)


def interval_over(metrics: Mapping[str, float], split: str, metric: str = "success"
                  ) -> tuple[str, int]:
    """(over, runs) of an entry's interval on ``split`` (harness.eval.stats): over its
    training seeds where it had two or more, else its one policy's evaluation seeds. An entry
    recorded before intervals kept ``<split>.<metric>.runs`` gives ("", 0): its interval was
    over training x evaluation seeds."""
    from harness.eval.stats import EVALUATION, TRAINING_SEEDS

    runs = metrics.get(policy(split, metric, "runs"))
    if runs is None:
        return "", 0
    return (TRAINING_SEEDS if metrics.get(train_seeds(split), 1) >= 2 else EVALUATION), int(runs)
