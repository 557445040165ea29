"""A kept result (``docs/results/*.json``) as a benchmark writes it: what it measured, the
command, the commit, the date, the machine and the protocol beside the figures, so no figure
in the docs is typed by hand.

    from record import save
    save(path, what="...", protocol="...", result=out)
"""

from __future__ import annotations

import json
import os
import shlex
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def record(what: str, protocol: str, result) -> dict:
    from harness.provenance import git_sha, invocation

    script = os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)
    made = invocation()  # the date and host, as a harness run summary records them
    return {"what": what,
            "command": " ".join(["python", script, *map(shlex.quote, sys.argv[1:])]),
            "git_sha": git_sha(), "date": made["date"], "host": made["host"],
            "protocol": protocol, "result": result}


def save(path: str | None, what: str, protocol: str, result) -> None:
    """Write the record to ``path`` (nothing when None) and say where."""
    if not path:
        return
    # the record first: opening the file empties it, and a kept record's own file, emptied,
    # would make the commit read dirty
    kept = record(what, protocol, result)
    with open(path, "w") as f:
        json.dump(kept, f, indent=1)
        f.write("\n")
    print(f"kept in {path}", file=sys.stderr)  # the last stdout line stays the JSON
