"""Keep a `.ci/run` log's phase times as JSON (docs/results/ci-phases.json), so the README's CI
figures come from data: each phase's seconds, the test line's passed/failed counts and its
slowest tests, with the commit, the date and the machine.

    CI=true bash .ci/run > ci.log 2>&1
    python scripts/ci_phases.py ci.log --sha "$(git rev-parse HEAD)"
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import sys


def parse(text: str) -> dict:
    if "== CI phases" not in text:
        raise ValueError("no '== CI phases' block: not a finished .ci/run log")
    block = text.split("== CI phases", 1)[1]
    phases = {m[1]: int(m[2]) for m in re.finditer(r"^(\S+)\s+(\d+) s$", block, re.M)}
    summaries = re.findall(r"^=+ (.*) in ([\d.]+)s.*=+$", text, re.M)
    counts = []
    for line, seconds in summaries:
        got = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|errors?|skipped)", line)}
        counts.append({**got, "seconds": float(seconds)})
    slowest = [{"seconds": float(s), "when": w, "test": t} for s, w, t in re.findall(
        r"^([\d.]+)s (call|setup|teardown)\s+(\S+)$", text, re.M)]
    exit_code = re.search(r"^EXIT (\d+)$", text, re.M)
    return {"phases_s": phases, "pytest_sessions": counts, "slowest": slowest,
            "exit": int(exit_code[1]) if exit_code else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="the output of `CI=true bash .ci/run`")
    ap.add_argument("--sha", required=True, help="the commit the log ran on")
    ap.add_argument("--out", default="docs/results/ci-phases.json")
    args = ap.parse_args()
    try:
        result = parse(open(args.log, errors="replace").read())
    except (OSError, ValueError) as e:
        sys.exit(f"{args.log}: {e}")
    result.update(command="CI=true bash .ci/run (on a fresh clone)", git_sha=args.sha,
                  date=datetime.date.today().isoformat(), cpus=os.cpu_count())
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps(result["phases_s"]))


if __name__ == "__main__":
    main()
