"""Where runs land: the ``runs/`` folder and its parts (one run's folder, training runs,
LARM artifacts, sweeps), the one default MLflow store in it, and MLflow's artifacts beside a
sqlite store. The commands' defaults come from here, so every one agrees on the layout:

- ``runs/run/<taskset>/<fm>/<budget>/``: ``harness run`` (its LARMs, runs, plots, summary);
- ``runs/train/<taskset>/<larms>/<algo...>/<variant>/seed<N>/``: ``harness train``
  (:attr:`harness.rl.config.TrainConfig.run_dir` names the part under ``runs/train``);
- ``runs/generation/<fm>/``: ``harness generate``'s LARM artifacts;
- ``runs/sweep/<name>/``: a sweep whose trials go to a remote storage;
- ``runs/mlflow.db`` and ``runs/mlartifacts/``: the store.

Every command that records (``harness run``, ``train``, ``submit``, ``sweep``, the boards)
opens the same store by default: ``$MLFLOW_TRACKING_URI`` where it is set, else
``runs/mlflow.db``. MLflow puts an experiment's artifacts under ``./mlruns`` of whatever folder
the process started in unless told otherwise; a sqlite store here keeps them beside the
database instead (``mlartifacts/<experiment>``), so nothing lands outside ``runs/``.
"""

from __future__ import annotations

import os

#: The folder commands write under when not told otherwise.
DEFAULT_STORE = "runs"
TRAIN_FOLDER = os.path.join(DEFAULT_STORE, "train")
GENERATION_FOLDER = os.path.join(DEFAULT_STORE, "generation")


def run_folder(taskset: str, fm: str, budget: str) -> str:
    """``harness run``'s folder for one task set, FM and budget."""
    return os.path.join(DEFAULT_STORE, "run", taskset, fm, budget)


def sweep_folder(name: str) -> str:
    """A sweep's local folder when its trials go to a remote storage."""
    return os.path.join(DEFAULT_STORE, "sweep", name)


def default_uri(store: str = DEFAULT_STORE) -> str:
    """``$MLFLOW_TRACKING_URI``, else the sqlite store ``<store>/mlflow.db`` (absolute)."""
    return os.environ.get("MLFLOW_TRACKING_URI") or \
        f"sqlite:///{os.path.abspath(os.path.join(store, 'mlflow.db'))}"


def artifact_location(uri: str, experiment: str) -> str | None:
    """Where a new experiment's artifacts go: beside a sqlite store's database (a relative
    database path is sqlite's, from the working folder; MLflow takes only absolute file URIs);
    a tracking server decides for itself (None).

    >>> artifact_location("sqlite:////data/runs/mlflow.db", "policy/xland-1")
    'file:///data/runs/mlartifacts/policy_xland-1'
    >>> artifact_location("sqlite:///runs/x.db", "b") == f"file://{os.getcwd()}/runs/mlartifacts/b"
    True
    >>> artifact_location("http://mlflow:5000", "policy/xland-1") is None
    True
    """
    if not uri.startswith("sqlite:///"):
        return None
    folder = os.path.abspath(os.path.dirname(uri[len("sqlite:///"):]))
    return "file://" + os.path.join(folder, "mlartifacts", experiment.replace("/", "_"))
