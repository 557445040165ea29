"""``harness run`` end to end (generate -> verify -> correctness -> train -> evaluate ->
boards -> plots) on xland-1 with the smoke budget, and ``harness evaluate`` on a split."""

import json
import os

import pytest
from typer.testing import CliRunner

from harness.cli import app
from leaderboards.store import Store


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    uri = f"sqlite:///{root}/mlflow.db"
    # Options from a --config file, the command line's own on top (its --budget wins).
    config = root / "run.yaml"
    config.write_text(f"taskset: xland-1\nbudget: paper\nout_dir: {root / 'out'}\n")
    here = root / "cwd"  # the folder it is run from: nothing may land there (no ./mlruns)
    here.mkdir()
    before = os.getcwd()
    os.chdir(here)
    try:
        result = CliRunner().invoke(app, ["run", "--config", str(config), "--budget", "smoke",
                                          "--tracking-uri", uri])
    finally:
        os.chdir(before)
    return root, uri, result


def test_harness_run_smoke_goes_through_every_stage(smoke):
    root, uri, result = smoke
    assert result.exit_code == 0, result.output
    summary = json.loads((root / "out" / "summary.json").read_text())
    assert summary["verified"] == "1/1" and summary["correctness"]["fully_correct"] == 1.0
    assert os.listdir(root / "cwd") == []  # everything under --out and the named store
    # what produced it, and a paste-ready table of it
    assert summary["steps"] > 0 and summary["train_seeds"] == [0]
    assert summary["provenance"]["harness_git_sha"]
    results = (root / "out" / "results.md").read_text()
    assert "| full | train |" in results and f"{summary['steps']:,} env steps" in results
    row = summary["variants"]["full"]
    assert 0.0 <= row["train"]["success"]["point"] <= 1.0
    assert row["train"]["success"]["low"] <= row["train"]["success"]["point"]
    # one training seed: the interval is the one policy's evaluation, and says so
    assert (row["train"]["success"]["over"], row["train"]["success"]["runs"]) == \
        ("evaluation", 1)
    assert "one policy's evaluation" in result.output
    # One training seed: mean ± sd over it is its mean, sd 0, n 1.
    assert row["train"]["success_mean_sd"]["n"] == 1 and row["train"]["success_mean_sd"]["sd"] == 0
    assert 0.0 <= row["train"]["success_mean_sd"]["mean"] <= 1.0
    # per task, one success per training seed, whose mean over tasks is the seed's mean
    per_task = row["train"]["task_success"]
    assert set(per_task) == {"xland-medium-1"} and len(per_task["xland-medium-1"]) == 1
    assert per_task["xland-medium-1"][0] == row["train"]["success_mean_sd"]["mean"]
    # one training seed: no mean ± sd column (its sd is 0 by definition); one line says
    # what every row's interval is over, and the training episodes have their own table
    assert "mean ± sd" not in result.output
    assert "intervals over: 1 policy, 1 eval seed" in result.output
    assert "training episodes (the paper's statistic" in result.output
    assert set(summary["seconds"]) >= {"generate + verify", "correctness", "train",
                                       "evaluate ppo/full", "plots", "total"}
    for name in ("learning-success.png", "learning-return_rm.png", "success-vs-tasks.png",
                 "instruction-pca.png"):
        path = root / "out" / "plots" / name
        assert path.stat().st_size > 5000 and path.read_bytes()[:4] == b"\x89PNG"
    assert "MLflow UI: mlflow ui --backend-store-uri" in result.output
    assert "s of stages," in result.output and "since the command started" in result.output
    # the smoke budget's few envs live past an episode's step limit: episodes end, so the
    # training columns and the curves have values (the README's first run shows something)
    assert row["train_success"]["last_tenth"] is not None, row


def test_harness_run_fills_both_boards_with_the_record_schema(smoke):
    _, uri, _ = smoke
    store = Store(uri)
    (policy,) = store.entries("policy/xland-1")
    tags = policy.data.tags
    assert tags["entry"] == "reference/ppo/full/smoke"
    assert {tags["algo"], tags["variant"], tags["fm"], tags["seeds"]} == {"ppo", "full",
                                                                          "reference", "0"}
    assert tags["harness_sha"] and tags["taskset_version"]
    assert policy.data.params["algo"] == "ppo"
    (corr,) = store.entries("larm-correctness/xland-1")
    assert corr.data.metrics["fully_correct.rate"] == 1.0
    for run in (corr, policy):
        artifacts = {a.path for a in store.client.list_artifacts(run.info.run_id, "plots")}
        assert {"plots/instruction-pca.png", "plots/learning-success.png"} <= artifacts
    assert tags["extra.budget"] == "smoke"


def test_a_second_run_in_the_same_folder_reuses_everything(smoke):
    root, uri, _ = smoke
    result = CliRunner().invoke(app, ["run", "--taskset", "xland-1", "--budget", "smoke",
                                      "--out", str(root / "out"), "--tracking-uri", uri])
    assert result.exit_code == 0, result.output
    assert len(Store(uri).entries("policy/xland-1")) == 1  # same policy digest: same entry
    assert len(Store(uri).entries("larm-correctness/xland-1")) == 1


def test_harness_evaluate_reports_every_task_and_seed(smoke, tmp_path):
    root, _, _ = smoke
    policy = next((root / "out" / "train").rglob("policy"))
    out = tmp_path / "eval.json"
    result = CliRunner().invoke(app, ["evaluate", str(policy), "--split", "train", "--seeds",
                                      "0,1", "--episodes", "3", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["seeds"] == [0, 1] and data["tasks"] == ["xland-medium-1"]
    for r in data["results"]:
        assert len(r["success"]) == 3 and all(0 < n <= 243 for n in r["length"])
        assert all(e[0] == r["states"][0] for e in r["reached"])  # every episode starts at u0
    assert "success IQM" in result.output


def test_harness_evaluate_refuses_a_split_the_set_lacks(smoke):
    root, _, _ = smoke
    policy = next((root / "out" / "train").rglob("policy"))
    result = CliRunner().invoke(app, ["evaluate", str(policy), "--split", "held-out"])
    assert result.exit_code == 2 and "no held-out task" in result.output


def test_harness_run_keeps_third_party_chatter_out_of_the_console(smoke):
    root, _, result = smoke
    assert "Overriding environment" not in result.output
    assert "new API stack" not in result.output and "Loading weights" not in result.output
    assert "View detailed results" not in result.output  # Tune's banner
    assert "Configuration for experiment" not in result.output
    # the run's own log, and each training run's (a Tune trial, in a process of its own)
    log = "".join(p.read_text() for p in (root / "out").rglob("third-party.log"))
    assert "on the new API stack!" in log


def test_harness_run_config_names_an_unknown_option(tmp_path):
    config = tmp_path / "run.yaml"
    config.write_text("taskset: xland-1\nbudjet: smoke\n")
    result = CliRunner().invoke(app, ["run", "--config", str(config)])
    assert result.exit_code == 2 and "budjet: not an option of harness run" in result.output
    assert not (tmp_path / "runs").exists()


def test_harness_run_takes_the_fms_rounds_repairs_and_token_cap(tmp_path):
    """`--rounds/--repairs/--max-tokens` (and the same keys in --config) reach the generation
    stage: a replayed FM that never writes a machine is asked exactly rounds x (repairs + 1)
    times, each request capped."""
    import json as json_

    from harness.generation.loop import GenerationConfig
    from harness.stages import generate_stage
    from tasksets.registry import load_taskset

    answers = tmp_path / "answers.json"
    answers.write_text(json_.dumps(["no machine here"] * 20))
    models = tmp_path / "models.yaml"
    models.write_text(f"mute:\n  backend: replay\n  family: none\n  params_b: 0\n"
                      f"  model: {answers}\n")
    ts = load_taskset("xland-1")
    cfg = GenerationConfig(rounds=2, repairs=1).capped(64)
    gen = generate_stage(ts, "mute", str(tmp_path / "gen"), [str(models)], None, cfg)
    assert set(gen.statuses.values()) == {"no-larm"}
    [task_dir] = (tmp_path / "gen" / "mute").iterdir()
    records = [json_.loads(line) for line in open(task_dir / "transcript.jsonl")]
    assert sum(r["kind"] == "answer" for r in records) == 2 * (1 + 1)
    assert json_.loads((task_dir / "manifest.json").read_text())["config"]["max_tokens_rm"] == 64
    # The command line checks the values; a --config file's keys are the options' names.
    result = CliRunner().invoke(app, ["run", "--taskset", "xland-1", "--rounds", "0"])
    assert result.exit_code == 2 and "--rounds" in result.output
    config = tmp_path / "run.yaml"
    config.write_text("taskset: xland-1\nrounds: 1\nrepairs: 0\nmax_tokens: 8\n")
    result = CliRunner().invoke(app, ["run", "--config", str(config)])
    assert result.exit_code == 2 and "max_tokens" in result.output, result.output


def test_harness_run_names_a_bad_budget(tmp_path):
    result = CliRunner().invoke(app, ["run", "--taskset", "xland-1", "--budget", "huge",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--budget huge" in result.output


def test_harness_run_names_a_missing_embedder_before_any_stage(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", "--taskset", "xland-1", "--embedder",
                                      str(tmp_path / "no-model"), "--out", str(out)])
    assert result.exit_code == 2 and "nothing is downloaded" in result.output, result.output
    assert not out.exists()


def test_harness_correctness_over_generated_artifacts(smoke, tmp_path):
    root, _, _ = smoke
    out = tmp_path / "verdicts.json"
    result = CliRunner().invoke(app, ["correctness", "--taskset", "xland-1", "--fm",
                                      "reference", "--fm", "missing-fm", "--artifacts",
                                      str(root / "out" / "generation"), "--samples", "8",
                                      "--solved", "1", "--no-record", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["reference"][0]["fully_correct"] is True
    assert data["missing-fm"][0]["parses"] is False  # no artifact: a failed verdict, named
    assert "missing-fm/xland-medium-1: parses: " in result.output


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the suite's 600 s is for one test of the fast selection
def test_harness_run_xland_10_default_learns(tmp_path):
    """The README's main command with its defaults (12-17 minutes on 2 cores): full's
    evaluated success interval lies above baseline's, its IQM is at least the README's 0.3
    (it read 0.42 there: one training seed, so a seed's spread is allowed for), and its RM
    return climbs."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    result = CliRunner().invoke(app, ["run", "--taskset", "xland-10", "--out",
                                      str(tmp_path / "out"), "--tracking-uri", uri])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    full, baseline = summary["variants"]["full"], summary["variants"]["baseline"]
    rise = full["train_return_rm"]
    assert rise["last_tenth"] > 1.5 * rise["first_tenth"]  # the RM return climbs
    assert full["train"]["success"]["low"] > baseline["train"]["success"]["high"]
    assert full["train"]["success"]["point"] >= 0.3
    reached = {v: sum(r["train"]["progress"].values()) for v, r in (("full", full),
                                                                   ("baseline", baseline))}
    assert reached["full"] > reached["baseline"]  # z_u and R_RM take it further along


@pytest.mark.slow
def test_harness_run_with_a_real_fm_reports_its_larms(tmp_path):
    """The embedded SmolLM2 writes the LARMs: whatever it writes is judged and, if verified,
    trained on; a run with no verified LARM stops after the correctness board, saying so."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    result = CliRunner().invoke(app, ["run", "--taskset", "xland-1", "--fm", "smollm2-135m",
                                      "--max-tokens", "256", "--rounds", "1", "--repairs", "0",
                                      "--budget", "smoke", "--out", str(tmp_path / "out"),
                                      "--tracking-uri", uri])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["fm"] == "smollm2-135m"
    (corr,) = Store(uri).entries("larm-correctness/xland-1")
    assert corr.data.tags["family"] != "reference"
    assert summary.get("stopped") or summary["variants"]


def test_harness_correctness_names_an_unknown_task(smoke):
    root, _, _ = smoke
    result = CliRunner().invoke(app, ["correctness", "--taskset", "xland-1", "--fm", "reference",
                                      "--artifacts", str(root / "out" / "generation"),
                                      "--task", "nope", "--no-record"])
    assert result.exit_code == 2 and "--task nope: not in xland-1" in result.output


# 2 min: four Tune trials; CI keeps harness run's smoke and the 2-node sweep's trials
@pytest.mark.slow
def test_per_task_runs_one_policy_per_env_with_a_baseline_arm(tmp_path):
    """``--per-task``: a policy per train task, each evaluated on its own task, one entry per
    arm; an arm with an exploration bonus (``baseline+icm``) is trained with it."""
    import shutil

    from tasksets import registry

    ref = tmp_path / "reference" / "minigrid"
    ref.mkdir(parents=True)
    for name in ("doorkey.rm", "doorkey_labels.py"):
        shutil.copy(f"{registry.HERE}/reference/minigrid/{name}", ref / name)
    tasks = "".join(
        f"  - id: {tid}\n    env: MiniGrid-DoorKey-5x5-v0\n{extra}"
        "    mission: use the key to open the door and then get to the goal\n"
        f"    spec: {{family: doorkey, size: 5{spec}}}\n"
        "    larm: reference/minigrid/doorkey.rm\n"
        "    labels: reference/minigrid/doorkey_labels.py\n    split: train\n"
        for tid, extra, spec in (("dk5", "", ""), ("dk5-fixed", "    env_kwargs: "
                                                   "{layout_seed: 0}\n", ", layout_seed: 0")))
    path = tmp_path / "two.yaml"
    path.write_text(f"name: two-doorkeys\ndescription: two\nfamily: minigrid\ntasks:\n{tasks}")
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    result = CliRunner().invoke(app, [
        "run", "--taskset", str(path), "--budget", "smoke", "--per-task", "--variant", "full",
        "--variant", "baseline+icm", "--steps", "256", "--out", str(tmp_path / "out"),
        "--tracking-uri", uri])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert set(summary["variants"]) == {"full", "baseline+icm"}
    assert {"train", "evaluate ppo/full on dk5", "evaluate ppo/full on dk5-fixed",
            "evaluate ppo+icm/baseline on dk5"} <= set(summary["seconds"])
    for task in ("dk5", "dk5-fixed"):  # each policy trained on its own task only
        run = (tmp_path / "out" / "per-task" / task / "train" / "two" / "reference"
               / "ppo-icm" / "baseline" / "seed0")
        state = json.loads((run / "state.json").read_text())
        assert state["config"]["tasks"] == [task]
        assert state["config"]["overrides"]["intrinsic_reward"] == "icm"
    # Four runs on 2 cores as Tune trials: each a process of its own with one CPU and one
    # torch thread.
    assert "train 4 runs" in result.output
    # the run folders' states (Tune's copies of them are under trials-*/)
    states = [json.loads(p.read_text()) for p in (tmp_path / "out" / "per-task").rglob(
        "state.json")]
    assert len(states) == 4 and {s["config"]["overrides"]["torch_threads"] for s in states} == {1}
    assert len({s["ran_on"]["driver"]["pid"] for s in states}) == 4
    # two at a time: a trial claims a core no running trial holds
    client = Store(uri).client
    trained = client.search_runs([client.get_experiment_by_name("train/two-doorkeys")
                                  .experiment_id])
    assert len(trained) == 4
    # each MLflow run named after its folder (one seed: MLflow's random names would clash)
    assert {r.info.run_name for r in trained} == {
        f"two/reference/ppo{bonus}/{variant}/seed0 on {task}" for bonus, variant in (
            ("", "full"), ("-icm", "baseline")) for task in ("dk5", "dk5-fixed")}
    entries = {e.data.tags["entry"]: e for e in Store(uri).entries("policy/two-doorkeys")}
    assert set(entries) == {"reference/ppo/full/smoke/per-task",
                            "reference/ppo+icm/baseline/smoke/per-task"}
    icm = entries["reference/ppo+icm/baseline/smoke/per-task"]
    assert icm.data.tags["extra.intrinsic"] == "icm:0.01"
    scores = Store(uri).scores(icm)
    assert sorted(scores["train"]["tasks"]) == ["dk5", "dk5-fixed"]  # both policies' tasks
    bad = CliRunner().invoke(app, ["run", "--taskset", str(path), "--variant", "baseline+count",
                                   "--out", str(tmp_path / "bad")])
    assert bad.exit_code != 0 and "--variant baseline+count: use a variant" in bad.output


def test_the_paper_budget_adds_the_familys_exploration_baselines():
    from harness import families
    from harness.pipeline import BUDGETS, PipelineError, arms, parse_arm

    minigrid = families.get("minigrid")
    assert arms(BUDGETS["paper"], minigrid) == (
        "full", "no-rm-reward", "no-embedding", "baseline", "baseline+icm", "baseline+rnd",
        "baseline+disagreement")
    assert arms(BUDGETS["paper"], families.get("xland")) == BUDGETS["paper"].variants
    assert arms(BUDGETS["small"], minigrid) == ("full", "baseline")
    assert parse_arm("full+rnd") == ("full", "rnd") and parse_arm("full") == ("full", None)
    with pytest.raises(PipelineError, match="--variant fast: use a variant"):
        arms(BUDGETS["small"], minigrid, ["fast"])
