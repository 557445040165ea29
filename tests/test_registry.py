"""The task-set registry: every shipped set loads and means what its YAML says; broken
definitions end as a TaskSetError that names the file and the task."""

import itertools
import json
import os

import numpy as np
import pytest

from harness import families
from harness.envs.xland_rules import read_benchmark, write_benchmark
from harness.larm.diagnostics import has_errors
from harness.larm.labeling import METAWORLD, MINIGRID, check_source
from harness.larm.verifier import verify
from tasksets import registry
from tasksets.registry import SPLITS, TaskSetError, list_tasksets, load_taskset

REFERENCE = os.path.join(registry.HERE, "reference")
MEDIUM = os.path.join(registry.HERE, "xland", "medium-2k.npz")
PAPER_SETS = [n for n in list_tasksets() if n.endswith("-paper")]
LOADABLE = [n for n in list_tasksets() if not n.endswith("-paper")]


def _specs(name):
    return [json.dumps(t.spec, sort_keys=True) for t in load_taskset(name).tasks]


@pytest.fixture
def fresh_cache():
    """The registry caches loaded files by path: start and end each test without it."""
    registry._load.cache_clear()
    yield
    registry._load.cache_clear()


def test_the_expected_sets_are_registered():
    assert {"xland-1", "xland-3", "xland-5", "xland-10", "xland-zeroshot", "xland-1000",
            "minigrid-doorkey", "minigrid-hard", "minigrid-sequence",
            "metaworld-5"} <= set(LOADABLE)
    assert {"xland-1-paper", "xland-3-paper", "xland-5-paper", "xland-10-paper"} <= \
        set(PAPER_SETS)


@pytest.mark.parametrize("name", LOADABLE)
def test_registered_set_loads_with_unique_ids_and_known_splits(name):
    ts = load_taskset(name)
    assert ts.name == name and ts.description and ts.tasks
    ids = [t.id for t in ts.tasks]
    assert len(ids) == len(set(ids))
    assert {t.split for t in ts.tasks} <= set(SPLITS)
    assert len(ts.split("train")) + len(ts.split("held-out")) == len(ts.tasks)
    assert ts.task(ids[-1]).id == ids[-1]
    for t in ts.tasks:
        assert t.mission and t.env and t.family in families.names() and t.api


def test_unknown_split_and_task_id_are_task_set_errors():
    ts = load_taskset("xland-3")
    with pytest.raises(TaskSetError, match="unknown split"):
        ts.split("test")
    with pytest.raises(TaskSetError, match="no task 'nope'"):
        ts.task("nope")
    with pytest.raises(TaskSetError, match="unknown task set 'nope'"):
        load_taskset("nope")


def test_xland_sets_are_nested_in_order():
    chain = [_specs(n) for n in ("xland-1", "xland-3", "xland-5", "xland-10")]
    assert [len(c) for c in chain] == [1, 3, 5, 10]
    for small, big in itertools.pairwise(chain):
        assert big[:len(small)] == small
    assert len(set(chain[-1])) == 10


def test_xland_zeroshot_held_out_tasks_pair_two_train_skills_in_both_orders():
    """Each held-out task makes the products of exactly two train tasks with their own rules
    and puts them next to each other (the relation every train goal asks for): every ordered
    pair of train skills once, and never a train task's goal."""
    from harness.envs.xland_rules import Goal

    tile_near = Goal("tile_near", ()).encode()[0]
    ts = load_taskset("xland-zeroshot")
    train, held = ts.split("train"), ts.split("held-out")
    assert len(train) == 4 and len(held) == 4 * 3
    skill = {}  # the one rule of a train task -> its index
    for i, t in enumerate(train):
        (rule,) = t.spec["rules"]
        assert t.spec["goal"][0] == tile_near, t.id
        skill[json.dumps(rule)] = i
    pairs = []
    for t in held:
        rules = [skill[json.dumps(r)] for r in t.spec["rules"]]  # a KeyError: not a skill
        assert len(rules) == 2 and rules[0] != rules[1], t.id
        goal = t.spec["goal"]
        assert goal[0] == tile_near and goal not in [u.spec["goal"] for u in train], t.id
        assert t.id == f"zeroshot-T{rules[0] + 1}xT{rules[1] + 1}"
        pairs.append(tuple(rules))
    assert sorted(pairs) == [(i, j) for i in range(4) for j in range(4) if i != j]


def test_xland_1000_has_1000_distinct_tasks():
    ts = load_taskset("xland-1000")
    assert len(ts.tasks) == 1000
    assert len(set(_specs("xland-1000"))) == 1000


def test_xland_reference_is_compiled_from_the_ruleset():
    task = load_taskset("xland-1").tasks[0]
    ref = task.reference()
    assert "def " in ref.labeling_source and ref.larm.events
    assert not has_errors(verify(ref.larm))


@pytest.mark.parametrize("name, policy", [("minigrid-doorkey", MINIGRID),
                                          ("minigrid-hard", MINIGRID),
                                          ("minigrid-sequence", MINIGRID),
                                          ("metaworld-5", METAWORLD)])
def test_reference_larms_verify_against_their_labeling_functions(name, policy):
    for task in load_taskset(name).tasks:
        ref = task.reference()
        _, functions, diags = check_source(ref.labeling_source, policy)
        assert not has_errors(diags), (task.id, diags)
        found = verify(ref.larm, labeling_functions=list(functions))
        assert not has_errors(found), (task.id, [d.message for d in found])


@pytest.mark.parametrize("name", PAPER_SETS)
def test_paper_set_without_the_official_file_says_how_to_get_it(name, tmp_path, monkeypatch,
                                                               fresh_cache):
    monkeypatch.setenv("XLAND_MINIGRID_DATA", str(tmp_path))
    with pytest.raises(TaskSetError) as e:
        load_taskset(name)
    assert "medium-1m" in str(e.value) and "XLAND_MINIGRID_DATA" in str(e.value)
    assert f"{name}.yaml" in str(e.value)


def test_paper_set_loads_from_the_official_file(tmp_path, monkeypatch, fresh_cache):
    from tasksets.xland_generator import generate_benchmark

    from xminigrid.benchmarks import save_bz2_pickle

    path = tmp_path / "medium_1m_v3"  # upstream's format: a bz2 pickle of the arrays
    write_benchmark(generate_benchmark("medium", 861, 5), str(tmp_path / "ours.npz"))
    with np.load(tmp_path / "ours.npz") as z:
        save_bz2_pickle({k: z[k] for k in z.files}, str(path))
    monkeypatch.setenv("XLAND_MINIGRID_DATA", str(tmp_path))
    ts = load_taskset("xland-10-paper")
    indices = [212, 197, 260, 859, 594, 571, 602, 751, 660, 616]
    assert [t.id for t in ts.tasks] == [f"medium-1m-{i}" for i in indices]
    assert [t.ruleset for t in ts.tasks] == read_benchmark(str(path), indices)


# ---------------------------------------------------------------- broken definitions

def _doorkey(**fields):
    task = {"id": "t1", "env": "MiniGrid-DoorKey-5x5-v0", "mission": "open the door",
            "larm": os.path.join(REFERENCE, "minigrid", "doorkey.rm"),
            "labels": os.path.join(REFERENCE, "minigrid", "doorkey_labels.py")}
    task.update(fields)
    return {k: v for k, v in task.items() if v is not None}


def _write(tmp_path, data, name="broken.yaml"):
    import yaml

    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _xland(index, benchmark=MEDIUM):
    return {"name": "x", "family": "xland", "benchmark": str(benchmark),
            "tasks": [{"id": "t1", "ruleset": index}]}


def test_a_valid_file_by_path_loads(tmp_path):
    path = _write(tmp_path, {"name": "ok", "family": "minigrid", "tasks": [_doorkey()]})
    ts = load_taskset(str(path))
    assert ts.name == "ok" and ts.task("t1").reference().larm.events


@pytest.mark.parametrize("data, message", [
    ({"family": "minigrid", "tasks": [_doorkey(mission=None)]}, "missing 'mission'"),
    ({"family": "minigrid", "tasks": [_doorkey(mission="")]}, "missing 'mission'"),
    ({"family": "craftium", "tasks": [_doorkey()]}, "family 'craftium' is not one of"),
    ({"family": "minigrid", "tasks": [_doorkey(split="test")]}, "split 'test' is not one of"),
    ({"family": "minigrid", "tasks": [_doorkey(), _doorkey()]}, "duplicate task id 't1'"),
    ({"family": "minigrid", "tasks": [_doorkey(larm="nope/missing.rm")]},
     "reference LARM file 'nope/missing.rm' does not exist"),
    ({"family": "minigrid", "tasks": [_doorkey(labels="missing_labels.py")]},
     "labeling file 'missing_labels.py' does not exist"),
    (_xland(5000), "ruleset 5000 out of range"),
    (_xland(-1), "ruleset -1 out of range"),
    (_xland("first"), "'ruleset' must be an index"),
])
def test_broken_task_names_the_file_and_the_task(tmp_path, data, message):
    path = _write(tmp_path, data)
    with pytest.raises(TaskSetError) as e:
        load_taskset(str(path))
    assert message in str(e.value)
    assert str(path) in str(e.value) and "task t1" in str(e.value)


def test_benchmark_that_is_not_a_benchmark(tmp_path):
    junk = tmp_path / "junk.bz2"
    junk.write_bytes(os.urandom(512))
    path = _write(tmp_path, _xland(0, junk))
    with pytest.raises(TaskSetError) as e:
        load_taskset(str(path))
    assert "not an xminigrid benchmark file" in str(e.value)
    assert str(path) in str(e.value) and "task t1" in str(e.value) and str(junk) in str(e.value)


def test_non_mapping_task_names_its_position(tmp_path):
    path = _write(tmp_path, {"family": "minigrid", "tasks": [_doorkey(), "doorkey-6x6"]})
    with pytest.raises(TaskSetError) as e:
        load_taskset(str(path))
    assert f"{path}, task 1" in str(e.value) and "must be a mapping, got str" in str(e.value)


@pytest.mark.parametrize("text, message", [
    ("name: x\ntasks: [{id: a, env: b\n  - oops: [\n", "not valid YAML"),
    ("- just\n- a list\n", "expected a mapping"),
    ("name: x\ntasks: []\n", "has no tasks"),
])
def test_broken_file_names_the_file(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(TaskSetError) as e:
        load_taskset(str(path))
    assert message in str(e.value) and str(path) in str(e.value)


@pytest.mark.parametrize("content", [b"STATES: u0\nTRANSITION_FUNCTION:\n(u0, x -> u0\n",
                                     b"\xff\xfe\x00 not text"])
def test_corrupt_reference_larm_is_an_error_naming_the_task(tmp_path, content):
    rm = tmp_path / "corrupt.rm"
    rm.write_bytes(content)
    path = _write(tmp_path, {"family": "minigrid", "tasks": [_doorkey(larm="corrupt.rm")]})
    task = load_taskset(str(path)).task("t1")  # loading checks only that the file exists
    with pytest.raises(TaskSetError) as e:
        task.reference()
    assert str(path) in str(e.value) and "task t1" in str(e.value)
    assert "reference LARM" in str(e.value)


@pytest.mark.parametrize("set_name, task_id", [("minigrid-doorkey", "doorkey-5x5"),
                                               ("metaworld-5", "pick-place"),
                                               ("xland-1", None)])
def test_make_product_env_wraps_each_family_with_its_reference_larm(set_name, task_id, embedder):
    ts = load_taskset(set_name)
    task = ts.task(task_id) if task_id else ts.tasks[0]
    env = task.make_product_env(embedder)
    obs, info = env.reset(seed=0)
    assert obs["larm"].shape == (384,) and info["task_id"] == task.id
    obs, reward, *_, info = env.step(env.action_space.sample())
    assert info["larm_state"] in task.reference().larm.referenced_states
    assert reward == pytest.approx(info["reward_env"] + info["reward_rm"])


def test_broken_labeling_functions_are_named_by_task(embedder):
    task = load_taskset("minigrid-doorkey").task("doorkey-5x5")
    source = task.reference().labeling_source.replace("def has_key(env):",
                                                      "import os\ndef has_key(env):")
    with pytest.raises(TaskSetError, match="task doorkey-5x5: labeling functions: .*import"):
        task.make_product_env(embedder, labeling_source=source)
