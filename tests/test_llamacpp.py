"""The [llamacpp] extra for real: the same GGUF model run by llama-cpp-python, in-process and
behind llama.cpp's own OpenAI-compatible server (``python -m llama_cpp.server``), which the
test starts on 127.0.0.1 and stops.

The extra is built from source (eight minutes here), so CI leaves it out; run these where it
is installed: ``CMAKE_ARGS="$(scripts/llama_cmake_args.sh)" pip install -e '.[llamacpp]'``,
then ``pytest -m llamacpp``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from harness.generation import prompts
from harness.generation.checks import extract_rm
from llm_serving import Constraint, FMError, chat, complete, get_model
from llm_serving.openai_compat import OpenAIBackend
from llm_serving.registry import ModelSpec, make_backend, resolve_model_file
from ports import free_port

pytestmark = pytest.mark.llamacpp
SMALL = (6, 8, 4, 12)


def _model_file() -> str:
    pytest.importorskip("llama_cpp")  # here, not at import: -m "not llamacpp" collects no skip
    return resolve_model_file(get_model("smollm2-135m").model)


def test_llamacpp_backend_writes_a_machine_under_the_grammar(tmp_path):
    path = _model_file()
    spec = ModelSpec(name="smollm2-llamacpp", backend="llama.cpp", family="smollm",
                     params_b=0.135, model=path, n_ctx=4096)
    backend = make_backend(spec)
    [c] = backend.generate([chat(("user", "A reward machine for: pick up the ball."),
                                 max_tokens=400, seed=1, constraint=Constraint(
                                     "grammar", prompts.rm_grammar(*SMALL)))])
    assert c.constrained == "grammar" and extract_rm(c.text)[0] is not None, c.text
    with pytest.raises(FMError, match="not a valid GBNF grammar"):
        backend.generate([chat(("user", "x"), max_tokens=4,
                               constraint=Constraint("grammar", "root ::= ("))])
    backend.close()
    from llm_serving.llamacpp import LlamaCppBackend
    with pytest.raises(FMError, match="no GGUF file"):
        LlamaCppBackend(str(tmp_path / "missing.gguf"))


@pytest.fixture(scope="module")
def server():
    """``python -m llama_cpp.server`` with SmolLM2 on 127.0.0.1, stopped after the module."""
    path, port = _model_file(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "llama_cpp.server", "--model", path, "--host", "127.0.0.1",
         "--port", str(port), "--n_ctx", "4096", "--use_mmap", "False", "--verbose", "False",
         "--model_alias", "smollm2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                break
        except OSError:
            if proc.poll() is not None:
                pytest.fail(f"llama_cpp.server exited: {proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.3)
    else:
        proc.kill()
        pytest.fail("llama_cpp.server did not listen within 60 s")
    yield f"http://127.0.0.1:{port}/v1"
    proc.terminate()
    proc.wait(timeout=30)


def test_openai_backend_against_llama_cpps_server(server):
    backend = OpenAIBackend(server, "smollm2", flavour="llama.cpp", concurrency=2)
    grammar = chat(("user", "A reward machine for: pick up the ball."), max_tokens=400, seed=3,
                   constraint=Constraint("grammar", prompts.rm_grammar(*SMALL)))
    plain = chat(("user", "Name one colour."), max_tokens=12, seed=0, n=2)
    rm, colours, cont = backend.generate([grammar, plain, complete("Roses are red, violets "
                                                                   "are", max_tokens=6)])
    assert cont.text.strip() and cont.completion_tokens > 0
    assert rm.constrained == "grammar" and extract_rm(rm.text)[0] is not None, rm.text
    assert len(colours.texts) == 2 and all(t.strip() for t in colours.texts)
    assert rm.prompt_tokens > 0 and rm.completion_tokens > 0 and rm.latency_s > 0
    backend.close()
