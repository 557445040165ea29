"""FM answers built to break `harness generate`: each becomes a diagnostic in a written artifact,
the transcript kept whole, on every re-run (no crash that repeats and loses the task).

The answers are replayed through the real CLI (the `replay` backend reads them from a JSON file,
where a lone surrogate is an escape like any other)."""

from __future__ import annotations

import json
import os

import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.generation import checks
from harness.generation.artifacts import read_artifact, task_dir
from test_generation import GOOD_INSTRUCTIONS, GOOD_LF, GOOD_RM, RM_TEXT, STATES, TASK

from harness.larm.text import LARMParseError, parse_larm

#: Diagnostic codes only this file triggers (test_verifier checks every code has a trigger).
CODES_EXERCISED = {"answer-not-text", "internal-error"}
OK = "NO CHANGES NEEDED"
SURROGATE = "\ud800"


def generate(tmp_path, answers, *extra):
    (tmp_path / "answers.json").write_text(json.dumps(answers))  # \ud800 -> "\\ud800"
    (tmp_path / "models.yaml").write_text("scripted:\n  backend: replay\n  family: test\n"
                                          "  params_b: 0\n  model: answers.json\n")
    res = CliRunner().invoke(app, ["generate", "--taskset", "minigrid-doorkey", "--task",
                                   TASK.id, "--fm", "scripted", "--out", str(tmp_path / "out"),
                                   "--models", str(tmp_path / "models.yaml"), "--rounds", "1",
                                   "--repairs", "1", *extra])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output
    folder = task_dir(str(tmp_path / "out"), "scripted", TASK.id)
    return res, folder


def records(folder):
    with open(os.path.join(folder, "transcript.jsonl"), encoding="utf-8") as f:
        return [json.loads(line) for line in f]


def codes(folder, phase):
    return {i["code"] for r in records(folder) if r["kind"] == "diagnostics"
            and r["phase"] == phase for i in r["items"]}


@pytest.mark.parametrize("workers", ["0", "1"])
def test_lone_surrogates_in_code_and_instructions_are_diagnostics(tmp_path, workers):
    bad_lf = GOOD_LF.replace("def ", f"# {SURROGATE}\ndef ", 1)
    bad_instructions = GOOD_INSTRUCTIONS.replace("instruction", f"go {SURROGATE}", 1)
    answers = [GOOD_RM, OK, bad_lf, GOOD_LF, OK, bad_instructions, GOOD_INSTRUCTIONS]
    res, folder = generate(tmp_path, answers, "--workers", workers)
    assert res.exit_code == 0, res.output
    assert "answer-not-text" in codes(folder, "labeling")
    assert "answer-not-text" in codes(folder, "instructions")
    art = read_artifact(str(tmp_path / "out"), "scripted", TASK.id)
    assert art.status == "verified" and SURROGATE not in art.labeling_source
    # The transcript keeps every answer whole, the surrogates too (JSON escapes them).
    assert [r["text"] for r in records(folder) if r["kind"] == "answer"] == answers


def test_a_reward_past_decimal_range_is_a_parse_error_and_no_larm_says_why(tmp_path):
    huge = GOOD_RM.replace("-> 1.0\n", "-> 1e999999999\n", 1)
    assert huge != GOOD_RM
    res, folder = generate(tmp_path, [huge, huge], "--workers", "0")
    assert res.exit_code == 0, res.output
    verification = json.load(open(os.path.join(folder, "verification.json")))
    assert verification["status"] == "no-larm"
    # no-larm artifacts carry the codes that kept every answer out (they were once empty)
    assert [d["code"] for d in verification["diagnostics"]] == ["parse-error"]
    assert "at most 1E+9" in verification["diagnostics"][0]["message"]
    # The re-run skips the written task instead of crashing on it again: nothing is written,
    # and no "0/0" bar stands for the nothing left to do.
    written = os.stat(os.path.join(folder, "verification.json")).st_mtime_ns
    again, _ = generate(tmp_path, [huge, huge], "--workers", "0")
    assert again.exit_code == 0 and "0/0" not in again.output, again.output
    assert os.stat(os.path.join(folder, "verification.json")).st_mtime_ns == written


def test_a_state_named_like_a_section_is_written_as_json(tmp_path):
    rm = GOOD_RM.replace(STATES[-1], "FINAL_STATES")
    assert checks.extract_rm(rm)[0].states[-1] == "FINAL_STATES"
    instructions = GOOD_INSTRUCTIONS.replace(STATES[-1], "FINAL_STATES")
    answers = [rm, rm, GOOD_LF, OK, instructions]
    res, folder = generate(tmp_path, answers, "--workers", "0")
    assert res.exit_code == 0, res.output
    assert "larm.json" in os.listdir(folder) and "larm.rm" not in os.listdir(folder)
    art = read_artifact(str(tmp_path / "out"), "scripted", TASK.id)
    assert art.status == "invalid" and "FINAL_STATES" in art.larm.instructions
    verification = json.load(open(os.path.join(folder, "verification.json")))
    assert "invalid-name" in {d["code"] for d in verification["diagnostics"]}


def test_a_harness_bug_on_an_answer_is_an_artifact_not_a_lost_batch(tmp_path, monkeypatch):
    # A fault no answer can produce once the checks are fixed: a check that raises.
    def broken(answer):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr("harness.generation.loop.extract_python", broken)
    res, folder = generate(tmp_path, [GOOD_RM, OK, GOOD_LF], "--workers", "0")
    assert res.exit_code == 0, res.output
    verification = json.load(open(os.path.join(folder, "verification.json")))
    assert verification["status"] == "no-larm"
    [diag] = verification["diagnostics"]
    assert diag["code"] == "internal-error" and "RecursionError" in diag["message"]
    assert len([r for r in records(folder) if r["kind"] == "answer"]) == 3


@pytest.mark.parametrize("source", ["\x00def f(env):\n    return True\n",
                                    f"def f(env):\n    return '{SURROGATE}'\n",
                                    "x = " + "(" * 5000 + ")" * 5000 + "\n"])
def test_function_names_never_raises(source):
    assert checks.function_names(source) == []


def test_reward_bound_in_both_formats():
    with pytest.raises(LARMParseError, match="at most"):
        parse_larm(RM_TEXT.replace("-> 1.0\n", "-> -2e9\n", 1))
    assert parse_larm(RM_TEXT.replace("-> 1.0\n", "-> 1e9\n", 1)) is not None
