"""The ReAct agent: MiniGrid's view as text, the action grammar, and real episodes played by
the embedded model (SmolLM2-135M, in-process), recorded on the policy board."""

from __future__ import annotations

import gymnasium as gym
import pytest
from typer.testing import CliRunner

from harness import families
from harness.cli import app
from harness.eval.react import (action_grammar, action_regex, evaluate_react, parse_action)
from harness.eval.rollout import EvalError

MINIGRID = families.get("minigrid")


def test_the_action_names_are_minigrids_actions_in_order():
    from minigrid.core.actions import Actions

    assert MINIGRID.react_actions == tuple(a.name for a in Actions)
    assert MINIGRID.react_noop in MINIGRID.react_actions
    assert families.get("xland").react_actions == ()  # no text rendering: refused, below


def test_the_view_in_words_follows_the_grid():
    import minigrid  # noqa: F401

    env = gym.make("MiniGrid-DoorKey-5x5-v0").unwrapped
    env.reset(seed=0)
    text = MINIGRID.describe(env)
    assert text.startswith("Ahead of you: ") and text.endswith("You carry nothing.")
    # every object the view holds is named, by position relative to the agent
    image = env.gen_obs()["image"]
    kinds = {int(k) for k in image[..., 0].ravel()}
    from minigrid.core.constants import OBJECT_TO_IDX
    for obj in ("key", "door"):
        assert (OBJECT_TO_IDX[obj] in kinds) == (f" {obj} " in text), (obj, text)
    # carry the key: the sentence changes with the state
    from minigrid.core.world_object import Key
    env.carrying = Key("yellow")
    assert MINIGRID.describe(env).endswith("You carry a yellow key.")


def test_answers_are_read_back_to_legal_actions():
    acts = MINIGRID.react_actions
    assert parse_action("Thought: the key is left\nAction: left", acts) == 0
    assert parse_action("Thought: x\nAction: toggle", acts) == 5
    assert parse_action("Action: forward\nThought: no, Action: pickup", acts) == 3  # the last
    assert parse_action("Thought: jump\nAction: jump", acts) is None
    assert parse_action("I will go forward", acts) is None
    import re
    assert re.fullmatch(action_regex(acts), "Thought: go\nAction: done")
    assert not re.fullmatch(action_regex(acts), "Thought: go\nAction: fly")
    assert 'action ::= "left" | "right"' in action_grammar(acts)


def test_react_plays_real_episodes_with_legal_actions_on_the_embedded_model(tmp_path):
    agents = []
    ev, stats = evaluate_react("smollm2-135m", "minigrid-doorkey", "train",
                               tasks=["doorkey-5x5"], seeds=[0], episodes=1, max_steps=3,
                               progress=False, agents=agents)
    assert ev.policy == "react/smollm2-135m" and ev.tasks == ["doorkey-5x5"]
    (result,) = ev.results
    assert result.length == [3] and len(result.success) == 1
    agent = agents[0]
    assert agent.constraint.kind == "grammar"  # decoded under the action grammar
    assert stats.invalid == 0 and len(agent.transcript) == 3
    for prompt, answer in agent.transcript:
        assert prompt.startswith("Mission: use the key to open the door")
        assert parse_action(answer, agent.actions) is not None, answer
        assert answer.startswith("Thought: ")
    cost = stats.summary()
    assert cost["episodes"] == 1 and cost["completion_tokens_per_episode"] > 0
    assert cost["seconds_per_episode"] > 0
    # the same episodes as a policy evaluation: episode 0 of seed 0 starts from the env seed
    # the rollout uses, and replaying the agent's actions there gives its last view
    from harness.eval.rollout import _episodes  # noqa: F401 - the loop it ran in
    from tasksets.registry import load_taskset
    task = load_taskset("minigrid-doorkey").task("doorkey-5x5")
    env = task.make_env()
    env.reset(seed=0 * 100_003 + 0)
    first = agent.transcript[0][0]
    assert MINIGRID.describe(env.unwrapped) in first
    for _, answer in agent.transcript[:2]:
        env.step(parse_action(answer, agent.actions))
    assert MINIGRID.describe(env.unwrapped) in agent.transcript[2][0]


@pytest.mark.slow  # CI keeps ReAct's real episodes on the embedded model above
def test_cli_records_react_on_the_policy_board_once(tmp_path):
    uri = f"sqlite:///{tmp_path}/store.db"
    args = ["evaluate", "--agent", "react", "--fm", "smollm2-135m", "--taskset",
            "minigrid-doorkey", "--split", "train", "--task", "doorkey-5x5", "--seeds", "1",
            "--episodes", "1", "--max-steps", "2", "--tracking-uri", uri]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "recorded react/smollm2-135m on policy/minigrid-doorkey" in result.output
    assert "tokens and" in result.output and "0 answers without a legal action" in result.output
    from leaderboards.store import Store
    (entry,) = Store(uri).entries("policy/minigrid-doorkey")
    tags = entry.data.tags
    assert tags["entry"] == "react/smollm2-135m" and tags["algo"] == "react"
    assert tags["family"] == "smollm" and float(tags["extra.tokens_per_episode"]) > 0
    assert "train.success.iqm" in entry.data.metrics
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and "already on the board" in again.output


def test_what_react_cannot_do_is_said():
    with pytest.raises(EvalError, match="XLand-MiniGrid has no text rendering"):
        evaluate_react("smollm2-135m", "xland-1", "train", progress=False)
    with pytest.raises(EvalError, match="--fm reference: the reference compiler writes LARMs"):
        evaluate_react("reference", "minigrid-doorkey", "train", progress=False)
    with pytest.raises(EvalError, match="--fm no-such-model"):
        evaluate_react("no-such-model", "minigrid-doorkey", "train", progress=False)
    result = CliRunner().invoke(app, ["evaluate", "--agent", "react", "--taskset",
                                      "minigrid-doorkey"])
    assert result.exit_code != 0 and "--agent react takes --fm and --taskset" in result.output
