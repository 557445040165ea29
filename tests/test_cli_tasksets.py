"""`harness tasksets list|show` through the real console script: exit codes, no tracebacks."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

HARNESS = [str(Path(sys.executable).parent / "harness")]


def run(*args, env=None):
    proc = subprocess.run(HARNESS + list(args), check=False, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "COLUMNS": "200", **(env or {})})
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stdout + proc.stderr
    return proc


def test_list_shows_every_set_and_the_paper_sets_status(tmp_path):
    proc = run("tasksets", "list", env={"XLAND_MINIGRID_DATA": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    rows = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:-1]]
            for line in proc.stdout.splitlines() if line.startswith("│")}
    assert rows["xland-10"][:3] == ["xland", "10", "0"]
    assert rows["xland-zeroshot"][:3] == ["xland", "4", "12"]
    assert rows["minigrid-doorkey"][0] == "minigrid"
    assert rows["minigrid-doorkey"][3].startswith("MiniGrid DoorKey at four sizes")
    assert rows["xland-10-paper"][1:3] == ["-", "-"]
    assert "needs the official XLand-MiniGrid benchmark 'medium-1m'" in rows["xland-10-paper"][3]


def test_show_lists_tasks_with_their_missions():
    proc = run("tasksets", "show", "xland-3")
    assert proc.returncode == 0, proc.stderr
    for task_id in ("xland-medium-1", "xland-medium-3", "xland-medium-6"):
        assert task_id in proc.stdout
    assert "Goal:" in proc.stdout and "split: train" in proc.stdout
    assert "REWARD_MACHINE" not in proc.stdout  # --larm is off without --task


def test_show_one_task_prints_its_reference_larm_and_labels():
    proc = run("tasksets", "show", "minigrid-hard", "--task", "unlock-to-unlock")
    assert proc.returncode == 0, proc.stderr
    assert "REWARD_MACHINE" in proc.stdout and "def has_ball(env)" in proc.stdout
    assert "blocked-unlock-pickup" not in proc.stdout


def test_show_limit_says_how_many_were_left_out():
    proc = run("tasksets", "show", "xland-1000", "--limit", "2", "--larm")
    assert proc.returncode == 0, proc.stderr
    assert "998 more task(s) not shown" in proc.stdout
    assert proc.stdout.count("REWARD_MACHINE") == 2 and "xland-medium-2 " not in proc.stdout


@pytest.mark.parametrize("args, message", [
    (["nope"], "unknown task set 'nope'"),
    (["xland-3", "--task", "nope"], "no task 'nope'"),
    (["xland-10-paper"], "XLAND_MINIGRID_DATA"),
])
def test_show_unusable_input_exits_2_with_the_error(args, message, tmp_path):
    proc = run("tasksets", "show", *args, env={"XLAND_MINIGRID_DATA": str(tmp_path)})
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr and "error:" in proc.stderr
