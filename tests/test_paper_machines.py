"""``--larms paper``: the paper's printed machines as a LARM source, trained on as printed with
their findings shown, refused where they cannot run."""

import subprocess
import sys
from decimal import Decimal
from pathlib import Path

import pytest

from harness.rl.train import TrainError, larm_warnings, task_larms
from tasksets.paper_machines import PaperMachineError, machine_for, paper_machines
from tasksets.registry import load_taskset


def test_six_machines_in_the_papers_order_with_their_findings():
    machines = paper_machines()
    assert [m.title for m in machines.values()] == [
        "DoorKey", "BlockedUnlockPickup", "UnlockToUnlock", "KeyCorridor", "Craftium",
        "Metaworld"]
    codes = {m.name: {d.code for d in m.errors} for m in machines.values()}
    assert codes["doorkey"] == codes["blocked_unlock_pickup"] == set()
    assert codes["metaworld"] == {"positive-reward-cycle"}
    assert codes["key_corridor"] == codes["unlock_to_unlock"] == {"terminal-dominance"}
    assert {"undeclared-state", "reward-without-transition"} <= codes["craftium"]
    assert [m.name for m in machines.values() if not m.runnable] == ["craftium"]
    for m in machines.values():  # our instructions cover every state of a runnable machine
        if m.runnable:
            assert set(m.larm.instructions) == set(m.larm.states)


def test_every_task_named_exists_in_a_registered_set():
    from tasksets.registry import list_tasksets

    ours = {t.id for name in list_tasksets() if not name.endswith("-paper")
            for t in load_taskset(name).tasks}
    named = {t for m in paper_machines().values() for t in m.tasks}
    assert named <= ours


def test_tasks_without_a_machine_and_unrunnable_machines_are_refused_by_name():
    with pytest.raises(PaperMachineError, match="no reward machine for task xland-medium-1; "
                       "its machines are for .*doorkey-8x8"):
        machine_for("xland-medium-1")
    with pytest.raises(PaperMachineError, match="Craftium machine .*collect-diamond.*without "
                       "labeling functions"):
        machine_for("collect-diamond")
    with pytest.raises(TrainError, match="no reward machine for task xland-medium-1"):
        task_larms(load_taskset("xland-1"), "paper")


def test_task_larms_gives_the_printed_machine_and_training_lists_its_findings():
    (triple,) = task_larms(load_taskset("metaworld-5"), "paper", ["pick-place"])
    assert triple.larm.reward_table()[("u2", "not_grasp_success", "u0")] == Decimal("-0.40")
    assert "def near_object(obs, info)" in triple.labeling_source
    found = larm_warnings([triple], 0.99, "paper")
    assert any("Metaworld" in w and "[positive-reward-cycle]" in w for w in found)
    # a reference machine gets only the discount check, not the paper's findings
    ref = task_larms(load_taskset("metaworld-5"), "reference", ["pick-place"])
    assert not any("paper machine" in w for w in larm_warnings(ref, 0.99, "reference"))


def test_the_paper_doorkey_machine_pays_its_rewards_on_a_solved_episode(embedder):
    from harness.envs.minigrid_solver import solve

    taskset = load_taskset("minigrid-doorkey")
    (triple,) = task_larms(taskset, "paper", ["doorkey-5x5"])
    env = triple.task.make_product_env(embedder, larm=triple.larm,
                                       labeling_source=triple.labeling_source)
    env.reset(seed=0)
    paid, terminated = [], False
    for a in solve(env):
        _, _, terminated, _, info = env.step(a)
        if info["reward_rm"]:
            paid.append(round(info["reward_rm"], 6))
    assert terminated and info["larm_final"] and info["success"]
    assert paid == [0.2, 0.3, 1.0]


def test_cli_lists_each_machine_with_its_verdict():
    harness = str(Path(sys.executable).parent / "harness")
    proc = subprocess.run([harness, "larm", "paper", "--gamma", "0.99"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any(line.startswith("refused") and "Craftium" in line for line in lines)
    assert any(line.startswith("trained as printed Metaworld") for line in lines)
    assert any(line.startswith("sound DoorKey") for line in lines)
    assert "discounted-positive-cycle" in proc.stdout and "positive-reward-cycle" in proc.stdout
    assert "[bold" not in proc.stdout


def test_train_refuses_a_task_without_a_paper_machine_before_it_writes_anything(tmp_path):
    harness = str(Path(sys.executable).parent / "harness")
    proc = subprocess.run([harness, "train", "--taskset", "xland-1", "--larms", "paper",
                           "--algo", "ppo", "--steps", "100", "--out", str(tmp_path / "runs")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "no reward machine for task xland-medium-1" in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_the_printed_machines_stand_on_the_correctness_board_as_gpt_4o(tmp_path):
    """`harness correctness --fm paper` judges the printed machines and labeling functions as
    any FM's artifacts are judged, on the tasks the paper prints one for, and records them on
    the board: BlockedUnlockPickup's is fully correct; UnlockToUnlock's and KeyCorridor's fail
    to verify (terminal dominance) and in structure and labeling."""
    import json

    from typer.testing import CliRunner

    from harness.cli import app
    from leaderboards.store import Store

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    result = CliRunner().invoke(app, ["correctness", "--taskset", "minigrid-hard", "--fm",
                                      "paper", "--artifacts", str(tmp_path / "none"),
                                      "--samples", "16", "--tracking-uri", uri, "--json",
                                      str(tmp_path / "v.json")])
    assert result.exit_code == 0, result.output
    verdicts = {v["task_id"]: v for v in json.loads((tmp_path / "v.json").read_text())["paper"]}
    assert verdicts["blocked-unlock-pickup"]["fully_correct"] is True
    for task in ("unlock-to-unlock", "key-corridor-s3r3"):
        v = verdicts[task]
        assert v["parses"] and not v["verifies"] and not v["fully_correct"], v
        assert v["reasons"]["verifies"].startswith("terminal-dominance"), v
    (entry,) = Store(uri).entries("larm-correctness/minigrid-hard")
    assert entry.data.tags["family"] == "gpt-4o" and entry.data.tags["entry"] == "paper"
    assert entry.data.metrics["tasks"] == 3.0
    refused = CliRunner().invoke(app, ["correctness", "--taskset", "xland-1", "--fm", "paper",
                                       "--no-record"])
    assert refused.exit_code != 0
    assert "--fm paper: the paper prints no reward machine for any task of xland-1" in \
        refused.output
