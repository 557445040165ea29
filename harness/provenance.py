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
