"""Task-set files built to break or abuse the harness, through the real `harness tasksets show`
and `harness train`: a pickle that would run code, paths that leave the task set's folder,
wrong types, bytes that are not text, a folder, deep nesting and an alias bomb. Each is one
message naming the file (and key), exit 2, no traceback, no marker file, bounded time."""

from __future__ import annotations

import bz2
import os
import pickle
import shutil

import pytest
import yaml
from typer.testing import CliRunner

from harness.cli import app
from tasksets import registry

REFERENCE = os.path.join(registry.HERE, "reference", "minigrid")


def invoke(*args):
    registry._load.cache_clear()
    res = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    return res


def doorkey_set(folder, **task):
    """A valid one-task MiniGrid set in ``folder`` (its files copied beside it)."""
    for name in ("doorkey.rm", "doorkey_labels.py"):
        shutil.copy(os.path.join(REFERENCE, name), folder / name)
    entry = {"id": "t1", "env": "MiniGrid-DoorKey-5x5-v0", "mission": "open the door",
             "larm": "doorkey.rm", "labels": "doorkey_labels.py", **task}
    path = folder / "set.yaml"
    path.write_text(yaml.safe_dump({"name": "hostile", "family": "minigrid",
                                    "tasks": [{k: v for k, v in entry.items()
                                               if v is not None}]}))
    return path


def refused(path, *needles, command=("tasksets", "show")):
    res = invoke(*command, path)
    assert res.exit_code == 2, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and str(path) in lines[0], res.output
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_a_valid_set_is_shown(tmp_path):
    res = invoke("tasksets", "show", doorkey_set(tmp_path), "--task", "t1")
    assert res.exit_code == 0 and "open the door" in res.output, res.output


def test_a_benchmark_pickle_that_would_run_code_never_runs(tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    with bz2.open(tmp_path / "evil.bz2", "wb") as f:
        pickle.dump({"goals": Exploit(), "rules": 0, "init_tiles": 0, "num_rules": 0}, f)
    path = tmp_path / "evil.yaml"
    path.write_text(yaml.safe_dump({"family": "xland", "benchmark": "evil.bz2",
                                    "tasks": [{"id": "x", "ruleset": 0}]}))
    refused(path, "only build numpy arrays")
    refused(path, "only build numpy arrays", command=("train", "--algo", "ppo", "--taskset"))
    assert not marker.exists()


@pytest.mark.parametrize("key", ["labels", "larm"])
def test_paths_that_leave_the_task_set_are_refused(tmp_path, key):
    secret = tmp_path / "outside" / "secret.txt"
    secret.parent.mkdir()
    secret.write_text("the secret\n")
    inside = tmp_path / "set"
    inside.mkdir()
    link = inside / "innocent.py"
    os.symlink(secret, link)
    for target in ("../outside/secret.txt", str(secret), "/etc/passwd", "innocent.py"):
        path = doorkey_set(inside, **{key: target})
        line = refused(path, f"{key} {target!r} is outside the task set's folder")
        res = invoke("tasksets", "show", path, "--task", "t1")
        assert "the secret" not in res.output and "root:" not in res.output
        assert line


@pytest.mark.parametrize("change, message", [
    ({"spec": ["a", "b"]}, "'spec' must be a mapping, not list"),
    ({"env_kwargs": 5}, "'env_kwargs' must be a mapping, not int"),
    ({"larm": 123}, "'larm' must be a file name, not int"),
    ({"mission": {"a": 1}}, "'mission' must be text, not dict"),
])
def test_wrong_types_name_the_key(tmp_path, change, message):
    refused(doorkey_set(tmp_path, **change), message, "task t1")


def test_every_wrong_type_of_a_task_is_in_its_one_message(tmp_path):
    refused(doorkey_set(tmp_path, spec=["a"], env_kwargs=5, labels=7),
            "'spec' must be a mapping", "'env_kwargs' must be a mapping", "'labels' must be")


@pytest.mark.parametrize("bounds", [[5], "0-10", [3, "x"], [-1, 4], [0, 10**9], True])
def test_a_malformed_ruleset_range(tmp_path, bounds):
    path = tmp_path / "range.yaml"
    path.write_text(yaml.safe_dump({"family": "xland", "benchmark": "xland/none.npz",
                                    "tasks": [], "ruleset_range": bounds}))
    refused(path, "'ruleset_range' must be")


def test_bytes_a_folder_and_deep_nesting(tmp_path):
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"name: x\ntasks: []\n# \xff\xfe\n")
    refused(binary, "not UTF-8")
    folder = tmp_path / "x.yaml"
    folder.mkdir()
    refused(folder, "is a folder")
    deep = tmp_path / "deep.yaml"
    deep.write_text("tasks: " + "[" * 5000 + "]" * 5000 + "\n")
    refused(deep, "nested too deeply")


def test_an_alias_bomb_is_refused_in_bounded_time_and_memory(tmp_path):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 11):  # each level 11 times the last: 11**11 strings once walked
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ",".join(f"*{prev}" for _ in range(11)) + "]")
    # where a walk would meet it: taskset_version and the messages repr a task's env_kwargs
    lines.append("family: minigrid\ntasks: [{id: t1, env: x, mission: m, env_kwargs: {k: *k}}]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    assert len(bomb.read_bytes()) < 1000
    refused(bomb, "aliases")


def test_a_huge_file_is_refused_by_its_size(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("tasks: []\n" + "# padding\n" * (registry.MAX_YAML_BYTES // 10 + 1))
    refused(big, "a task-set file has at most")
