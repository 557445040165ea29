"""The FM backends with real models: the embedded model (SmolLM2-135M-Instruct from PyPI, run by
transformers under llguidance's constraints), the OpenAI client's dialects and its errors, and
the loop end to end on a MiniGrid and an XLand task. The OpenAI client against a real server is
in tests/test_vllm.py (vLLM's own server) and tests/test_llamacpp.py (llama.cpp's)."""

from __future__ import annotations

import json
import os
import re

import pytest

from harness.generation import prompts
from harness.generation.artifacts import read_artifact
from harness.generation.checks import extract_rm
from harness.generation.loop import GenerationConfig
from harness.generation.runner import generate
from harness.larm.verifier import verify
from llm_serving import Constraint, FMError, chat, complete, get_model, make_backend
from llm_serving.openai_compat import OpenAIBackend
from llm_serving.registry import resolve_model_file
from tasksets.registry import load_taskset
from ports import free_port

SMOLLM = "smollm2-135m"
#: Small budgets: the point is the real path, not the tiny model's (poor) machines.
SMALL = (6, 8, 4, 12)  # RM grammar bounds: a rambling model still closes its machine
QUICK = GenerationConfig(rounds=1, repairs=0, max_tokens_rm=400, max_tokens_critic=48,
                         max_tokens_labeling=256, max_tokens_instructions=160, samples=6,
                         rm_grammar_limits=SMALL)


@pytest.fixture(scope="module")
def embedded():
    backend = make_backend(get_model(SMOLLM))
    yield backend
    backend.close()


# two 400-token machines (1 min under CI's load); CI keeps the loop below, whose machine parses
# under the same grammar, and n=2 in the next test
@pytest.mark.slow
def test_embedded_model_under_the_rm_grammar_writes_a_parsable_machine(embedded):
    request = chat(("system", prompts.SYSTEM), ("user", "Write a reward machine: pick up the "
                                                "key, open the door, reach the goal."),
                   max_tokens=400, seed=1, n=2, constraint=Constraint("grammar",
                                                                      prompts.rm_grammar(*SMALL)))
    [c] = embedded.generate([request])
    assert len(c.texts) == 2 and c.constrained == "grammar"
    assert c.prompt_tokens > 20 and 0 < c.completion_tokens <= 2 * 400 and c.latency_s > 0
    for text in c.texts:
        larm, _, diags = extract_rm(text)
        assert larm is not None, (text, diags)  # the grammar ends within the token budget


def test_embedded_model_json_schema_and_plain_chat(embedded):
    schema = json.dumps({"type": "object", "properties": {"verdict": {"enum": ["ok", "fix"]}},
                         "required": ["verdict"]})
    plain, constrained = embedded.generate([
        chat(("user", "Say hello."), max_tokens=16, seed=0, n=2),
        chat(("user", "Is this fine? Answer in JSON."), max_tokens=32, seed=0,
             constraint=Constraint("json_schema", schema))])
    assert plain.text.strip() and plain.constrained is None and len(plain.texts) == 2
    assert plain.prompt_tokens > 3 and 0 < plain.completion_tokens <= 2 * 16
    assert plain.latency_s > 0
    assert json.loads(constrained.text)["verdict"] in ("ok", "fix")
    # A plain completion (base models have no chat template), here under a grammar too.
    [cont] = embedded.generate([complete("STATES: u0, u1\nINITIAL_STATE:", max_tokens=8,
                                         seed=0, constraint=Constraint("grammar",
                                                                       'root ::= " u" [0-9]'))])
    assert cont.text in (" u0", " u1", " u2", " u3", " u4", " u5", " u6", " u7", " u8", " u9")
    with pytest.raises(ValueError, match="either a chat"):
        complete("x", messages=({"role": "user", "content": "y"},))
    # A regular expression is enforced too, to the end of the answer.
    [code] = embedded.generate([chat(("user", "Give a room code."), max_tokens=12, seed=0,
                                     constraint=Constraint("regex", "[A-D][0-9]{3}"))])
    assert code.constrained == "regex" and re.fullmatch("[A-D][0-9]{3}", code.text), code.text


def test_an_answer_cut_at_the_token_limit_is_fed_back_as_truncated(embedded):
    from harness.generation.loop import generate_tasks

    task = load_taskset("minigrid-doorkey").tasks[0]
    cfg = GenerationConfig(rounds=1, repairs=1, max_tokens_rm=12, max_tokens_instructions=8)
    result = generate_tasks([task], embedded, cfg)[task.id]
    first = next(r for r in result.transcript if r["kind"] == "diagnostics")
    assert "answer-truncated" in [i["code"] for i in first["items"]]
    retry = [r for r in result.transcript if r["kind"] == "prompt" and r["phase"] == "rm"][1]
    assert "12-token limit" in retry["messages"][-1]["content"]
    assert result.status == "no-larm"


def test_embedded_backend_errors_name_the_problem(embedded, tmp_path):
    with pytest.raises(FMError, match="grammar constraint does not compile.*Expected '\\)'"):
        embedded.generate([chat(("user", "x"), max_tokens=4,
                                constraint=Constraint("grammar", "root ::= ("))])
    with pytest.raises(FMError, match="grammar constraint is not valid.*class range"):
        embedded.generate([chat(("user", "x"), max_tokens=4,
                                constraint=Constraint("grammar", "root ::= [z-a]"))])
    with pytest.raises(FMError, match="json_schema constraint is not valid.*strin"):
        embedded.generate([chat(("user", "x"), max_tokens=4,
                                constraint=Constraint("json_schema", '{"type": "strin"}'))])
    with pytest.raises(FMError, match="no GGUF file"):
        from llm_serving.embedded import EmbeddedBackend
        EmbeddedBackend(str(tmp_path / "missing.gguf"))
    with pytest.raises(FMError, match="no chat template named 'chatml'.*gemma"):
        EmbeddedBackend(resolve_model_file(get_model(SMOLLM).model), chat_template="chatml")


def test_openai_backend_reports_a_dead_server():
    port = free_port()  # nothing listens there
    backend = OpenAIBackend(f"http://127.0.0.1:{port}/v1", "m", max_retries=0, timeout_s=5)
    with pytest.raises(FMError, match=rf"127.0.0.1:{port}.*Connection"):
        backend.generate([chat(("user", "hi"), max_tokens=4)])


@pytest.mark.parametrize("taskset", [  # CI keeps XLand's; the same loop on DoorKey is slow
    pytest.param("minigrid-doorkey", marks=pytest.mark.slow), "xland-1"])
def test_embedded_model_generates_a_larm_end_to_end(taskset, tmp_path):
    ts = load_taskset(taskset)
    task = ts.tasks[0]
    [summary] = generate(ts, [SMOLLM], str(tmp_path), QUICK, workers=0, tasks=[task],
                         progress=False)
    assert summary.written == [task.id] and summary.fm_seconds > 0
    art = read_artifact(str(tmp_path), SMOLLM, task.id)
    records = [json.loads(line) for line in open(os.path.join(art.path, "transcript.jsonl"))]
    phases = {r["phase"] for r in records if r["kind"] == "answer"}
    # Under the grammar the machine parses, so every phase ran; the instructions grammar lists
    # exactly the machine's states, so every state has one. The critic reads only machines that
    # passed the automatic critic.
    assert art.larm is not None and {"rm", "instructions"} <= phases
    clean = any(r["kind"] == "diagnostics" and r["phase"] == "rm" and
                not any(i["severity"] == "error" for i in r["items"]) for r in records)
    assert ("rm-critic" in phases) == clean
    verification = json.load(open(os.path.join(art.path, "verification.json")))
    # A state without an instruction (the answer ran out of tokens) is an error, never filled in.
    missing = {d["data"]["state"] for d in verification["diagnostics"]
               if d["code"] == "missing-instruction"}
    assert set(art.larm.instructions) | missing == set(art.larm.referenced_states)
    assert not set(art.larm.instructions) & missing
    if art.larm.events:
        assert "labeling" in phases
    assert verification["status"] == art.status in ("verified", "invalid")
    # The recorded verdict agrees with the verifier run on the written files.
    names = [] if art.labeling_source is None else [
        line.split("(")[0][4:] for line in art.labeling_source.splitlines()
        if line.startswith("def ")]
    errors = [d for d in verify(art.larm, names) if d.severity == "error"]
    assert (art.status == "verified") <= (errors == [])
    m = art.manifest
    assert m["fm"]["family"] == "smollm" and m["prompt_tokens"] > 0 and m["seed"] == 0


def test_openai_backend_speaks_each_servers_constraint_dialect():
    grammar, schema = Constraint("grammar", "root ::= \"a\""), Constraint("json_schema", "{}")
    vllm = OpenAIBackend("http://127.0.0.1:9/v1", "m", flavour="vllm")
    assert vllm._body(chat(("user", "x"), constraint=grammar)) == {
        "extra_body": {"structured_outputs": {"grammar": 'root ::= "a"'}}}
    assert vllm._body(chat(("user", "x"), constraint=Constraint("regex", "a+"))) == {
        "extra_body": {"structured_outputs": {"regex": "a+"}}}
    llama = OpenAIBackend("http://127.0.0.1:9/v1", "m", flavour="llama.cpp")
    assert llama._body(chat(("user", "x"), constraint=schema)) == {
        "response_format": {"type": "json_object", "schema": {}}}
    plain = OpenAIBackend("http://127.0.0.1:9/v1", "m")
    assert plain._body(chat(("user", "x"), constraint=grammar)) == {}
    with pytest.raises(FMError, match="unknown server flavour"):
        OpenAIBackend("http://127.0.0.1:9/v1", "m", flavour="tgi")
