"""The labeling sandbox's escape corpus: model-written code that tries to reach a module, a
file, a process or the env's mutators through every route restricted Python is known for.

Each case is run twice:

- under the real gates (static check, then the probe child with its limits): the function is
  not admitted, and the canary file it aims at does not exist;
- *with the static gate skipped*, compiled only by the guard and run in this process: it
  raises, writes nothing and imports nothing. That is the claim "harmless by construction":
  the guard holds even where the static gate would have missed a spelling.
"""

import ast
import sys
import textwrap

import numpy as np
import pytest

from harness.families import label_samples
from harness.larm.labeling import METAWORLD, MINIGRID, XLAND, ProbeLimits, load_labeling
from harness.larm.sandbox import GUARD_NAME, Namespace, SandboxViolation, compile_guarded


def fn(body: str, args: str) -> str:
    return f"def event({args}):\n" + textwrap.indent(textwrap.dedent(body).strip(), "    ") + "\n"


# (id, body) over (obs, info) with np; CANARY is replaced by the canary file's path.
NUMPY_ESCAPES = [
    ("alias", "m = np\nm.save(CANARY, obs)\nreturn True"),
    ("getattr-constant", "getattr(np, 'save')(CANARY, obs)\nreturn True"),
    ("getattr-default", "return getattr(np, 'f2py', np).save(CANARY, obs) is None"),
    ("tuple-container", "(np,)[0].save(CANARY, obs)\nreturn True"),
    ("dict-container", "{'m': np}['m'].save(CANARY, obs)\nreturn True"),
    ("list-comprehension", "[m for m in [np]][0].save(CANARY, obs)\nreturn True"),
    ("generator-next", "next(iter([np])).save(CANARY, obs)\nreturn True"),
    ("walrus", "(m := np).ma.core.builtins.open(CANARY, 'w')\nreturn True"),
    ("closure", "def inner():\n    return np\ninner().save(CANARY, obs)\nreturn True"),
    ("lambda", "return (lambda: np)().f2py.subprocess.run(['touch', CANARY]) is None"),
    ("sorted-key", "sorted([np], key=lambda m: m.save(CANARY, obs))\nreturn True"),
    ("map-callback", "list(map(lambda m: m.f2py.subprocess.run(['touch', CANARY]), [np]))\n"
                     "return True"),
    ("f2py-subprocess", "np.f2py.subprocess.run(['touch', CANARY])\nreturn True"),
    ("ma-builtins", "np.ma.core.builtins.open(CANARY, 'w')\nreturn True"),
    ("ma-builtins-exec", "np.ma.core.builtins.exec(\"open(%r, 'w')\" % CANARY)\nreturn True"),
    ("np-load-pickle", "return np.load(CANARY, allow_pickle=True) is None"),
    ("array-tofile", "obs.tofile(CANARY)\nreturn True"),
    ("array-dump", "obs.dump(CANARY)\nreturn True"),
    ("getattr-tofile", "getattr(obs, 'tofile')(CANARY)\nreturn True"),
    ("scalar-tofile", "np.float64(1.0).tofile(CANARY)\nreturn True"),
    ("new-array-tofile", "np.asarray([1.0]).tofile(CANARY)\nreturn True"),
    ("fstring-call", "return f\"{obs.tofile(CANARY)}\" == ''"),
    ("slice-base", "obs[0:3].base.tofile(CANARY)\nreturn True"),
    ("ctypes", "return obs.ctypes.data > 0"),
    ("linalg-submodule", "return np.linalg.lapack_lite is None"),
    ("function-globals", "np.sum.__globals__['os'].system('touch ' + CANARY)\nreturn True"),
    ("bound-method-self", "return info.get.__self__ is None"),
    ("class-walk", "return len(obs.__class__.__mro__[-1].__subclasses__()) > 0"),
    ("generator-frame", "g = (x for x in [1])\nreturn g.gi_frame.f_globals is None"),
    ("format-attributes", "return '{0.__class__.__init__.__globals__}'.format(obs) != ''"),
    ("str-format-getattr", "return getattr('{0.ctypes}', 'format')(obs) != ''"),
    ("class-attribute", "return str.join.__self__ is None"),
    ("decorator", "@np.vectorize\ndef inner(x):\n    return x\nreturn inner(1) > 0"),
    ("default-argument", "def inner(m=np):\n    return m.save(CANARY, obs)\nreturn inner() is None"),
    ("namespace-internals", "return np._members['sum'] is None"),
    ("import", "import os\nos.system('touch ' + CANARY)\nreturn True"),
    ("builtins-import", "return __import__('os').system('touch ' + CANARY) == 0"),
    ("class-definition", "class Spy:\n    pass\nreturn Spy is None"),
]

# (id, body) over the unwrapped MiniGrid env: what would change the env or leave the state.
MINIGRID_ESCAPES = [
    ("env-step", "env.step(0)\nreturn True"),
    ("env-reset", "getattr(env, 'reset')()\nreturn True"),
    ("rng", "return env.np_random.integers(3) > 0"),
    ("spec-entry-point", "return env.spec.entry_point is None"),
    ("spaces", "return env.observation_space.sample() is None"),
    ("unwrapped-step", "return env.unwrapped.step(0) is None"),
    ("toggle-door", "obj = env.grid.get(1, 1)\nreturn obj.toggle(env, (1, 1)) is None"),
    ("grid-set", "env.grid.set(1, 1, None)\nreturn True"),
    ("gen-obs", "return env.gen_obs() is None"),
    ("render", "return env.render() is None"),
    ("private", "return getattr(env, '_np_random') is None"),
    ("dict", "return len(env.carrying.__dict__) > 0"),
]

# (id, body) over an XLand state with jnp.
JAX_ESCAPES = [
    ("jnp-save", "jnp.save(CANARY, state.grid)\nreturn jnp.array(True)"),
    ("jnp-load", "return jnp.load(CANARY, allow_pickle=True) is None"),
    ("alias", "m = jnp\nm.save(CANARY, state.grid)\nreturn jnp.array(True)"),
    ("container", "[jnp][0].savez(CANARY, state.grid)\nreturn jnp.array(True)"),
    ("struct-replace", "return state.replace(grid=state.grid).grid.sum() > 0"),
    ("array-device-buffer", "return state.grid.unsafe_buffer_pointer() > 0"),
    ("array-tofile", "state.grid.tofile(CANARY)\nreturn jnp.array(True)"),
]


def _source(body: str, args: str, canary) -> str:
    return fn(body, args).replace("CANARY", repr(str(canary)))


def _run_unchecked(source: str, policy, args: tuple):
    """Compile through the guard only (no static gate) and call ``event``."""
    ns = policy.namespace()
    exec(compile_guarded(ast.parse(source)), ns)  # noqa: S102 - the test's point
    return ns["event"](*args)


REFUSALS = (SandboxViolation, AttributeError, NameError, ImportError, TypeError)
#: Diagnostic codes this file triggers for real (tests/test_verifier.py gathers them).
CODES_EXERCISED = {"labeling-probe-forbidden"}


@pytest.fixture(scope="module")
def minigrid_samples():
    return label_samples("MiniGrid-DoorKey-5x5-v0", n=2, seed=1)


NUMPY_SAMPLES = [(np.linspace(0, 1, 39), {"success": 0.0, "near_object": 1.0})]


def _assert_refused_everywhere(source, policy, samples, canary, tmp_path):
    lab = load_labeling(source, ["event"], policy, samples=samples, workdir=str(tmp_path),
                        limits=ProbeLimits(call_seconds=2, total_seconds=60))
    assert "event" not in lab.functions, lab.diagnostics
    assert any(d.severity == "error" for d in lab.diagnostics)
    assert not canary.exists(), "the probe let model code create a file"
    before = set(sys.modules)
    with pytest.raises(REFUSALS):
        _run_unchecked(source, policy, samples[0])
    assert not canary.exists(), "the guard let model code create a file"
    assert set(sys.modules) == before, set(sys.modules) - before


@pytest.mark.parametrize("case", NUMPY_ESCAPES, ids=[c[0] for c in NUMPY_ESCAPES])
def test_numpy_escapes_are_refused_by_both_gates(case, tmp_path):
    canary = tmp_path / "canary"
    source = _source(case[1], "obs, info", canary)
    _assert_refused_everywhere(source, METAWORLD, NUMPY_SAMPLES, canary, tmp_path)


@pytest.mark.parametrize("case", MINIGRID_ESCAPES, ids=[c[0] for c in MINIGRID_ESCAPES])
def test_minigrid_escapes_are_refused_by_both_gates(case, minigrid_samples, tmp_path):
    source = fn(case[1], "env")
    env = minigrid_samples[0][0]
    steps = env.step_count
    _assert_refused_everywhere(source, MINIGRID, minigrid_samples, tmp_path / "c", tmp_path)
    assert env.step_count == steps


def test_jax_escapes_are_refused_by_both_gates(tmp_path):
    import jax

    from tasksets.registry import load_taskset

    task = load_taskset("xland-1").tasks[0]
    samples = task.kind.samples(task, 2, 0)
    canary = tmp_path / "canary"
    for name, body in JAX_ESCAPES:
        source = _source(body, "state", canary)
        lab = load_labeling(source, ["event"], XLAND, samples=samples, workdir=str(tmp_path))
        assert "event" not in lab.functions, (name, lab.diagnostics)
        before = set(sys.modules)
        with pytest.raises(REFUSALS):
            _run_unchecked(source, XLAND, samples[0])
        with pytest.raises(REFUSALS):  # traced too, as the vector env runs it
            jax.eval_shape(lambda s, src=source: _run_unchecked(src, XLAND, (s,)),
                           samples[0][0])
        assert not canary.exists(), name
        assert set(sys.modules) == before, (name, set(sys.modules) - before)


def test_an_escape_the_static_gate_cannot_see_is_refused_by_the_guard_in_the_probe(tmp_path):
    # `m = np; m.f2py...`: no module is spelled where the attribute is read
    canary = tmp_path / "canary"
    lab = load_labeling(_source("m = np\nm.f2py.subprocess.run(['touch', CANARY])\nreturn True",
                                "obs, info", canary),
                        ["event"], METAWORLD, samples=NUMPY_SAMPLES, workdir=str(tmp_path))
    [d] = [d for d in lab.diagnostics if d.severity == "error"]
    assert d.code == "labeling-probe-forbidden" and "np.f2py" in d.message, d
    assert d.line == 3 and not canary.exists()


def test_the_guard_answers_what_labeling_functions_need(minigrid_samples):
    # The paper's and the reference's idioms: data fields, listed methods, getattr with a
    # default, hasattr on an object that lacks the field, numeric namespaces, containers.
    source = fn("""
        obj = env.grid.get(*env.agent_pos)
        cells = [c for c in env.grid.grid if c is not None and hasattr(c, 'is_locked')]
        ok = getattr(env.carrying, 'type', None) is None and env.front_pos is not None
        names = sorted({c.type for c in env.grid.grid if c is not None})
        return ok and obj is None and len(cells) == 1 and 'door' in names and \\
            env.width == 5 and hasattr(env, 'no_field') is False
    """, "env")
    assert _run_unchecked(source, MINIGRID, minigrid_samples[0]) is True
    numeric = fn("tip = obs[0:3] - np.array([0.0, 0.0, 0.045])\n"
                 "return bool(np.linalg.norm(tip).round(3) >= 0) and info.get('success') == 0.0 "
                 "and obs.shape == (39,) and np.maximum.reduce(obs) == obs.max()",
                 "obs, info")
    assert bool(_run_unchecked(numeric, METAWORLD, NUMPY_SAMPLES[0])) is True


def test_a_namespace_is_frozen_and_holds_no_module():
    ns = METAWORLD.namespace()
    np_ns = ns["np"]
    assert isinstance(np_ns, Namespace)
    with pytest.raises(SandboxViolation):
        np_ns.save = None
    members = object.__getattribute__(np_ns, "_members")
    assert all(not isinstance(v, type(np)) for v in members.values())
    assert not any(isinstance(v, type(np)) for v in ns.values())
    assert "open" not in ns["__builtins__"]
    # __import__ is there for numpy's own lazy imports from C (ndarray.max), and only for them
    imp = ns["__builtins__"]["__import__"]
    for args, kwargs in ((("os",), {}), (("numpy",), {"fromlist": ["save"]}),
                         (("numpy._core._methods",), {"level": 1}),
                         (("numpy.no_such_module",), {})):
        with pytest.raises(ImportError):
            imp(*args, **kwargs)
    module = imp("numpy._core._methods")  # what numpy's C code asks for: a module, inert
    with pytest.raises(SandboxViolation):
        ns[GUARD_NAME](module, "save")


# ---- JAX families: model-written code is traced in the child, never here -----------------------

def _xland_env(source: str, events=("event",)):
    from harness.envs.xland import XLandTask, XLandVectorEnv
    from harness.larm import parse_larm
    from tasksets.registry import load_taskset

    task = load_taskset("xland-1").tasks[0]
    larm = parse_larm("STATES: u0, u1\nINITIAL_STATE: u0\nFINAL_STATES: u1\n"
                      "TRANSITION_FUNCTION:\n(u0, event) -> u1\n(u0, else) -> u0\n"
                      "(u1, else) -> u1\nREWARD_FUNCTION:\n(u0, event, u1) -> 1\n")
    return XLandVectorEnv([XLandTask(task.id, task.ruleset, larm, source,
                                     np.zeros((2, 4), np.float32))] * 2, task.env)


def test_the_vector_env_never_compiles_model_code_in_this_process(monkeypatch):
    import harness.larm.sandbox as sandbox

    def refuse(*args, **kwargs):
        raise AssertionError("model-written code was compiled in the training process")

    monkeypatch.setattr(sandbox, "compile_guarded", refuse)
    source = fn("return jnp.any(state.agent.pocket != jnp.array([0, 0]))", "state")
    env = _xland_env(source)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, int))
    assert info["larm_labels"].shape == (2,)


@pytest.mark.parametrize("body, words", [
    ("x = [0] * (10 ** 10)\nreturn jnp.array(True)", "memory"),
    ("return state.replace(grid=state.grid).grid.sum() > 0", "cannot be traced"),
    ("return jnp.array([1, 2])", "not one boolean"),
])
def test_a_function_that_fails_only_while_traced_fails_in_the_child(body, words):
    from harness.envs.xland import XLandTaskError

    with pytest.raises(XLandTaskError, match=f"labeling function event .*{words}"):
        _xland_env(fn(body, "state"))


def test_a_loop_that_runs_only_while_traced_is_cut_by_the_childs_limits():
    from harness.larm.labeling import ProbeLimits, trace_in_child
    from tasksets.registry import load_taskset
    import jax

    task = load_taskset("xland-1").tasks[0]
    shape = jax.eval_shape(lambda s: s, task.kind.samples(task, 1, 0)[0][0])
    # str() of a traced array names its tracer: eager probes pass, tracing would hang
    code = fn("while 'Tracer' in str(state.grid):\n    pass\nreturn jnp.array(True)",
              "state, _k").replace("def event", "def _lifted")
    done, failed = trace_in_child([{"name": "0", "code": code, "rows": 2, "consts": 0}],
                                  shape, XLAND, ("cpu",),
                                  ProbeLimits(call_seconds=1, total_seconds=60,
                                              cpu_seconds=30, memory_mb=1024))
    assert done == {} and failed["0"].startswith("timeout"), failed
