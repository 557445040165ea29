"""Third-party messages that ask nothing of the user go to a log in the run folder, not the
console, each filtered where it starts:

- JAX's ``os.fork() was called`` RuntimeWarning (the labeling probe's child process starts by
  fork; it never touches JAX);
- gymnasium's ``Overriding environment ... already in registry`` (RLlib registers its env
  wrapper again for every algorithm built in one process);
- RLlib's ``You are running ... on the new API stack!`` notice (the harness chose that stack);
- transformers' "Loading weights" bar (the sentence embedder, loaded once per command);
- everything Ray Tune and Ray Train log (``harness sweep`` and ``harness run`` train their runs
  as Tune trials and show one progress line per trial instead);
- MLflow's notes on a new store (its schema migrations, through alembic) and on a new
  experiment (the harness made both on purpose).

Everything else, warnings included, still reaches the console.
"""

from __future__ import annotations

import logging
import os
import sys
import warnings
from contextlib import contextmanager
from typing import Iterator

#: Substrings of the warnings that go to the log instead of the console.
QUIET_WARNINGS = ("os.fork() was called", "already in registry")
#: Logger name -> substrings of its records that go to the log.
QUIET_LOGS = {"ray.rllib.algorithms.algorithm_config": ("on the new API stack!",),
              "mlflow.tracking.fluent": ("does not exist. Creating a new experiment",)}
#: Loggers whose every record, their children's included, goes to the log.
QUIET_TREES = ("ray.tune", "ray.train", "mlflow.store.db.utils", "alembic")
LOG_NAME = "third-party.log"
_ACTIVE: list[str] = []  # the log of the outermost block, while one is open


class _ToLog(logging.Handler):
    def __init__(self, log):
        super().__init__()
        self.log = log

    def emit(self, record: logging.LogRecord) -> None:
        self.log(f"{record.name} {record.levelname}: {record.getMessage()}")


class _Divert(logging.Filter):
    def __init__(self, patterns, log):
        super().__init__()
        self.patterns, self.log = patterns, log

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if any(p in text for p in self.patterns):
            self.log(f"{record.name} {record.levelname}: {text}")
            return False
        return True


@contextmanager
def quiet(folder: str) -> Iterator[str]:
    """Within the block, the messages above go to ``folder/third-party.log`` (appended; the
    folder and the file are made at the first message). A block inside another (``harness
    run`` training a variant) keeps the outer one's log: one log per run folder. Yields the
    log's path."""
    if _ACTIVE:
        yield _ACTIVE[0]
        return
    path = os.path.join(folder, LOG_NAME)

    def log(line: str) -> None:
        os.makedirs(folder, exist_ok=True)
        with open(path, "a", encoding="utf-8") as f:
            f.write(line.rstrip() + "\n")

    shown = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if any(p in str(message) for p in QUIET_WARNINGS):
            log(f"{category.__name__} at {filename}:{lineno}: {message}")
        else:
            shown(message, category, filename, lineno, file, line)

    filters = [(logging.getLogger(name), _Divert(patterns, log))
               for name, patterns in QUIET_LOGS.items()]
    for logger, f in filters:
        logger.addFilter(f)
    trees = [(logging.getLogger(name), _ToLog(log)) for name in QUIET_TREES]
    propagate = [logger.propagate for logger, _ in trees]
    for logger, handler in trees:
        logger.addHandler(handler)
        logger.propagate = False
    warnings.showwarning = showwarning
    _ACTIVE.append(path)
    bars = os.environ.get("HF_HUB_DISABLE_PROGRESS_BARS")
    os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] = "1"  # read when transformers is imported
    if "transformers" in sys.modules:  # already imported: switch its bars off directly
        sys.modules["transformers"].utils.logging.disable_progress_bar()
    try:
        yield path
    finally:
        _ACTIVE.clear()
        warnings.showwarning = shown
        for logger, f in filters:
            logger.removeFilter(f)
        for (logger, handler), before in zip(trees, propagate):
            logger.removeHandler(handler)
            logger.propagate = before
        if bars is None:
            os.environ.pop("HF_HUB_DISABLE_PROGRESS_BARS", None)
        else:
            os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] = bars
