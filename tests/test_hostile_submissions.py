"""Submissions built to break the evaluator, through the real `harness submit` in a child
process (Ray's own error printing happens there): non-finite weights, weights that fit no
module, and specs that ask for huge modules. One message, exit 2, no traceback and no Ray
"Unhandled error" frames; nothing is recorded."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from safetensors.torch import load_file, save_file
from test_leaderboards import tiny  # noqa: F401 - the module-scoped policy fixture

from harness.rl.policy import SAFETENSORS, SPEC_FILE, PolicyError, read_spec

HARNESS = [sys.executable, "-c", "from harness.cli import app; app()"]


def submit(folder, tiny, tmp_path):  # noqa: F811
    db = tmp_path / "m.db"
    res = subprocess.run(HARNESS + ["submit", str(folder), "--taskset", tiny["taskset"],
                                    "--name", "hostile", "--episodes", "1", "--seeds", "0,1",
                                    "--tracking-uri", f"sqlite:///{db}"],
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, "COLUMNS": "250"})
    text = res.stdout + res.stderr
    assert "Traceback" not in text and "Unhandled error" not in text, text[-3000:]
    return res


def copy_with(tiny, tmp_path, change):  # noqa: F811
    folder = tmp_path / "policy"
    shutil.copytree(tiny["policy"], folder)
    state = load_file(folder / SAFETENSORS)
    change(state)
    save_file(state, folder / SAFETENSORS)
    return folder


def test_non_finite_weights_are_refused_before_any_ray_task(tiny, tmp_path):  # noqa: F811
    def poison(state):
        name = next(k for k, v in state.items() if v.is_floating_point())
        state[name][..., 0] = float("nan")

    res = submit(copy_with(tiny, tmp_path, poison), tiny, tmp_path)
    assert res.returncode == 2 and "non-finite weights" in res.stderr, res.stderr
    assert len([line for line in res.stderr.splitlines() if line.strip()]) == 1


def test_weights_that_fit_no_module_end_as_one_message(tiny, tmp_path):  # noqa: F811
    # Fails inside the evaluation's Ray tasks (each builds the module): the others are
    # cancelled and drained, so Ray prints nothing after the message.
    def reshape(state):
        name = next(k for k, v in state.items() if v.ndim == 2)
        state[name] = state[name][:, :-1].contiguous()

    res = submit(copy_with(tiny, tmp_path, reshape), tiny, tmp_path)
    assert res.returncode == 2 and "do not fit" in res.stderr, res.stderr


@pytest.mark.parametrize("algo, overrides, message", [
    ("rainbow", {"atoms": 10**9}, "atoms = 1000000000 is out of bounds"),
    ("rainbow", {"atoms": 200_000}, "atoms = 200000 is out of bounds"),
    ("ppo", {"atoms": 51}, "no hyperparameter 'atoms'"),
    ("ppo", {"num_envs": "many"}, "num_envs must be a finite whole number"),
])
def test_a_spec_asking_for_a_huge_or_unknown_module_is_refused_when_read(
        tiny, tmp_path, algo, overrides, message):  # noqa: F811
    folder = tmp_path / "policy"
    shutil.copytree(tiny["policy"], folder)
    spec = {**json.loads((folder / SPEC_FILE).read_text()), "algo": algo, "preset": None,
            "overrides": overrides}
    (folder / SPEC_FILE).write_text(json.dumps(spec))
    with pytest.raises(PolicyError, match=message):
        read_spec(str(folder))  # before any module is built (200k atoms took 3.9 GB)


def test_a_submission_keeps_third_party_notes_off_the_console(tiny, tmp_path):  # noqa: F811
    """MLflow's new-store and new-experiment notes and the embedder's loading bar go to
    runs/third-party.log of the folder the command ran in."""
    res = subprocess.run(HARNESS + ["submit", tiny["policy"], "--taskset", tiny["taskset"],
                                    "--name", "quiet", "--episodes", "1", "--seeds", "0",
                                    "--tracking-uri", f"sqlite:///{tmp_path}/m.db"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    text = res.stdout + res.stderr
    assert res.returncode == 0, text[-3000:]
    for note in ("INFO mlflow", "Creating initial MLflow database", "does not exist. Creating",
                 "Loading weights"):
        assert note not in text, text[-3000:]
    log = (tmp_path / "runs" / "third-party.log").read_text()
    assert "Creating initial MLflow database tables" in log, log
