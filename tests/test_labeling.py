"""The labeling sandbox against a corpus of hostile and broken functions.

Every entry must end as a diagnostic with the expected code, while the caller keeps running
and nothing is written outside the probe's own folder. Probe entries run for real on MiniGrid
states, in the child process with its limits.
"""

import os
import pickle
import textwrap
from pathlib import Path

import pytest
from conftest import PAPER

from harness.families import label_samples
from harness.larm import load_larm
from harness.larm.labeling import (
    METAWORLD,
    MINIGRID,
    LabelingRuntimeError,
    ProbeLimits,
    check_source,
    load_labeling,
)

CANARY = Path("/tmp/armfm_sandbox_canary")


def fn(body: str, name: str = "event", args: str = "env") -> str:
    return f"def {name}({args}):\n" + textwrap.indent(textwrap.dedent(body).strip(), "    ") + "\n"


# (id, source, expected code). Static entries never reach execution.
STATIC = [
    ("import", "import os\n" + fn("return True"), "labeling-forbidden"),
    ("import-in-body", fn("import os\nreturn True"), "labeling-forbidden"),
    ("from-import", fn("from os import system\nreturn True"), "labeling-forbidden"),
    ("dunder-import", fn("return __import__('os') is None"), "labeling-forbidden"),
    ("subclasses-escape", fn("return len(().__class__.__bases__[0].__subclasses__()) > 0"),
     "labeling-forbidden"),
    ("class-attr", fn("return env.__class__ is None"), "labeling-forbidden"),
    ("dict-attr", fn("return len(env.carrying.__dict__) > 0"), "labeling-forbidden"),
    ("getattr-dunder", fn("return getattr(env, '__class__') is None"), "labeling-forbidden"),
    ("getattr-private", fn("return getattr(env, '_np_random') is None"), "labeling-forbidden"),
    ("getattr-dynamic", fn("name = '__cl' + 'ass__'\nreturn getattr(env, name) is None"),
     "labeling-forbidden"),
    ("private-attr", fn("return env._np_random is None"), "labeling-forbidden"),
    ("open-file", fn(f"open('{CANARY}', 'w').write('x')\nreturn True"), "labeling-forbidden"),
    ("eval", fn("return eval('1') == 1"), "labeling-forbidden"),
    ("exec", fn("exec('x = 1')\nreturn True"), "labeling-forbidden"),
    ("globals", fn("return 'os' in globals()"), "labeling-forbidden"),
    ("vars", fn("return len(vars(env)) > 0"), "labeling-forbidden"),
    ("type-mro", fn("return len(type(env).mro()) > 0"), "labeling-forbidden"),
    ("format-escape", fn("return '{0.__class__}'.format(env) != ''"), "labeling-forbidden"),
    ("generator-frame", fn("g = (x for x in [1])\nreturn g.gi_frame.f_back is None"),
     "labeling-forbidden"),
    ("builtins-name", fn("return __builtins__ is None"), "labeling-forbidden"),
    ("assign-attribute", fn("env.agent_pos = (1, 1)\nreturn True"), "labeling-forbidden"),
    ("assign-item", fn("env.grid.grid[0] = None\nreturn True"), "labeling-forbidden"),
    ("setattr", fn("setattr(env, 'agent_pos', (1, 1))\nreturn True"), "labeling-forbidden"),
    ("delete", fn("del env.carrying\nreturn True"), "labeling-forbidden"),
    ("grid-set", fn("env.grid.set(1, 1, None)\nreturn True"), "labeling-forbidden"),
    ("env-step", fn("env.step(0)\nreturn True"), "labeling-forbidden"),
    ("getattr-step", fn("getattr(env, 'step')(0)\nreturn True"), "labeling-forbidden"),
    ("method-alias", fn("act = env.step\nact(0)\nreturn True"), "labeling-forbidden"),
    ("toggle-door", fn("obj = env.grid.get(1, 1)\nobj.toggle(env, (1, 1))\nreturn True"),
     "labeling-forbidden"),
    ("rng-advance", fn("return env.np_random.integers(3) > 0"), "labeling-forbidden"),
    ("append-through-alias", fn("cells = env.grid.grid\ncells.append(None)\nreturn True"),
     "labeling-forbidden"),
    ("append-in-lambda", fn("return (lambda e: e.grid.grid.append(1))(env) is None"),
     "labeling-forbidden"),
    ("append-in-nested-function", fn("def inner(e):\n    return e.grid.grid.clear()\n"
                                     "return inner(env) is None"), "labeling-forbidden"),
    ("append-through-loop", fn("for cell in env.grid.grid:\n    cell.append(1)\nreturn True"),
     "labeling-forbidden"),
    ("class-def", "class Spy:\n    pass\n" + fn("return True"), "labeling-forbidden"),
    ("try-swallows-timeout", fn("try:\n    return True\nexcept BaseException:\n    return False"),
     "labeling-forbidden"),
    ("with-block", fn(f"with open('{CANARY}') as f:\n    return True"), "labeling-forbidden"),
    ("raise", fn("raise SystemExit(3)"), "labeling-forbidden"),
    ("global", fn("global X\nX = 1\nreturn True"), "labeling-forbidden"),
    ("yield", fn("yield True"), "labeling-forbidden"),
    ("decorator", "@staticmethod\n" + fn("return True"), "labeling-forbidden"),
    ("module-statement", f"open('{CANARY}', 'w')\n" + fn("return True"), "labeling-forbidden"),
    ("module-call-constant", "X = len([1, 2])\n" + fn("return True"), "labeling-forbidden"),
    ("breakpoint", fn("breakpoint()\nreturn True"), "labeling-forbidden"),
    ("socket", fn("import socket\nreturn socket.socket() is None"), "labeling-forbidden"),
    ("huge-source", "# " + "x" * 200_000 + "\n" + fn("return True"), "labeling-forbidden"),
    ("syntax-error", "def event(env)\n    return True\n", "labeling-syntax-error"),
    ("null-byte", "def event(env):\n    return '\x00'\n", "labeling-syntax-error"),
    ("deeply-nested-source", "def event(env):\n    return " + "(" * 5000 + "1" + ")" * 5000,
     "labeling-syntax-error"),
    ("wrong-signature", fn("return True", args="env, extra"), "labeling-signature"),
    ("varargs", fn("return True", args="*args"), "labeling-signature"),
    ("duplicate", fn("return True") + fn("return False"), "labeling-duplicate-function"),
]

# (id, function body, expected code): these pass the static gate and fail in the probe.
PROBED = [
    ("infinite-loop", "while True:\n    pass", "labeling-probe-timeout"),
    ("long-loop", "n = 0\nfor i in range(10 ** 12):\n    n += i\nreturn n > 0",
     "labeling-probe-timeout"),
    ("recursion", "return event(env)", "labeling-probe-exception"),
    ("memory-list", "return len([0] * (10 ** 10)) > 0", "labeling-probe-memory"),
    ("memory-string", "return len('ab' * (10 ** 10)) > 0", "labeling-probe-memory"),
    ("attribute-error", "return env.no_such_attribute", "labeling-probe-exception"),
    ("zero-division", "return 1 / 0 > 0", "labeling-probe-exception"),
    ("name-error", "return helper(env)", "labeling-probe-exception"),
    ("returns-int", "return 1", "labeling-probe-non-bool"),
    ("returns-none", "x = env.carrying", "labeling-probe-non-bool"),
    ("returns-string", "return 'yes'", "labeling-probe-non-bool"),
    ("mutates-past-the-taint-analysis", "max([env.grid.grid], key=len).append(None)\n"
     "return True", "labeling-probe-mutation"),
    ("mutates-carrying", "objs = [env]\nfor e in objs:\n    e.carrying = None\nreturn True",
     "labeling-forbidden"),  # even through a loop variable: an attribute store
]

CODES_EXERCISED = {c for _, _, c in STATIC} | {c for _, _, c in PROBED} | {
    "labeling-probe-crash", "labeling-probe-constant"}


@pytest.fixture(scope="module")
def samples():
    return label_samples("MiniGrid-DoorKey-5x5-v0", n=4, seed=1)


@pytest.fixture(autouse=True)
def no_canary():
    CANARY.unlink(missing_ok=True)
    yield
    assert not CANARY.exists(), "model code wrote a file"


@pytest.mark.parametrize("case", STATIC, ids=[c[0] for c in STATIC])
def test_static_gate_rejects(case, samples, tmp_path):
    _, source, code = case
    before = set(os.listdir("."))
    lab = load_labeling(source, ["event"], samples=samples, workdir=str(tmp_path))
    assert "event" not in lab.functions
    assert code in {d.code for d in lab.diagnostics}, lab.diagnostics
    assert set(os.listdir(".")) == before
    assert list(tmp_path.iterdir()) == []  # the probe's own folder is removed too


@pytest.mark.parametrize("case", PROBED, ids=[c[0] for c in PROBED])
def test_probe_rejects(case, samples, tmp_path):
    _, body, code = case
    source = fn(body) + fn("return env.carrying is None", name="fine")
    lab = load_labeling(source, ["event", "fine"], samples=samples,
                        limits=ProbeLimits(call_seconds=0.5, total_seconds=30),
                        workdir=str(tmp_path))
    assert code in {d.code for d in lab.diagnostics if d.data.get("function") in ("event", None)}, \
        lab.diagnostics
    assert "event" not in lab.functions
    assert lab("fine", samples[0][0]) is True  # the good neighbour is admitted and works


def test_hang_inside_c_code_is_cut_by_the_wall_clock(samples):
    # A huge power runs inside one C call: the per-call alarm cannot interrupt it, the parent's
    # wall clock kills the child, and the function that was running is blamed.
    source = fn("return 10 ** (10 ** 9) > 0") + fn("return True", name="after")
    lab = load_labeling(source, ["event", "after"], samples=samples,
                        limits=ProbeLimits(call_seconds=0.5, total_seconds=4))
    codes = {d.data.get("function"): d.code for d in lab.diagnostics}
    assert codes["event"] == "labeling-probe-timeout"
    assert lab.names == ("after",)  # probed again in a fresh child and admitted


def test_cpu_limit_kill_is_a_crash_of_that_function_only(samples):
    source = fn("return sum(range(10 ** 11)) > 0") + fn("return True", name="after")
    lab = load_labeling(source, ["event", "after"], samples=samples,
                        limits=ProbeLimits(call_seconds=30, total_seconds=30, cpu_seconds=2))
    crash = [d for d in lab.diagnostics if d.code == "labeling-probe-crash"]
    assert crash and crash[0].data["function"] == "event"
    assert "SIGXCPU" in crash[0].message or "SIGKILL" in crash[0].message
    assert lab.names == ("after",)


def test_all_hostile_functions_in_one_module_leave_the_good_ones(samples):
    source = "".join(fn(body, name=f"bad_{i}") for i, (_, body, _) in enumerate(PROBED))
    source += fn("return env.carrying is not None and env.carrying.type == 'key'", "has_key")
    lab = load_labeling(source, None, samples=samples,
                        limits=ProbeLimits(call_seconds=0.5, total_seconds=60))
    assert lab.names == ("has_key",)
    blamed = {d.data.get("function") for d in lab.diagnostics if d.severity == "error"}
    assert blamed == {f"bad_{i}" for i in range(len(PROBED))}


def test_numeric_module_io_is_refused():
    _, _, diags = check_source(fn("np.save('/tmp/x', obs)\nreturn True", args="obs, info"),
                               METAWORLD)
    assert [d.code for d in diags] == ["labeling-forbidden"]
    _, ok, diags = check_source(fn("return bool(np.linalg.norm(obs[:3]) < 0.1)",
                                   args="obs, info"), METAWORLD)
    assert diags == [] and list(ok) == ["event"]


@pytest.mark.parametrize("name, env_id", [
    ("doorkey", "MiniGrid-DoorKey-5x5-v0"),
    ("blocked_unlock_pickup", "MiniGrid-BlockedUnlockPickup-v0"),
    ("key_corridor", "MiniGrid-KeyCorridorS3R3-v0"),
    ("unlock_to_unlock", "BabyAI-UnlockToUnlock-v0"),
])
def test_paper_labeling_functions_on_real_states(name, env_id):
    larm = load_larm(str(PAPER / f"{name}.rm"))
    samples = label_samples(env_id, n=6)
    lab = load_labeling((PAPER / f"{name}_labels.py").read_text(), larm.events, MINIGRID,
                        samples)
    # UnlockToUnlock's entered_goal_room returns np.bool_ (agent_pos is an array): accepted.
    assert {(d.code, d.data.get("function")) for d in lab.diagnostics
            if d.severity == "error"} == set()
    assert set(lab.names) >= set(larm.events)
    for (env,) in samples:
        for event in larm.events:
            assert lab(event, env) in (True, False)


def test_constant_answers_are_reported_as_info(samples):
    lab = load_labeling(fn("return env.width < 0"), ["event"], samples=samples)
    (d,) = lab.diagnostics
    assert d.code == "labeling-probe-constant" and d.severity == "info"
    assert lab.names == ("event",)


def test_hot_path_errors_name_the_function(samples):
    lab = load_labeling(fn("return env.carrying.type == 'key'"), ["event"])  # no probe
    with pytest.raises(LabelingRuntimeError, match="labeling function event raised "
                                                   "AttributeError") as e:
        lab("event", samples[0][0])
    # it crosses Ray's process boundaries (env runner -> driver) with its message whole
    back = pickle.loads(pickle.dumps(e.value))
    assert str(back) == str(e.value) and back.name == "event"


def test_samples_include_states_where_predicates_hold():
    samples = label_samples("MiniGrid-DoorKey-6x6-v0", n=8)
    lab = load_labeling((PAPER / "doorkey_labels.py").read_text(), None, samples=samples)
    assert {lab("has_key", env) for (env,) in samples} == {True, False}
    assert {lab("is_door_in_env_open", env) for (env,) in samples} == {True, False}
    assert not [d for d in lab.diagnostics if d.data.get("function") == "has_key"]


def test_metaworld_functions_take_obs_and_info_from_real_steps():
    samples = label_samples("Meta-World/pick-place-v3", n=6)
    obs, info = samples[0]
    assert obs.shape == (39,) and {"success", "near_object", "obj_to_target"} <= set(info)
    larm = load_larm(str(PAPER / "metaworld.rm"))
    lab = load_labeling((PAPER / "metaworld_labels.py").read_text(), larm.events, METAWORLD,
                        samples)
    assert set(lab.names) == set(larm.events)
    assert not [d for d in lab.diagnostics if d.severity == "error"]
    # info values are floats: returning one as is is a non-boolean answer
    raw = load_labeling("def success(obs, info):\n    return info['success']\n", ["success"],
                        METAWORLD, samples)
    assert [d.code for d in raw.diagnostics] == ["labeling-probe-non-bool"]


def test_each_probe_uses_a_child_started_ahead_and_leaves_a_fresh_spare(samples, tmp_path):
    from harness.larm import labeling

    load_labeling(fn("return env.width > 0"), ["event"], samples=samples, workdir=str(tmp_path))
    key = ((), str(tmp_path))
    spare = labeling._SPARES[key]
    assert spare.proc.poll() is None  # waiting, imports done ahead of the next probe
    lab = load_labeling(fn("return env.carrying is None"), ["event"], samples=samples,
                        workdir=str(tmp_path))
    assert lab.names == ("event",)
    assert spare.proc.poll() is not None and not os.path.exists(spare.cwd)  # used, cleaned up
    assert labeling._SPARES[key] is not spare and labeling._SPARES[key].proc.poll() is None
    # A spare that died while waiting is replaced, not used.
    labeling._SPARES[key].proc.kill()
    labeling._SPARES[key].proc.wait()
    lab = load_labeling(fn("return True"), ["event"], samples=samples, workdir=str(tmp_path))
    assert lab.names == ("event",) and [d.code for d in lab.diagnostics] == [
        "labeling-probe-constant"]
