"""Keep CI's measurements as JSON, so the figures and the schedule come from data.

- a `.ci/run` log's phase times (docs/results/ci-phases.json, the README's CI figures): each
  phase's seconds, the test line's passed/failed counts and its slowest tests, with the
  commit, the date and the machine;
- with ``--junit``, each test file's seconds from a JUnit XML report of the test line
  (tests/durations.json), by which tests/conftest.py starts the heaviest files first.

    CI=true bash .ci/run > ci.log 2>&1
    python scripts/ci_phases.py ci.log --sha "$(git rev-parse HEAD)"
    .venv/bin/pytest <the test line> --junitxml=junit.xml
    python scripts/ci_phases.py --junit junit.xml --sha "$(git rev-parse HEAD)"

With ``--dist loadfile`` a file runs on one worker and the workers take files in collection
order: a long file taken last runs alone while the other worker idles. Longest first is the
classic fix (LPT scheduling). Refresh the durations when the selection changes much.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import sys
import xml.etree.ElementTree as ET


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


def file_seconds(junit_xml: str) -> dict[str, float]:
    """{test file: seconds summed over its tests' setup, call and teardown}, heaviest first."""
    import collections

    totals: collections.Counter[str] = collections.Counter()
    for case in ET.parse(junit_xml).getroot().iter("testcase"):
        # pytest's classname: "tests.test_x" (a class's name may follow), or a doctest's
        # module, "harness.eval.stats"
        parts = case.get("classname", "").split(".")
        module = parts[:2] if parts[0] == "tests" else parts
        totals["/".join(module) + ".py"] += float(case.get("time", 0))
    return {k: round(v, 1) for k, v in totals.most_common()}


def durations(junit: str, sha: str, out: str) -> None:
    try:
        files = file_seconds(junit)
    except (OSError, ET.ParseError, ValueError) as e:
        sys.exit(f"{junit}: not a JUnit XML report ({e})")
    if not files:
        sys.exit(f"{junit}: no test cases in it")
    with open(out, "w", encoding="utf-8") as f:
        json.dump({"sha": sha, "date": datetime.date.today().isoformat(),
                   "seconds_summed": round(sum(files.values()), 1), "files": files}, f,
                  indent=1)
        f.write("\n")
    print(f"{out}: {len(files)} files, {sum(files.values()):.0f} s summed")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", help="the output of `CI=true bash .ci/run`")
    ap.add_argument("--junit", help="a JUnit XML report of the test line, for the durations")
    ap.add_argument("--sha", required=True, help="the commit it ran on")
    ap.add_argument("--out", help="where to write (default docs/results/ci-phases.json, or "
                                  "tests/durations.json with --junit)")
    args = ap.parse_args()
    if args.junit:
        return durations(args.junit, args.sha, args.out or "tests/durations.json")
    if not args.log:
        ap.error("give a .ci/run log, or --junit REPORT")
    args.out = args.out or "docs/results/ci-phases.json"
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
