"""Where a result came from: the harness version and git commit, for manifests and boards."""

from __future__ import annotations

import functools
import os
import subprocess

from harness import __version__

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@functools.cache
def git_sha() -> str | None:
    """The checkout's commit (with ``-dirty`` when it has local changes), or None outside git."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return sha + ("-dirty" if dirty.strip() else "")


def provenance() -> dict[str, str | None]:
    return {"harness_version": __version__, "harness_git_sha": git_sha()}


def invocation() -> dict[str, str]:
    """How this process was asked for its result: the command line, the UTC time and the
    host's cores, so a summary kept in ``docs/results/`` carries its own record."""
    import datetime
    import shlex
    import sys

    from harness.cluster import usable_cores

    argv = [os.path.basename(sys.argv[0]) or "python", *sys.argv[1:]]
    return {"command": " ".join(shlex.quote(a) for a in argv),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "host": f"{len(usable_cores())} usable cores of {os.cpu_count()}"}
