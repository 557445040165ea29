"""Training's MLflow metrics, kept through a tracking server that goes away.

A training run outlives a tracking server restart: each iteration's metrics are queued with
their step and wall-clock time and sent in one ``log_batch``; a send that fails keeps them
queued, and the next iteration sends everything still queued, in order. MLflow's stores ignore
a metric logged twice with the same (key, step, time, value), so a send that reached the server
but lost its answer is not doubled by the retry. At the end of training :meth:`MetricLog.drain`
waits, bounded, for the server before the run's artifacts are logged.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from typing import Iterator, Mapping

#: How long the end of training waits for an unreachable tracking server.
DRAIN_WAIT_S = 600.0
#: One send's HTTP retries and timeout while training (MLflow's defaults, 7 retries with
#: exponential backoff and 120 s, would stall an iteration for minutes during an outage).
HTTP_RETRIES, HTTP_TIMEOUT_S = "1", "15"


def tolerate_outages() -> None:
    """Short HTTP retries for this process's MLflow client, unless the user set them."""
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", HTTP_RETRIES)
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", HTTP_TIMEOUT_S)


@contextmanager
def first_use_lock(uri: str) -> Iterator[None]:
    """Processes that open one sqlite store at once take turns (a lock file beside it):
    MLflow's first open creates and migrates the schema, which two at once break ("duplicate
    column name", "Online migration expected to match one row"). Other stores: no lock."""
    path = uri[len("sqlite:///"):] if uri.startswith("sqlite:///") else None
    if path is None:
        yield
        return
    import fcntl

    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    with open(os.path.abspath(path) + ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class MetricLog:
    """Queued metrics of one MLflow run (``client``: an ``MlflowClient``)."""

    def __init__(self, client, run_id: str, batch: int = 900) -> None:
        self.client, self.run_id, self.batch = client, run_id, batch  # MLflow takes 1,000
        self.pending: list = []
        self.failures = 0  # sends that failed since the last one that went through
        self.last_error = ""

    def log(self, metrics: Mapping[str, float], step: int) -> bool:
        """Queue one iteration's metrics and send what is queued; False if the server did
        not take them (they stay queued)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.pending += [Metric(k, float(v), now, int(step)) for k, v in metrics.items()]
        return self.flush()

    def flush(self) -> bool:
        while self.pending:
            chunk = self.pending[:self.batch]
            try:
                self.client.log_batch(self.run_id, metrics=chunk)
            except Exception as e:  # noqa: BLE001 - any failed send keeps the metrics
                self.failures += 1
                self.last_error = f"{type(e).__name__}: {str(e)[:200]}"
                return False
            del self.pending[:len(chunk)]
        self.failures = 0
        return True

    def drain(self, wait_s: float = DRAIN_WAIT_S, pause_s: float = 5.0) -> bool:
        """Send what is queued, retrying for up to ``wait_s``; False if it never went."""
        deadline = time.monotonic() + wait_s
        while not self.flush():
            if time.monotonic() >= deadline:
                return False
            time.sleep(pause_s)
        return True
