"""The generation loop on answers a real model gives only by chance (replayed), the automatic
critic's checks, artifacts, resume, the reference FM and the --human mode."""

from __future__ import annotations

import json
import os

import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.generation import prompts
from harness.generation.artifacts import (
    ArtifactError,
    is_done,
    read_artifact,
    task_dir,
    write_result,
)
from harness.generation.checks import (
    MAX_ANSWER_CHARS,
    extract_instructions,
    extract_python,
    extract_rm,
)
from harness.generation.loop import GenerationConfig, generate_tasks, verdict
from harness.generation.runner import generate, reference_result
from harness.larm.text import write_larm
from harness.larm.verifier import verify
from llm_serving import FMError, ReplayBackend, get_model
from tasksets.registry import load_taskset

#: Diagnostic codes this file (and test_llm_serving's truncation test) triggers for real.
CODES_EXERCISED = {"answer-empty", "answer-too-long", "answer-no-block", "answer-truncated",
                   "labeling-trace-error"}
DOORKEY = load_taskset("minigrid-doorkey")
TASK = DOORKEY.tasks[0]
REF = TASK.reference()
RM_TEXT = write_larm(REF.larm.with_instructions({}))
GOOD_RM = f"Here is the machine.\n```plaintext\n{RM_TEXT}```\nIt rewards progress."
GOOD_LF = f"```python\n{REF.labeling_source}```"
STATES = list(REF.larm.referenced_states)
GOOD_INSTRUCTIONS = "\n".join(f"{s}: instruction for {s}" for s in STATES)


def codes(transcript, phase):
    return [[i["code"] for i in r["items"]] for r in transcript
            if r["kind"] == "diagnostics" and r["phase"] == phase]


# ---- the automatic critic's extraction ------------------------------------------------------

def test_extract_rm_takes_the_block_out_of_prose_and_verifies_it():
    larm, text, diags = extract_rm(GOOD_RM)
    assert larm is not None and text.strip() == RM_TEXT.strip()
    assert diags == [d for d in verify(larm) if d.code != "missing-instruction"]
    # No fence: the machine is read from its first header line on.
    larm2, _, _ = extract_rm("Sure!\n" + RM_TEXT)
    assert larm2 == larm


@pytest.mark.parametrize("answer, code", [
    ("", "answer-empty"),
    ("   \n", "answer-empty"),
    ("x" * (MAX_ANSWER_CHARS + 1), "answer-too-long"),
    ("I think the agent should pick up the key.", "answer-no-block"),
    ("```plaintext\nREWARD_MACHINE:\nSTATES: u0, u1\nINITIAL_STATE: u0\nTRANSITION_FUNCTION:\n"
     "(u0, has_key -> u1\n```", "parse-error"),
    # missing sections: the parser names the first one missing
    ("```plaintext\nREWARD_MACHINE:\nSTATES: u0, u1\nINITIAL_STATE: u0\n```", "parse-error"),
    # wrong states: a transition into a state that is not declared
    ("```plaintext\nSTATES: u0\nINITIAL_STATE: u0\nTRANSITION_FUNCTION:\n(u0, e) -> u9\n"
     "(u9, else) -> u9\nREWARD_FUNCTION:\n(u0, e, u9) -> 1\n```", "undeclared-state"),
])
def test_malformed_rm_answers_are_diagnostics(answer, code):
    _, _, diags = extract_rm(answer)
    assert code in [d.code for d in diags]


def test_extract_python_joins_blocks_and_rejects_prose():
    source, diags = extract_python("a\n```python\ndef a(env):\n    return True\n```\nand\n"
                                   "```python\ndef b(env):\n    return False\n```")
    assert diags == [] and "def a" in source and "def b" in source
    assert extract_python("def a(env):\n    return True\n")[0] is not None
    assert [d.code for d in extract_python("no code here, sorry")[1]] == ["answer-no-block"]


def test_xland_functions_that_run_eagerly_but_cannot_be_traced_are_reported():
    from harness.generation.checks import check_labeling

    task = load_taskset("xland-1").tasks[0]
    ref = task.reference()
    event = ref.larm.events[0]
    python_if = ref.labeling_source + f"\n\ndef {event}(state):\n    if state.step_num > 3:\n" \
        "        return jnp.array(True)\n    return jnp.array(False)\n"
    clean = check_labeling(task, ref.larm, ref.labeling_source, task.samples(4))
    assert [d for d in clean if d.severity == "error"] == []
    diags = check_labeling(task, ref.larm, python_if.replace(
        f"def {event}(state):", f"def old_{event}(state):", 1), task.samples(4))
    trace = [d for d in diags if d.code == "labeling-trace-error"]
    assert trace and event in trace[0].message


def test_extract_instructions_tolerates_bullets_and_names_the_missing():
    found, diags = extract_instructions("- **u0**: Pick up the key\n* u1 - open the door\n"
                                        "u7: not a state\n", ["u0", "u1", "u2"])
    assert found == {"u0": "Pick up the key", "u1": "open the door"}
    assert [(d.code, d.severity, d.data["state"]) for d in diags] == [
        ("missing-instruction", "error", "u2")]


def test_verdict_reads_the_last_verdict():
    assert verdict("fine.\nNO CHANGES NEEDED")
    assert not verdict("CHANGES REQUIRED\n- add a penalty")
    assert not verdict("NO CHANGES NEEDED? No: CHANGES REQUIRED - fix u1")
    assert not verdict("I have no opinion.")


def test_the_default_rm_grammar_admits_every_reference_machine():
    states, transitions, rewards, name = GenerationConfig().rm_grammar_limits
    grammar = prompts.rm_grammar(states, transitions, rewards, name)
    assert f"transition{{1,{transitions}}}" in grammar and f"{{0,{name - 1}}}" in grammar
    for ts in ("minigrid-doorkey", "minigrid-hard", "metaworld-5", "xland-10",
               "xland-zeroshot", "craftax-chains"):
        for t in load_taskset(ts).tasks:
            larm = t.reference().larm
            assert len(larm.states) <= states and len(larm.transitions) <= transitions
            assert len(larm.rewards) <= rewards
            assert max(map(len, (*larm.states, *larm.events))) <= name
    # The instruction grammar lists every state once, in order.
    g = prompts.instruction_grammar(["u0", "u1"])
    assert '"u0: " text "\\n" "u1: " text "\\n"' in g


# ---- the loop on malformed output -----------------------------------------------------------

def test_malformed_outputs_become_diagnostics_and_retries_never_a_crash():
    broken = "```python\ndef has_key(env:\n    return True\n```"
    raising = "```python\n" + REF.labeling_source + "\ndef " + REF.larm.events[0] + \
        "(env):\n    return env.no_such_attribute\n```"
    answers = [
        "",                                   # rm r1: empty
        "y" * (1 << 20),                      # rm r1: a 1 MB answer
        "Let me think about the mission.",    # rm r1: prose only -> repairs used up
        GOOD_RM.replace("u1", "u9", 1),       # rm r2: wrong states
        GOOD_RM,                              # rm r2: fixed
        "CHANGES REQUIRED\n- penalise dropping the key",  # critic r2
        GOOD_RM,                              # rm r3
        "Good. NO CHANGES NEEDED",            # critic r3
        broken,                               # labeling r1: broken Python
        raising,                              # labeling r1: defined twice / raises
        GOOD_LF,                              # labeling r1: good
        "NO CHANGES NEEDED",                  # labeling critic
        f"{STATES[0]}: only the first",       # instructions: missing states
        GOOD_INSTRUCTIONS,
    ]
    backend = ReplayBackend(answers)
    result = generate_tasks([TASK], backend, GenerationConfig(rounds=3, repairs=2))[TASK.id]
    assert backend.answers == []  # every answer was asked for: retries happened
    rm_codes = codes(result.transcript, "rm")
    assert "answer-empty" in rm_codes[0] and "answer-too-long" in rm_codes[1]
    assert "answer-no-block" in rm_codes[2] and "undeclared-state" in rm_codes[3]
    lf_codes = codes(result.transcript, "labeling")
    assert "labeling-syntax-error" in lf_codes[0]
    assert {"labeling-duplicate-function"} & set(lf_codes[1])
    assert result.status == "verified" and result.approved == {"rm": True, "labeling": True}
    # Instructions found in an earlier attempt are kept; the retry filled in the rest.
    assert result.larm.instructions == {**{s: f"instruction for {s}" for s in STATES},
                                        STATES[0]: "only the first"}
    # Automatic feedback reached the generator before any critic: the 2nd rm prompt says so.
    rm_prompts = [r for r in result.transcript if r["kind"] == "prompt" and r["phase"] == "rm"]
    assert "automatic check" in rm_prompts[1]["messages"][-1]["content"]
    # The critic's feedback went back too, and the 1 MB answer is kept whole in the transcript.
    assert any("penalise dropping the key" in m["content"] for r in rm_prompts
               for m in r["messages"])
    assert any(len(r.get("text", "")) == 1 << 20 for r in result.transcript)


def test_a_model_that_never_writes_a_machine_ends_as_no_larm():
    backend = ReplayBackend(["nothing useful"] * 6)
    result = generate_tasks([TASK], backend, GenerationConfig(rounds=2, repairs=2))[TASK.id]
    assert result.status == "no-larm" and result.larm is None
    assert len([r for r in result.transcript if r["kind"] == "answer"]) == 6


def test_replay_reports_running_out_of_answers():
    with pytest.raises(FMError, match="no answer left"):
        generate_tasks([TASK], ReplayBackend([]), GenerationConfig())


# ---- artifacts, resume, the reference FM ----------------------------------------------------

def test_artifacts_round_trip_and_resume(tmp_path):
    out = str(tmp_path)
    result = reference_result(TASK)
    folder = write_result(out, "reference", result, {"taskset": DOORKEY.name})
    art = read_artifact(out, "reference", TASK.id)
    assert art.larm == REF.larm and art.labeling_source == REF.labeling_source
    assert art.manifest["prompts_version"] == prompts.PROMPTS_VERSION
    assert set(os.listdir(folder)) == {"larm.rm", "labeling.py", "instructions.json",
                                       "transcript.jsonl", "verification.json", "manifest.json"}
    # An interrupted write leaves a folder without a manifest: not done, replaced next time.
    half = task_dir(out, "reference", DOORKEY.tasks[1].id)
    os.makedirs(half)
    assert not is_done(out, "reference", DOORKEY.tasks[1].id)
    [summary] = generate(DOORKEY, ["reference"], out, progress=False)
    assert summary.skipped == [TASK.id] and TASK.id not in summary.written
    assert set(summary.written) == {t.id for t in DOORKEY.tasks} - {TASK.id}
    assert read_artifact(out, "reference", DOORKEY.tasks[1].id).status == "verified"
    [again] = generate(DOORKEY, ["reference"], out, progress=False)
    assert again.written == [] and len(again.skipped) == len(DOORKEY.tasks)


def test_artifacts_are_read_as_untrusted(tmp_path):
    out = str(tmp_path)
    write_result(out, "reference", reference_result(TASK), {})
    path = task_dir(out, "reference", TASK.id)
    with open(os.path.join(path, "larm.rm"), "w") as f:
        f.write("STATES: u0\nINITIAL_STATE u0\n")
    with pytest.raises(ArtifactError, match="larm.rm"):
        read_artifact(out, "reference", TASK.id)
    with open(os.path.join(path, "manifest.json"), "w") as f:
        json.dump({"task_id": "someone-else"}, f)
    with pytest.raises(ArtifactError, match="not task"):
        read_artifact(out, "reference", TASK.id)
    with pytest.raises(ArtifactError, match="cannot name a folder"):
        task_dir(out, "../escape", TASK.id)


def test_a_full_disk_is_a_clear_error_that_leaves_nothing_a_rerun_would_trust(tmp_path):
    """A real write fault: `harness generate` in a child whose files may not grow past 768 bytes
    (RLIMIT_FSIZE; the kernel refuses the write with EFBIG, as a full disk refuses it with
    ENOSPC). Its machine fits, its manifest (written last) does not: the task's folder must
    not appear, no temporary folder may stay, and the earlier finished artifact must stay
    as it was."""
    import resource
    import signal
    import subprocess
    import sys

    out = str(tmp_path)
    write_result(out, "reference", reference_result(TASK), {})  # an earlier, finished one
    before = read_artifact(out, "reference", TASK.id)

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write(), not a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (768, 768))

    script = ("import sys; from harness.cli import app; sys.argv = ['harness', 'generate', "
              f"'--taskset', 'minigrid-doorkey', '--fm', 'reference', '--out', {out!r}]; app()")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, preexec_fn=limit)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "cannot write task" in proc.stderr and "EFBIG" in proc.stderr, proc.stderr[-2000:]
    assert "a re-run generates the task again" in proc.stderr
    fm_dir = os.path.dirname(task_dir(out, "reference", TASK.id))
    assert not [n for n in os.listdir(fm_dir) if ".tmp-" in n]  # nothing half-written
    assert sorted(os.listdir(fm_dir)) == [TASK.id]  # no folder for the task that failed
    assert read_artifact(out, "reference", TASK.id) == before  # the finished one, untouched
    # and a re-run without the limit writes every task
    [summary] = generate(DOORKEY, ["reference"], out, progress=False)
    assert set(summary.written) == {t.id for t in DOORKEY.tasks} - {TASK.id}


def test_reference_fm_via_the_cli_writes_every_task_of_xland_and_minigrid(tmp_path):
    runner = CliRunner()
    for name in ("xland-3", "minigrid-doorkey"):
        res = runner.invoke(app, ["generate", "--taskset", name, "--fm", "reference",
                                  "--out", str(tmp_path)])
        assert res.exit_code == 0, res.output
        for t in load_taskset(name).tasks:
            art = read_artifact(str(tmp_path), "reference", t.id)
            assert art.status == "verified" and art.larm == t.reference().larm


def test_generate_takes_its_options_from_a_config_file(tmp_path):
    config = tmp_path / "gen.yaml"
    config.write_text(f"taskset: xland-3\nfm: reference\nout_dir: {tmp_path / 'ignored'}\n"
                      "limit: 2\n")
    res = CliRunner().invoke(app, ["generate", "--config", str(config), "--out",
                                   str(tmp_path / "out")])  # the command line wins
    assert res.exit_code == 0, res.output
    written = sorted(os.listdir(tmp_path / "out" / "reference"))
    assert written == sorted(t.id for t in load_taskset("xland-3").tasks[:2])
    assert not (tmp_path / "ignored").exists()
    config.write_text("taskset: xland-3\nfms: reference\n")
    res = CliRunner().invoke(app, ["generate", "--config", str(config)])
    assert res.exit_code == 2 and "fms: not an option of harness generate" in res.output


def test_fms_list_and_registry_errors(tmp_path):
    res = CliRunner().invoke(app, ["fms", "list"])
    assert res.exit_code == 0 and "smollm2-135m" in res.output and "vllm" in res.output
    bad = tmp_path / "models.yaml"
    bad.write_text("mine:\n  backend: openai\n  family: qwen\n  params_b: 7\n  model: q\n")
    with pytest.raises(FMError, match=r"models.yaml: model mine: an openai backend needs "
                                      "base_url"):
        get_model("mine", [str(bad)])
    bad.write_text("mine:\n  backend: llama.cpp\n  family: x\n  params_b: 1\n  colour: red\n")
    res = CliRunner().invoke(app, ["fms", "list", "--models", str(bad)])
    assert res.exit_code == 2 and "unknown keys ['colour']" in res.output


# ---- --human: a person takes the critic's place ---------------------------------------------

def test_human_mode_at_the_terminal(tmp_path):
    answers = [GOOD_RM, GOOD_RM.replace("-0.2", "-0.3"), GOOD_LF, GOOD_INSTRUCTIONS]
    (tmp_path / "answers.json").write_text(json.dumps(answers))
    (tmp_path / "models.yaml").write_text("scripted:\n  backend: replay\n  family: test\n"
                                          "  params_b: 0\n  model: answers.json\n")
    typed = "penalise losing the key more\n\n\n"  # feedback, then approve rm, approve labeling
    res = CliRunner().invoke(app, ["generate", "--taskset", "minigrid-doorkey", "--task",
                                   TASK.id, "--fm", "scripted", "--human", "--out",
                                   str(tmp_path / "out"), "--models",
                                   str(tmp_path / "models.yaml")], input=typed)
    assert res.exit_code == 0, res.output
    assert "candidate:" in res.output and "feedback for the generator" in res.output
    folder = task_dir(str(tmp_path / "out"), "scripted", TASK.id)
    records = [json.loads(line) for line in open(os.path.join(folder, "transcript.jsonl"))]
    humans = [r for r in records if r["kind"] == "human"]
    assert [h["text"] for h in humans] == ["penalise losing the key more", "NO CHANGES NEEDED",
                                           "NO CHANGES NEEDED"]
    # The generator saw the whole history and the person's comment.
    second = [r for r in records if r["kind"] == "prompt" and r["phase"] == "rm"][1]
    assert "penalise losing the key more" in second["messages"][-1]["content"]
    manifest = json.load(open(os.path.join(folder, "manifest.json")))
    assert manifest["mode"] == "human" and manifest["status"] == "verified"
    assert "-0.3" in open(os.path.join(folder, "larm.rm")).read()
