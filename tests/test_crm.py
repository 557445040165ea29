"""Counterfactual experience (CRM): the full-label product wrapper, the replay's expansion of a
record to every machine state against a brute-force walk of each machine, uniform and
prioritized sampling over (record, state) pairs, and a short real CRM training through RLlib."""

from __future__ import annotations

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid envs)
import numpy as np
import pytest
from ray.rllib.core.columns import Columns
from ray.rllib.env.single_agent_episode import SingleAgentEpisode

from harness.envs.product import LARMWrapper
from harness.larm.labeling import load_labeling
from harness.larm.text import parse_larm
from harness.rl.config import TrainError
from harness.rl.crm import CRMError, CRMMachines
from harness.rl.lean_replay import TransitionReplay
from harness.rl.train import TrainConfig, build_algorithm

# Two machines of different sizes, so the batch pads: a has a priority between two events that
# can hold at once, a negative reward, an else transition that moves, and a final state; b is a
# two-step chain with a final state.
MACHINE_A = """REWARD_MACHINE:
STATES: a0, a1, a2, a3
INITIAL_STATE: a0
TRANSITION_FUNCTION:
(a0, e1) -> a1
(a0, e0) -> a2
(a0, else) -> a0
(a1, e2) -> a0
(a1, e0) -> a3
(a1, else) -> a1
(a2, e1) -> a3
(a2, else) -> a1
(a3, else) -> a3
REWARD_FUNCTION:
(a0, e1, a1) -> 0.25
(a0, e0, a2) -> 0.5
(a1, e2, a0) -> -0.25
(a1, e0, a3) -> 1.0
(a2, e1, a3) -> 2.0
(a2, else, a1) -> 0.125
INSTRUCTIONS:
a0: zero
a1: one
a2: two
a3: done
"""
MACHINE_B = """REWARD_MACHINE:
STATES: b0, b1, b2
INITIAL_STATE: b0
TRANSITION_FUNCTION:
(b0, f) -> b1
(b0, else) -> b0
(b1, f) -> b2
(b1, else) -> b1
(b2, else) -> b2
REWARD_FUNCTION:
(b0, f, b1) -> 0.5
(b1, f, b2) -> 1.0
INSTRUCTIONS:
b0: first
b1: second
b2: done
"""
GAMMA = 0.9
OBS = gym.spaces.Box(0, 255, (1,), np.uint8)


def _wrapper(text: str, task_id: str, variant: str = "full", shaping=None) -> LARMWrapper:
    larm = parse_larm(text)
    source = "\n".join(f"def {e}(env):\n    return False\n" for e in larm.events)
    n = len(larm.referenced_states)
    z = np.arange(n * 2, dtype=np.float32).reshape(n, 2) + 10 * len(task_id)
    return LARMWrapper(gym.make("MiniGrid-Empty-5x5-v0"), larm,
                       load_labeling(source, larm.events), z, task_id=task_id, variant=variant,
                       all_labels=True, shaping_gamma=shaping)


@pytest.fixture(scope="module")
def machines():
    return CRMMachines.of([_wrapper(MACHINE_A, "task-a"), _wrapper(MACHINE_B, "task-b")])


def _episode(task_id: str, labels, env_rewards, terminated=False, start=0, key="larm_labels",
             states=None):
    """An episode of the product space with its infos: obs[t] = start + t; ``states`` names
    the machine state at each observation (the wrapper's ``larm_state``)."""
    n = len(labels)
    obs = [{"obs": np.array([start + t], np.uint8), "larm": np.zeros(2, np.float32)}
           for t in range(n + 1)]
    infos = [{}] + [{key: m, "reward_env": r, "task_id": task_id}
                    for m, r in zip(labels, env_rewards)]
    for info, state in zip(infos, states or []):
        info["larm_state"] = state
    episode = SingleAgentEpisode(observations=obs, actions=list(range(n)),
                                 rewards=[r + 5.0 for r in env_rewards],  # R_RM of the real u
                                 infos=infos, terminated=terminated, len_lookback_buffer=0)
    episode.to_numpy()
    return episode


def _brute_force(wrapper: LARMWrapper, u: int, labels, env_rewards, terminated: bool,
                 gamma: float, rm: bool = True):
    """Walk the machine from ``u`` with its own one-machine step (LARMTables.step)."""
    t, ret = wrapper.tables, 0.0
    for k, (mask, r_env) in enumerate(zip(labels, env_rewards)):
        u, r_rm, _ = t.step(u, lambda j: bool(mask >> j & 1))
        if terminated and k == len(labels) - 1 and wrapper.shaping_gamma is not None:
            r_rm += wrapper.shaping_gamma * wrapper.values[u]  # Phi = 0 where the env ends
        ret += gamma ** k * (r_env + (r_rm if rm else 0.0))
        if t.final[u]:
            return ret, True, k + 1, u
    return ret, terminated, len(labels), u


def _replay(machines, n_step: int, alpha=None, capacity: int = 64, crm_real: float = 0.0,
            crm_consistent: bool = False):
    space = gym.spaces.Dict(obs=OBS, larm=gym.spaces.Box(-np.inf, np.inf, (2,), np.float32))
    return TransitionReplay(space, capacity, n_step=n_step, gamma=GAMMA, alpha=alpha, seed=1,
                            crm=machines, crm_real=crm_real, crm_consistent=crm_consistent)


def _lived(wrapper: LARMWrapper, labels) -> list[str]:
    """The states a machine really walks through on ``labels`` (its own one-machine step)."""
    t = wrapper.tables
    u, names = t.initial, [t.states[t.initial]]
    for mask in labels:
        u = t.step(u, lambda j: bool(mask >> j & 1))[0]
        names.append(t.states[u])
    return names


# Label bitmasks over each machine's events (A: e1, e0, e2 in the order they appear; B: f).
RNG = np.random.default_rng(7)
EPISODE_A = (RNG.integers(0, 8, 9).tolist(), RNG.normal(size=9).round(3).tolist())
EPISODE_B = (RNG.integers(0, 2, 6).tolist(), RNG.normal(size=6).round(3).tolist())


@pytest.mark.parametrize("n_step", [1, 3])
@pytest.mark.parametrize("alpha", [None, 0.7])
@pytest.mark.parametrize("shaping", [None, 0.8])
def test_every_counterfactual_matches_a_brute_force_walk(n_step, alpha, shaping):
    """Prioritized or not, 1- or 3-step, with the machine's rewards or potential-shaped ones
    (whose Phi is 0 where the env terminates in a non-final state)."""
    wrappers = {"task-a": _wrapper(MACHINE_A, "task-a", shaping=shaping),
                "task-b": _wrapper(MACHINE_B, "task-b", shaping=shaping)}
    machines = CRMMachines.of(list(wrappers.values()))
    assert wrappers["task-a"].tables.events == ("e1", "e0", "e2")
    replay = _replay(machines, n_step, alpha)
    replay.add_episodes([_episode("task-a", *EPISODE_A, terminated=True),
                         _episode("task-b", *EPISODE_B, terminated=False, start=100)])
    # task-b's episode did not end: its last n - 1 steps wait for more rewards
    assert len(replay) == 9 + 6 - (n_step - 1)
    expected = {}  # leaf -> (return, done, n, u_end, obs, next obs)
    records = [("task-a", t, *EPISODE_A, True, 0) for t in range(9)] + \
              [("task-b", t, *EPISODE_B, False, 100) for t in range(6 - (n_step - 1))]
    for i, (task, t, labels, rewards, terminated, start) in enumerate(records):
        w = wrappers[task]
        end = min(t + n_step, len(labels))
        for u in range(len(w.tables.states)):
            if w.tables.final[u]:
                continue
            walk = _brute_force(w, u, labels[t:end], rewards[t:end],
                                terminated and end == len(labels), GAMMA)
            expected[i * machines.max_states + u] = (*walk, start + t, start + end, task)
    assert replay._pairs == len(expected) == 9 * 3 + (6 - (n_step - 1)) * 2
    seen = set()
    for _ in range(60):
        index, batch = replay.sample(32)
        for j, leaf in enumerate(index):
            ret, done, n, u_end, obs, next_obs, task = expected[int(leaf)]  # KeyError: bad pair
            seen.add(int(leaf))
            u = int(leaf) % machines.max_states
            w = wrappers[task]
            assert batch[Columns.REWARDS][j] == pytest.approx(ret, abs=1e-5)
            assert bool(batch[Columns.TERMINATEDS][j]) is done
            assert batch["n_step"][j] == n
            assert int(batch[Columns.OBS]["obs"][j, 0]) == obs
            assert int(batch[Columns.NEXT_OBS]["obs"][j, 0]) == next_obs
            assert np.array_equal(batch[Columns.OBS]["larm"][j], w.embeddings[u])
            assert np.array_equal(batch[Columns.NEXT_OBS]["larm"][j], w.embeddings[u_end])
    assert seen == set(expected)  # every pair is reachable, and no final or padded one


def test_uniform_sampling_is_uniform_over_pairs(machines):
    replay = _replay(machines, 1)
    replay.add_episodes([_episode("task-a", [0] * 4, [0.0] * 4, terminated=True),
                         _episode("task-b", [0] * 4, [0.0] * 4, terminated=True)])
    leaves = np.concatenate([replay.sample(256)[0] for _ in range(100)])
    _, counts = np.unique(leaves, return_counts=True)
    # 4 records x 3 starts + 4 records x 2 starts = 20 pairs, each 1/20 (not 1/8 per record)
    assert len(counts) == 20
    assert np.allclose(counts / counts.sum(), 1 / 20, atol=0.012)


def test_prioritized_sampling_and_weights_are_per_pair(machines):
    replay = _replay(machines, 1, alpha=1.0)
    replay.add_episodes([_episode("task-b", [1, 1], [0.0, 0.0], terminated=True)])
    # records 0 and 1, states b0 and b1 (b2 is final; rows are padded to A's 4 states)
    leaves = np.array([0, 1, 4, 5])
    replay.update_priorities(leaves, np.array([1.0, 2.0, 3.0, 4.0]) - 1e-6)
    index, batch = replay.sample(4000, beta=1.0)
    freq = np.array([(index == leaf).mean() for leaf in leaves])
    assert np.allclose(freq, [0.1, 0.2, 0.3, 0.4], atol=0.02)
    # importance weights (N p)^-beta over the 4 pairs, scaled by their max
    weight = {int(leaf): w for leaf, w in zip(index, batch["weights"])}
    assert weight[0] == pytest.approx(1.0)  # (4 * 0.1)^-1 = 2.5, the largest
    assert weight[5] == pytest.approx((4 * 0.4) ** -1 / 2.5, rel=1e-4)
    # overwriting the ring removes a record's pairs and gives the new one the max priority
    small = _replay(machines, 1, alpha=1.0, capacity=2)
    small.add_episodes([_episode("task-a", [0, 0, 0], [0.0] * 3, terminated=True)])
    assert small._pairs == 2 * 3 and len(small) == 2


@pytest.mark.parametrize("real", [1.0, 0.5])
def test_crm_real_draws_its_share_of_a_batch_at_the_lived_state(real):
    """With crm_real = f, f of a uniform batch is (record, the state the agent was in), the
    rest uniform over pairs; a record whose lived state is final has no lived pair."""
    wrappers = [_wrapper(MACHINE_A, "task-a"), _wrapper(MACHINE_B, "task-b")]
    machines = CRMMachines.of(wrappers)
    labels_b = [0, 1, 0, 1, 0, 0]  # b0 b0 b1 b1 b2(final) b2 b2: the last two live in b2
    lived = {"task-a": _lived(wrappers[0], EPISODE_A[0]), "task-b": _lived(wrappers[1], labels_b)}
    assert lived["task-b"] == ["b0", "b0", "b1", "b1", "b2", "b2", "b2"]
    replay = _replay(machines, 1, crm_real=real)
    replay.add_episodes([_episode("task-a", *EPISODE_A, terminated=True, states=lived["task-a"]),
                         _episode("task-b", labels_b, [0.0] * 6, terminated=True, start=100,
                                  states=lived["task-b"])])
    u_max = machines.max_states
    records = [(wrappers[0], name) for name in lived["task-a"][:9]] + \
              [(wrappers[1], name) for name in lived["task-b"][:6]]
    real_leaves = {i * u_max + w.tables.states.index(name) for i, (w, name) in enumerate(records)
                   if not w.tables.final[w.tables.states.index(name)]}
    n = len(real_leaves)
    assert n == 9 + 4 and replay._pairs == 9 * 3 + 6 * 2  # task-b's records 4, 5 live in b2
    leaves = np.concatenate([replay.sample(200)[0] for _ in range(50)])
    share = np.isin(leaves, list(real_leaves)).mean()
    # f of the batch draws records for their lived pair (13 of 15 have one), and the uniform
    # rest hits a lived pair with probability 13 / 39
    expected = real * n / 15 + (1 - real * n / 15) * n / replay._pairs
    assert share == pytest.approx(expected, abs=0.02)
    assert set(np.unique(leaves)) <= set(range(len(records) * u_max))


def test_resting_states_are_those_the_machines_own_step_leaves_in_place(machines):
    wrappers = [_wrapper(MACHINE_A, "task-a"), _wrapper(MACHINE_B, "task-b")]
    for b, w in enumerate(wrappers):
        t = w.tables
        for mask in range(8):
            got = machines.resting(np.array([b]), np.array([mask]))[0]
            want = [t.step(u, lambda j: bool(mask >> j & 1))[0] == u
                    for u in range(len(t.states))]
            assert got.tolist() == want + [False] * (machines.max_states - len(want)), mask


@pytest.mark.parametrize("alpha, real", [(None, 0.0), (None, 0.5), (0.7, 0.0)])
def test_consistent_counterfactuals_start_only_where_the_labels_of_s_leave_the_machine(alpha,
                                                                                       real):
    """crm_consistent: a record expands to the non-final states its s's labels (those of the
    info before the step; none on the reset's) leave at rest, and to its lived state always
    (only to it where the env ended); sampling, uniform, mixed or prioritized, draws exactly
    those pairs."""
    w = _wrapper(MACHINE_A, "task-a")
    machines = CRMMachines.of([w, _wrapper(MACHINE_B, "task-b")])
    labels, rewards = EPISODE_A
    lived = _lived(w, labels)
    replay = _replay(machines, 1, alpha, crm_real=real, crm_consistent=True)
    replay.add_episodes([_episode("task-a", labels, rewards, terminated=True, states=lived)])
    t, u_max = w.tables, machines.max_states
    expected = set()
    for k in range(len(labels)):
        before = labels[k - 1] if k else 0
        for u, name in enumerate(t.states):
            rests = t.step(u, lambda j: bool(before >> j & 1))[0] == u
            ended = k == len(labels) - 1  # the env ended there: the lived pair only
            if not t.final[u] and ((rests and not ended) or name == lived[k]):
                expected.add(k * u_max + u)
    assert replay._pairs == len(expected) < len(labels) * 3, "some pairs are inconsistent"
    seen = set(np.concatenate([replay.sample(64)[0] for _ in range(60)]).tolist())
    assert seen == expected


def test_all_labels_reset_reports_the_labels_of_the_first_state():
    larm = parse_larm(MACHINE_B)
    wrapper = LARMWrapper(gym.make("MiniGrid-Empty-5x5-v0"), larm,
                          load_labeling("def f(env):\n    return env.agent_pos[0] == 1\n",
                                        larm.events), np.zeros((3, 2), np.float32),
                          task_id="b", all_labels=True)
    _, info = wrapper.reset(seed=0)
    assert info["larm_labels"] == 1 and info["larm_state"] == "b0"  # Empty starts at (1, 1)
    _, info = LARMWrapper(gym.make("MiniGrid-Empty-5x5-v0"), larm,
                          load_labeling("def f(env):\n    return False\n", larm.events),
                          np.zeros((3, 2), np.float32), task_id="b", all_labels=True
                          ).reset(seed=0)
    assert info["larm_labels"] == 0


def test_crm_real_refuses_what_it_cannot_draw(machines):
    with pytest.raises(CRMError, match="prioritized replay"):
        _replay(machines, 1, alpha=0.5, crm_real=0.5)
    with pytest.raises(CRMError, match=r"crm_real = 1.5: .* \[0, 1\]"):
        _replay(machines, 1, crm_real=1.5)
    replay = _replay(machines, 1, crm_real=0.5)
    with pytest.raises(CRMError, match="step 0 of an episode \\(task 'task-b'\\): machine state "
                                       "None"):
        replay.add_episodes([_episode("task-b", [0], [0.0], terminated=True)])
    with pytest.raises(CRMError, match="machine state 'a0' is not one of its machine's"):
        replay.add_episodes([_episode("task-b", [0], [0.0], terminated=True,
                                      states=["a0", "b0"])])
    with pytest.raises(TrainError, match="crm_real=0.5 with --algo rainbow"):
        TrainConfig(taskset="minigrid-doorkey", algo="rainbow", crm=True,
                    overrides={"crm_real": "0.5"})
    mixed = TrainConfig(taskset="minigrid-doorkey", algo="dqn", crm=True,
                        overrides={"crm_real": "0.5"})
    assert "dqn-crm-real0.5" in mixed.run_dir  # another mix is another run
    consistent = TrainConfig(taskset="minigrid-doorkey", algo="dqn", crm=True,
                             overrides={"crm_real": "0.5", "crm_consistent": "true"})
    assert "dqn-crm-real0.5-consistent" in consistent.run_dir


def test_full_labels_step_the_machine_exactly_as_short_circuit_labels(embedder):
    from tasksets.registry import load_taskset

    task = load_taskset("minigrid-doorkey").task("doorkey-5x5")
    envs = [task.make_product_env(embedder, all_labels=flag) for flag in (False, True)]
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 6, 300)
    for env in envs:
        env.reset(seed=3)
    lab, events = envs[1].labeling, envs[1].tables.events
    seen = set()
    for a in actions:
        steps = [env.step(int(a)) for env in envs]
        (_, r0, *_, i0), (_, r1, *_, i1) = steps
        assert (r0, i0["larm_state"], i0["larm_event"]) == (r1, i1["larm_state"],
                                                              i1["larm_event"])
        assert "larm_labels" not in i0
        truth = sum(1 << j for j, e in enumerate(events) if lab(e, envs[1].unwrapped))
        assert i1["larm_labels"] == truth
        seen.add(truth)
        if steps[0][2] or steps[0][3]:
            for env in envs:
                env.reset(seed=4)
    assert len(seen) > 1  # the walk labeled more than one thing true


def test_crm_refuses_what_it_cannot_expand(machines):
    with pytest.raises(CRMError, match="no-embedding"):
        CRMMachines.of([_wrapper(MACHINE_B, "b", variant="no-embedding")])
    plain = _wrapper(MACHINE_B, "b")
    plain.all_labels = False
    with pytest.raises(CRMError, match="all_labels"):
        CRMMachines.of([plain])
    replay = _replay(machines, 1)
    episode = _episode("task-a", [0], [0.0], terminated=True, key="labels")
    with pytest.raises(CRMError, match="step 0 of an episode: its info has no larm_labels"):
        replay.add_episodes([episode])
    with pytest.raises(CRMError, match="task 'elsewhere' is not one of"):
        replay.add_episodes([_episode("elsewhere", [0], [0.0], terminated=True)])
    # consistent, an ended one-step episode keeps only its lived pair, here unknown: none
    ended = _replay(machines, 1, crm_consistent=True)
    ended.add_episodes([_episode("task-a", [0], [0.0], terminated=True)])
    with pytest.raises(CRMError, match="none of the 1 stored records has a counterfactual"):
        ended.sample(4)
    for kwargs, message in (({"algo": "ppo"}, "off-policy"),
                            ({"variant": "baseline"}, "sees z_u"),
                            ({"variant": "no-embedding"}, "sees z_u")):
        with pytest.raises(TrainError, match=message):
            TrainConfig(taskset="minigrid-doorkey", crm=True, **kwargs)


def test_the_compiled_vector_envs_labels_step_every_machine_as_the_env_did(embedder):
    """XLand's compiled step exports every event's label: stepping each sub-env's machine on
    them from its last state (CRM's own step) gives the state the env moved it to."""
    from harness.rl.envs import vector_train_env
    from harness.rl.train import task_larms
    from tasksets.registry import load_taskset

    env = vector_train_env(task_larms(load_taskset("xland-3"), "reference"), embedder, "full",
                           6)
    machines = CRMMachines.build(*env.env.machines())
    assert machines.task_ids == tuple(dict.fromkeys(env.task_ids))
    row = np.array([machines.index()[t] for t in env.task_ids])
    _, info = env.reset(seed=0)
    u = info["larm_state"]
    rng, moved, seen = np.random.default_rng(0), 0, set()
    for _ in range(300):
        _, _, term, trunc, info = env.step(rng.integers(0, 6, 6))
        fresh = info["larm_event"] < 0  # a sub-env's reset step: no transition
        u_next, _ = machines.step(row, u, info["larm_labels"].astype(np.int64))
        assert [machines.state_row(b, s) for b, s in zip(row, u)] == list(u)  # rows already
        assert np.array_equal(u_next[~fresh], info["larm_state"][~fresh])
        assert list(info["task_id"]) == list(env.task_ids)
        moved += int((info["larm_state"] != u)[~fresh].sum())
        seen |= set(info["larm_labels"].tolist())
        u = info["larm_state"]
    assert moved > 0 and len(seen) > 1  # machines moved, and labels varied


def test_a_short_crm_training_replays_counterfactual_pairs_and_their_td_errors(local_ray, tmp_path):
    """Rainbow with a remote env runner: the episodes' infos cross to the learner, and
    batches hold states the agent was not in."""
    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5", "doorkey-6x6"],
                      algo="rainbow", steps=10**6, num_env_runners=1,
                      num_envs_per_env_runner=4, out=str(tmp_path), crm=True,
                      overrides={"learning_starts": 200})
    assert "rainbow-crm" in cfg.run_dir
    algo = build_algorithm(cfg)[0]
    try:
        for _ in range(2):
            result = algo.train()
        replay = algo.replay
        assert replay.crm.task_ids == ("doorkey-5x5", "doorkey-6x6")
        assert replay._pairs == 3 * len(replay)  # u0-u2 of each record; u3 is final
        assert np.isfinite(result["learners"]["default_policy"]["qf_loss"])
        index, batch = replay.sample(512)
        states = index % replay.crm.max_states
        assert set(states.tolist()) == {0, 1, 2}
        z = replay.crm.embeddings[replay.task[index // replay.crm.max_states], states]
        assert np.array_equal(batch[Columns.OBS]["larm"], z)
        leaves = replay.tree.tree[replay.tree.size:replay.tree.size + 3 * len(replay)]
        assert len(np.unique(leaves)) > 2  # TD errors of pairs reached the tree
    finally:
        algo.stop()


# a second CRM training; CI keeps the one above and the consistent pairs' unit tests
@pytest.mark.slow
def test_a_short_consistent_crm_training_keeps_the_pairs_the_real_infos_allow(local_ray,
                                                                              tmp_path):
    """DQN on TileSequence with crm_consistent, the episodes RLlib's runner gave: each record
    expands to its lived state and to the non-final states the labels of its s (the infos
    before each step, the reset's included) leave at rest, and to no other; the step where
    the env ended the episode to its lived state only."""
    cfg = TrainConfig(taskset="minigrid-sequence", tasks=["tiles-red-blue-yellow"], algo="dqn",
                      steps=10**6, num_env_runners=0, out=str(tmp_path), crm=True,
                      overrides={"learning_starts": 200, "crm_consistent": True})
    assert "dqn-crm-consistent" in cfg.run_dir
    algo = build_algorithm(cfg)[0]
    replay, seen = algo.replay, []
    add = replay.add_episodes

    def spy(episodes):  # the episodes as the replay got them, in its order (1-step records)
        seen.extend((e.get_infos(), e.is_terminated) for e in episodes)
        return add(episodes)

    replay.add_episodes = spy
    try:
        for _ in range(3):
            result = algo.train()
        assert np.isfinite(result["learners"]["default_policy"]["qf_loss"])
        assert replay.n_step == 1 and len(replay) < replay.capacity
        t = replay.crm.tables
        expected = []
        for infos, terminated in seen:
            for k in range(len(infos) - 1):
                before, lived = infos[k].get("larm_labels", 0), infos[k]["larm_state"]
                rests = replay.crm.resting(np.array([0]), np.array([before]))[0]
                ended = terminated and k == len(infos) - 2  # the env's success: lived only
                row = [bool(not t.final[0, u] and ((rests[u] and not ended) or f"u{u}" == lived))
                       for u in range(replay.crm.max_states)]
                expected.append(row)
        n = len(replay)
        assert n == len(expected) and "larm_labels" in seen[0][0][0], "the reset's labels"
        assert np.array_equal(replay.pairs[:n], np.array(expected))
        assert replay._pairs == int(replay.pairs[:n].sum())
    finally:
        algo.stop()


@pytest.mark.slow  # 2-3 min; CI keeps the DoorKey CRM training and the XLand label check
def test_a_short_crm_training_on_the_compiled_xland_env(local_ray, tmp_path):
    """Rainbow on xland-3's vector env in one process: labels and task ids reach the replay
    through RLlib's episodes, and updates run on counterfactual pairs."""
    cfg = TrainConfig(taskset="xland-3", algo="rainbow", steps=10**6, num_env_runners=0,
                      num_envs_per_env_runner=6, out=str(tmp_path), crm=True,
                      overrides={"learning_starts": 300})
    algo = build_algorithm(cfg)[0]
    try:
        for _ in range(8):
            result = algo.train()
        replay = algo.replay
        assert len(replay.crm.task_ids) == 3 and len(replay) > 300
        assert replay._pairs == int(replay._starts[replay.task[:len(replay)]].sum())
        assert set(replay.task[:len(replay)].tolist()) == {0, 1, 2}  # every task's records
        assert np.isfinite(result["learners"]["default_policy"]["qf_loss"])
    finally:
        algo.stop()


def test_sac_replays_counterfactual_experience_on_meta_world(local_ray, tmp_path):
    """SAC runs the lean off-policy step, so the CRM replay serves it as it does DQN: every
    record of a Meta-World episode expands to the machine's non-final states, with the
    continuous actions as they were taken; with crm_real, the wrapper's infos give each record
    the state it was lived in."""
    from tasksets.registry import load_taskset

    task = load_taskset("metaworld-5").split("train")[0].id
    cfg = TrainConfig(taskset="metaworld-5", tasks=[task], algo="sac", steps=10**6,
                      out=str(tmp_path), crm=True,
                      overrides={"learning_starts": 100, "batch_size": 32, "crm_real": 0.5})
    assert "sac-crm-real0.5" in cfg.run_dir
    algo = build_algorithm(cfg)[0]
    try:
        for _ in range(2):
            result = algo.train()
        replay = algo.replay
        starts = int(replay.crm.starts[0].sum())  # the machine's non-final states
        assert starts >= 2 and replay._pairs == starts * len(replay)
        assert np.isfinite(result["learners"]["default_policy"]["qf_loss"])
        index, batch = replay.sample(256)
        assert len(set((index % replay.crm.max_states).tolist())) == starts
        assert batch[Columns.ACTIONS].shape == (256, 4)
        assert batch[Columns.ACTIONS].dtype == np.float32
        lived = replay.real_u[:len(replay)]
        assert replay.crm_real == 0.5 and lived.min() >= 0
        assert (lived == replay.crm.tables.initial[0]).any()  # every episode starts there
    finally:
        algo.stop()
