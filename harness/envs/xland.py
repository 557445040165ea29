"""XLand-MiniGrid with LARMs: a gymnasium vector env in which every sub-env has its own ruleset
and its own LARM, and a single-env gymnasium Env for tools that want one.

The vector env runs one compiled call per step: ``vmap(env.step)`` over all sub-envs, the
labeling functions of every task evaluated on the new states, the LARM tables stepped with
:func:`batch_step`, and the embeddings of the new LARM states gathered. Labeling functions are
traced once per *shape*: functions that differ only in the integers inside ``jnp.array(...)``
literals (the reference compiler writes tile codes there) share one traced function, vmapped
over their literals; so 1,024 tasks compile to a handful of functions.

Autoreset is gymnasium's NEXT_STEP mode (what RLlib assumes): a sub-env whose episode ended
returns its reset observation on the next call and ignores that action. Only the ended
sub-envs are reset, in the smallest of a few fixed slot counts that holds them (8, 64, or all
sub-envs when more ended): each count is one compiled step, and unused slots still cost a reset.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from harness.envs.xland_rules import DEFAULT_ENV, Ruleset
from harness.errors import HarnessError
from harness.larm.diagnostics import has_errors
from harness.larm.labeling import XLAND, check_source
from harness.larm.model import LARM
from harness.larm.runtime import batch_step, compile_larm, stack_tables

ACTIONS = ("forward", "turn right", "turn left", "pick up", "put down", "toggle")

XLAND_API = """\
XLand-MiniGrid labeling functions have the signature `def event(state) -> bool` and must be
traceable by JAX (`jax.jit(jax.vmap(event))`): use `jnp` (jax.numpy) only, no Python `if` on
array values (use `&`, `|`, `jnp.where`), no loops over traced values. They are evaluated
after every env step on the new state:
- `state.grid`: uint8 array [H, W, 2]; `state.grid[row, col]` is (tile, colour).
- `state.agent.position`: int array (row, col); `state.agent.direction`: 0 up, 1 right,
  2 down, 3 left; `state.agent.pocket`: (tile, colour) held, (0, 0) when empty.
- `state.step_num`: steps taken in the episode.
Directions are absolute: up is row - 1 (towards row 0), right is col + 1.
Tiles: 0 empty, 1 floor, 2 wall, 3 ball, 4 square, 5 pyramid, 6 goal, 7 key, 8 locked door,
9 closed door, 10 open door, 11 hex, 12 star. Colours: 0 empty, 1 red, 2 green, 3 blue,
4 purple, 5 yellow, 6 grey, 7 black, 8 orange, 9 white, 10 brown, 11 pink.
A tile "exists" when it is on the grid or in the pocket. Write tile codes inside
`jnp.array([...])` literals, e.g. `jnp.all(state.agent.pocket == jnp.array([7, 3]))` holds
while the agent carries the blue key.
"""


class XLandTaskError(HarnessError, ValueError):
    """A task the XLand env cannot run; the message names the task."""


@dataclass(frozen=True)
class XLandTask:
    """One sub-env's task: its ruleset, LARM, labeling source and state embeddings."""

    task_id: str
    ruleset: Ruleset
    larm: LARM
    labeling_source: str
    embeddings: np.ndarray  # [U, dim], one row per compiled LARM state


def _make(env_id: str, ruleset: Ruleset | None = None):
    import xminigrid

    try:
        env, params = xminigrid.make(env_id)
    except Exception as e:  # noqa: BLE001 - xminigrid raises bare errors for unknown ids
        raise XLandTaskError(f"unknown XLand env id {env_id!r} ({e})") from None
    if ruleset is not None:
        # Pad to a bucket of 16 (padding rules and tiles are no-ops), so that rulesets of
        # different sizes share one compiled reset/step instead of one compile each.
        params = params.replace(ruleset=_ruleset_arrays(
            ruleset, _bucket(len(ruleset.rules)), _bucket(len(ruleset.init_tiles))))
    return env, params


def _bucket(n: int, size: int = 16) -> int:
    return size * max(1, -(-n // size))


def _ruleset_arrays(ruleset: Ruleset, n_rules: int | None = None, n_tiles: int | None = None):
    from xminigrid.types import RuleSet

    enc = ruleset.encode(n_rules, n_tiles)
    return RuleSet(goal=jnp.asarray(enc["goal"]), rules=jnp.asarray(enc["rules"]),
                   init_tiles=jnp.asarray(enc["init_tiles"]))


# ------------------------------------------------------------------ labeling, traced in batch

@dataclass(frozen=True)
class _Lifted:
    key: str  # the function's code with its jnp.array integer literals taken out
    constants: tuple[int, ...]
    function: Callable[[Any, jax.Array], jax.Array]  # (state, constants) -> bool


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


#: Traced-once functions by their lifted code, shared by every env built in this process.
_LIFTED_CODE: dict[str, Callable] = {}


def _lift(fn: ast.FunctionDef, tree: ast.Module, module_ns: Callable[[], dict]) -> _Lifted:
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
    if key not in _LIFTED_CODE:
        ns = module_ns()
        exec(compile(ast.fix_missing_locations(ast.Module(body=[body], type_ignores=[])),  # noqa: S102 - checked source
                     "<labeling>", "exec"), ns)
        _LIFTED_CODE[key] = ns.pop("_lifted")
    return _Lifted(key, tuple(lifter.constants), _LIFTED_CODE[key])


def lift_labeling(source: str, events: Sequence[str], task_id: str) -> list[_Lifted]:
    """Admit ``source`` through the XLand sandbox policy and lift each event's function.
    Raises :class:`XLandTaskError` naming the task and the problem."""
    tree, checked, diags = check_source(source, XLAND)
    missing = [e for e in events if e not in checked]
    if has_errors(diags) or missing or tree is None:
        problems = [f"{d.code}: {d.message}" for d in diags if d.severity == "error"]
        problems += [f"no admitted labeling function for event {e}" for e in missing]
        raise XLandTaskError(f"task {task_id}: " + "; ".join(problems))
    ns: dict[str, Any] = {}

    def module_ns() -> dict:  # the module's checked definitions, executed once, on demand
        if not ns:
            ns.update(XLAND.namespace())
            kept = [n for n in tree.body if isinstance(n, ast.FunctionDef) and
                    checked.get(n.name) is n or isinstance(n, ast.Assign)]
            exec(compile(ast.Module(body=kept, type_ignores=[]), "<labeling>", "exec"), ns)  # noqa: S102
        return ns

    return [_lift(checked[e], tree, module_ns) for e in events]


class BatchLabeling:
    """Truth of every sub-env's events on a batch of states: ``holds(states) -> [B, E_max]``.
    Pure and traceable; sub-env ``b`` evaluates its own task's functions, column order as in
    its LARM."""

    def __init__(self, lifted: Sequence[Sequence[_Lifted]], e_max: int,
                 names: Sequence[tuple[str, Sequence[str]]], state_shape: Any):
        """``names[b]`` is (task id, event names) of sub-env ``b``; ``state_shape`` one state's
        ``jax.eval_shape``, to check each traced function once, naming a task that uses it."""
        groups: dict[str, tuple[Callable, list[int], list[int], list[tuple[int, ...]]]] = {}
        for b, functions in enumerate(lifted):
            for j, f in enumerate(functions):
                fn, rows, cols, consts = groups.setdefault(f.key, (f.function, [], [], []))
                rows.append(b)
                cols.append(j)
                consts.append(f.constants)
        self.groups = [(fn, np.array(r, np.int32), np.array(c, np.int32),
                        np.array(k, np.int32).reshape(len(r), -1))
                       for fn, r, c, k in groups.values()]
        self.n_envs, self.e_max = len(lifted), e_max
        for fn, rows, cols, consts in self.groups:
            task_id, events = names[rows[0]]
            where = f"task {task_id}: labeling function {events[cols[0]]}"
            try:
                out = jax.eval_shape(fn, state_shape, jax.ShapeDtypeStruct(consts.shape[1:],
                                                                          np.int32))
            except Exception as e:  # noqa: BLE001 - model code: any tracing failure
                raise XLandTaskError(f"{where} cannot be traced by JAX ({type(e).__name__}: "
                                     f"{str(e).splitlines()[0] if str(e) else ''})") from None
            shape = getattr(out, "shape", ())
            if shape != () or not (out.dtype == bool if hasattr(out, "dtype") else True):
                raise XLandTaskError(f"{where} returns {getattr(out, 'dtype', type(out))}"
                                     f"{list(shape)}, not one boolean")

    def __call__(self, states) -> jax.Array:
        holds = jnp.zeros((self.n_envs, self.e_max), bool)
        for fn, rows, cols, consts in self.groups:
            sub = jax.tree.map(lambda x, rows=rows: x[rows], states)
            values = jax.vmap(lambda s, k, fn=fn: jnp.asarray(fn(s, k), bool))(
                sub, jnp.asarray(consts))
            holds = holds.at[rows, cols].set(values)
        return holds


# ------------------------------------------------------------------ the vector env

class XLandVectorEnv(gym.vector.VectorEnv):
    """``len(tasks)`` XLand sub-envs, sub-env ``b`` running ``tasks[b]``.

    Observation ``Dict(obs=uint8 [B, 5, 5, 2] (the symbolic view), larm=float32 [B, dim])``;
    reward ``R_env + R_RM`` (see :mod:`harness.envs.product` for the ablation ``variant``).
    ``infos`` holds arrays: ``larm_state`` (index into the task's compiled states),
    ``larm_event`` (column that fired, its LARM's event count for else, -1 on a reset),
    ``larm_final``, ``reward_env``, ``reward_rm``, ``success`` and ``task_index``.

    Example:
        >>> from harness.envs.xland_rules import Goal, Ruleset, Tile
        >>> from harness.envs.xland_reference import compile_ruleset
        >>> rs = Ruleset(Goal("hold", (Tile(3, 1),)), (), (Tile(3, 1),))
        >>> ref = compile_ruleset(rs)
        >>> task = XLandTask("hold-red-ball", rs, ref.larm, ref.labeling_source,
        ...                  np.eye(2, dtype=np.float32))
        >>> env = XLandVectorEnv([task, task])
        >>> obs, infos = env.reset(seed=0)
        >>> obs["obs"].shape, obs["larm"].shape, infos["larm_state"].tolist()
        ((2, 5, 5, 2), (2, 2), [0, 0])

    Warning:
        Sub-envs share the env id (grid size) and the compiled step; rules, goals, object
        counts and LARMs may all differ. The first step compiles (seconds).
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, tasks: Sequence[XLandTask], env_id: str = DEFAULT_ENV,
                 variant: str = "full", reset_slots: int | Sequence[int] = (8, 64),
                 with_larm: bool = True):
        from xminigrid.types import RuleSet

        from harness.envs.product import VARIANTS

        if not tasks:
            raise XLandTaskError("XLandVectorEnv needs at least one task")
        if variant not in VARIANTS:
            raise XLandTaskError(f"variant {variant!r} is not one of {', '.join(VARIANTS)}")
        self.tasks, self.variant, self.num_envs = list(tasks), variant, len(tasks)
        self.with_larm = with_larm  # False: the bare env (no labeling, u fixed, z_u zero)
        self.env, params = _make(env_id)
        n_rules = max(1, max(len(t.ruleset.rules) for t in tasks))
        n_tiles = max(1, max(len(t.ruleset.init_tiles) for t in tasks))
        encoded = [t.ruleset.encode(n_rules, n_tiles) for t in tasks]
        self.params = params.replace(ruleset=RuleSet(
            goal=jnp.asarray(np.stack([e["goal"] for e in encoded])),
            rules=jnp.asarray(np.stack([e["rules"] for e in encoded])),
            init_tiles=jnp.asarray(np.stack([e["init_tiles"] for e in encoded]))))

        tables, lifted, names, seen = [], [], [], {}
        for t in tasks:
            if id(t) not in seen:  # sub-envs may share a task object
                seen[id(t)] = (self._compile(t), lift_labeling(t.labeling_source,
                                                               t.larm.events, t.task_id))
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
                raise XLandTaskError(f"task {t.task_id}: embedding dim {t.embeddings.shape[1]}"
                                     f" differs from the first task's {dim}")
            emb[b, :len(t.embeddings)] = t.embeddings
        if variant in ("no-embedding", "baseline") or not with_larm:
            emb[:] = 0
        self.use_rm_reward = variant in ("full", "no-embedding")
        one = jax.tree.map(lambda x: x[0], self.params)
        state_shape = jax.eval_shape(self.env.reset, one, jax.random.key(0)).state
        self.labels = BatchLabeling(lifted, batch.priority.shape[2], names, state_shape)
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
        obs_shape = self.env.observation_shape(params)
        self.single_observation_space = gym.spaces.Dict({
            "obs": gym.spaces.Box(0, 255, tuple(obs_shape), np.uint8),
            "larm": gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)})
        self.single_action_space = gym.spaces.Discrete(self.env.num_actions(params))
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space,
                                                         self.num_envs)
        self._carry = None
        self._done = np.zeros(self.num_envs, bool)

    @staticmethod
    def _compile(task: XLandTask):
        tables = compile_larm(task.larm)
        if task.embeddings.ndim != 2 or len(task.embeddings) != len(tables.states):
            raise XLandTaskError(f"task {task.task_id}: embeddings must be "
                                 f"[{len(tables.states)}, dim], got "
                                 f"{list(np.shape(task.embeddings))}")
        return tables

    # -- pure, compiled functions
    def _reset_all(self, consts, key):
        keys = jax.random.split(key, self.num_envs)
        timestep = jax.vmap(self.env.reset)(self.params, keys)
        u = consts[3]
        return timestep, u, key

    def _step(self, consts, carry, actions, reset_rows):
        next_state, reward, priority, initial, final, emb = consts
        timestep, u, key = carry
        key, sub = jax.random.split(key)
        stepped = jax.vmap(self.env.step)(self.params, timestep, actions)
        # NEXT_STEP autoreset: rows listed in reset_rows (padded with num_envs) start over.
        rows = jnp.minimum(reset_rows, self.num_envs - 1)
        fresh = jax.vmap(self.env.reset)(jax.tree.map(lambda x: x[rows], self.params),
                                         jax.random.split(sub, reset_rows.shape[0]))
        timestep = jax.tree.map(lambda s, f: s.at[reset_rows].set(f, mode="drop"),
                                stepped, fresh)
        is_reset = jnp.zeros(self.num_envs, bool).at[reset_rows].set(True, mode="drop")
        if self.with_larm:
            holds = self.labels(timestep.state)
            u_next, r_rm, fired = batch_step(next_state, reward, priority, u, holds, xp=jnp)
        else:
            u_next, r_rm, fired = u, jnp.zeros(self.num_envs), jnp.full(self.num_envs, -1)
        u_next = jnp.where(is_reset, initial, u_next)
        r_rm = jnp.where(is_reset, 0.0, r_rm)
        fired = jnp.where(is_reset, -1, fired)
        last = timestep.step_type == 2
        terminated = last & (timestep.discount == 0)
        truncated = last & ~terminated
        r_env = timestep.reward
        total = r_env + (r_rm if self.use_rm_reward else 0.0)
        rows_all = jnp.arange(self.num_envs)
        out = {"obs": timestep.observation, "larm": emb[rows_all, u_next],
               "reward": total, "terminated": terminated, "truncated": truncated,
               "larm_state": u_next, "larm_event": fired,
               "larm_final": final[rows_all, u_next], "reward_env": r_env,
               "reward_rm": r_rm if self.use_rm_reward else jnp.zeros_like(r_rm),
               "success": terminated & (r_env > 0)}
        return (timestep, u_next, key), out

    def timestep(self, b: int):
        """Sub-env ``b``'s current xminigrid TimeStep (for :class:`XLandEnv` comparisons)."""
        return jax.tree.map(lambda x: x[b], self._carry[0])

    # -- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = int(np.random.SeedSequence(seed).generate_state(1)[0]) if seed is None else seed
        self._carry = self._reset_fn(self._consts, jax.random.key(seed))
        self._done[:] = False
        timestep, u, _ = self._carry
        u = np.asarray(u)
        rows = np.arange(self.num_envs)
        obs = {"obs": np.asarray(timestep.observation),
               "larm": np.asarray(self._consts[5])[rows, u]}
        infos = {"larm_state": u, "task_index": rows}
        return obs, infos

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


# ------------------------------------------------------------------ one env

class XLandEnv(gym.Env):
    """One XLand-MiniGrid episode stream for one ruleset, as a plain gymnasium Env.

    ``self.state`` is the xminigrid ``State`` after the last call (what labeling functions
    take: use ``label_args=xland_state`` with :class:`LARMWrapper`). ``reset(options=
    {"timestep": ts})`` continues from a given TimeStep, e.g. one sub-env of an
    :class:`XLandVectorEnv` (:meth:`XLandVectorEnv.timestep`), so the two can be compared
    step by step.
    """

    metadata = {"render_modes": []}

    def __init__(self, ruleset: Ruleset, env_id: str = DEFAULT_ENV):
        self.ruleset = ruleset
        self.env, self.params = _make(env_id, ruleset)
        self.observation_space = gym.spaces.Box(
            0, 255, tuple(self.env.observation_shape(self.params)), np.uint8)
        self.action_space = gym.spaces.Discrete(self.env.num_actions(self.params))
        self._reset, self._step = _jitted(env_id)
        self.timestep = None

    @property
    def state(self):
        return self.timestep.state

    def reset_from(self, timestep):
        """Continue from an existing xminigrid TimeStep (e.g. one sub-env of a vector env)."""
        self.timestep = timestep
        return np.asarray(timestep.observation), {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options={"timestep": ts}`` continues from ``ts`` instead of a fresh episode."""
        super().reset(seed=seed)
        if options and "timestep" in options:
            return self.reset_from(options["timestep"])
        key = jax.random.key(int(self.np_random.integers(2**31)))
        return self.reset_from(self._reset(self.params, key))

    def step(self, action):
        if self.timestep is None:
            raise RuntimeError("call reset() before step()")
        self.timestep = self._step(self.params, self.timestep, jnp.asarray(action, jnp.int32))
        ts = self.timestep
        last = bool(ts.step_type == 2)
        terminated = last and float(ts.discount) == 0.0
        return (np.asarray(ts.observation), float(ts.reward), terminated,
                last and not terminated, {})


_JITTED: dict[str, tuple[Callable, Callable]] = {}


def _jitted(env_id: str) -> tuple[Callable, Callable]:
    """One compiled reset/step per env id, shared by every XLandEnv (rulesets are inputs)."""
    if env_id not in _JITTED:
        env, _ = _make(env_id)
        _JITTED[env_id] = (jax.jit(env.reset), jax.jit(env.step))
    return _JITTED[env_id]


def xland_state(env: gym.Env, obs: Any, info: dict) -> tuple:
    """XLand labeling input for :class:`LARMWrapper`: ``(state,)``."""
    return (env.unwrapped.state,)
