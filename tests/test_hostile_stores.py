"""Leaderboard commands on stores that are not what they claim: one message, exit 2, within
seconds, and nothing created or changed (read-only commands never create or migrate a store;
no command writes MLflow's tables into another application's sqlite file)."""

from __future__ import annotations

import hashlib
import os
import socket
import sqlite3
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from harness.cli import app
from leaderboards.store import BoardError, Store

HARNESS = [sys.executable, "-c", "from harness.cli import app; app()"]
READ_ONLY = [["leaderboard", "show", "policy/xland-10"], ["leaderboard", "list"],
             ["leaderboard", "chart", "--png", "chart.png"]]


def harness(args, cwd, timeout=60):
    res = subprocess.run(HARNESS + args, capture_output=True, text=True, timeout=timeout,
                         cwd=cwd, env={**os.environ, "COLUMNS": "250"})
    text = res.stdout + res.stderr
    assert "Traceback" not in text, text[-3000:]
    return res


def tree(root):
    """Every file under root with its digest: what a command must leave as it was."""
    out = {}
    for folder, _, files in os.walk(root):
        for name in files:
            path = os.path.join(folder, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, root)] = hashlib.sha256(f.read()).hexdigest()
    return out


@pytest.fixture(scope="module")
def mlflow_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("real") / "mlflow.db"
    Store(f"sqlite:///{path}")  # creates MLflow's tables, as the first recording run does
    return path


def _stores(tmp_path, mlflow_db):
    truncated = tmp_path / "truncated.db"
    data = mlflow_db.read_bytes()
    truncated.write_bytes(data[:len(data) // 3])
    (tmp_path / "random.db").write_bytes(os.urandom(50_000))
    (tmp_path / "text.db").write_text("this is a shopping list\n")
    (tmp_path / "folder.db").mkdir()
    other = tmp_path / "notes.db"
    with sqlite3.connect(other) as db:
        db.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, body TEXT)")
        db.execute("INSERT INTO notes (body) VALUES ('keep me')")
    return {"truncated": (truncated, "damaged sqlite|cannot open"),
            "random": (tmp_path / "random.db", "not an sqlite database"),
            "text": (tmp_path / "text.db", "not an sqlite database"),
            "folder": (tmp_path / "folder.db", "is a folder"),
            "other": (other, "not an MLflow store"),
            "missing": (tmp_path / "no" / "such" / "mlflow.db", "no store there")}


@pytest.mark.parametrize("kind", ["truncated", "random", "text", "folder", "other", "missing"])
def test_read_only_commands_refuse_a_bad_store_and_change_nothing(tmp_path, mlflow_db, kind,
                                                                  monkeypatch):
    path, message = _stores(tmp_path, mlflow_db)[kind]
    before = tree(tmp_path)
    monkeypatch.chdir(tmp_path)
    for command in READ_ONLY:
        res = CliRunner().invoke(app, command + ["--tracking-uri", f"sqlite:///{path}"],
                                 env={"COLUMNS": "250"})
        assert isinstance(res.exception, SystemExit) and res.exit_code == 2, \
            (command, res.output, res.exception)
        lines = [line for line in res.output.splitlines() if line.strip()]
        assert len(lines) == 1 and str(path) in lines[0], res.output
        assert any(m in lines[0] for m in message.split("|")), lines[0]
    assert tree(tmp_path) == before  # no db, folder, table, migration or chart made
    assert not (tmp_path / "no").exists()


def test_writing_never_adds_mlflow_tables_to_another_applications_database(tmp_path,
                                                                           mlflow_db):
    path, _ = _stores(tmp_path, mlflow_db)["other"]
    before = path.read_bytes()
    with pytest.raises(BoardError, match="not an MLflow store"):
        Store(f"sqlite:///{path}")
    assert path.read_bytes() == before


def test_a_server_that_does_not_answer_fails_within_seconds(tmp_path):
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for command in READ_ONLY[:2]:
        res = harness(command + ["--tracking-uri", f"http://127.0.0.1:{port}"], cwd=tmp_path,
                      timeout=60)  # MLflow's own retries took 254 s
        assert res.returncode == 2 and "no tracking server answers" in res.stderr, res.stderr


def test_a_good_store_still_opens_read_only(mlflow_db):
    assert Store(f"sqlite:///{mlflow_db}", read_only=True).boards() == []
