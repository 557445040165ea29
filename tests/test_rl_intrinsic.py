"""Intrinsic rewards (ICM, RND, Disagreement): each against its paper's formula, each trained
for real on MiniGrid transitions until a seen state pays less than an unseen one, and each
inside real DQN, PPO and SAC training runs (SAC with the paper's policy delay)."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from harness.cli import app
from harness.rl.intrinsic import (ICM, ICM_BETA, METHODS, RND, Disagreement, IntrinsicError,
                                  make_intrinsic)
from harness.rl.presets import INTRINSICS
from harness.rl.train import TrainConfig, TrainError

OBS = gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)
ACTIONS = gym.spaces.Discrete(7)


def _transitions(env_id: str, n: int, seed: int):
    """``n`` real (obs, action, next_obs) of a MiniGrid env under random actions."""
    import minigrid  # noqa: F401 - registers the envs

    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = ([], [], [])
    while len(out[0]) < n:
        a = int(rng.integers(ACTIONS.n))
        nxt, _, term, trunc, _ = env.step(a)
        for part, x in zip(out, (obs["image"], a, nxt["image"])):
            part.append(x)
        obs = env.reset(seed=seed)[0] if term or trunc else nxt
    return tuple(np.stack(p) for p in out)


def _batch(n=32, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 11, (n, 7, 7, 3)), rng.integers(0, 7, n),
            rng.integers(0, 11, (n, 7, 7, 3)))


def test_icm_reward_and_loss_are_the_papers_formulas():
    m = make_intrinsic("icm", OBS, ACTIONS, coef=1.0, seed=3)
    obs, act, nxt = _batch()
    o, a, o2 = m.observations(obs), m.actions(act), m.observations(nxt)
    assert torch.equal(a, torch.nn.functional.one_hot(torch.as_tensor(act), 7).float())
    phi, phi2 = m.encoder(o), m.encoder(o2)
    predicted = m.forward_model(torch.cat([phi, a], -1))
    expected = 0.5 * ((predicted - phi2) ** 2).sum(-1)  # r = eta/2 ||f(phi(s), a) - phi(s')||^2
    assert torch.allclose(m.raw(o, a, o2), expected)
    inverse = torch.nn.functional.cross_entropy(m.inverse(torch.cat([phi, phi2], -1)),
                                                torch.as_tensor(act))
    loss = (1 - ICM_BETA) * inverse + ICM_BETA * expected.mean()
    assert torch.allclose(m.loss(o, a, o2), loss)
    assert ICM_BETA == 0.2


def test_rnd_reward_is_the_prediction_error_on_normalised_clipped_observations():
    m = make_intrinsic("rnd", OBS, ACTIONS, coef=1.0, seed=1)
    obs, act, nxt = _batch(64)
    m.bonus(obs, act, nxt)  # the running mean and sd now describe nxt
    x = torch.as_tensor(nxt).reshape(64, -1).float()
    mean, sd = m.obs_rms.mean.float(), m.obs_rms.var.float().sqrt()
    assert torch.allclose(mean, x.mean(0), atol=1e-3)  # Chan's merge, from a near-empty prior
    normed = ((x - mean) / sd).clamp(-5, 5)
    assert torch.allclose(m.observations(nxt), normed, atol=1e-5)
    expected = ((m.predictor(normed) - m.target(normed)) ** 2).sum(-1)
    assert torch.allclose(m.raw(None, None, normed), expected)
    assert not any(p.requires_grad for p in m.target.parameters())  # the target stays random


def test_disagreement_is_the_ensembles_variance_and_the_bonus_is_normalised():
    m = make_intrinsic("disagreement", OBS, ACTIONS, coef=0.5, seed=2)
    obs, act, nxt = _batch()
    o, a = m.observations(obs), m.actions(act)
    preds = torch.stack([f(torch.cat([m.features(o), a], -1)) for f in m.ensemble])
    assert preds.shape == (5, 32, 128)
    expected = ((preds - preds.mean(0)) ** 2).mean(0).mean(-1)
    assert torch.allclose(m.raw(o, a, None), expected, atol=1e-6)
    # bonus = coef x raw / running sd of the raw rewards (RLeXplore's "rms"), the raw reward
    # taken after the observation statistics took in the batch: replayed on a twin
    twin = make_intrinsic("disagreement", OBS, ACTIONS, coef=0.5, seed=2)
    got = m.bonus(obs, act, nxt)
    twin.obs_rms.update(torch.as_tensor(nxt).reshape(32, -1).float())
    raw = twin.raw(twin.observations(obs), a, None)
    twin.reward_rms.update(raw)
    assert torch.allclose(got, 0.5 * raw / twin.reward_rms.std.float(), rtol=1e-4)


@pytest.mark.parametrize("name", ["icm", "rnd", "disagreement"])
def test_a_trained_module_pays_less_for_what_it_has_seen(name):
    seen = _transitions("MiniGrid-DoorKey-5x5-v0", 256, seed=0)
    unseen = _transitions("MiniGrid-LavaGapS7-v0", 256, seed=1)  # lava: a new kind of tile
    m = make_intrinsic(name, OBS, ACTIONS, coef=1.0, seed=0)
    first = float(m.bonus(*seen).mean())
    for step in range(300):
        rows = np.random.default_rng(step).integers(256, size=64)
        m.bonus(*(part[rows] for part in seen))
    familiar = float(m.bonus(*seen, learn=False).mean())
    novel = float(m.bonus(*unseen, learn=False).mean())
    assert familiar < first  # seen again and again, a state grows less novel
    assert novel > 2 * familiar, (first, familiar, novel)


def test_a_decayed_bonus_is_its_twins_times_the_decay_per_learning_call():
    """RLeXplore's beta x (1 - kappa)^t: the same module (same seed, same batches) with a
    decay pays exactly (1 - decay)^n of the undecayed bonus at its n-th learning call, and a
    call that does not learn moves no clock."""
    plain = make_intrinsic("rnd", OBS, ACTIONS, coef=0.5, seed=1)
    decayed = make_intrinsic("rnd", OBS, ACTIONS, coef=0.5, seed=1, decay=0.1)
    for n in range(1, 6):
        batch = _batch(seed=n)
        a, b = plain.bonus(*batch), decayed.bonus(*batch)
        assert torch.allclose(b, a * 0.9 ** n, rtol=1e-5), (n, a[:3], b[:3])
        assert decayed.weight == pytest.approx(0.5 * 0.9 ** n)
    decayed.bonus(*_batch(seed=9), learn=False)
    assert decayed.calls == 5
    with pytest.raises(IntrinsicError, match=r"intrinsic_decay 1.0: give a number in \[0, 1\)"):
        make_intrinsic("icm", OBS, ACTIONS, 1.0, decay=1.0)
    from harness.rl.presets import PresetError, preset
    with pytest.raises(PresetError, match="intrinsic_decay"):
        preset("dqn", {"intrinsic_decay": 1.5})


def test_bad_names_coefficients_and_spaces_are_errors():
    assert INTRINSICS == ("none", "icm", "rnd", "disagreement") == ("none", *METHODS)
    assert make_intrinsic("none", OBS, ACTIONS, 1.0) is None
    assert isinstance(make_intrinsic("RND", OBS, ACTIONS, 1.0), RND)
    with pytest.raises(IntrinsicError, match="--intrinsic curiosity: use one of none, icm"):
        make_intrinsic("curiosity", OBS, ACTIONS, 1.0)
    with pytest.raises(IntrinsicError, match="--intrinsic-coef nan"):
        make_intrinsic("icm", OBS, ACTIONS, float("nan"))
    with pytest.raises(IntrinsicError, match="needs a Discrete or Box action space"):
        ICM(OBS, gym.spaces.MultiBinary(3), 1.0)
    with pytest.raises(TrainError, match="--intrinsic curious: use one of none, icm, rnd"):
        TrainConfig(taskset="minigrid-doorkey", intrinsic="curious")
    with pytest.raises(TrainError, match="--intrinsic-coef -1.0: give a finite number"):
        TrainConfig(taskset="minigrid-doorkey", intrinsic="icm", intrinsic_coef=-1.0)
    from harness.rl.presets import PresetError, preset
    with pytest.raises(PresetError, match="intrinsic_reward must be one of none, icm, rnd, "
                                          "disagreement, not 'count'"):
        preset("dqn", {"intrinsic_reward": "count"})
    # a continuous action space is a Box: SAC's actions feed the forward models as they are
    box = gym.spaces.Box(-1, 1, (4,), np.float32)
    m = Disagreement(gym.spaces.Box(-10, 10, (39,), np.float32), box, 1.0)
    assert m.bonus(np.zeros((8, 39)), np.zeros((8, 4)), np.ones((8, 39))).shape == (8,)


def test_dqn_with_icm_trains_for_real_and_records_the_bonus(local_ray, tmp_path):
    result = CliRunner().invoke(app, [
        "train", "--taskset", "minigrid-doorkey", "--task", "doorkey-5x5", "--algo", "dqn",
        "--variant", "baseline", "--steps", "1500", "--hp", "learning_starts=500",
        "--intrinsic", "icm", "--intrinsic-coef", "0.05", "--num-env-runners", "0",
        "--out", str(tmp_path), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"])
    assert result.exit_code == 0, result.output
    run_dir = tmp_path / "minigrid-doorkey" / "reference" / "dqn-icm" / "baseline" / "seed0"
    curve = json.loads((run_dir / "state.json").read_text())["curve"]
    bonus = [c["learner.intrinsic_reward_mean"] for c in curve
             if "learner.intrinsic_reward_mean" in c]
    assert bonus and all(math.isfinite(b) and b > 0 for b in bonus), curve[-1]
    from harness.rl.policy import read_spec
    spec = read_spec(str(run_dir / "policy"))
    assert spec.overrides["intrinsic_reward"] == "icm" and spec.intrinsic == "icm:0.05"


def test_ppo_with_disagreement_adds_the_bonus_before_gae(local_ray, tmp_path):
    from harness.rl.train import train

    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo="ppo",
                      steps=512, out=str(tmp_path), checkpoint_every=100,
                      intrinsic="disagreement",
                      overrides={"lr": 3e-4, "num_envs": 2, "rollout_steps": 128,
                                 "intrinsic_decay": 0.5})
    assert cfg.run_dir.endswith("ppo-disagreement/full/seed0")
    seen = []
    train(cfg, progress=False, on_iteration=seen.append)
    bonus = [m["learner.intrinsic_reward_mean"] for m in seen]
    assert len(bonus) == 2 and all(b > 0 for b in bonus), seen
    # one learning call per rollout: the weight halves each iteration
    assert [m["learner.intrinsic_weight"] for m in seen] == pytest.approx([0.005, 0.0025])
    from harness.rl.policy import read_spec
    assert read_spec(cfg.run_dir + "/policy").intrinsic == "disagreement:0.01:decay=0.5"


@pytest.mark.slow  # 1 min; CI keeps SAC training (test_rl_train) and its CRM (test_crm)
def test_sac_runs_the_papers_rnd_and_policy_delay(local_ray, tmp_path):
    from harness.rl.train import build_algorithm
    from tasksets.registry import load_taskset

    task = load_taskset("metaworld-5").split("train")[0].id
    cfg = TrainConfig(taskset="metaworld-5", tasks=[task], algo="sac", steps=150,
                      out=str(tmp_path), overrides={"learning_starts": 100, "batch_size": 32})
    assert cfg.run_dir.endswith("/sac/full/seed0")  # the table's RND is SAC's default
    algo, _ = build_algorithm(cfg)
    try:
        for _ in range(3):
            result = algo.train()
        learner = algo.learner_group._learner
        assert learner.config.policy_frequency == 2
        assert learner.critic_updates >= 20
        # the policy and alpha stepped on every second critic update, from the first
        assert learner.policy_updates == (learner.critic_updates + 1) // 2
        stats = result["learners"]["default_policy"]
        assert stats["intrinsic_reward_mean"] > 0
        assert algo._lean and algo.intrinsic.name == "rnd"  # the lean step adds the bonus
    finally:
        algo.stop()
    off = TrainConfig(taskset="metaworld-5", algo="sac", intrinsic="none", out=str(tmp_path))
    assert off.run_dir.endswith("/sac-none/full/seed0")
