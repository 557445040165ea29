"""A vision-language model as the reward (``harness train --reward clip --clip-model PATH``).

The paper's VLM-as-reward baseline (appendix, "VFMs as zero-shot reward models"; Rocamonde et
al. 2023): every step's reward is the cosine similarity of the CLIP embeddings of the rendered
frame and of the task's mission. With a baseline description b (``--clip-baseline``, the
paper's "negative description"), the goal-baseline regularised reward of Rocamonde et al.:

    R(s) = 1 - 1/2 || alpha * proj_L(x) + (1 - alpha) * x - g ||^2

with x, g, b the unit embeddings of the frame, the goal and the baseline, and proj_L the
projection onto the line through b and g (alpha = 0.5 unless ``clip_alpha`` says otherwise).

The model is any local CLIP checkpoint folder, read through ``transformers`` with
``local_files_only``: nothing is downloaded. The wrapper replaces the env's reward, so it
trains the ``baseline`` variant (no machine reward, no z_u); the env's own reward stays in
``info["reward_env"]`` and success is still the env's.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np

from harness.errors import HarnessError

ALPHA = 0.5
HOW_TO_GET = ("a local CLIP checkpoint folder (config.json, the weights and the processor "
              "files), e.g. from `huggingface-cli download openai/clip-vit-base-patch32 "
              "--local-dir clip-vit-b32` on a machine with internet; the harness downloads "
              "nothing")


class ClipRewardError(HarnessError, ValueError):
    pass


def check_clip_model(path: str | None) -> None:
    """A clear error, before anything is built, when ``path`` cannot be a CLIP checkpoint."""
    if not path:
        raise ClipRewardError(f"--reward clip needs --clip-model PATH: {HOW_TO_GET}")
    if not os.path.isfile(os.path.join(path, "config.json")):
        raise ClipRewardError(f"--clip-model {path}: no CLIP checkpoint there (no "
                              f"config.json); give {HOW_TO_GET}")


class ClipScorer:
    """CLIP from a local folder: unit image and text embeddings, and the reward."""

    def __init__(self, path: str | None, device: str = "cpu"):
        check_clip_model(path)
        import torch
        from transformers import CLIPModel, CLIPProcessor

        try:
            self.model = CLIPModel.from_pretrained(path, local_files_only=True).to(device).eval()
            self.processor = CLIPProcessor.from_pretrained(path, local_files_only=True)
        except (OSError, ValueError, KeyError) as e:
            raise ClipRewardError(f"--clip-model {path}: not a CLIP checkpoint transformers "
                                  f"can read: {e}") from None
        self.path, self.device, self._torch = path, device, torch

    @staticmethod
    def _features(out):
        # transformers 5 returns a model output whose pooler_output is the projection
        return out if hasattr(out, "norm") else out.pooler_output

    def text(self, texts: list[str]) -> np.ndarray:
        torch = self._torch
        batch = self.processor(text=texts, return_tensors="pt", padding=True)
        with torch.no_grad():
            z = self._features(self.model.get_text_features(
                input_ids=batch["input_ids"].to(self.device),
                attention_mask=batch["attention_mask"].to(self.device)))
        return _unit(z.cpu().numpy())

    def image(self, frames: list[np.ndarray]) -> np.ndarray:
        torch = self._torch
        batch = self.processor(images=frames, return_tensors="pt")
        with torch.no_grad():
            z = self._features(self.model.get_image_features(
                pixel_values=batch["pixel_values"].to(self.device)))
        return _unit(z.cpu().numpy())


def _unit(z: np.ndarray) -> np.ndarray:
    return z / np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), 1e-12)


def clip_reward(x: np.ndarray, goal: np.ndarray, baseline: np.ndarray | None = None,
                alpha: float = ALPHA) -> np.ndarray:
    """The reward of unit frame embeddings ``x`` [N, d] for the unit goal embedding: their
    cosine similarity, or with ``baseline`` the goal-baseline regularised reward."""
    if baseline is None:
        return x @ goal
    direction = _unit(goal - baseline)
    projected = baseline + ((x - baseline) @ direction)[:, None] * direction
    mixed = alpha * projected + (1 - alpha) * x
    return 1.0 - 0.5 * np.sum((mixed - goal) ** 2, axis=-1)


class ClipReward(gym.Wrapper):
    """Pays :func:`clip_reward` of the frame after each step for ``goal`` (the mission)."""

    def __init__(self, env: gym.Env, scorer: ClipScorer, goal: str,
                 baseline: str | None = None, alpha: float = ALPHA):
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ClipRewardError("--reward clip: the env must render frames (render_mode "
                                  f"rgb_array), not {env.render_mode!r}")
        self.scorer, self.alpha = scorer, float(alpha)
        texts = [goal] + ([baseline] if baseline else [])
        z = scorer.text(texts)
        self.goal, self.baseline = z[0], (z[1] if baseline else None)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        frame = np.asarray(self.env.render())
        r = float(clip_reward(self.scorer.image([frame]), self.goal, self.baseline,
                              self.alpha)[0])
        info = {**info, "reward_env": info.get("reward_env", reward), "reward_clip": r}
        return obs, r, terminated, truncated, info
