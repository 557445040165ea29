"""The docs list every diagnostic code and build as a strict MkDocs site; the benchmarks run
and end in one JSON line."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from harness.larm.diagnostics import CODES

ROOT = Path(__file__).parent.parent


def test_the_larm_format_page_lists_every_diagnostic_code():
    page = (ROOT / "docs" / "larm-format.md").read_text()
    assert [c for c in CODES if f"| `{c}` |" not in page] == []


def test_the_docs_build_as_a_strict_site_and_every_readme_link_resolves(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "site" / "cli" / "index.html").exists()
    readme = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)#\s]+)", readme)
    assert targets and [t for t in targets if not (ROOT / t).exists()] == []


def test_ruff_finds_nothing():
    """The lint the project holds itself to ([tool.ruff] in pyproject.toml)."""
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-1000:]


def test_ruff_format_holds_for_every_file_but_its_listed_debt():
    """``ruff format --check`` passes on every Python file except those in
    tests/format_debt.txt, and each of those still needs it (a formatted one comes off)."""
    debt = [line for line in (ROOT / "tests" / "format_debt.txt").read_text().splitlines()
            if line and not line.startswith("#")]
    proc = subprocess.run([sys.executable, "-m", "ruff", "format", "--check", "--no-cache",
                           "--output-format", "concise", str(ROOT)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    unformatted = {os.path.relpath(line.split(":", 1)[0], ROOT) if os.path.isabs(line) else
                   line.split(":", 1)[0] for line in proc.stdout.splitlines()
                   if "unformatted" in line}
    assert sorted(unformatted - set(debt)) == [], "run ruff format on these"
    assert sorted(set(debt) - unformatted) == [], "formatted now: take them off the debt list"


def _mypy(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_the_type_check_passes_and_its_debt_list_holds_only_modules_that_fail(tmp_path):
    """mypy over harness/ ([tool.mypy] in pyproject.toml) passes; each module on the debt list
    still fails without it, so a module that has been typed must come off the list."""
    import tomllib

    proc = _mypy()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-1000:]
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]
    debt = {m for o in config["overrides"] for m in o["module"]}
    bare = tmp_path / "mypy.ini"
    bare.write_text("[mypy]\nignore_missing_imports = True\nno_site_packages = True\n")
    proc = _mypy("--config-file", str(bare), *config["files"])
    failing = {line.split(":", 1)[0].removesuffix(".py").replace("/", ".")
               for line in proc.stdout.splitlines() if ": error:" in line}
    assert proc.returncode == 1 and debt <= failing, sorted(debt - failing)


def test_the_cli_reference_is_what_the_cli_says(tmp_path):
    """docs/cli.md is typer's own rendering of the app: regenerate it with
    ``typer harness.cli utils docs --name harness --output docs/cli.md``."""
    out = tmp_path / "cli.md"
    proc = subprocess.run([sys.executable, "-m", "typer", "harness.cli", "utils", "docs",
                           "--name", "harness", "--output", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out.read_text() == (ROOT / "docs" / "cli.md").read_text(), \
        "docs/cli.md is stale: regenerate it (see this test's docstring)"


def test_larm_core_benchmark_prints_json_last():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/larm_core.py"), "--machines",
                           "32", "--steps", "10", "--verify", "20"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["machines"] == 32
    assert result["batch_numpy_machine_steps_per_s"] > 0 and result["verify_machines_per_s"] > 0


@pytest.mark.slow  # 1.5 min compiling XLand and Craftax steps
def test_env_step_benchmark_prints_json_last():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/env_step.py"),
                           "--minigrid-steps", "100", "--xland-envs", "8", "--xland-steps", "3",
                           "--craftax-envs", "4", "--craftax-steps", "3"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["xland_envs"] == 8
    assert result["minigrid_time_ratio_wrapped_over_bare"] > 0
    assert result["xland_throughput_ratio_wrapped_over_bare"] > 0
    assert result["craftax_envs"] == 4 and result["craftax_throughput_ratio_wrapped_over_bare"] > 0


@pytest.mark.slow  # 1.3 min; CI keeps the embedded model's LARM loop (test_llm_serving)
def test_generation_benchmark_prints_json_last():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/generation.py"), "--tasks",
                           "1", "--rounds", "1", "--repairs", "0", "--max-tokens", "48",
                           "--speed-prompts", "1"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["tasks"] == 1 and result["fm_s"] > 0 and 0 <= result["harness_share"] < 1
    assert result["larms_per_minute"] > 0
    # the same prompt decoded free and under the RM grammar, prompt time taken off both
    free, constrained = (result[f"embedded_tokens_per_s_{k}"] for k in ("free", "grammar"))
    assert free > 0 and constrained > 0
    assert result["grammar_over_free"] == pytest.approx(constrained / free, rel=0.01)


@pytest.mark.slow  # 1 min of PPO training; CI keeps the benchmark's argument checks
def test_learning_check_benchmark_plots_and_prints_json_last(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/learning_check.py"),
                           "--task", "doorkey-5x5", "--steps", "512", "--seeds", "0",
                           "--variants", "full", "--out", str(tmp_path), "--eval-episodes",
                           "2", "--save", str(tmp_path / "kept.json")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    kept = json.loads((tmp_path / "kept.json").read_text())  # the record for docs/results
    assert kept["result"] == result and kept["git_sha"] and "--steps 512" in kept["command"]
    assert "training seeds 0" in kept["protocol"] and "2 episodes" in kept["protocol"]
    assert result["plot"] == str(tmp_path / "kept.png")  # the plot beside its record
    assert set(result["final"]["success"]) == {"full"}
    assert len(result["final"]["return_env"]["full"]) == 1
    evaluated = result["evaluated"]["full"]  # the trained policy, rolled out: 3 seeds x 2
    assert 0 <= evaluated["ci95"][0] <= evaluated["success_iqm"] <= evaluated["ci95"][1] <= 1
    assert len(evaluated["per_seed"]) == 1
    (reached,) = result["steps_to_success_0.9"]["full"]  # one run: None or within its steps
    assert reached is None or 0 < reached <= 1024
    assert Path(result["plot"]).stat().st_size > 1000


@pytest.mark.slow  # DQN training; CI keeps test_eval_epsilon's frozen-policy rollouts
def test_dqn_policy_churn_compares_learning_and_frozen_episodes_of_one_run():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/dqn_policy_churn.py"),
                           "--task", "tiles-red-blue-yellow", "--steps", "1200", "--window",
                           "1200", "--episodes", "2", "--churn-iterations", "2",
                           "--hp", "learning_starts=200", "--hp", "exploration_fraction=0.5"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["steps"] >= 1200 and result["frozen_episodes"] == 2
    assert result["epsilon"] == pytest.approx(0.01)  # past exploration: the table's final one
    for key in ("frozen_success", "frozen_greedy_success"):
        assert 0 <= result[key] <= 1
    assert len(result["churn_per_iteration"]) == 2
    # MiniGrid's seven actions, each frozen episode's steps counted once per mode
    assert all(len(c) == 7 and sum(c) >= 2 for c in result["frozen_actions"].values())
    assert all(0 <= c <= 1 for c in result["churn_per_iteration"])
    # learning episodes: those ended in the window, each once (None when none ended)
    assert (result["learning_success"] is None) == (result["learning_episodes"] == 0)


def test_learning_check_refuses_a_negative_runner_count():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/learning_check.py"),
                           "--num-env-runners", "-1"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "--num-env-runners: -1 is negative" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_learning_check_refuses_a_crm_real_outside_zero_to_one():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/learning_check.py"),
                           "--crm-real", "1.5"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--crm-real: 1.5 is not a fraction" in proc.stderr


@pytest.mark.parametrize("args, message", [
    (["--variants", "full+crm-consistent"], "--crm with --algo ppo: counterfactual experience"),
    (["--algo", "dqn", "--variants", "full+crm", "--hp", "crm_consistent=maybe"],
     "crm_consistent must be true or false, not 'maybe'"),
])
def test_learning_check_turns_a_bad_arm_or_hp_into_a_message(tmp_path, args, message):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/learning_check.py"),
                           "--taskset", "minigrid-sequence", "--task", "tiles-red-blue-yellow",
                           "--steps", "100", "--seeds", "0", "--eval-episodes", "0",
                           "--out", str(tmp_path), *args],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_paper_machine_farming_pays_the_farmer_more_under_the_paper_machine(tmp_path):
    """One real pick-place episode per scripted policy: the grasp-and-drop loop walks the
    paper machine's +0.20 cycle (many transitions, more RM return than the reference machine
    pays for the same trajectory); the expert solves and is paid alike by both."""
    plot = tmp_path / "farming.png"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/paper_machine_farming.py"),
                           "--episodes", "1", "--plot", str(plot)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout.strip().splitlines()[-1])["summary"]
    mean = {name: {k: v["mean"] for k, v in row.items()} for name, row in s.items()}
    assert mean["expert/paper"]["success"] == mean["expert/reference"]["success"] == 1.0
    assert mean["expert/paper"]["rm_return"] == pytest.approx(mean["expert/reference"]["rm_return"])
    assert mean["farmer/paper"]["success"] == 0.0
    assert mean["farmer/paper"]["transitions"] > 5 * mean["farmer/reference"]["transitions"]
    assert mean["farmer/paper"]["rm_return"] > mean["farmer/reference"]["rm_return"] + 0.8
    assert plot.stat().st_size > 1000


def test_paper_machine_farming_refuses_a_task_it_cannot_run():
    for args, message in ((["--task", "nope"], "--task nope: not a train task of metaworld-5"),
                          (["--taskset", "minigrid-doorkey", "--task", "doorkey-5x5"],
                           "a minigrid task; the scripted policies are Meta-World's"),
                          (["--episodes", "0"], "--episodes: 0")):
        proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/paper_machine_farming.py"),
                               *args], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr


# trains DQN twice (0.5 min); CI keeps the script's argument checks below
@pytest.mark.slow
def test_train_throughput_benchmark_prints_ratios_last():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/train_throughput.py"),
                           "--part", "dqn", "--against", "dqn_one_process", "--steps", "1400",
                           "--repeats", "1"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["dqn_one_process_ratio"] > 0 and result["cleanrl_steps_per_s"] > 0
    # "the same network": the loop's Q-network has exactly the harness module's parameters
    assert result["params"]["cleanrl"] == result["params"]["dqn_one_process"]


def test_train_throughput_takes_a_list_of_parts_and_refuses_an_unknown_one():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/train_throughput.py"),
                           "--part", "rainbow,sak"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "'rainbow,sak': give some of dqn" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow  # compiles a Craftax step for PPO (about 1.5 min)
def test_train_throughput_times_craftax_ppo_against_its_bound_and_keeps_a_record(tmp_path):
    kept = tmp_path / "craftax.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/train_throughput.py"),
                           "--part", "craftax", "--craftax-envs", "8", "--craftax-rollout", "8",
                           "--craftax-iterations", "1", "--save", str(kept)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (result["craftax_ppo_envs"], result["craftax_ppo_rollout_steps"],
            result["craftax_ppo_updates_per_iteration"]) == (8, 8, 16)  # 4 epochs x 4
    bound = 64 / (8 * result["craftax_ppo_env_step_ms"] / 1000 +
                  16 * result["craftax_ppo_update_ms"] / 1000)
    assert result["craftax_ppo_bound_steps_per_s"] == pytest.approx(bound)
    assert result["craftax_ppo_vs_bound"] == pytest.approx(
        result["craftax_ppo_steps_per_s"] / bound)
    record = json.loads(kept.read_text())
    assert record["result"] == result and "--part craftax" in record["command"]
    assert record["command"].startswith("python benchmarks/train_throughput.py")
    assert "4 epochs x 4 minibatches" in record["protocol"] and record["git_sha"]


def test_a_kept_record_says_what_ran_where_and_how(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from record import save

    monkeypatch.setattr(sys, "argv", [str(ROOT / "benchmarks/x.py"), "--steps", "3 4"])
    save(str(tmp_path / "r.json"), what="a test", protocol="none", result={"rate": 1.5})
    record = json.loads((tmp_path / "r.json").read_text())
    assert record["command"] == "python benchmarks/x.py --steps '3 4'"
    assert set(record) == {"what", "command", "git_sha", "date", "host", "protocol", "result"}
    assert record["result"] == {"rate": 1.5} and "usable cores" in record["host"]
    # the commit is read before the old record is overwritten: a record kept over itself
    # (its file tracked) must not see its own emptied file as a local change
    import harness.provenance as provenance

    seen = []
    monkeypatch.setattr(provenance, "git_sha",
                        lambda: seen.append((tmp_path / "r.json").read_text()) or "abc")
    save(str(tmp_path / "r.json"), what="again", protocol="none", result={"rate": 2.0})
    assert seen and json.loads(seen[0])["what"] == "a test"
    assert json.loads((tmp_path / "r.json").read_text())["git_sha"] == "abc"


@pytest.mark.slow  # compiles the anchor's whole training step (about a minute)
def test_ppo_anchor_trains_on_the_harness_xland_step_and_prints_json_last():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/ppo_anchor.py"), "--taskset",
                           "xland-3", "--num-envs", "6", "--rollout-steps", "16",
                           "--iterations", "2"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["num_envs"] == 6 and result["steps"] == 2 * 16 * 6
    assert result["steps_per_s"] > 0 and 0 <= result["success"] <= 1


@pytest.mark.slow  # two PPO steps on XLand, each compiled and profiled (about 1.5 min)
def test_ppo_profile_puts_the_iteration_in_buckets_that_fit_its_wall_time():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/ppo_profile.py"),
                           "--iterations", "1", "--warmup", "1", "--num-envs", "20",
                           "--rollout-steps", "8", "--epochs", "1", "--minibatches", "2"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    for step in ("rllib", "lean"):
        row = result[step]
        assert row["env step (compiled XLand + LARM)"] > 0, row
        assert row["learner: forward + loss + backward + optimizer"] > 0, row
        parts = sum(v for k, v in row.items() if k not in (
            "wall_s_per_iteration", "env_steps_per_iteration", "env_steps_per_s", "other"))
        assert parts <= row["wall_s_per_iteration"] * 1.05, row
    assert result["lean"]["episode bookkeeping"] == 0 < result["rllib"]["episode bookkeeping"]


@pytest.mark.slow  # builds Rainbow on xland-10, compiles its env, runs it and its loop (2 min)
def test_rainbow_profile_times_the_bare_update_and_the_bound_it_sets():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/rainbow_profile.py"),
                           "--updates", "20", "--env-steps", "640"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert 0 < result["forward_train_ms"] < result["forward_loss_backward_step_ms"], result
    assert 0 < result["lean_loss_ms"] and 0 < result["rllib_loss_ms"], result
    bound = 1 / (result["forward_loss_backward_step_ms"] / 4000 + result["env_step_us"] / 1e6)
    assert result["bound_steps_per_s"] == pytest.approx(bound), result
    assert result["harness_git_sha"] is not None or "harness_version" in result
    # the run against the CleanRL-style loop on the same env and module
    assert result["rainbow_vs_cleanrl"] == pytest.approx(
        result["rainbow_xland_steps_per_s"] / result["rainbow_cleanrl_steps_per_s"]), result


@pytest.mark.slow  # builds SAC on Meta-World, times 3 pairs of its 512-batch update, runs it
def test_sac_profile_times_the_update_pairs_and_the_bound_they_set():  # and its loop (2 min)
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/sac_profile.py"),
                           "--updates", "3", "--env-steps", "8"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    # the table's delay: a critics-only update costs less than one that steps the policy too
    assert 0 < result["critic_update_ms"] < result["full_update_ms"], result
    assert (result["batch"], result["policy_frequency"], result["updates_per_env_step"]) == (
        512, 2, 1.0)
    bound = 1 / (result["update_ms"] / 1000 + result["env_step_us"] / 1e6)
    assert result["bound_steps_per_s"] == pytest.approx(bound), result
    assert result["sac_vs_cleanrl"] == pytest.approx(
        result["sac_metaworld_steps_per_s"] / result["sac_cleanrl_steps_per_s"]), result


def test_gpu_check_script_parses_and_names_every_gpu_path():
    """The GPU check cannot run here (no CUDA); it must at least parse, and cover the learner
    on CUDA, the JAX env and anchor on the device, and vLLM in a Ray actor."""
    script = ROOT / "benchmarks" / "gpu_check.sh"
    proc = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    text = script.read_text()
    for needle in ("num_gpus=1", "ppo_anchor.py", "XLandVectorEnv", "@ray.remote(num_gpus=1)",
                   "from vllm import LLM"):
        assert needle in text, needle


def test_steps_to_success_pools_iterations_until_a_window_of_episodes():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from learning_check import steps_to

    # one episode per iteration, all won after iteration 150: 90 of the last 100 at 240
    curve = [{"env_steps": 64 * i, "episodes": float(i), "success": float(i > 150)}
             for i in range(1, 400)]
    assert steps_to(curve, 0.9) == 64 * 240
    # a lucky first episode is no success rate; nor is a run with fewer than 100 episodes
    assert steps_to([{"env_steps": 64, "episodes": 1.0, "success": 1.0}], 0.9) is None
    # iterations in which no episode ended carry no weight
    sparse = [{"env_steps": 64 * i, "episodes": float(i // 3), "success": 1.0}
              for i in range(1, 400)]
    assert steps_to(sparse, 0.9) == 64 * 300
    assert steps_to(curve, 1.01) is None
