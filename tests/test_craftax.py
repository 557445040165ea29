"""Craftax-Classic: reference machines, the compiled vector env, the scripted player, task-set
errors, training and evaluation, all on the real Craftax env."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from harness.envs.craftax import (ACHIEVEMENTS, DIAMOND_CHAIN, CraftaxEnv, CraftaxTask,
                                  CraftaxTaskError, CraftaxVectorEnv, reference_larm)
from harness.envs.craftax_solver import next_action, solve
from harness.larm.runtime import compile_larm
from harness.larm.verifier import verify
from tasksets.registry import TaskSetError, load_taskset

TASKS = {t.id: t for name in ("craftax-chains", "craftax-diamond")
         for t in load_taskset(name).tasks}


def _task(goal: str, larm=None, source=None, max_steps: int = 10_000) -> CraftaxTask:
    ref_larm, ref_source = reference_larm(goal)
    larm, source = larm or ref_larm, source or ref_source
    n = len(compile_larm(larm).states)
    return CraftaxTask(goal, ACHIEVEMENTS.index(goal), larm, source,
                       np.eye(n, 4, dtype=np.float32), max_steps)


@pytest.mark.parametrize("goal", DIAMOND_CHAIN)
def test_every_reference_machine_verifies_clean_and_pays_the_goal_most(goal):
    larm, _ = reference_larm(goal)
    diagnostics = verify(larm)
    assert not [d for d in diagnostics if d.severity in ("error", "warning")], diagnostics
    assert larm.final_states == (f"u{DIAMOND_CHAIN.index(goal) + 1}",)
    goal_pay = [r.value for r in larm.rewards if r.event == goal]
    other = [r.value for r in larm.rewards if r.event != goal]
    assert goal_pay and all(v == 1 for v in goal_pay)
    assert sum(other) < 1  # no path of sub-goals outweighs the goal (Proposition 1)


@pytest.mark.parametrize("task_id", ["collect-stone", "make-stone-pickaxe", "collect-iron",
                                     "collect-diamond"])
def test_a_solved_episode_ends_final_exactly_when_the_env_succeeds(task_id, embedder):
    task = TASKS[task_id]
    states = task.kind.solved_episode(task, seed=0)
    assert states, f"{task_id}: the scripted player reached the goal on none of 8 worlds"
    # replay the same world and actions through the product MDP (the reference LARM)
    seed, actions, _ = solve(task.make_env(), task.spec["goal"], seed=0)
    assert len(actions) == len(states)
    env = task.make_product_env(embedder)
    env.reset(seed=seed)
    finals, successes = [], []
    for a in actions:
        *_, terminated, truncated, info = env.step(a)
        finals.append(info["larm_final"])
        successes.append(info["success"])
    assert terminated and successes[-1] and not any(successes[:-1])
    assert finals[-1] and not any(finals[:-1])


def test_the_vector_env_driven_by_the_scripted_player_pays_the_chain_and_ends_final():
    goal = "collect_stone"
    env = CraftaxVectorEnv([_task(goal)] * 3)
    env.reset(seed=1)
    rm, done_at = np.zeros(3), {}
    for t in range(600):
        states = jax.device_get(env._carry[0])
        actions = [next_action(jax.tree.map(lambda x, b=b: x[b], states), goal)
                   for b in range(3)]
        _, reward, term, trunc, info = env.step(np.array(actions))
        open_ = np.array([b not in done_at for b in range(3)])
        rm[open_] += info["reward_rm"][open_]
        assert np.allclose(reward, info["reward_env"] + info["reward_rm"])
        for b in np.flatnonzero((term | trunc) & open_):
            done_at[b] = (t, bool(info["success"][b]), bool(info["larm_final"][b]),
                          bool(info["achievements"][b, ACHIEVEMENTS.index(goal)]))
        # before the end, no sub-env is final
        assert not (info["larm_final"] & open_ & ~(term | trunc)).any()
        if len(done_at) == 3:
            break
    solved = [b for b, (_, success, final, achieved) in done_at.items() if success]
    assert solved, done_at
    for b in solved:
        _, success, final, achieved = done_at[b]
        assert final and achieved
        assert rm[b] == pytest.approx(3 * 0.16 + 1.0)  # wood, table, pickaxe, then the goal


def test_ended_sub_envs_start_on_fresh_worlds_from_the_pool_and_it_refills():
    # 2 sub-envs truncated after 3 steps, a pool of 3: the resets at steps 3, 7 and 11 (the
    # step after each end) take 2 worlds each, so the pool is refilled twice; every reset
    # row must start on a new, unseen world
    env = CraftaxVectorEnv([_task("collect_wood", max_steps=3)] * 2, reset_pool=3)
    env.reset(seed=0)
    maps = [m.tobytes() for m in np.asarray(env._carry[0].map)]
    resets = 0
    for t in range(12):
        *_, term, trunc, info = env.step(np.zeros(2, int))  # noop
        state = jax.device_get(env._carry[0])
        fresh = info["larm_event"] == -1
        assert fresh.all() if t % 4 == 3 else not fresh.any(), (t, info["larm_event"])
        for b in np.flatnonzero(fresh):
            assert state.timestep[b] == 0 and not state.achievements[b].any()
            assert info["larm_state"][b] == 0
            maps.append(state.map[b].tobytes())
            resets += 1
    assert resets == 6 and len(set(maps)) == len(maps)  # no world dealt twice
    assert int(env._carry[4]) == 2  # taken from the last refill


@pytest.mark.slow  # 1 min compiling a Craftax step of its own; XLand's ablation modes are CI's
def test_baseline_variant_pays_no_rm_reward_and_hides_the_embedding():
    env = CraftaxVectorEnv([_task("collect_wood")] * 2, variant="baseline")
    obs, _ = env.reset(seed=0)
    assert obs["obs"].shape == (2, 1345) and not obs["larm"].any()
    for _ in range(30):
        obs, reward, *_, info = env.step(np.full(2, 5))  # "do", whatever is ahead
        assert not info["reward_rm"].any() and not obs["larm"].any()


def test_untraceable_and_non_boolean_labeling_functions_name_the_task():
    larm, _ = reference_larm("collect_wood")
    py_if = "def collect_wood(state):\n    if state.inventory.wood > 0:\n        return True\n" \
            "    return False\n"
    with pytest.raises(CraftaxTaskError, match="task collect_wood: .*cannot be traced by JAX"):
        CraftaxVectorEnv([_task("collect_wood", larm, py_if)])
    counts = "def collect_wood(state):\n    return state.inventory.wood\n"
    with pytest.raises(CraftaxTaskError, match="returns int32"):
        CraftaxVectorEnv([_task("collect_wood", larm, counts)])
    task = TASKS["collect-stone"]
    diags = task.kind.extra_checks(task, larm, py_if)
    assert [d.code for d in diags] == ["labeling-trace-error"]


def test_task_set_errors_name_the_file_the_task_and_the_problem(tmp_path):
    def write(body: str):
        path = tmp_path / "bad.yaml"
        path.write_text("name: bad\nfamily: craftax\ntasks:\n" + body)
        return str(path)

    with pytest.raises(TaskSetError, match=r"bad.yaml.*t1.*goal 'eat_cow'"):
        load_taskset(write("  - {id: t1, goal: eat_cow}\n"))
    with pytest.raises(TaskSetError, match=r"t2.*Craftax-Symbolic-v1.*full Craftax is not"):
        load_taskset(write("  - {id: t2, goal: collect_wood, env: Craftax-Symbolic-v1}\n"))
    with pytest.raises(TaskSetError, match=r"t3.*max_steps must be an integer"):
        load_taskset(write("  - {id: t3, goal: collect_wood, max_steps: -4}\n"))
    with pytest.raises(TaskSetError, match=r"t4.*missing 'goal'"):
        load_taskset(write("  - {id: t4}\n"))


def test_the_single_env_ends_on_death_without_success():
    env = CraftaxEnv("collect_diamond", max_steps=10_000)
    env.reset(seed=0)
    for t in range(2000):  # sleeping-free noops: thirst and hunger kill by ~400 steps
        _, reward, terminated, truncated, _ = env.step(0)
        if terminated or truncated:
            break
    assert terminated and not truncated and reward == 0
    assert int(env.state.player_health) <= 0


def test_samples_reach_late_links_of_the_chain():
    task = TASKS["collect-diamond"]
    samples = task.samples(16, seed=0)
    assert len(samples) == 16
    late = [s for (s,) in samples if s.achievements[ACHIEVEMENTS.index("collect_iron")]]
    assert late  # not only random-walk states: the labeling checks see iron and beyond


# Slow (about 4 minutes on 2 cores): CI keeps `harness run` end to end on XLand
# (tests/test_pipeline.py) and Craftax's env, LARM, solver and generation loop here.
@pytest.mark.slow
def test_harness_run_smoke_on_the_diamond_task_reports_achievements(local_ray, tmp_path):
    import json

    from typer.testing import CliRunner

    from harness.cli import app

    result = CliRunner().invoke(app, ["run", "--taskset", "craftax-diamond", "--budget", "smoke",
                                      "--out", str(tmp_path / "out"), "--tracking-uri",
                                      f"sqlite:///{tmp_path}/mlflow.db"])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["verified"] == "1/1" and summary["correctness"]["fully_correct"] == 1.0
    train = summary["variants"]["full"]["train"]
    assert 0.0 <= train["success"]["point"] <= 1.0
    shares = train["achievements"]["collect-diamond"]
    assert shares and set(shares) <= set(ACHIEVEMENTS)
    assert all(0 < v <= 1 for v in shares.values())


@pytest.mark.slow
def test_ppo_trains_and_evaluates_on_craftax_with_achievements(local_ray, tmp_path, embedder):
    from harness.eval.rollout import evaluate
    from harness.rl.config import TrainConfig
    from harness.rl.train import train

    seen = []
    cfg = TrainConfig(taskset="craftax-chains", algo="ppo", steps=2 * 768, out=str(tmp_path),
                      checkpoint_every=100, overrides={"num_envs": 6, "rollout_steps": 128})
    result = train(cfg, progress=False, on_iteration=seen.append)
    assert [m["env_steps"] for m in seen] == [768, 1536]
    ev = evaluate(result["policy"], split="held-out", seeds=(0,), episodes=2,
                  max_steps=300, progress=False, embedder=embedder)
    (res,) = ev.results
    assert res.task_id == "collect-diamond" and len(res.achievements) == 2
    assert set(a for e in res.achievements for a in e) <= set(ACHIEVEMENTS)
    assert set(res.progress()) == {f"u{i}" for i in range(11)}


def test_the_generation_loop_reports_an_untraceable_function_and_takes_the_repair():
    from harness.generation.loop import GenerationConfig, generate_tasks
    from harness.larm.text import write_larm
    from llm_serving import ReplayBackend

    task = TASKS["collect-stone"]
    ref = task.reference()
    rm = write_larm(ref.larm.with_instructions({}))
    python_if = ref.labeling_source.replace(
        "def collect_wood(state):\n    return state.achievements[0]",
        "def collect_wood(state):\n    if state.achievements[0]:\n        return True\n"
        "    return False")
    assert python_if != ref.labeling_source
    states = list(ref.larm.referenced_states)
    backend = ReplayBackend([
        f"```plaintext\n{rm}```", "NO CHANGES NEEDED",
        f"```python\n{python_if}```", f"```python\n{ref.labeling_source}```",
        "NO CHANGES NEEDED", "\n".join(f"{s}: do step {s}" for s in states)])
    result = generate_tasks([task], backend, GenerationConfig(rounds=1, repairs=1))[task.id]
    labeling = [[i["code"] for i in r["items"]] for r in result.transcript
                if r["kind"] == "diagnostics" and r["phase"] == "labeling"]
    assert "labeling-trace-error" in labeling[0]
    assert result.status == "verified" and backend.answers == []
    prompts = [m["content"] for r in result.transcript if r["kind"] == "prompt"
               for m in r["messages"]]
    assert any("state.achievements" in p and "Craftax-Classic" in p for p in prompts)


@pytest.mark.slow  # CI keeps the embedded model's whole loop on XLand (test_llm_serving)
def test_the_embedded_model_runs_the_whole_loop_on_the_diamond_task(local_ray, tmp_path):
    from harness.generation.loop import GenerationConfig
    from harness.generation.runner import generate

    ts = load_taskset("craftax-diamond")
    short = GenerationConfig(rounds=1, repairs=0, max_tokens_rm=64, max_tokens_critic=16,
                             max_tokens_labeling=24, max_tokens_instructions=24, samples=4)
    [summary] = generate(ts, ["smollm2-135m"], str(tmp_path), short, workers=0,
                         progress=False)
    assert sorted(summary.written) == ["collect-diamond"] and summary.failed == {}


#: A short PPO run on the diamond task: 32 envs x 64 steps, lr 3e-4 (craftax_chain.py's
#: settings, whose 500k-step runs collect wood in every evaluated episode), 60k env steps;
#: then 64 episodes of at most 300 steps each.
SHORT_CRAFTAX = {"num_envs": 32, "rollout_steps": 64, "lr": 3e-4}
STEPS, EPISODES, MAX_STEPS = 60_000, 64, 300


def test_a_short_ppo_run_collects_wood_more_often_than_its_untrained_module(local_ray,
                                                                             tmp_path):
    """The Craftax learning check CI keeps: PPO + the reference LARM on craftax-diamond for a
    few tens of thousands of env steps; rolled out as `harness evaluate` does (actions
    sampled), the trained policy reaches the chain's first link (the env's own collect_wood
    achievement) in more episodes than the same module untrained, a near-uniform policy: 0.73
    against 0.47 of 64 episodes when this was written (place_table 0.44 against 0.06), so
    the margin of 0.1 asserted is three standard errors of the difference below it. About
    100 s on 2 cores."""
    from harness.eval.rollout import evaluate
    from harness.rl.policy import PolicySpec, export_policy
    from harness.rl.train import TrainConfig, build_algorithm, train, trained_module

    cfg = TrainConfig(taskset="craftax-diamond", algo="ppo", variant="full", steps=STEPS,
                      seed=0, out=str(tmp_path), checkpoint_every=10**6,
                      overrides=SHORT_CRAFTAX)
    untrained, _ = build_algorithm(cfg)
    folder = export_policy(trained_module(untrained),
                           PolicySpec(algo="ppo", taskset="craftax-diamond",
                                      overrides=SHORT_CRAFTAX), str(tmp_path / "untrained"))
    untrained.stop()
    trained = train(cfg, progress=False)["policy"]
    wood = {}
    for name, path in (("untrained", folder), ("trained", trained)):
        ev = evaluate(path, split="train", seeds=(0,), episodes=EPISODES,
                      max_steps=MAX_STEPS, progress=False)
        (result,) = ev.results
        wood[name] = result.achieved().get("collect_wood", 0.0)
    assert wood["trained"] >= wood["untrained"] + 0.1, wood
