"""The paper's hyperparameter tables as presets, and what RLlib receives from them."""

from __future__ import annotations

import pytest

from harness import families
from harness.rl.presets import PRESETS, PresetError, preset, rllib_config


def test_dqn_preset_reaches_rllib_with_the_papers_update_ratio():
    cfg = rllib_config("dqn", total_timesteps=1_000_000)
    assert cfg.lr == 1e-4 and cfg.gamma == 0.99 and cfg.train_batch_size_per_learner == 32
    assert cfg.training_intensity == 8  # 32 replayed per 4 sampled: one update per 4 steps
    assert cfg.num_steps_sampled_before_learning_starts == 80_000
    assert cfg.target_network_update_freq == 2_500 and cfg.tau == 1.0
    assert cfg.epsilon == [[0, 1.0], [350_000, 0.01]]  # exploration fraction 0.35
    assert cfg.double_q is False and cfg.dueling is False and cfg.num_atoms == 1
    assert cfg.n_step == 1  # one-step targets; the table sets none
    assert cfg.replay_buffer_config["capacity"] == 1_000_000
    assert cfg.grad_clip is None  # the table clips nothing (RLlib's default would clip at 40)
    # The lean step samples 8 steps from each of 8 envs, then makes 16 updates: the same ratio.
    assert cfg.rollout_fragment_length == 8 and cfg.num_envs_per_env_runner == 8
    assert cfg.lean_step and cfg.total_timesteps == 1_000_000


def test_rainbow_preset_is_distributional_prioritized_n_step_and_epsilon_greedy():
    cfg = rllib_config("rainbow")
    assert cfg.n_step == 3 and cfg.num_atoms == 51 and (cfg.v_min, cfg.v_max) == (-10, 10)
    assert cfg.dueling and cfg.double_q and cfg.noisy is False
    buf = cfg.replay_buffer_config
    assert buf["type"] == "PrioritizedEpisodeReplayBuffer"
    assert (buf["alpha"], buf["beta"]) == (0.5, 0.4)
    assert cfg.epsilon == [[0, 1.0], [500_000, 0.05]] and cfg.lr == 6.25e-5


def test_ppo_preset_batches_and_anneals_as_the_table_says():
    cfg = rllib_config("ppo", total_timesteps=2_000)
    assert cfg.num_envs_per_env_runner == 4 and cfg.rollout_fragment_length == 128
    assert cfg.train_batch_size_per_learner == 512 and cfg.minibatch_size == 128
    assert cfg.num_epochs == 4 and cfg.clip_param == 0.1 and cfg.lambda_ == 0.95
    assert cfg.lr == [[0, 5e-5], [2_000, 0.0]] and cfg.grad_clip == 0.5
    assert cfg.entropy_coeff == 0.01 and cfg.vf_loss_coeff == 0.5


def test_ppo_on_xland_takes_xland_minigrids_settings_and_the_lean_step():
    assert families.get("xland").preset("ppo") == "ppo-xland"
    assert families.get("minigrid").preset("ppo") == "ppo"
    assert families.get("xland").preset("rainbow") == "rainbow"
    cfg = rllib_config("ppo-xland", total_timesteps=1_000_000)
    # upstream's train_single_task.py: 16 steps, 1 epoch of 16 minibatches, lr 1e-3, clip 0.2
    assert cfg.rollout_fragment_length == 16 and cfg.num_envs_per_env_runner == 1024
    assert cfg.train_batch_size_per_learner == 16 * 1024 and cfg.minibatch_size == 1024
    assert cfg.num_epochs == 1 and cfg.clip_param == 0.2 and cfg.lr == [[0, 1e-3],
                                                                        [1_000_000, 0.0]]
    assert cfg.lean_step and cfg.torch_threads == 2
    # sampling: two threads for XLand's CNN over 1,024 rows; one for the Craftax/MiniGrid table
    assert cfg.sample_threads == 0 and rllib_config("ppo").sample_threads == 1
    assert set(PRESETS["ppo-xland"]) == set(PRESETS["ppo"])  # one override vocabulary
    # two encoders by default (they learned faster per step); one shared, as upstream's
    # ActorCriticRNN, on request, with an optional hidden layer per head
    assert cfg.model_config["vf_share_layers"] is False
    assert cfg.model_config["head_fcnet_hiddens"] == []
    shared = rllib_config("ppo-xland", overrides={"share_encoder": "true", "head_hidden": 256})
    assert shared.model_config["vf_share_layers"] is True
    assert shared.model_config["head_fcnet_hiddens"] == [256]


def test_sac_preset():
    cfg = rllib_config("sac")
    assert cfg.train_batch_size_per_learner == 512 and cfg.tau == 0.005
    assert cfg.num_steps_sampled_before_learning_starts == 5_000
    assert cfg.training_intensity == 512  # one critic update of 512 per env step
    assert cfg.replay_buffer_config["type"] == "EpisodeReplayBuffer"  # no PER in the table


def test_overrides_are_typed_and_unknown_keys_are_errors():
    assert preset("dqn", {"lr": "3e-4", "learning_starts": "1000"})["learning_starts"] == 1000
    assert rllib_config("dqn", overrides={"lr": 3e-4}).lr == 3e-4
    with pytest.raises(PresetError, match="preset dqn: no hyperparameter 'atoms'"):
        preset("dqn", {"atoms": 51})
    with pytest.raises(PresetError, match="preset ppo: lr must be a finite number, not 'abc'"):
        preset("ppo", {"lr": "abc"})
    # NaN, infinities, negative rates and fractions of steps are refused by name, not raised
    # later as ZeroDivisionError or OverflowError
    for key, value, words in (("lr", "nan", "finite number"), ("lr", -1e-3, "out of bounds"),
                              ("lr", 0, "out of bounds"), ("gamma", 1.5, "out of bounds"),
                              ("num_envs", "inf", "finite whole number"),
                              ("num_envs", 2.5, "finite whole number"),
                              ("num_envs", True, "finite whole number")):
        with pytest.raises(PresetError, match=f"ppo: {key} .*{words}"):
            preset("ppo", {key: value})
    # booleans arrive as text from --hp: "false" must not read as a non-empty, true string
    assert preset("ppo", {"clip_vloss": "false"})["clip_vloss"] is False
    assert preset("ppo", {"clip_vloss": "Yes"})["clip_vloss"] is True
    with pytest.raises(PresetError, match="clip_vloss must be true or false, not 'maybe'"):
        preset("ppo", {"clip_vloss": "maybe"})
    with pytest.raises(PresetError, match="unknown preset 'a2c'"):
        preset("a2c")
    assert set(PRESETS) == {"dqn", "rainbow", "ppo", "ppo-xland", "sac"}


def test_more_minibatches_than_the_batch_is_refused_by_name():
    with pytest.raises(PresetError, match=r"num_minibatches = 16 is more than the batch "
                                          r"\(num_envs x rollout_steps = 1\)"):
        rllib_config("ppo-xland", 1000, {"num_envs": 1, "rollout_steps": 1})


def test_every_number_of_every_preset_is_bounded_by_its_algorithm():
    """A submission's policy.json may ask for any value: each number a preset has must have a
    bound, or an untrusted spec could build a module of any size."""
    from harness.rl import algos

    for algo in algos.all_algorithms():
        for name, table in algo.presets.items():
            unbounded = [k for k, v in table.items() if isinstance(v, (int, float))
                         and not isinstance(v, bool) and algo.bound(k) is None]
            assert unbounded == [], f"{algo.name}/{name}: {unbounded}"
            low, high = algo.bound("lr")
            with pytest.raises(PresetError, match="out of bounds"):
                preset(name, {"lr": high * 2})


def test_an_algorithm_is_asked_for_its_traits_not_compared_by_name():
    from harness.rl import algos

    assert algos.names() == ("dqn", "rainbow", "ppo", "sac")
    assert algos.where("q_learner") == ("dqn", "rainbow")
    assert algos.where("replays") == ("dqn", "rainbow", "sac")
    assert [a.name for a in algos.all_algorithms() if a.recurrent] == ["ppo"]
    assert algos.owner("ppo-xland") is algos.get("ppo")
    # the evaluation epsilon: a Q-learner's final exploration, 0 for a sampling policy
    assert algos.get("rainbow").final_epsilon(preset("rainbow")) == 0.05
    assert algos.get("sac").final_epsilon(preset("sac")) == 0.0
    assert algos.get("dqn").epsilon_applies(0.05) and not algos.get("ppo").epsilon_applies(0.05)
    with pytest.raises(algos.AlgorithmError, match="unknown algorithm 'a2c'; use one of dqn"):
        algos.get("a2c")
    # one catalog per algorithm, RLlib's module with the product encoder
    assert {a.catalog().__name__ for a in algos.all_algorithms()} == {
        "ProductDQNCatalog", "ProductPPOCatalog", "ProductSACCatalog"}


def test_a_run_folder_names_what_makes_another_run():
    """Another bonus, or a module of another shape, is another run folder; another learning
    rate is the same run's setting."""
    from harness.rl import algos

    ppo, sac = algos.get("ppo"), algos.get("sac")
    assert ppo.folder_suffix({}) == "" and ppo.folder_suffix({"lr": 1e-3}) == ""
    assert ppo.folder_suffix({"memory": 128, "latent": "128"}) == "-gru128-latent128"
    assert ppo.folder_suffix({"intrinsic_reward": "RND"}) == "-rnd"
    assert sac.folder_suffix({}) == "" and sac.folder_suffix({"intrinsic_reward": "none"}) == \
        "-none"


def test_the_ppo_batch_stays_one_rollout_of_every_env():
    from harness.rl import algos

    ppo = algos.get("ppo")
    config = rllib_config("ppo-xland", 1000)  # 1,024 envs x 16 steps in 16 minibatches
    assert ppo.fit_batch(config, 64) is None
    assert (config.train_batch_size_per_learner, config.minibatch_size) == (64 * 16, 64)
    refused = ppo.fit_batch(rllib_config("ppo-xland", 1000, {"rollout_steps": 1}), 8)
    assert refused and "a batch of 8 steps cannot make 16 minibatches" in refused
