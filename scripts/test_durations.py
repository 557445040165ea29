"""Keep each test file's measured seconds (tests/durations.json) from a JUnit XML report, so
the test line can start the heaviest files first (tests/conftest.py).

With ``--dist loadfile`` a file runs on one worker, and the workers take files in collection
order: a long file taken last runs alone while the other worker idles. Longest first is the
classic fix (LPT scheduling). Refresh the file when the test selection changes much:

    .venv/bin/pytest -m "not slow and not vllm and not llamacpp" -n 2 --dist loadfile \\
        --no-loadscope-reorder --junitxml=junit.xml
    python scripts/test_durations.py junit.xml --sha "$(git rev-parse HEAD)"
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import xml.etree.ElementTree as ET


def file_seconds(junit_xml: str) -> dict[str, float]:
    """{test file: seconds summed over its tests' setup, call and teardown}, heaviest first."""
    totals: collections.Counter[str] = collections.Counter()
    for case in ET.parse(junit_xml).getroot().iter("testcase"):
        # pytest's classname: "tests.test_x" (a class's name may follow), or a doctest's
        # module, "harness.eval.stats"
        parts = case.get("classname", "").split(".")
        module = parts[:2] if parts[0] == "tests" else parts
        totals["/".join(module) + ".py"] += float(case.get("time", 0))
    return {k: round(v, 1) for k, v in totals.most_common()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("junit", help="a JUnit XML report of the test line (--junitxml)")
    ap.add_argument("--sha", required=True, help="the commit it ran on")
    ap.add_argument("--out", default="tests/durations.json")
    args = ap.parse_args()
    files = file_seconds(args.junit)
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump({"sha": args.sha, "date": datetime.date.today().isoformat(),
                   "seconds_summed": round(sum(files.values()), 1), "files": files}, f,
                  indent=1)
        f.write("\n")
    print(f"{args.out}: {len(files)} files, {sum(files.values()):.0f} s summed")


if __name__ == "__main__":
    main()
