"""`harness larm check` and `show` on files built to break them: each ends as one message and
an exit code, never a traceback; user text is printed as text (no rich markup, no emoji); big
inputs are refused by size or reported in collapsed form, in bounded time and memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.larm.text import MAX_LARM_CHARS

GOOD = """REWARD_MACHINE:
STATES: u0, u1
INITIAL_STATE: u0
TRANSITION_FUNCTION:
(u0, at_goal) -> u1
(u0, else) -> u0
(u1, else) -> u1
REWARD_FUNCTION:
(u0, at_goal, u1) -> 1
"""


def run(*args):
    res = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    return res


# The child records its own peak RSS (VmHWM, which exec resets) at exit. Neither
# RUSAGE_CHILDREN nor wait4's ru_maxrss will do: both count the RSS a child inherits from the
# test process at fork, gigabytes once other tests have loaded JAX and torch.
MEASURED = [sys.executable, "-c", (
    "import atexit, os\n"
    "def _peak():\n"
    "    with open('/proc/self/status') as f:\n"
    "        kb = next(line for line in f if line.startswith('VmHWM')).split()[1]\n"
    "    with open(os.environ['HARNESS_TEST_PEAK'], 'w') as f:\n"
    "        f.write(kb)\n"
    "atexit.register(_peak)\n"
    "from harness.cli import app\n"
    "app()\n")]


def run_process(*args, timeout=120):
    """The real command in a child process; returns (result, the child's peak RSS in MB)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        peak_file = os.path.join(tmp, "peak")
        res = subprocess.run(MEASURED + [str(a) for a in args], capture_output=True, text=True,
                             timeout=timeout, env={**os.environ, "COLUMNS": "200",
                                                   "HARNESS_TEST_PEAK": peak_file})
        with open(peak_file) as f:
            peak_kb = int(f.read())
    assert "Traceback" not in res.stdout + res.stderr, res.stderr[-2000:]
    return res, peak_kb / 1024


def test_a_reward_past_decimal_range_is_a_parse_error(tmp_path):
    path = tmp_path / "huge.rm"
    path.write_text(GOOD.replace("-> 1\n", "-> 1e999999999\n"))
    for command in (["larm", "check"], ["larm", "show"]):
        res = run(*command, path)
        assert res.exit_code == 1 and "at most 1E+9" in res.output, res.output


def test_deep_json_is_a_parse_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text('{"states": ' + "[" * 100_000 + "]" * 100_000 + "}")
    res = run("larm", "check", path)
    assert res.exit_code == 1 and "nested too deeply" in res.output, res.output


def test_user_text_is_printed_as_text(tmp_path):
    path = tmp_path / "doorkey[v2].rm"
    path.write_text(GOOD + "INSTRUCTIONS:\nu0: go to the [goal] :warning: [/]\n"
                    "u1: done [bold]now[/bold]\n")
    shown = run("larm", "show", path)
    assert shown.exit_code == 0, shown.output
    assert "doorkey[v2].rm" in shown.output
    assert "[goal] :warning: [/]" in shown.output and "[bold]now[/bold]" in shown.output
    checked = run("larm", "check", path)
    assert checked.exit_code == 0 and "doorkey[v2].rm" in checked.output, checked.output
    # A parse error that quotes markup: the quote is printed, not rendered (was MarkupError).
    bad = tmp_path / "[red]bad.rm"
    bad.write_text("STATES: u0\n[/] [goal]\n")
    res = run("larm", "check", bad)
    assert res.exit_code == 1 and "[red]bad.rm" in res.output and "'[/] [goal]'" in res.output


def test_a_file_past_the_size_bound_is_refused_before_reading(tmp_path):
    path = tmp_path / "big.rm"
    line = "(u0, e) -> u0\n"
    with open(path, "w") as f:
        f.write("STATES: u0\nINITIAL_STATE: u0\nTRANSITION_FUNCTION:\n")
        f.write(line * (4 * MAX_LARM_CHARS // len(line) + 10))
    res = run("larm", "check", path)
    assert res.exit_code == 2 and "a LARM file has at most" in res.output, res.output


def test_many_repeated_findings_are_collapsed(tmp_path):
    path = tmp_path / "dups.rm"
    lines = GOOD.split("REWARD_FUNCTION:")
    dup = "(u0, at_goal) -> u1\n" * 60_000  # 1.2 MB: under the bound
    path.write_text(lines[0] + dup + "REWARD_FUNCTION:" + lines[1])
    res, peak_mb = run_process("larm", "check", path)
    assert res.returncode == 0, res.stderr  # duplicates are warnings
    assert res.stdout.count("duplicate-transition") == 11  # ten shown, one count
    assert "... and 59,990 more [duplicate-transition]" in res.stdout
    as_json, _ = run_process("larm", "check", "--json", "-", path)
    report = json.loads(as_json.stdout)["files"][0]
    assert len(report["diagnostics"]) <= 20 and report["omitted"] == {
        "duplicate-transition": 59_990}
    assert len(as_json.stdout) < 20_000 and peak_mb < 2_000


@pytest.mark.parametrize("positive", [True, False])
def test_a_5000_state_machine_is_checked_in_bounded_time(tmp_path, positive):
    n = 5000
    rows = [f"(u{i}, e{i}) -> u{i + 1}\n(u{i}, back) -> u{(i * 7919) % (i + 1)}\n"
            f"(u{i}, else) -> u{i}\n" for i in range(n - 1)]
    rewards = [f"(u{i}, e{i}, u{i + 1}) -> {'0.1' if positive else '-0.1'}\n"
               for i in range(n - 1)]
    path = tmp_path / "wide.rm"
    path.write_text("STATES: " + ", ".join(f"u{i}" for i in range(n)) + "\nINITIAL_STATE: u0\n"
                    "TRANSITION_FUNCTION:\n" + "".join(rows) + "REWARD_FUNCTION:\n"
                    + "".join(rewards))
    res, peak_mb = run_process("larm", "check", path, timeout=120)  # was 78-117 s
    assert res.returncode == 1
    assert ("positive-reward-cycle" in res.stdout) == positive, res.stdout[-2000:]
    assert peak_mb < 2_000
