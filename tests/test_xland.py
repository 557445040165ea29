"""XLand-MiniGrid: our ruleset generator, descriptions, the reference compiler, the vector env
against a one-env-at-a-time reference, and solved episodes of every task set."""

from __future__ import annotations

import bz2
import os
import pickle

import jax
import numpy as np
import pytest

from harness.envs.product import LARMWrapper
from harness.envs.xland import (
    XLandEnv,
    XLandTask,
    XLandTaskError,
    XLandVectorEnv,
    xland_state,
)
from harness.envs.xland_rules import (
    Goal,
    Rule,
    Ruleset,
    RulesetError,
    Tile,
    describe_ruleset,
    production_chain,
    read_benchmark,
    write_benchmark,
)
from harness.envs.xland_reference import compile_ruleset
from harness.envs.xland_solver import SolverError, solve
from harness.larm.labeling import XLAND, load_labeling
from harness.larm.runtime import compile_larm
from harness.larm.verifier import verify
from tasksets.registry import load_taskset
from tasksets.xland_generator import (
    SETTINGS,
    SHIPPED,
    ZEROSHOT,
    generate_benchmark,
    generate_zeroshot,
    shipped_path,
)

DIM = 8


def _task(task_id: str, ruleset: Ruleset, dim: int = DIM) -> XLandTask:
    ref = compile_ruleset(ruleset)
    n = len(compile_larm(ref.larm).states)
    emb = np.random.default_rng(abs(hash(task_id)) % 2**32).normal(size=(n, dim))
    return XLandTask(task_id, ruleset, ref.larm, ref.labeling_source, emb.astype(np.float32))


def _set_tasks(*names: str) -> list:
    return [t for name in names for t in load_taskset(name).tasks]


# ---------------------------------------------------------------- generator and files

def test_generator_is_deterministic_by_seed_and_seeds_differ():
    assert generate_benchmark("medium", 30, 7) == generate_benchmark("medium", 30, 7)
    assert generate_benchmark("medium", 30, 7) != generate_benchmark("medium", 30, 8)


def test_shipped_files_are_what_the_generator_writes():
    for name, (level, n, seed) in SHIPPED.items():
        assert read_benchmark(shipped_path(name)) == generate_benchmark(level, n, seed), name
    name, seed = ZEROSHOT
    assert read_benchmark(shipped_path(name)) == generate_zeroshot(seed)[0]


@pytest.mark.parametrize("level", list(SETTINGS))
def test_generated_rulesets_follow_their_level(level):
    s = SETTINGS[level]
    for r in generate_benchmark(level, 200, 11):
        chain = production_chain(r)
        all_tiles = [t for rule in r.rules for t in (*rule.inputs, rule.product)] + \
            list(r.goal.tiles)
        assert len(set(r.init_tiles)) == len(r.init_tiles)
        assert r.goal.kind in ("hold", "near", "tile_near")
        assert len(r.rules) - len(chain) <= s.max_distractor_rules
        # the chain is at most chain_depth deep: every product's inputs are placed or made
        depth = {t: 0 for t in r.init_tiles}
        for product, rule in chain:
            depth[product] = 1 + max(depth[t] for t in rule.inputs)
        assert max([depth[t] for t in r.goal.tiles]) <= s.chain_depth
        # produced tiles are never placed: "the tile exists" means "it was made"
        assert not {p for p, _ in chain} & set(r.init_tiles)
        assert set(all_tiles) - {p for p, _ in chain} - {rule.product for rule in r.rules} \
            <= set(r.init_tiles)


def test_upstream_pickles_are_read_by_an_unpickler_that_builds_arrays_only(tmp_path):
    from xminigrid.benchmarks import save_bz2_pickle

    rulesets = generate_benchmark("small", 5, 3)
    write_benchmark(rulesets, str(tmp_path / "b.npz"))  # ours: .npz, no pickle inside
    with np.load(tmp_path / "b.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for protocol in (2, 4, -1):  # upstream saves with xminigrid's save_bz2_pickle
        save_bz2_pickle(arrays, str(tmp_path / f"up{protocol}.bz2"), protocol=protocol)
        assert read_benchmark(str(tmp_path / f"up{protocol}.bz2")) == rulesets
    assert read_benchmark(str(tmp_path / "b.npz")) == rulesets


def test_a_benchmark_pickle_that_would_run_code_is_refused_before_it_runs(tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    evil = tmp_path / "evil.bz2"
    with bz2.open(evil, "wb") as f:
        pickle.dump({"goals": Exploit()}, f)
    with pytest.raises(RulesetError, match="names posix.system.*only build numpy arrays"):
        read_benchmark(str(evil))
    assert not marker.exists()
    with pytest.raises(RulesetError, match="write_benchmark|\\.npz"):
        write_benchmark(generate_benchmark("small", 2, 3), str(tmp_path / "x.bz2"))


def test_broken_benchmark_files_are_named(tmp_path):
    junk = tmp_path / "junk.bz2"
    junk.write_bytes(b"not bz2 at all")
    with pytest.raises(RulesetError, match="junk.bz2.*not an xminigrid benchmark"):
        read_benchmark(str(junk))
    bad = tmp_path / "bad.bz2"
    with bz2.open(bad, "wb") as f:
        pickle.dump({"goals": np.zeros((1, 5), np.uint8) + 99,
                     "rules": np.zeros((1, 1, 7), np.uint8),
                     "init_tiles": np.zeros((1, 1, 2), np.uint8),
                     "num_rules": np.zeros(1)}, f)
    with pytest.raises(RulesetError, match="bad.bz2, ruleset 0.*goal encoding"):
        read_benchmark(str(bad))
    with pytest.raises(RulesetError, match="out of range"):
        read_benchmark(shipped_path("trivial-256.npz"), [256])


def test_description_names_goal_every_rule_and_object_with_spelled_out_directions():
    r = Ruleset(Goal("tile_near", (Tile(3, 1), Tile(7, 3)), "up"),
                (Rule("hold", (Tile(4, 2),), Tile(3, 1)),
                 Rule("near", (Tile(5, 5),), Tile(11, 6), "left")),  # a distractor
                (Tile(4, 2), Tile(7, 3), Tile(5, 5)))
    text = describe_ruleset(r)
    assert "the blue key is directly above (one row up from) the red ball" in text
    assert "pick up the green square, it turns into a red ball" in text
    assert "yellow pyramid is directly left of you" in text  # distractors are described too
    assert "Objects in the room: green square, blue key, yellow pyramid." in text
    assert "up is towards the top row" in text


# ---------------------------------------------------------------- reference compiler

def test_reference_larms_of_a_thousand_tasks_verify_clean_and_trace():
    rulesets = read_benchmark(shipped_path("medium-2k.npz"), range(1000))
    for i, r in enumerate(rulesets):
        ref = compile_ruleset(r)
        lab = load_labeling(ref.labeling_source, ref.larm.events, XLAND)
        diags = verify(ref.larm, lab.names) + lab.diagnostics
        assert not diags, (i, [d.message for d in diags])
        assert len(ref.larm.states) == len(production_chain(r)) + 2


def test_reference_instructions_follow_the_chain():
    r = Ruleset(Goal("near", (Tile(3, 1),), "left"),
                (Rule("tile_near", (Tile(4, 2), Tile(7, 3)), Tile(3, 1)),),
                (Tile(4, 2), Tile(7, 3)))
    larm = compile_ruleset(r).larm
    assert dict(larm.instructions) == {
        "u0": "Put the green square next to the blue key",
        "u1": "Position yourself to the right of the red ball", "u2": "Task complete"}
    assert larm.final_states == ("u2",)


# ---------------------------------------------------------------- envs

def _solved(task, seeds=range(5)):
    """(seed, actions) solving ``task``'s episode from reset(seed), or None."""
    env = XLandEnv(task.ruleset, task.env)
    for seed in seeds:
        env.reset(seed=seed)
        try:
            return seed, solve(env)
        except SolverError:
            continue
    return None


def _replay(task, seed, actions):
    ref = compile_ruleset(task.ruleset)
    lab = load_labeling(ref.labeling_source, ref.larm.events, XLAND)
    n = len(compile_larm(ref.larm).states)
    env = LARMWrapper(XLandEnv(task.ruleset, task.env), ref.larm, lab,
                      np.zeros((n, 4), np.float32), task_id=task.id, label_args=xland_state)
    env.reset(seed=seed)
    finals = []
    for a in actions:
        *_, terminated, truncated, info = env.step(a)
        finals.append(info["larm_final"])
    return info, finals, terminated


@pytest.mark.parametrize("task", [t for t in _set_tasks("xland-10")] +
                         list(load_taskset("xland-zeroshot").tasks[:3]), ids=lambda t: t.id)
def test_reference_larm_is_final_exactly_when_a_solved_episode_succeeds(task):
    found = _solved(task)
    assert found is not None, f"{task.id}: the scripted solver found no solution in 5 layouts"
    info, finals, terminated = _replay(task, *found)
    assert terminated and info["success"], task.id
    assert finals[-1] and not any(finals[:-1]), task.id


@pytest.mark.slow
@pytest.mark.parametrize("task", list(load_taskset("xland-zeroshot").tasks[3:]),
                         ids=lambda t: t.id)
def test_every_held_out_zeroshot_task_has_a_solved_episode_that_ends_final(task):
    test_reference_larm_is_final_exactly_when_a_solved_episode_succeeds(task)


@pytest.mark.slow
def test_xland_1000_sample_solved_episodes_end_final_exactly_at_success():
    tasks = load_taskset("xland-1000").tasks[:100:4]
    solved = 0
    for task in tasks:
        found = _solved(task)
        if found is None:  # the script gives up on some layouts: counted below, not hidden
            continue
        solved += 1
        info, finals, terminated = _replay(task, *found)
        assert terminated and info["success"] and finals[-1] and not any(finals[:-1]), task.id
    assert solved >= 0.9 * len(tasks)


def test_vector_env_matches_one_env_at_a_time_reference_on_the_same_actions():
    tasks = [_task(t.id, t.ruleset) for t in _set_tasks("xland-5")] + \
        [_task(t.id, t.ruleset) for t in load_taskset("xland-zeroshot").tasks[:3]]
    venv = XLandVectorEnv(tasks, reset_slots=(2, 4))
    obs, infos = venv.reset(seed=3)
    rng = np.random.default_rng(0)
    plans, refs = [], []
    for b, task in enumerate(tasks):
        single = XLandEnv(task.ruleset)
        single.reset(options={"timestep": venv.timestep(b)})
        try:
            plan = solve(single)  # progress through the LARM, not only u0
        except SolverError:
            plan = []
        plans.append(plan + list(rng.integers(0, 6, 80 - len(plan))))
        lab = load_labeling(task.labeling_source, task.larm.events, XLAND)
        ref = LARMWrapper(XLandEnv(task.ruleset), task.larm, lab, task.embeddings,
                          task_id=task.task_id, label_args=xland_state)
        ref_obs, _ = ref.reset(options={"timestep": venv.timestep(b)})
        np.testing.assert_array_equal(ref_obs["obs"], obs["obs"][b])
        np.testing.assert_allclose(ref_obs["larm"], obs["larm"][b])
        refs.append(ref)
    assert sum(len(p) > 0 for p in plans) >= 6
    alive = np.ones(len(tasks), bool)
    progressed = np.zeros(len(tasks), bool)
    for t in range(80):
        obs, reward, term, trunc, infos = venv.step(np.array([p[t] for p in plans]))
        for b, ref in enumerate(refs):
            if not alive[b]:
                continue
            r_obs, r_reward, r_term, r_trunc, r_info = ref.step(plans[b][t])
            states = compile_larm(tasks[b].larm).states
            assert states[infos["larm_state"][b]] == r_info["larm_state"], (b, t)
            assert infos["reward_rm"][b] == pytest.approx(r_info["reward_rm"])
            assert reward[b] == pytest.approx(r_reward, abs=1e-6)
            assert (term[b], trunc[b]) == (r_term, r_trunc)
            assert bool(infos["larm_final"][b]) == r_info["larm_final"]
            np.testing.assert_array_equal(obs["obs"][b], r_obs["obs"])
            np.testing.assert_allclose(obs["larm"][b], r_obs["larm"])
            progressed[b] |= infos["larm_state"][b] != 0
            alive[b] = not (r_term or r_trunc)
    assert progressed.sum() >= 6  # the comparison covered real LARM progress
    assert (~alive).sum() >= 5  # and episodes that ended


def test_vector_env_autoresets_on_the_next_step_and_starts_the_larm_over():
    task = _task("t", load_taskset("xland-1").tasks[0].ruleset)
    venv = XLandVectorEnv([task, task])
    venv.reset(seed=0)
    single = XLandEnv(task.ruleset)
    single.reset(options={"timestep": venv.timestep(0)})
    plan = solve(single)
    for a in plan:
        obs, reward, term, trunc, infos = venv.step(np.array([a, 2]))
    assert term[0] and infos["success"][0] and infos["larm_final"][0] and not term[1]
    obs, reward, term, trunc, infos = venv.step(np.array([0, 2]))
    assert infos["larm_state"][0] == 0 and infos["larm_event"][0] == -1
    assert reward[0] == 0 and not term[0]
    np.testing.assert_allclose(obs["larm"][0], task.embeddings[0])


def test_every_task_of_every_xland_set_steps_in_one_vector_env_and_random_play_stays_short():
    tasks = [_task(t.id, t.ruleset) for t in
             _set_tasks("xland-10", "xland-zeroshot", "xland-1000")]
    venv = XLandVectorEnv(tasks)
    obs, _ = venv.reset(seed=0)
    assert obs["obs"].shape == (len(tasks), 6, 5, 2)  # the 5x5 view and the heading row
    rng = np.random.default_rng(1)
    for _ in range(15):
        obs, reward, term, trunc, infos = venv.step(rng.integers(0, 6, len(tasks)))
        assert venv.observation_space.contains(obs)
        # the LARM is final only where the env succeeded on this very step
        assert not np.any(infos["larm_final"] & ~infos["success"])
    assert len(venv.labels.groups) <= 24  # 1,036 tasks share a handful of traced functions


@pytest.mark.parametrize("variant", [  # each compiles a step of its own; CI keeps baseline,
    pytest.param("no-rm-reward", marks=pytest.mark.slow),  # which drops both parts
    pytest.param("no-embedding", marks=pytest.mark.slow), "baseline"])
def test_vector_env_ablation_modes_keep_shapes_and_drop_their_part(variant):
    task = _task("t", load_taskset("xland-1").tasks[0].ruleset)
    venv = XLandVectorEnv([task], variant=variant)
    obs, _ = venv.reset(seed=0)
    single = XLandEnv(task.ruleset)
    single.reset(options={"timestep": venv.timestep(0)})
    rm_total = 0.0
    for a in solve(single):
        obs, reward, term, trunc, infos = venv.step(np.array([a]))
        assert obs["larm"].shape == (1, DIM)
        rm_total += float(infos["reward_rm"][0])
        assert reward[0] == pytest.approx(infos["reward_env"][0] + infos["reward_rm"][0])
    assert infos["larm_final"][0]
    assert (rm_total > 0) == (variant == "no-embedding")
    assert (np.abs(obs["larm"]).sum() > 0) == (variant == "no-rm-reward")


def test_broken_tasks_are_named():
    ruleset = load_taskset("xland-1").tasks[0].ruleset
    good = _task("fine", ruleset)
    broken = XLandTask("broken-task", ruleset, good.larm,
                       "import os\n" + good.labeling_source, good.embeddings)
    with pytest.raises(XLandTaskError, match="task broken-task: .*import"):
        XLandVectorEnv([good, broken])
    missing = XLandTask("missing-fn", ruleset, good.larm, "def other(state):\n    return True\n",
                        good.embeddings)
    with pytest.raises(XLandTaskError, match="task missing-fn: .*no admitted labeling function"):
        XLandVectorEnv([missing])
    wrong = XLandTask("wrong-emb", ruleset, good.larm, good.labeling_source, good.embeddings[:1])
    with pytest.raises(XLandTaskError, match="task wrong-emb: embeddings must be"):
        XLandVectorEnv([wrong])
    scalar = XLandTask("not-bool", ruleset, good.larm, good.labeling_source.replace(
        "return on_grid | held", "return state.grid"), good.embeddings)
    with pytest.raises(XLandTaskError, match=r"task not-bool: labeling function made_\w+ "
                                             r"returns uint8\[9, 9, 2\], not one boolean"):
        XLandVectorEnv([scalar])
    untraceable = XLandTask("py-if", ruleset, good.larm, good.labeling_source.replace(
        "return on_grid | held", "return True if on_grid else held"), good.embeddings)
    with pytest.raises(XLandTaskError, match="task py-if: .* cannot be traced by JAX"):
        XLandVectorEnv([untraceable])


def test_single_env_is_a_gymnasium_env():
    from gymnasium.utils.env_checker import check_env

    env = XLandEnv(load_taskset("xland-1").tasks[0].ruleset)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6, 5, 2) and env.state.grid.shape == (9, 9, 2)
    assert isinstance(env.state.grid, jax.Array)


def test_the_observation_shows_the_heading_and_the_pocket_the_view_hides():
    """Row 5 of the observation: (HEADING_TILE + direction, 0), then the pocket's (tile,
    colour); the 5x5 view above it is xminigrid's own."""
    from harness.envs.xland import HEADING_TILE
    from harness.envs.xland_solver import solve

    ruleset = load_taskset("xland-1").tasks[0].ruleset
    scout = XLandEnv(ruleset)
    scout.reset(seed=0)
    for action in (1, 1, 1, 1):
        scout.step(action)
    actions = [1, 1, 1, 1] + solve(scout)  # replayed below on the same episode
    env = XLandEnv(ruleset)
    env.reset(seed=0)
    headings, pockets = set(), set()
    for action in actions:
        obs, *_ = env.step(action)
        np.testing.assert_array_equal(obs[:5], np.asarray(env.timestep.observation))
        assert obs[5, 0, 0] == HEADING_TILE + int(env.state.agent.direction)
        assert obs[5, 0, 1] == 0 and not obs[5, 2:].any()
        np.testing.assert_array_equal(obs[5, 1], np.asarray(env.state.agent.pocket))
        headings.add(int(obs[5, 0, 0]))
        pockets.add(tuple(obs[5, 1].tolist()))
    assert len(headings) == 4  # four right turns: every heading shown
    assert len(pockets) > 1  # the solver picks something up: the pocket shows it
