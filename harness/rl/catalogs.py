"""RLlib catalogs that give the default DQN / PPO / SAC modules the product encoder.

``RLModuleSpec(module_class=DefaultDQNTorchRLModule, catalog_class=ProductDQNCatalog,
model_config={"fusion": "film", ...})``: dueling and distributional heads (DQN) or the
actor-critic heads (PPO), or the squashed-Gaussian policy and twin Q-functions (SAC, whose Q
encoder streams the product encoder and an action MLP) stay RLlib's; the encoder reads
``Dict(obs, larm)``. Other spaces fall through to RLlib's own choice.
"""

from __future__ import annotations

from ray.rllib.algorithms.dqn.dqn_catalog import DQNCatalog
from ray.rllib.algorithms.ppo.ppo_catalog import PPOCatalog
from ray.rllib.algorithms.sac.sac_catalog import SACCatalog

from .encoders import ProductEncoderConfig, is_product_space


class _ProductEncoder:
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        if is_product_space(observation_space):
            return ProductEncoderConfig.for_space(
                observation_space, fusion=model_config_dict.get("fusion", "concat"),
                latent_dim=int(model_config_dict.get("latent_dim", 256)),
                memory=int(model_config_dict.get("memory", 0)))
        return super()._get_encoder_config(observation_space, model_config_dict, action_space)


class ProductDQNCatalog(_ProductEncoder, DQNCatalog):
    pass


class ProductPPOCatalog(_ProductEncoder, PPOCatalog):
    def build_actor_critic_encoder(self, framework: str):
        """RLlib's actor-critic pair; each part told its role, so that a recurrent encoder
        reads its own hidden state (encoders.MEMORY_IN) from the batch both parts see."""
        encoder = super().build_actor_critic_encoder(framework)
        if getattr(encoder, "critic_encoder", None) is not None:
            encoder.critic_encoder.role = "critic"
        return encoder


class ProductSACCatalog(_ProductEncoder, SACCatalog):
    pass
