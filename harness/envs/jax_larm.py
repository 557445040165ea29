"""The compiled LARM vector env that JAX families share: one jitted call per step runs the
env's own step over every sub-env, the labeling functions of every task on the new states,
the LARM tables (:func:`harness.larm.runtime.batch_step`) and the gather of the new LARM
states' embeddings. XLand-MiniGrid and Craftax subclass :class:`LARMVectorEnv` with their
env's reset, step and outcome; everything about LARMs lives here.

Labeling functions are traced once per *shape*: functions that differ only in the integers
inside ``jnp.array(...)`` literals (the XLand reference compiler writes tile codes there)
share one traced function, vmapped over their literals; so 1,024 tasks compile to a handful
of functions. They are traced in a sandboxed child process and come back as ``jax.export``
computations: model-written Python never runs in the process that trains.

Autoreset is gymnasium's NEXT_STEP mode (what RLlib assumes): a sub-env whose episode ended
returns its reset observation on the next call and ignores that action. Only the ended
sub-envs are reset, in the smallest of a few fixed slot counts that holds them (8, 64, or all
sub-envs when more ended): each count is one compiled step, and unused slots still cost a reset.
An env whose fresh state does not depend on the sub-env's task (Craftax: a world is a world)
keeps a pool of fresh states instead (``reset_pool``): an ended sub-env takes the next one, and
the pool is refilled in one call when it runs short, so a step pays a copy where it paid a
world's generation.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from typing import Any, Sequence

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from harness.errors import HarnessError
from harness.larm.diagnostics import has_errors
from harness.larm.labeling import SandboxPolicy, check_source, trace_in_child
from harness.larm.runtime import batch_step, compile_larm, stack_tables


class VectorTaskError(HarnessError, ValueError):
    """A task a compiled vector env cannot run; the message names the task."""


# ------------------------------------------------------------------ labeling, traced in batch

@dataclass(frozen=True)
class _Lifted:
    key: str  # the function's code with its jnp.array integer literals taken out
    constants: tuple[int, ...]
    code: str  # a checked module defining _lifted(state, constants) -> bool, as source


def _is_array_call(node: ast.AST) -> bool:
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
        node.func.attr in ("array", "asarray") and isinstance(node.func.value, ast.Name) and \
        node.func.value.id == "jnp"


class _LiftLiterals(ast.NodeTransformer):
    """Replace int literals inside ``jnp.array(...)`` positional arguments by ``_k[i]``."""

    def __init__(self):
        self.constants: list[int] = []
        self.depth = 0

    def visit_Call(self, node: ast.Call) -> ast.AST:
        if not _is_array_call(node):
            return self.generic_visit(node)
        self.depth += 1
        node.args = [self.visit(a) for a in node.args]
        self.depth -= 1
        return node

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        if self.depth and type(node.value) is int:
            self.constants.append(node.value)
            return ast.Subscript(ast.Name("_k", ast.Load()),
                                 ast.Constant(len(self.constants) - 1), ast.Load())
        return node


def _lift(fn: ast.FunctionDef, tree: ast.Module, kept: list[ast.stmt]) -> _Lifted:
    lifter = _LiftLiterals()
    body = lifter.visit(ast.parse(ast.unparse(fn)).body[0])
    body.name = "_lifted"
    body.args.args.append(ast.arg("_k"))
    module_names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)} | {
        t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
        if isinstance(t, ast.Name)}
    helpers = {n.id for n in ast.walk(body) if isinstance(n, ast.Name)} & module_names
    # A function that calls module helpers shares code only with the same module.
    key = ast.dump(body) + (ast.dump(tree) if helpers else "")
    code = ast.unparse(ast.fix_missing_locations(ast.Module(
        body=(kept if helpers else []) + [body], type_ignores=[])))
    return _Lifted(key, tuple(lifter.constants), code)


def lift_labeling(source: str, events: Sequence[str], task_id: str, policy: SandboxPolicy,
                  error: type[Exception] = None) -> list[_Lifted]:
    """Admit ``source`` through the family's sandbox ``policy`` (the static gate: nothing of
    it runs here) and lift each event's function. Raises ``error`` (:class:`VectorTaskError`)
    naming the task and the problem."""
    error = error or VectorTaskError
    tree, checked, diags = check_source(source, policy)
    missing = [e for e in events if e not in checked]
    if has_errors(diags) or missing or tree is None:
        problems = [f"{d.code}: {d.message}" for d in diags if d.severity == "error"]
        problems += [f"no admitted labeling function for event {e}" for e in missing]
        raise error(f"task {task_id}: " + "; ".join(problems))
    kept = [n for n in tree.body if isinstance(n, ast.FunctionDef) and
            checked.get(n.name) is n or isinstance(n, ast.Assign)]
    return [_lift(checked[e], tree, kept) for e in events]


#: Exported computations by (lifted code, rows, constants, state shape, platforms), shared by
#: every env built in this process: each is traced once, in a child.
_EXPORTED: dict[tuple, Any] = {}


def _platforms() -> tuple[str, ...]:
    """What the exported computations are lowered for: this process's backend."""
    backend = jax.default_backend()
    return ("cuda",) if backend == "gpu" else (backend,)


class BatchLabeling:
    """Truth of every sub-env's events on a batch of states: ``holds(states) -> [B, E_max]``.
    Pure and traceable; sub-env ``b`` evaluates its own task's functions, column order as in
    its LARM.

    The model-written functions never run in this process: a sandboxed child traces each
    distinct one, vmapped over the sub-envs that use it, and answers a ``jax.export``
    serialization (:func:`harness.larm.labeling.trace_in_child`); this process only
    deserializes and calls the computations."""

    def __init__(self, lifted: Sequence[Sequence[_Lifted]], e_max: int,
                 names: Sequence[tuple[str, Sequence[str]]], state_shape: Any,
                 policy: SandboxPolicy, error: type[Exception] = None):
        """``names[b]`` is (task id, event names) of sub-env ``b``; ``state_shape`` one state's
        ``jax.eval_shape``, to trace each function once, naming a task that uses it."""
        from jax import export

        groups: dict[str, tuple[str, list[int], list[int], list[tuple[int, ...]]]] = {}
        for b, functions in enumerate(lifted):
            for j, f in enumerate(functions):
                code, rows, cols, consts = groups.setdefault(f.key, (f.code, [], [], []))
                rows.append(b)
                cols.append(j)
                consts.append(f.constants)
        built = [(code, np.array(r, np.int32), np.array(c, np.int32),
                  np.array(k, np.int32).reshape(len(r), -1))
                 for code, r, c, k in groups.values()]
        self.n_envs, self.e_max = len(lifted), e_max
        error = error or VectorTaskError
        leaves, treedef = jax.tree.flatten(state_shape)
        shape_key = (str(treedef), tuple((x.shape, str(x.dtype)) for x in leaves))
        keys = [(code, len(rows), consts.shape[1], shape_key, _platforms())
                for code, rows, _, consts in built]
        jobs = [{"name": str(i), "code": code, "rows": len(rows), "consts": consts.shape[1]}
                for i, ((code, rows, _, consts), key) in enumerate(zip(built, keys))
                if key not in _EXPORTED]
        if jobs:
            done, failed = trace_in_child(jobs, state_shape, policy, _platforms())
            for job in jobs:
                i = int(job["name"])
                task_id, events = names[built[i][1][0]]
                where = f"task {task_id}: labeling function {events[built[i][2][0]]}"
                if job["name"] in failed:
                    kind, _, detail = failed[job["name"]].partition(": ")
                    raise error(f"{where} returns {detail.removeprefix('returns ')}"
                                if kind == "shape" else
                                f"{where} cannot be traced by JAX ({detail})")
                _EXPORTED[keys[i]] = export.deserialize(bytearray(done[job["name"]]))
        self.groups = [(_EXPORTED[key], rows, cols, consts)
                       for key, (_, rows, cols, consts) in zip(keys, built)]

    def __call__(self, states) -> jax.Array:
        holds = jnp.zeros((self.n_envs, self.e_max), bool)
        for exported, rows, cols, consts in self.groups:
            sub = jax.tree.map(lambda x, rows=rows: x[rows], states)
            values = exported.call(jax.tree.leaves(sub), jnp.asarray(consts))
            holds = holds.at[rows, cols].set(values)
        return holds


# ------------------------------------------------------------------ the vector env

#: Events whose labels one int32 bitmask of the compiled step holds.
MAX_LABEL_BITS = 31


def _strong(tree):
    """``tree`` without weak types: a reset's Python-int fields (Craftax's player direction)
    are weakly typed, a step's are not, and a carry that changes type between calls is
    traced and compiled again (20 s for Craftax)."""
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, x.dtype), tree)


class LARMVectorEnv(gym.vector.VectorEnv):
    """``len(tasks)`` sub-envs of one JAX env, sub-env ``b`` running ``tasks[b]`` (an object
    with ``task_id``, ``larm``, ``labeling_source`` and ``embeddings`` [U, dim], one row per
    compiled LARM state).

    Observation ``Dict(obs=the env's, larm=float32 [B, dim])``; reward ``R_env + R_RM`` (see
    :mod:`harness.envs.product` for the ablation ``variant``). ``infos`` holds arrays:
    ``larm_state`` (index into the task's compiled states), ``larm_event`` (column that fired,
    its LARM's event count for else, -1 on a reset), ``larm_final``, ``reward_env``,
    ``reward_rm``, ``success``, ``task_index``, ``larm_labels`` (every event's label as a
    bitmask in the task's own event order, bit j for event j, for counterfactual experience;
    machines of at most 31 events) and whatever the env's outcome adds.

    A subclass sets its env up, then calls :meth:`_setup`, and implements the pure functions
    :meth:`_env_reset`, :meth:`_env_step`, :meth:`_observe`, :meth:`_outcome` and
    :meth:`_label_shape` (and :meth:`_label_input` where labeling functions read less than
    the env state).
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}
    #: The error that names a task this env cannot run.
    Error: type[VectorTaskError] = VectorTaskError
    #: The sandbox policy its labeling functions are admitted under.
    policy: SandboxPolicy
    #: Names of the bool columns of ``infos["achievements"]``, where the env reports them.
    achievement_names: tuple[str, ...] = ()
    #: Fresh env states kept ready for resets (0: none). Only for an env whose
    #: :meth:`_env_reset` ignores ``rows``: a pooled state goes to whichever sub-env ends.
    reset_pool: int = 0

    # -- the env's part: pure, traced functions over batched env states
    def _env_reset(self, rows: jax.Array, keys: jax.Array):
        """Fresh env states for the sub-envs ``rows`` (one key each)."""
        raise NotImplementedError

    def _env_step(self, env_state, actions: jax.Array, key: jax.Array):
        """Every sub-env stepped by its action."""
        raise NotImplementedError

    def _observe(self, env_state) -> jax.Array:
        raise NotImplementedError

    def _outcome(self, env_state) -> dict[str, jax.Array]:
        """``obs``, ``reward_env``, ``terminated``, ``truncated``, ``success`` (and any extra
        per-sub-env infos) of the states after a step (reset rows included)."""
        raise NotImplementedError

    def _label_input(self, env_state):
        """What labeling functions take, batched (the env state itself unless overridden)."""
        return env_state

    def _label_shape(self):
        """``jax.eval_shape`` of one sub-env's :meth:`_label_input`."""
        raise NotImplementedError

    # -- the LARM part
    def _setup(self, tasks: Sequence[Any], variant: str, reset_slots: int | Sequence[int],
               with_larm: bool, observation_space: gym.Space, num_actions: int) -> None:
        from harness.envs.product import VARIANTS

        if not tasks:
            raise self.Error(f"{type(self).__name__} needs at least one task")
        if variant not in VARIANTS:
            raise self.Error(f"variant {variant!r} is not one of {', '.join(VARIANTS)}")
        self.tasks, self.variant, self.num_envs = list(tasks), variant, len(tasks)
        self.with_larm = with_larm  # False: the bare env (no labeling, u fixed, z_u zero)
        tables, lifted, names, seen = [], [], [], {}
        for t in tasks:
            if id(t) not in seen:  # sub-envs may share a task object
                seen[id(t)] = (self._compile(t), lift_labeling(
                    t.labeling_source, t.larm.events, t.task_id, self.policy, self.Error))
            tables.append(seen[id(t)][0])
            lifted.append(seen[id(t)][1])
            names.append((t.task_id, t.larm.events))
        batch = stack_tables(tables)
        self.tables = batch
        self.n_events = batch.n_events
        dim = tasks[0].embeddings.shape[1]
        u_max = batch.next_state.shape[1]
        emb = np.zeros((self.num_envs, u_max, dim), np.float32)
        for b, t in enumerate(tasks):
            if t.embeddings.shape[1] != dim:
                raise self.Error(f"task {t.task_id}: embedding dim {t.embeddings.shape[1]} "
                                 f"differs from the first task's {dim}")
            emb[b, :len(t.embeddings)] = t.embeddings
        if variant in ("no-embedding", "baseline") or not with_larm:
            emb[:] = 0
        self.use_rm_reward = variant in ("full", "no-embedding")
        self.labels = BatchLabeling(lifted, batch.priority.shape[2], names, self._label_shape(),
                                    self.policy, self.Error)
        # Ended sub-envs are reset in a fixed number of slots per call (one compiled step per
        # slot count): the smallest bucket that holds them, or all sub-envs. Every slot costs
        # a reset whether used or not, so a small first bucket keeps the usual step cheap.
        buckets = (reset_slots,) if isinstance(reset_slots, int) else tuple(reset_slots)
        self.reset_buckets = tuple(sorted({min(int(k), self.num_envs) for k in buckets}))
        self._consts = tuple(jnp.asarray(a) for a in (batch.next_state, batch.reward,
                                                     batch.priority, batch.initial,
                                                     batch.final, emb))
        self._step_fn = jax.jit(self._step)  # traced once per reset-slot count in use
        self._reset_fn = jax.jit(self._reset_all)
        self._observe_fn = jax.jit(self._observe)
        self.single_observation_space = gym.spaces.Dict({
            "obs": observation_space,
            "larm": gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)})
        self.single_action_space = gym.spaces.Discrete(num_actions)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space,
                                                         self.num_envs)
        self._carry = None
        self._done = np.zeros(self.num_envs, bool)

    def machines(self) -> tuple[tuple[str, ...], list, list[np.ndarray], bool]:
        """Each task's machine once, as counterfactual experience takes them
        (``harness.rl.crm.CRMMachines.build``): task ids, compiled tables, the z_u rows the
        policy sees, and whether R_RM is paid."""
        if not self.with_larm:
            raise self.Error("counterfactual experience needs the LARM (with_larm=True)")
        if self.tables.priority.shape[2] > MAX_LABEL_BITS:
            raise self.Error(f"a machine has {self.tables.priority.shape[2]} events; the "
                             f"labels of at most {MAX_LABEL_BITS} fit the compiled step's "
                             "bitmask")
        first = {}
        for b, t in enumerate(self.tasks):
            first.setdefault(t.task_id, b)
        emb = np.asarray(self._consts[5])
        return (tuple(first), [self._compile(self.tasks[b]) for b in first.values()],
                [emb[b, :int(self.tables.n_states[b])] for b in first.values()],
                self.use_rm_reward)

    def _compile(self, task):
        tables = compile_larm(task.larm)
        if task.embeddings.ndim != 2 or len(task.embeddings) != len(tables.states):
            raise self.Error(f"task {task.task_id}: embeddings must be "
                             f"[{len(tables.states)}, dim], got "
                             f"{list(np.shape(task.embeddings))}")
        return tables

    # -- pure, compiled functions
    def _reset_all(self, consts, key):
        env_state = self._env_reset(jnp.arange(self.num_envs),
                                    jax.random.split(key, self.num_envs))
        key, sub = jax.random.split(key)
        pool = self._fresh_pool(sub) if self.reset_pool else None
        return _strong(env_state), consts[3], key, pool, jnp.int32(0)

    def _fresh_pool(self, key):
        size = self.reset_pool
        return _strong(self._env_reset(jnp.zeros(size, jnp.int32), jax.random.split(key, size)))

    def _fresh(self, reset_rows, key, pool, taken):
        """Fresh env states for the slots ``reset_rows`` (ended rows first, then padding
        ``num_envs``): generated, or the pool's next ones (refilled first when it has fewer
        left than the rows that ended). Returns (states, pool, count taken from it)."""
        slots = reset_rows.shape[0]
        if not self.reset_pool or slots > self.reset_pool:  # (all sub-envs ended: generate)
            rows = jnp.minimum(reset_rows, self.num_envs - 1)
            return self._env_reset(rows, jax.random.split(key, slots)), pool, taken
        ended = (reset_rows < self.num_envs).sum(dtype=jnp.int32)
        pool, taken = jax.lax.cond(taken + ended > self.reset_pool,
                                   lambda: (self._fresh_pool(jax.random.fold_in(key, 2)),
                                            jnp.int32(0)),
                                   lambda: (pool, taken))
        picks = jnp.minimum(taken + jnp.arange(slots), self.reset_pool - 1)
        return jax.tree.map(lambda x: x[picks], pool), pool, taken + ended

    def _step(self, consts, carry, actions, reset_rows):
        next_state, reward, priority, initial, final, emb = consts
        env_state, u, key, pool, taken = carry
        key, sub = jax.random.split(key)
        stepped = self._env_step(env_state, actions, sub)

        def with_resets(operand):
            # NEXT_STEP autoreset: rows listed in reset_rows (padded with num_envs) start over.
            stepped, pool, taken = operand
            fresh, pool, taken = self._fresh(reset_rows, sub, pool, taken)
            return jax.tree.map(lambda s, f: s.at[reset_rows].set(f, mode="drop"),
                                stepped, fresh), pool, taken

        # A step in which no episode ended skips the resets (a Craftax world costs more to
        # generate than a step of all sub-envs); the result is the same either way.
        env_state, pool, taken = jax.lax.cond(jnp.any(reset_rows < self.num_envs),
                                              with_resets, lambda o: o,
                                              (stepped, pool, taken))
        is_reset = jnp.zeros(self.num_envs, bool).at[reset_rows].set(True, mode="drop")
        if self.with_larm:
            holds = self.labels(self._label_input(env_state))
            u_next, r_rm, fired = batch_step(next_state, reward, priority, u, holds, xp=jnp)
            labels = (holds.astype(jnp.int32)
                      << jnp.arange(holds.shape[1], dtype=jnp.int32)).sum(axis=1)
        else:
            u_next, r_rm, fired = u, jnp.zeros(self.num_envs), jnp.full(self.num_envs, -1)
            labels = jnp.zeros(self.num_envs, jnp.int32)
        u_next = jnp.where(is_reset, initial, u_next)
        r_rm = jnp.where(is_reset, 0.0, r_rm)
        fired = jnp.where(is_reset, -1, fired)
        out = self._outcome(env_state)
        rows_all = jnp.arange(self.num_envs)
        out.update({"larm": emb[rows_all, u_next],
                    "reward": out["reward_env"] + (r_rm if self.use_rm_reward else 0.0),
                    "larm_state": u_next, "larm_event": fired,
                    "larm_labels": jnp.where(is_reset, 0, labels),
                    "larm_final": final[rows_all, u_next],
                    "reward_rm": r_rm if self.use_rm_reward else jnp.zeros_like(r_rm)})
        return (_strong(env_state), u_next, key, pool, taken), out

    def precompile(self) -> None:
        """Compile the step for every reset-slot count now; otherwise the first step that
        resets that many sub-envs compiles it, mid-run (benchmarks time steps, not that)."""
        if self._carry is None:
            raise RuntimeError("call reset() before precompile()")
        actions = jnp.zeros(self.num_envs, jnp.int32)
        for slots in sorted(set(self.reset_buckets) | {self.num_envs}):
            rows = jnp.arange(slots, dtype=jnp.int32)  # pure: the carry is left as it was
            jax.block_until_ready(self._step_fn(self._consts, self._carry, actions, rows))

    # -- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = int(np.random.SeedSequence(seed).generate_state(1)[0]) if seed is None else seed
        self._carry = self._reset_fn(self._consts, jax.random.key(seed))
        self._done[:] = False
        env_state, u = self._carry[:2]
        u = np.asarray(u)
        rows = np.arange(self.num_envs)
        obs = {"obs": np.asarray(self._observe_fn(env_state)),
               "larm": np.asarray(self._consts[5])[rows, u]}
        return obs, {"larm_state": u, "task_index": rows}

    def step(self, actions):
        if self._carry is None:
            raise RuntimeError("call reset() before step()")
        done_rows = np.flatnonzero(self._done)
        slots = next((k for k in self.reset_buckets if len(done_rows) <= k), self.num_envs)
        reset_rows = np.full(slots, self.num_envs, np.int32)
        reset_rows[:len(done_rows)] = done_rows
        self._carry, out = self._step_fn(self._consts, self._carry,
                                         jnp.asarray(actions, jnp.int32),
                                         jnp.asarray(reset_rows))
        out = {k: np.asarray(v) for k, v in out.items()}
        self._done = out["terminated"] | out["truncated"]
        obs = {"obs": out.pop("obs"), "larm": out.pop("larm")}
        reward, term, trunc = out.pop("reward"), out.pop("terminated"), out.pop("truncated")
        out["task_index"] = np.arange(self.num_envs)
        return obs, reward, term, trunc, out
