"""Labeling functions: untrusted Python written by a model, checked before it is run.

Admission has two gates (docs/design.md):

1. **Static** (:func:`check_source`): the source is parsed and walked against an AST allow-list.
   No imports, classes, ``try``/``with``/``raise`` (a ``try`` could swallow the probe's timeout),
   ``global``, generators or decorators; no attribute or name that starts with ``__``, no
   attribute that starts with ``_``, no frame/code introspection attributes, no
   ``str.format`` (it reads attributes by name); ``getattr``/``hasattr`` only with a constant,
   public attribute name; no assignment to attributes or items, no env-mutating method at all
   and no container-mutating method on anything bound to the function's arguments (a small
   taint analysis follows local names); only a small set of builtins, with no I/O. Module
   level holds only function definitions and literal constants, so loading the module runs no
   model-written statement.
2. **Probe** (:func:`probe`): every function that passed is called on sample inputs in a child
   process with CPU, memory, file-size and wall-clock limits. Exceptions, timeouts, memory
   exhaustion, crashes, non-boolean results and mutation of the input become diagnostics. The
   child answers in JSON lines, never pickle, so nothing it says can run code in the caller.

What the gates admit is harmless by construction, not by spelling (:mod:`harness.larm.sandbox`):
the functions' globals hold no module, only frozen namespaces of numeric functions, and every
attribute read (``x.a``, ``getattr``, ``hasattr``) is rewritten into the guard, which answers
only listed attributes of listed types. So the in-process hot path, which runs admitted
functions for speed, reaches nothing the guard does not give it, whatever the code spells.

Only functions that pass both gates are admitted (:class:`LabelingFunctions`). The machine never
imports the code: it knows event names, the registry maps names to admitted functions (PyCRM).
"""

from __future__ import annotations

import ast
import atexit
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .diagnostics import Diagnostic, diagnostic
from .sandbox import (GUARD_NAME, LINALG_FUNCTIONS, NEVER, NUMERIC_FUNCTIONS, Guard,
                      compile_guarded, numeric_namespace)
from .verifier import coverage_diagnostics

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MAX_SOURCE_CHARS = 100_000
MAX_AST_NODES = 20_000

# Builtins that are absent from the sandbox anyway; named so the diagnostic can say why.
DANGEROUS_NAMES = frozenset({
    "eval", "exec", "compile", "open", "input", "print", "breakpoint", "globals", "locals",
    "vars", "dir", "setattr", "delattr", "type", "object", "super", "memoryview", "help", "exit",
    "quit", "classmethod", "staticmethod", "property",
})
# Attributes that reach frames, code objects, files or the interpreter, or read attributes by
# name: refused statically with a diagnostic, and never answered by the guard either.
FORBIDDEN_ATTRIBUTES = NEVER | {"cr_await"}
# Environment methods that change the environment: never reachable, called or not.
ENV_MUTATORS = frozenset({
    "step", "reset", "close", "render", "seed", "gen_obs", "set", "put_obj", "place_obj",
    "place_agent", "horizontal_wall", "vertical_wall", "wall_rect", "toggle", "pickup", "drop",
    "np_random", "set_state", "set_env_state", "reset_model", "set_xyz_action", "write",
})
# Container methods that change their container: refused on anything that comes from the
# function's arguments (directly or through local names bound to them); fine on new locals.
CONTAINER_MUTATORS = frozenset({
    "append", "extend", "insert", "remove", "pop", "clear", "update", "setdefault", "popitem",
    "add", "discard", "sort", "reverse",
})
# The static gate's early word on ``np.x`` / ``jnp.x``; the namespaces themselves decide.
NUMERIC_MODULE_ATTRIBUTES = NUMERIC_FUNCTIONS | LINALG_FUNCTIONS | {"linalg"}

_ALLOWED_NODES = tuple(getattr(ast, n) for n in """
    Module FunctionDef arguments arg Return Assign AugAssign For While If Break Continue Pass
    Expr BoolOp And Or BinOp Add Sub Mult Div FloorDiv Mod Pow BitAnd BitOr BitXor LShift RShift
    UnaryOp Not USub UAdd Invert Compare Eq NotEq Lt LtE Gt GtE Is IsNot In NotIn IfExp Call
    keyword Attribute Subscript Slice Name Load Store Constant Tuple List Dict Set ListComp
    SetComp DictComp GeneratorExp comprehension Lambda NamedExpr Starred JoinedStr
    FormattedValue""".split())
_WHY_FORBIDDEN = {
    ast.Import: "imports", ast.ImportFrom: "imports", ast.ClassDef: "class definitions",
    ast.Try: "try blocks", ast.With: "with blocks", ast.Raise: "raise", ast.Global: "global",
    ast.Nonlocal: "nonlocal", ast.Delete: "del", ast.Yield: "generators (yield)",
    ast.YieldFrom: "generators (yield)", ast.AsyncFunctionDef: "async functions",
    ast.Await: "await", ast.Assert: "assert", ast.Match: "match statements",
}


@dataclass(frozen=True)
class SandboxPolicy:
    """What a family's labeling functions may use. Plain data, so the probe child can rebuild
    it: ``modules`` maps a global name to a numeric module given as a frozen namespace of its
    allow-listed functions (``("np", "numpy")``), ``views`` the family's state classes whose
    public data fields, and the read-only methods named beside them, the guard answers
    (:class:`harness.larm.sandbox.Guard`)."""

    arity: int = 1
    modules: tuple[tuple[str, str], ...] = ()
    allow_bool_arrays: bool = False  # 0-d boolean arrays count as booleans (JAX predicates)
    preload: tuple[str, ...] = ()  # modules a spare probe child imports ahead (sample types)
    views: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def namespace(self) -> dict[str, Any]:
        """The globals model-written code runs in: guarded builtins, the guard, and frozen
        numeric namespaces; no module."""
        guard = _guard(self.views)
        ns: dict[str, Any] = {"__builtins__": guard.builtins(), "__name__": "labeling",
                              GUARD_NAME: guard.getattr}
        for name, module in self.modules:
            ns[name] = numeric_namespace(name, module)
        return ns


_GUARDS: dict[tuple, Guard] = {}


def _guard(views: tuple) -> Guard:
    """One guard per set of views in a process: its per-type rules are cached."""
    if views not in _GUARDS:
        _GUARDS[views] = Guard(views)
    return _GUARDS[views]


_MINIGRID_VIEWS = (
    # unwrapped: the env itself (the functions already get the unwrapped env)
    ("minigrid.minigrid_env:MiniGridEnv", ("front_pos", "dir_vec", "right_vec", "in_view",
                                           "relative_coords", "unwrapped")),
    ("minigrid.core.grid:Grid", ("get",)),
    ("minigrid.core.world_object:WorldObj", ("can_pickup", "can_overlap", "can_contain",
                                             "see_behind", "encode")),
)
#: MiniGrid / BabyAI: ``def event(env) -> bool`` over the unwrapped env.
MINIGRID = SandboxPolicy(arity=1, views=_MINIGRID_VIEWS)
#: Meta-World: ``def event(obs, info) -> bool``.
METAWORLD = SandboxPolicy(arity=2, modules=(("np", "numpy"),))
#: XLand-MiniGrid: ``def event(state) -> bool array``, traced by jax.
XLAND = SandboxPolicy(arity=1, modules=(("jnp", "jax.numpy"),), allow_bool_arrays=True,
                      preload=("xminigrid.types",), views=(("xminigrid.types:*", ()),))
#: Craftax-Classic: ``def event(state) -> bool array`` over the Craftax ``EnvState``, traced.
CRAFTAX = SandboxPolicy(arity=1, modules=(("jnp", "jax.numpy"),), allow_bool_arrays=True,
                        preload=("craftax.craftax_classic.envs.craftax_state",),
                        views=(("craftax.craftax_classic.envs.craftax_state:*", ()),))


def check_source(source: str, policy: SandboxPolicy = MINIGRID
                 ) -> tuple[ast.Module | None, dict[str, ast.FunctionDef], list[Diagnostic]]:
    """The static gate. Returns the tree, the functions that passed, and the diagnostics."""
    if not isinstance(source, str):
        return None, {}, [diagnostic("labeling-syntax-error", "the labeling source is not text")]
    if len(source) > MAX_SOURCE_CHARS:
        return None, {}, [diagnostic("labeling-forbidden", f"the labeling source has "
                                     f"{len(source):,} characters; the limit is "
                                     f"{MAX_SOURCE_CHARS:,}")]
    try:
        tree = ast.parse(source, "<labeling>")
    except SyntaxError as e:
        return None, {}, [diagnostic("labeling-syntax-error", f"{e.msg} (column {e.offset})",
                                     e.lineno, column=e.offset)]
    except (ValueError, RecursionError, MemoryError) as e:
        return None, {}, [diagnostic("labeling-syntax-error", f"cannot parse: {e!r:.200}")]
    if sum(1 for _ in ast.walk(tree)) > MAX_AST_NODES:
        return None, {}, [diagnostic("labeling-forbidden", f"the labeling source has more than "
                                     f"{MAX_AST_NODES:,} syntax nodes")]
    out: list[Diagnostic] = []
    functions: dict[str, ast.FunctionDef] = {}
    module_names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    hostile_module = False
    defined: dict[str, int] = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            problems = _check_function(node, policy, module_names)
            if node.name in defined:
                problems.append(diagnostic("labeling-duplicate-function", f"{node.name} is "
                                           f"defined twice (first on line {defined[node.name]}); "
                                           "neither is admitted", node.lineno, function=node.name))
                functions.pop(node.name, None)
            elif not problems:
                functions[node.name] = node
            defined.setdefault(node.name, node.lineno)
            out += problems
        elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # a docstring or stray constant
        elif isinstance(node, ast.Assign) and all(isinstance(t, ast.Name) and
                                                  not t.id.startswith("__")
                                                  for t in node.targets) and _literal(node.value):
            continue  # module-level constant, e.g. GOAL_COLOR = "green"
        else:
            out.append(_forbidden(node, _WHY_FORBIDDEN.get(
                type(node), "module-level statements other than function definitions and "
                            "literal constants")))
            hostile_module = True
    if hostile_module:  # the module as a whole is not labeling code: admit none of it
        functions = {}
    return tree, functions, out


def _literal(node: ast.AST) -> bool:
    try:
        ast.literal_eval(node)
        return True
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return False


def _forbidden(node: ast.AST, what: str, function: str | None = None) -> Diagnostic:
    where = f" in {function}" if function else ""
    return diagnostic("labeling-forbidden", f"{what} are not allowed{where} (column "
                      f"{getattr(node, 'col_offset', 0) + 1})", getattr(node, "lineno", None),
                      function=function)


def _check_function(fn: ast.FunctionDef, policy: SandboxPolicy, module_names: set[str]
                    ) -> list[Diagnostic]:
    out: list[Diagnostic] = []
    name = fn.name
    if name.startswith("_"):
        out.append(diagnostic("labeling-forbidden", f"function name {name} starts with '_'; "
                              "event functions are public names", fn.lineno, function=name))
    a = fn.args
    if (a.vararg or a.kwarg or a.kwonlyargs or a.posonlyargs
            or len(a.args) - len(a.defaults) != policy.arity):
        wanted = ", ".join(["env"] if policy.arity == 1 else ["obs", "info"])
        out.append(diagnostic("labeling-signature", f"{name} must take exactly ({wanted})",
                              fn.lineno, function=name))
    if fn.decorator_list:
        out.append(_forbidden(fn.decorator_list[0], "decorators", name))
    if not all(_literal(d) for d in a.defaults):
        out.append(_forbidden(fn, "non-literal default arguments", name))
    tainted = _bound_to_arguments(fn)
    modules = {n for n, _ in policy.modules}
    for node in ast.walk(fn):
        if node is not fn and isinstance(node, ast.FunctionDef):
            if node.decorator_list or node.args.defaults:
                out.append(_forbidden(node, "decorated or defaulted nested functions", name))
            continue
        if isinstance(node, tuple(_WHY_FORBIDDEN)):
            out.append(_forbidden(node, _WHY_FORBIDDEN[type(node)], name))
        elif not isinstance(node, _ALLOWED_NODES):
            out.append(_forbidden(node, f"{type(node).__name__} nodes", name))
        elif isinstance(node, ast.Attribute):
            out += _check_attribute(node, name, modules, tainted)
        elif isinstance(node, ast.Name):
            if node.id.startswith("__"):
                out.append(_forbidden(node, f"dunder names ({node.id})", name))
            elif node.id in DANGEROUS_NAMES and node.id not in module_names:
                out.append(_forbidden(node, f"the builtin {node.id} and other I/O or "
                                            "introspection builtins", name))
        elif isinstance(node, ast.Subscript) and isinstance(node.ctx, ast.Store):
            out.append(_forbidden(node, "assignments to items (they could change the env)",
                                  name))
        elif isinstance(node, ast.Call):
            out += _check_getattr(node, name)
    return out


def _check_attribute(node: ast.Attribute, function: str, modules: set[str],
                     tainted: set[str]) -> list[Diagnostic]:
    if isinstance(node.ctx, ast.Store):
        return [_forbidden(node, "assignments to attributes (they would change the env)",
                           function)]
    if node.attr.startswith("_"):
        return [_forbidden(node, f"private or dunder attributes (.{node.attr})", function)]
    if node.attr in FORBIDDEN_ATTRIBUTES:
        return [_forbidden(node, f"the attribute .{node.attr}", function)]
    if node.attr in ENV_MUTATORS:
        return [_forbidden(node, f"the env-changing method .{node.attr}", function)]
    root = _root(node)
    if node.attr in CONTAINER_MUTATORS and isinstance(root, ast.Name) and root.id in tainted:
        return [_forbidden(node, f".{node.attr}() on data of the function's input (it would "
                                 "change the env)", function)]
    if isinstance(root, ast.Name) and root.id in modules and \
            node.attr not in NUMERIC_MODULE_ATTRIBUTES:
        return [_forbidden(node, f"{root.id}.{node.attr} (only numeric functions of "
                                 f"{root.id} may be used)", function)]
    return []


def _check_getattr(node: ast.Call, function: str) -> list[Diagnostic]:
    f = node.func
    if isinstance(f, ast.Name) and f.id in ("getattr", "hasattr"):
        attr = node.args[1] if len(node.args) > 1 else None
        if not (isinstance(attr, ast.Constant) and isinstance(attr.value, str)
                and not attr.value.startswith("_")
                and attr.value not in FORBIDDEN_ATTRIBUTES | ENV_MUTATORS | CONTAINER_MUTATORS):
            return [_forbidden(node, f"{f.id} with anything but a constant, public, "
                                     "non-mutating attribute name", function)]
    return []


def _bound_to_arguments(fn: ast.FunctionDef) -> set[str]:
    """The parameters and every local name bound to a value rooted at one of them
    (``g = env.grid.grid``, ``for row in g``), to a fixpoint. A call's result counts as new
    data (``list(env.grid.grid)`` is a copy); the probe's mutation check covers the rest."""
    # Every parameter counts, nested functions' and lambdas' too: any of them may get the env.
    tainted = {a.arg for node in ast.walk(fn) if isinstance(node, (ast.FunctionDef, ast.Lambda))
               for a in node.args.args}
    bindings: list[tuple[ast.AST, ast.AST]] = []
    for node in ast.walk(fn):
        if isinstance(node, ast.Assign):
            bindings += [(t, node.value) for t in node.targets]
        elif isinstance(node, (ast.AugAssign, ast.NamedExpr)):
            bindings.append((node.target, node.value))
        elif isinstance(node, (ast.For, ast.comprehension)):
            bindings.append((node.target, node.iter))
    changed = True
    while changed:
        changed = False
        for target, value in bindings:
            root = _root(value)
            if isinstance(root, ast.Name) and root.id in tainted:
                for name in ast.walk(target):
                    if isinstance(name, ast.Name) and name.id not in tainted:
                        tainted.add(name.id)
                        changed = True
    return tainted


def _root(node: ast.AST) -> ast.AST:
    """The name an expression's data comes from: ``env.grid.get(1, 2)[0]`` is rooted at ``env``
    (a method of the input returns the input's data); ``list(env.x)`` is new data, rooted at
    the call itself."""
    while isinstance(node, (ast.Attribute, ast.Subscript, ast.Call, ast.Starred)):
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Attribute):
                return node
            node = node.func
        node = node.value
    return node


def _build_namespace(functions: Mapping[str, ast.FunctionDef], tree: ast.Module,
                     policy: SandboxPolicy) -> dict[str, Any]:
    """Execute only the checked definitions and constants (nothing else reaches exec)."""
    kept = [n for n in tree.body if not isinstance(n, ast.FunctionDef) or
            functions.get(n.name) is n]
    module = ast.Module(body=[n for n in kept if not isinstance(n, ast.Expr)], type_ignores=[])
    ns = policy.namespace()
    exec(compile_guarded(module), ns)  # noqa: S102 - checked above, guarded by construction
    return ns


def is_boolean(value: Any, policy: SandboxPolicy) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    return policy.allow_bool_arrays and getattr(value, "shape", None) == () and \
        str(getattr(value, "dtype", "")) == "bool"


class LabelingRuntimeError(RuntimeError):
    """An admitted function failed in the hot path; names the function."""

    def __init__(self, name: str, error: BaseException):
        self.name, self.error = name, error
        super().__init__(f"labeling function {name} raised {type(error).__name__}: {error}")

    def __reduce__(self):  # rebuilt from both arguments: it crosses Ray's process boundaries
        return type(self), (self.name, self.error)


@dataclass
class LabelingFunctions:
    """The admitted functions, by event name, with the diagnostics of admission."""

    functions: dict[str, Callable[..., Any]]
    diagnostics: list[Diagnostic] = field(default_factory=list)
    policy: SandboxPolicy = MINIGRID

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.functions)

    def __call__(self, name: str, *args: Any) -> bool:
        try:
            value = self.functions[name](*args)
        except Exception as e:  # noqa: BLE001 - model code; the caller decides what to do
            raise LabelingRuntimeError(name, e) from e
        if not is_boolean(value, self.policy):
            raise LabelingRuntimeError(name, TypeError(f"returned {type(value).__name__}"))
        return bool(value)

    def holds(self, events: Sequence[str], *args: Any) -> Callable[[int], bool]:
        """``holds(column)`` for :meth:`LARMTables.step`: evaluates event ``events[column]``."""
        return lambda column: self(events[column], *args)


@dataclass(frozen=True)
class ProbeLimits:
    call_seconds: float = 1.0  # CPU time per call (a busy machine does not shorten it)
    total_seconds: float = 60.0  # wall clock per child process
    cpu_seconds: int = 30  # CPU per child process
    memory_mb: int = 256  # address space a child may add after loading its inputs


def load_labeling(source: str, events: Iterable[str] | None = None,
                  policy: SandboxPolicy = MINIGRID, samples: Sequence[tuple] | None = None,
                  limits: ProbeLimits = ProbeLimits(), workdir: str | None = None
                  ) -> LabelingFunctions:
    """Check, probe (when ``samples`` are given) and admit the functions in ``source``.

    ``events`` are the machine's event names: coverage (missing, extra, misnamed) is reported
    against them. ``samples`` are argument tuples, e.g. ``[(env_snapshot,), ...]``; they are
    pickled to the probe child. Never raises for bad source: everything ends as diagnostics.
    """
    tree, checked, out = check_source(source, policy)
    functions: dict[str, Callable[..., Any]] = {}
    if tree is not None and checked:
        if samples:
            failed, probe_diags = probe(source, list(checked), samples, policy, limits, workdir)
            out += probe_diags
            checked = {n: f for n, f in checked.items() if n not in failed}
        try:
            ns = _build_namespace(checked, tree, policy)
        except Exception as e:  # noqa: BLE001 - e.g. a constant too large to build
            out.append(diagnostic("labeling-forbidden", f"defining the functions failed: {e!r}"))
            ns = {}
        functions = {n: ns[n] for n in checked if n in ns}
    if events is not None:
        defined = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)] if tree else []
        out += coverage_diagnostics(events, defined)
    return LabelingFunctions(functions, out, policy)


def probe(source: str, names: Sequence[str], samples: Sequence[tuple],
          policy: SandboxPolicy = MINIGRID, limits: ProbeLimits = ProbeLimits(),
          workdir: str | None = None, values: dict[str, list[bool]] | None = None
          ) -> tuple[set[str], list[Diagnostic]]:
    """Run ``names`` on every sample in child processes. Returns the names that failed and the
    diagnostics; ``values``, when given, receives each passing function's answer on every
    sample. A child that dies or hangs costs only the function it was running: the others
    are probed again in a fresh child."""
    payload = pickle.dumps({"source": source, "samples": list(samples), "policy": policy,
                            "limits": limits})
    failed: set[str] = set()
    out: list[Diagnostic] = []
    for name, rec in _in_children(payload, names, limits, policy, workdir):
        if rec.get("done"):
            if values is not None:
                values[name] = list(rec.get("values", []))
            if rec.get("constant") is not None and len(samples) > 1:
                out.append(diagnostic("labeling-probe-constant", f"{name} returned "
                                      f"{rec['constant']} on all {len(samples)} "
                                      "samples", function=name))
            continue
        failed.add(name)
        where = f"{name}: " if "sample" not in rec else f"{name} on sample {rec['sample']}: "
        out.append(diagnostic(f"labeling-probe-{rec['kind']}", where + rec["detail"],
                              rec.get("line"), function=name,
                              **({"sample": rec["sample"]} if "sample" in rec else {})))
    return failed, out


#: Tracing is heavier than a probe call (JAX builds the whole computation), so more room.
TRACE_LIMITS = ProbeLimits(call_seconds=30.0, total_seconds=300.0, cpu_seconds=280,
                           memory_mb=1024)


def trace_in_child(jobs: Sequence[dict[str, Any]], state_shape: Any, policy: SandboxPolicy,
                   platforms: Sequence[str], limits: ProbeLimits = TRACE_LIMITS,
                   workdir: str | None = None) -> tuple[dict[str, bytes], dict[str, str]]:
    """Trace JAX labeling functions in a sandboxed child, never in this process, and bring
    each back as a serialized ``jax.export`` computation (StableHLO: loading it runs no
    Python). ``jobs``: ``{"name", "code", "rows", "consts"}``, ``code`` a checked module whose
    ``_lifted(state, k)`` is vmapped over ``rows`` states of ``state_shape`` (a pytree of
    ``jax.ShapeDtypeStruct``) and their ``consts`` integers. Returns the serialized
    computations and, for the jobs that failed, why (``"shape: ..."`` where the function does
    not return one boolean)."""
    import base64

    payload = pickle.dumps({"kind": "trace", "jobs": list(jobs), "state_shape": state_shape,
                            "policy": policy, "limits": limits, "platforms": tuple(platforms)})
    done: dict[str, bytes] = {}
    failed: dict[str, str] = {}
    for name, rec in _in_children(payload, [j["name"] for j in jobs], limits, policy,
                                  workdir):
        if rec.get("done") and isinstance(rec.get("exported"), str):
            done[name] = base64.b64decode(rec["exported"])
        else:
            failed[name] = f"{rec.get('kind', 'crash')}: {rec.get('detail', 'no answer')}"
    return done, failed


def _in_children(payload: bytes, names: Sequence[str], limits: ProbeLimits,
                 policy: SandboxPolicy, workdir: str | None):
    """Run the child's job for each of ``names``; yields (name, record): the child's
    ``done`` or ``fail`` record, or a ``fail`` of kind timeout or crash for the name that was
    running when its child died. The others go on in a fresh child."""
    pending = list(names)
    while pending:
        records, running, crash = _run_child(payload, pending, limits, policy, workdir)
        for rec in records:
            name = rec.get("done") or rec.get("fail")
            if name in pending:
                pending.remove(name)
                yield name, rec
        if running is not None and running in pending:
            pending.remove(running)
            kind = "timeout" if crash == "timeout" else "crash"
            why = "ran past its time limit" if kind == "timeout" else crash
            yield running, {"fail": running, "kind": kind,
                            "detail": f"the probe process {why}"}
        elif crash and pending:  # died before starting any function: inputs unusable
            for name in pending:
                yield name, {"fail": name, "kind": "crash",
                             "detail": f"the probe process could not run ({crash})"}
            pending = []


class _WarmChild:
    """A probe child started ahead of need: it has imported its policy's modules (JAX takes
    about 2 s) and waits on stdin. Each probe takes the spare and starts the next one, so the
    import overlaps with the work in between (the model's next answer)."""

    def __init__(self, preload: tuple[str, ...], workdir: str | None):
        self.cwd = tempfile.mkdtemp(prefix="larm-probe-", dir=workdir)
        env = {"PATH": os.environ.get("PATH", ""), "HOME": self.cwd, "TMPDIR": self.cwd,
               "PYTHONPATH": os.pathsep.join([_PACKAGE_ROOT, *(p for p in sys.path if p)]),
               "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "JAX_PLATFORMS": "cpu", "PYTHONDONTWRITEBYTECODE": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "harness.larm._probe_child",
                                      *preload], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, cwd=self.cwd, env=env)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.cwd, ignore_errors=True)


_SPARES: dict[tuple, _WarmChild] = {}


@atexit.register
def _close_spares() -> None:
    for child in _SPARES.values():
        child.close()
    _SPARES.clear()


def _take_child(policy: SandboxPolicy, workdir: str | None) -> _WarmChild:
    """The waiting child for this policy (or a new one), and a new spare in its place."""
    preload = tuple(module for _, module in policy.modules) + policy.preload
    key = (preload, workdir)
    child = _SPARES.pop(key, None)
    if child is None or child.proc.poll() is not None:
        if child is not None:
            child.close()
        child = _WarmChild(preload, workdir)
    _SPARES[key] = _WarmChild(preload, workdir)
    return child


def _run_child(payload: bytes, names: list[str], limits: ProbeLimits, policy: SandboxPolicy,
               workdir: str | None):
    """One child; returns (records, the function running when it died or None, why)."""
    message = pickle.dumps(names) + b"\n" + payload
    child = _take_child(policy, workdir)
    try:
        stdout, stderr = child.proc.communicate(message, timeout=limits.total_seconds)
        code = child.proc.returncode
        crash = None if code == 0 else _describe_exit(code, stderr)
    except subprocess.TimeoutExpired:
        child.proc.kill()
        stdout, _ = child.proc.communicate()
        crash = "timeout"
    finally:
        child.close()
    records, running = [], None
    for line in stdout.decode("utf-8", "replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(rec, dict):
            continue
        if "start" in rec:
            running = rec["start"]
        else:
            records.append(rec)
            running = None
    return records, (running if crash else None), crash


def _describe_exit(code: int, stderr: bytes) -> str:
    if code < 0:
        import signal
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    tail = stderr.decode("utf-8", "replace").strip().splitlines()[-1:] or [""]
    return f"exited with status {code} ({tail[0][:200]})"
