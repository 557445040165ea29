"""A real MLflow tracking server stopped and restarted while `harness train` runs: training goes
on, metrics queue and reach the run once the server is back, and no run is lost or doubled."""

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from harness.rl.tracking import MetricLog
from harness.rl.train import TrainConfig, train
from ports import free_port

MLFLOW = str(Path(sys.executable).parent / "mlflow")


class Server:
    """``mlflow server`` on a sqlite store and a local artifact folder, in its own session so
    stopping it takes its workers too."""

    def __init__(self, root: Path) -> None:
        self.root, self.port, self.proc = root, free_port(), None
        self.uri = f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 120.0) -> None:
        self.proc = subprocess.Popen(
            [MLFLOW, "server", "--backend-store-uri", f"sqlite:///{self.root}/mlflow.db",
             "--artifacts-destination", str(self.root / "artifacts"), "--host", "127.0.0.1",
             "--port", str(self.port), "--workers", "1"],
            stdout=open(self.root / "server.log", "ab"), stderr=subprocess.STDOUT,
            start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"{self.uri}/health", timeout=2) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.5)
        self.stop()
        log = (self.root / "server.log").read_text()[-2000:]
        raise AssertionError(f"mlflow server did not start: {log}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.proc = None


@pytest.fixture
def server(tmp_path):
    s = Server(tmp_path)
    s.start()
    yield s
    s.stop()


def test_training_survives_a_tracking_server_restart(server, tmp_path, local_ray):
    from mlflow import MlflowClient

    seen = []

    def on_iteration(metrics):
        seen.append(metrics["env_steps"])
        if len(seen) == 2:
            server.stop()  # iterations 3-5 log into the void
        elif len(seen) == 5:
            server.start()

    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo="ppo",
                      steps=8 * 512, out=str(tmp_path / "runs"), tracking_uri=server.uri,
                      overrides={"num_envs": 4, "rollout_steps": 128})
    result = train(cfg, progress=False, on_iteration=on_iteration)
    steps = [int(m["env_steps"]) for m in result["curve"]]
    assert len(steps) >= 6 and server.proc is not None  # it was stopped and started again

    client = MlflowClient(server.uri)
    (experiment,) = [e for e in client.search_experiments() if e.name == "train/minigrid-doorkey"]
    runs = client.search_runs([experiment.experiment_id])
    assert [r.info.run_id for r in runs] == [result["run_id"]]  # one run, not lost, not doubled
    history = client.get_metric_history(result["run_id"], "env_steps")
    assert sorted(m.step for m in history) == steps  # every iteration once, outage included
    assert sorted(m.value for m in history) == [float(s) for s in steps]
    names = {a.path for a in client.list_artifacts(result["run_id"])}
    assert {"policy", "state.json"} <= names


def test_a_server_that_never_comes_back_keeps_the_metrics_queued(monkeypatch):
    """Connection refused for real (nothing listens on the port): sends fail, nothing is
    dropped, and draining gives up after its bound."""
    from mlflow import MlflowClient

    log = MetricLog(MlflowClient(f"http://127.0.0.1:{free_port()}"), "0" * 32)
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    assert not log.log({"a": 1.0, "b": 2.0}, step=10)
    assert not log.log({"a": 3.0}, step=20)
    assert [(m.key, m.step) for m in log.pending] == [("a", 10), ("b", 10), ("a", 20)]
    assert log.failures == 2 and "log-batch" in log.last_error
    t0 = time.monotonic()
    assert not log.drain(wait_s=0.5, pause_s=0.1)
    assert time.monotonic() - t0 < 60 and len(log.pending) == 3
