"""``--address`` of a Ray cluster that is not there: one clear error within seconds, from every
command that takes it (Ray itself retries for minutes)."""

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.cluster import ClusterError, _host_port, check_reachable

HARNESS = str(Path(sys.executable).parent / "harness")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the socket is


def test_addresses_are_read_as_host_and_port():
    assert _host_port("10.0.0.5:6379") == ("10.0.0.5", 6379)
    assert _host_port("ray://head:10001") == ("head", 10001)
    assert _host_port("[::1]:6379") == ("::1", 6379)
    assert _host_port("auto") is None and _host_port("head") is None


def test_a_port_where_nothing_listens_is_one_error_naming_it():
    port = _closed_port()
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match=f"--address 127.0.0.1:{port}: no Ray cluster "
                                           "answers there"):
        check_reachable(f"127.0.0.1:{port}")
    assert time.monotonic() - t0 < 10
    check_reachable("auto")  # Ray resolves this one itself


@pytest.mark.parametrize("args", [
    ["run", "--taskset", "xland-1", "--budget", "smoke"],
    ["train", "--taskset", "minigrid-doorkey", "--task", "doorkey-5x5", "--steps", "10"],
])
def test_commands_refuse_an_unreachable_cluster_without_a_traceback(args, tmp_path):
    address = f"127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    proc = subprocess.run([HARNESS, *args, "--address", address, "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert f"--address {address}: no Ray cluster answers there" in proc.stderr
    assert time.monotonic() - t0 < 120
