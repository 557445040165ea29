"""``--address`` of a Ray cluster that is not there: one clear error within seconds, from every
command that takes it (Ray itself retries for minutes)."""

import os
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


def test_a_local_start_writes_rays_token_itself_and_says_so_in_one_line(tmp_path):
    """Ray's own 'Generated new authentication token' comes from its C++ core, past any
    logger; the harness writes the token first and says where and why, once."""
    token = tmp_path / ".ray" / "auth_token"  # Ray's default place, under a fresh home
    env = {**os.environ, "HOME": str(tmp_path)}
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        env.pop(name, None)
    code = ("from harness.cluster import init_ray\nimport ray\ninit_ray(num_cpus=1)\n"
            "ray.shutdown()\n")
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    said = first.stdout + first.stderr
    assert f"harness: wrote Ray's authentication token to {token}" in said, said[-2000:]
    assert "Generated new authentication token" not in said
    text = token.read_text()
    assert len(text) == 64 and int(text, 16) >= 0 and (token.stat().st_mode & 0o777) == 0o600
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0 and "authentication token" not in again.stdout + again.stderr
    assert token.read_text() == text  # the same token, reused
