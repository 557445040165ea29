"""The CLIP reward (``--reward clip``): a tiny CLIP built from a transformers config and saved
to a temporary folder (no CLIP weights ship on PyPI), read back as any local checkpoint is,
scoring real MiniGrid frames; the regularised formula; a short real DQN run on it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.rl.clip_reward import (ClipReward, ClipRewardError, ClipScorer, _unit,
                                    clip_reward)
from harness.rl.train import TrainConfig, TrainError


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory) -> str:
    """A random-weight CLIP (2 layers, 32 wide, 32x32 images) with a byte-level tokenizer."""
    from transformers import (CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPProcessor,
                              CLIPTokenizer)
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    out = str(tmp_path_factory.mktemp("tiny-clip"))
    chars = list(bytes_to_unicode().values())
    vocab = {t: i for i, t in enumerate(chars + [c + "</w>" for c in chars]
                                        + ["<|startoftext|>", "<|endoftext|>"])}
    layers = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                  num_attention_heads=2)
    config = CLIPConfig(text_config=dict(vocab_size=len(vocab), max_position_embeddings=77,
                                         **layers),
                        vision_config=dict(image_size=32, patch_size=8, **layers),
                        projection_dim=16)
    CLIPModel(config).save_pretrained(out)
    CLIPProcessor(image_processor=CLIPImageProcessor(size={"shortest_edge": 32},
                                                     crop_size={"height": 32, "width": 32}),
                  tokenizer=CLIPTokenizer(vocab=vocab, merges=[])).save_pretrained(out)
    return out


def test_the_reward_is_cosine_similarity_or_the_regularised_form():
    rng = np.random.default_rng(0)
    x, g, b = _unit(rng.normal(size=(5, 8))), _unit(rng.normal(size=8)), _unit(rng.normal(size=8))
    assert np.allclose(clip_reward(x, g), x @ g)
    # Rocamonde et al.: 1 - 1/2 ||alpha proj_L(x) + (1 - alpha) x - g||^2, L through b and g
    d = (g - b) / np.linalg.norm(g - b)
    proj = b + np.outer((x - b) @ d, d)
    expected = 1 - 0.5 * np.sum((0.5 * proj + 0.5 * x - g) ** 2, axis=1)
    assert np.allclose(clip_reward(x, g, b), expected)
    # alpha 0 is the unregularised distance form, which cosine similarity is for unit vectors
    assert np.allclose(clip_reward(x, g, b, alpha=0.0), x @ g)
    assert np.isclose(clip_reward(g[None], g, b)[0], 1.0)  # the goal itself scores 1


def test_the_wrapper_scores_real_frames_with_the_saved_model(tiny_clip):
    from tasksets.registry import load_taskset

    scorer = ClipScorer(tiny_clip)
    task = load_taskset("minigrid-doorkey").task("doorkey-5x5")
    env = ClipReward(task.make_env(render_mode="rgb_array"), scorer, task.mission)
    env.reset(seed=0)
    rewards = []
    for action in (0, 0, 2, 1):
        _, r, _, _, info = env.step(action)
        frame = env.render()
        assert frame.ndim == 3 and frame.shape[2] == 3
        z = scorer.image([frame])
        assert np.isclose(r, float(z[0] @ scorer.text([task.mission])[0]), atol=1e-5)
        assert info["reward_clip"] == r and info["reward_env"] == 0.0
        rewards.append(r)
    assert len(set(np.round(rewards, 6))) > 1  # the frame changes, and so does the reward
    assert all(-1.0 <= r <= 1.0 for r in rewards)


def test_without_a_model_the_error_says_how_to_get_one(tmp_path):
    with pytest.raises(ClipRewardError, match="needs --clip-model PATH: a local CLIP "
                                              "checkpoint folder.*downloads nothing"):
        ClipScorer(None)
    with pytest.raises(ClipRewardError, match=f"--clip-model {tmp_path}: no CLIP checkpoint"):
        ClipScorer(str(tmp_path))
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(ClipRewardError, match="not a CLIP checkpoint transformers can read"):
        ClipScorer(str(tmp_path))
    with pytest.raises(TrainError, match="--reward clip with --variant full: CLIP's reward "
                                         "replaces the env's"):
        TrainConfig(taskset="minigrid-doorkey", reward="clip")
    with pytest.raises(TrainError, match="--clip-model and --clip-baseline go with --reward"):
        TrainConfig(taskset="minigrid-doorkey", clip_model=str(tmp_path))
    result = CliRunner().invoke(app, ["train", "--taskset", "minigrid-doorkey", "--variant",
                                      "baseline", "--reward", "clip", "--out", str(tmp_path)])
    assert result.exit_code != 0 and "needs --clip-model PATH" in result.output
    assert not (tmp_path / "minigrid-doorkey").exists()  # refused before anything is written


def test_dqn_trains_on_the_clip_reward(local_ray, tiny_clip, tmp_path):
    from harness.rl.policy import read_spec
    from harness.rl.train import train

    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo="dqn",
                      variant="baseline", steps=600, out=str(tmp_path), num_env_runners=0,
                      reward="clip", clip_model=tiny_clip, clip_baseline="an empty grid",
                      overrides={"learning_starts": 300})
    assert cfg.run_dir.endswith("dqn-clip/baseline/seed0")
    seen = []
    result = train(cfg, progress=False, on_iteration=seen.append)
    assert seen[-1]["env_steps"] >= 600
    # the learner saw CLIP's reward: episode returns are its sums, not the env's zeros
    returns = [m["episode_return_mean"] for m in seen if "episode_return_mean" in m]
    assert returns and any(abs(r) > 1e-3 for r in returns), seen[-1]
    assert read_spec(result["policy"]).reward == "clip"
