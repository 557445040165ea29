"""Connecting to Ray: one place for every stage's ``--address``.

``ray.init(address="host:port")`` on an address where no cluster listens retries for minutes
and prints its connection warnings the while. A cluster's address is first tried with one TCP
connection, so a typo or a cluster that is down is one clear error within seconds.
"""

from __future__ import annotations

import os
import socket
from typing import Any

from harness.errors import HarnessError

#: How long the TCP check waits for the cluster's head.
CONNECT_TIMEOUT_S = 5.0


class ClusterError(HarnessError, ConnectionError):
    """A Ray cluster that cannot be reached; the message names the address."""


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of ``host:port`` or ``ray://host:port``; None for ``auto`` and the like."""
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_reachable(address: str) -> None:
    """A :class:`ClusterError` unless something answers at ``address`` (a ``host:port``)."""
    where = _host_port(address)
    if where is None:
        return
    try:
        with socket.create_connection(where, timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise ClusterError(f"--address {address}: no Ray cluster answers there "
                           f"({e.strerror or e}); start one with `ray start --head`, or leave "
                           "--address out for a local Ray") from None


def init_ray(address: str | None = None, **kwargs: Any) -> None:
    """``ray.init`` unless Ray is up already (a caller, e.g. ``harness run``, connected it):
    quiet, no dashboard, and a named cluster checked first."""
    import ray

    if ray.is_initialized():
        return
    if address:
        check_reachable(address)
    else:
        own_ray_token()
    options = dict(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
                   logging_level="ERROR")
    ray.init(address=address, **{**options, **kwargs})


def own_ray_token() -> str | None:
    """Ray's token authentication (on by default) has a local start write a token to
    ``~/.ray/auth_token`` (or ``$RAY_AUTH_TOKEN_PATH``) and announce it from its C++ core. Where
    none is there yet, write it here first, the way Ray would (256 random bits, readable by
    this user only), and say in one line of the harness's own where it is and why; Ray then
    finds it and says nothing. Returns the path written, or None."""
    import secrets
    import sys
    from pathlib import Path

    if os.environ.get("RAY_AUTH_TOKEN") or \
            os.environ.get("RAY_AUTH_MODE", "").lower() == "disabled":
        return None
    try:
        from ray._raylet import AuthenticationMode, get_authentication_mode

        if get_authentication_mode() != AuthenticationMode.TOKEN:
            return None
    except (ImportError, AttributeError):  # a Ray without token authentication
        return None
    path = Path(os.environ.get("RAY_AUTH_TOKEN_PATH") or Path.home() / ".ray" / "auth_token")
    if path.exists():
        return None
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:  # another process made it a moment ago: theirs it is
        return None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32))
    print(f"harness: wrote Ray's authentication token to {path} (Ray asks for one to start a "
          "local cluster; later runs reuse it)", file=sys.stderr)
    return str(path)


def usable_cores() -> list[int]:
    """The cores this process may run on (its affinity mask, not the machine's count): what a
    thread pool should be sized to, since a pool larger than its cores spins against itself."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux: no affinity masks, every core
        return list(range(os.cpu_count() or 1))


def where() -> dict[str, str | int | None]:
    """Where this process runs: the host, the process id and, inside Ray, the Ray node's id
    (what ``ray.get_runtime_context().get_node_id()`` and ``ray.nodes()`` call it).
    Artifacts, evaluation results and training runs record it, so a cluster run shows where
    its work went."""
    node = None
    try:
        import ray

        if ray.is_initialized():
            node = ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside Ray there is no node, only the host
        node = None
    return {"host": socket.gethostname(), "pid": os.getpid(), "ray_node": node}
