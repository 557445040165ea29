"""A real multi-node Ray cluster on this machine, for the scale-out and fault tests.

Each node is its own ``ray start`` (a head with ``--head``, the others with ``--address``),
so the harness commands under test connect to it with ``--address`` as they would to a
cluster of machines. Every node has one CPU and its own custom resource (``node_<name>``),
which is how a test tells the nodes apart and pins work to one. The cluster's processes all
carry its private ``--temp-dir`` in their command lines: teardown kills exactly those, and
never another Ray on the machine (``ray stop`` would).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

import psutil
import secrets

from ports import free_port

RAY = os.path.join(os.path.dirname(sys.executable), "ray")
#: Start and teardown bounds; a node that is not up by then fails the fixture.
START_TIMEOUT_S = 120
#: The GCS declares a node dead after this many missed health checks of this period: a killed
#: node is noticed within seconds, not Ray's default half a minute.
HEALTH_ENV = {"RAY_health_check_period_ms": "1000", "RAY_health_check_failure_threshold": "3",
              "RAY_health_check_initial_delay_ms": "1000", "RAY_USAGE_STATS_ENABLED": "0"}


_ALIVE = """
import json, sys
from ray._raylet import GcsClient
alive = {}
for info in GcsClient(address=sys.argv[1]).get_all_node_info(timeout=10).values():
    if info.state == 0:  # GcsNodeInfo.ALIVE
        alive.update({r: info.node_id.hex() for r in info.resources_total if r.startswith("node_")})
print(json.dumps(alive))
"""


@dataclass
class LocalCluster:
    temp_dir: str
    port: int
    #: Ray's token authentication (on by default for ``ray start``): every node and every
    #: client of the cluster carries it, as on a real cluster.
    token: str = field(default_factory=lambda: secrets.token_hex(32))
    nodes: list[str] = field(default_factory=list)

    @property
    def env(self) -> dict[str, str]:
        """What a process needs in its environment to join or use this cluster."""
        return {"RAY_AUTH_TOKEN": self.token}

    def environ(self) -> dict[str, str]:
        """This process's environment for a child of the cluster: its token, and none of
        the Ray settings an earlier local Ray of this process left behind."""
        base = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        return {**base, **self.env}

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def _start(self, name: str, head: bool) -> None:
        cmd = [RAY, "start", "--num-cpus=1", "--num-gpus=0", "--object-store-memory=300000000",
               f"--resources={json.dumps({f'node_{name}': 1})}", "--disable-usage-stats"]
        cmd += (["--head", f"--port={self.port}", "--node-ip-address=127.0.0.1",
                 f"--temp-dir={self.temp_dir}", "--include-dashboard=false"] if head else
                [f"--address={self.address}", "--node-ip-address=127.0.0.1"])
        env = {**self.environ(), **HEALTH_ENV, "JAX_PLATFORMS": "cpu", "OMP_NUM_THREADS": "1"}
        out = subprocess.run(cmd, env=env, capture_output=True, text=True,
                             timeout=START_TIMEOUT_S)
        if out.returncode != 0:
            raise RuntimeError(f"ray start for node {name} failed:\n{out.stdout}\n{out.stderr}")
        self.nodes.append(name)

    def add_node(self, name: str) -> None:
        """Start node ``name`` (the head, when it is the first) and wait until it is up; a
        lost node's name may be used again."""
        self._start(name, head=not self.nodes)
        self.wait_for(lambda alive: f"node_{name}" in alive, f"node {name} to join")

    def alive(self) -> dict[str, str]:
        """{custom resource: Ray node id} of the nodes the head's GCS sees alive. Asked from a
        child process: Ray caches its auth token once per process, so this one (whose
        earlier tests ran their own Rays) must never become a client of the cluster. (The
        state API would need the dashboard, which these nodes leave out.)"""
        out = subprocess.run([sys.executable, "-c", _ALIVE, self.address],
                             env=self.environ(), capture_output=True, text=True,
                             timeout=60)
        if out.returncode != 0:
            raise RuntimeError(f"listing the nodes failed: {out.stderr[-2000:]}")
        return json.loads(out.stdout.strip().splitlines()[-1])

    def wait_for(self, condition, what: str, timeout_s: float = START_TIMEOUT_S) -> None:
        deadline, last = time.monotonic() + timeout_s, None
        while time.monotonic() < deadline:
            try:
                if condition(self.alive()):
                    return
            except Exception as e:  # noqa: BLE001 - the head's GCS is not up yet
                last = e
            time.sleep(0.5)
        raise TimeoutError(f"waited {timeout_s:.0f} s for {what} (last error: {last})")

    def _processes(self, marker: str) -> list[psutil.Process]:
        found = []
        for p in psutil.process_iter(["cmdline"]):
            try:
                if marker in " ".join(p.info["cmdline"] or ()):
                    found.append(p)
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        return found

    def _raylets(self, name: str) -> list[psutil.Process]:
        return [p for p in self._processes(f"--static_resource_list=node_{name},")
                if p.name() == "raylet"]

    def running(self, name: str, what: str) -> bool:
        """Whether a worker process of node ``name`` runs ``what`` (Ray titles a worker
        ``ray::<task or Actor.method>``)."""
        for raylet in self._raylets(name):
            for p in raylet.children(recursive=True):
                try:
                    if " ".join(p.cmdline()).startswith(f"ray::{what}"):
                        return True
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    pass
        return False

    def wait_running(self, name: str, what: str, timeout_s: float = 300) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.running(name, what):
            if time.monotonic() > deadline:
                raise TimeoutError(f"node {name} ran no {what} within {timeout_s:.0f} s")
            time.sleep(0.2)

    def kill_node(self, name: str) -> None:
        """SIGKILL a node's raylet and every process under it: the node is lost, not drained."""
        raylets = self._raylets(name)
        if not raylets:
            raise RuntimeError(f"node {name}: no raylet found")
        _kill_trees(raylets, timeout_s=10)
        self.wait_for(lambda alive: f"node_{name}" not in alive, f"node {name} to be seen dead",
                      timeout_s=60)

    def shutdown(self) -> None:
        # Ray's workers and agents retitle themselves (``ray::IDLE``): found as children.
        _kill_trees(self._processes(self.temp_dir), timeout_s=15)
        shutil.rmtree(self.temp_dir, ignore_errors=True)


def _kill_trees(roots: list[psutil.Process], timeout_s: float) -> None:
    """SIGKILL ``roots`` and every process under them, and wait until they are gone."""
    victims = {}
    for root in roots:
        try:
            victims.update({p.pid: p for p in [root, *root.children(recursive=True)]})
        except psutil.NoSuchProcess:
            pass
    for p in victims.values():
        try:
            p.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(list(victims.values()), timeout=timeout_s)


def start_cluster(names=("a", "b")) -> LocalCluster:
    # A short path: Ray's unix sockets live under it and their names are limited to 107 bytes.
    cluster = LocalCluster(tempfile.mkdtemp(prefix="rc", dir="/tmp"), free_port())
    try:
        for name in names:
            cluster.add_node(name)
    except BaseException:
        cluster.shutdown()
        raise
    return cluster
