"""The anchor for XLand PPO throughput: a single-file PPO in JAX, PureJaxRL / xland-minigrid style.

    python benchmarks/ppo_anchor.py [--taskset xland-10] [--num-envs 1024] [--iterations 20]

Everything of one PPO iteration is one jitted call: a ``lax.scan`` over the rollout (the
policy, the compiled XLand step of :class:`harness.envs.xland.XLandVectorEnv` with every
task's labeling functions and LARM tables, and the z_u gather), GAE by a reverse scan, and one
epoch of minibatch updates with optax. It is what the harness's RLlib PPO is measured against
(``benchmarks/train_throughput.py --part ppo``): the same tasks, reference LARMs, ``full``
variant, network shape (the product encoder's tile embeddings, two 2x2 convolutions, z_u
through a 64-unit layer, a 256-unit latent, linear policy and value heads), batch, epochs and
minibatches as the ``ppo-xland`` preset. NEXT_STEP autoreset as in the harness: the row after
an episode's end is masked out of the loss.

Prints one JSON line: steps/s after the first (compiling) iteration, and the last success rate.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def build_env(taskset: str, num_envs: int, variant: str = "full"):
    from harness.larm.embeddings import SentenceTransformerEmbedder
    from harness.rl.envs import TableEmbedder, vector_train_env
    from harness.rl.train import task_larms
    from tasksets.registry import load_taskset

    triples = task_larms(load_taskset(taskset), "reference")
    table = TableEmbedder.of([larm for _, larm, _ in triples], SentenceTransformerEmbedder())
    num_envs = -(-num_envs // len(triples)) * len(triples)
    return vector_train_env(triples, table, variant, num_envs).env  # the bare XLandVectorEnv


def make_network(n_actions: int):
    import flax.linen as nn
    import jax.numpy as jnp

    from harness.rl.encoders import N_COLOURS, N_TILES

    class ActorCritic(nn.Module):
        @nn.compact
        def __call__(self, obs, larm):
            obs = obs.astype(jnp.int32)
            tiles = nn.Embed(N_TILES, 8)(jnp.clip(obs[..., 0], 0, N_TILES - 1))
            colours = nn.Embed(N_COLOURS, 8)(jnp.clip(obs[..., 1], 0, N_COLOURS - 1))
            x = jnp.concatenate([tiles, colours], -1)
            x = nn.relu(nn.Conv(32, (2, 2), padding="VALID")(x))
            x = nn.relu(nn.Conv(64, (2, 2), padding="VALID")(x))
            x = x.reshape(x.shape[0], -1)
            z = nn.relu(nn.Dense(64)(larm))
            h = nn.relu(nn.Dense(256)(jnp.concatenate([x, z], -1)))
            return nn.Dense(n_actions)(h), nn.Dense(1)(h)[..., 0]

    return ActorCritic()


def make_train(env, rollout_steps: int, minibatches: int, epochs: int, lr: float,
               total_iterations: int, gamma=0.99, lam=0.95, clip=0.2, ent=0.01, vf=0.5,
               vf_clip=10.0, max_grad_norm=0.5):
    import jax
    import jax.numpy as jnp
    import optax

    n, buckets = env.num_envs, env.reset_buckets
    net = make_network(int(env.single_action_space.n))
    schedule = optax.linear_schedule(lr, 0.0, total_iterations * epochs * minibatches)
    tx = optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(schedule))
    consts = env._consts

    def env_step(carry, actions, done):
        # the vector env's reset slots: the smallest bucket that holds the ended sub-envs
        sizes = (*buckets, n)
        branches = [lambda k=k: env._step(consts, carry, actions, jnp.nonzero(
            done, size=k, fill_value=n)[0].astype(jnp.int32)) for k in sizes]
        which = jnp.searchsorted(jnp.asarray(sizes), done.sum())
        return jax.lax.switch(which, branches)

    def rollout(state, _):
        params, opt, carry, obs, larm, done, key = state
        key, sub = jax.random.split(key)
        logits, value = net.apply(params, obs, larm)
        action = jax.random.categorical(sub, logits)
        logp = jax.nn.log_softmax(logits)[jnp.arange(n), action]
        carry, out = env_step(carry, action, done)
        ended = out["terminated"] | out["truncated"]
        row = {"obs": obs, "larm": larm, "action": action, "logp": logp, "value": value,
               "reward": out["reward"], "terminated": out["terminated"], "ended": ended,
               "valid": ~done, "success": out["success"]}
        return (params, opt, carry, out["obs"], out["larm"], ended, key), row

    def loss_fn(params, b):
        logits, value = net.apply(params, b["obs"], b["larm"])
        logp_all = jax.nn.log_softmax(logits)
        logp = logp_all[jnp.arange(len(b["action"])), b["action"]]
        ratio = jnp.exp(logp - b["logp"])
        surrogate = jnp.minimum(ratio * b["adv"], jnp.clip(ratio, 1 - clip, 1 + clip) * b["adv"])
        vf_loss = jnp.minimum((value - b["target"]) ** 2, vf_clip)
        entropy = -(jnp.exp(logp_all) * logp_all).sum(-1)
        per_row = -surrogate + vf * vf_loss - ent * entropy
        return (per_row * b["mask"]).sum() / jnp.maximum(1.0, b["mask"].sum())

    @jax.jit
    def iteration(state):
        state, rows = jax.lax.scan(rollout, state, None, rollout_steps)
        params, opt, carry, obs, larm, done, key = state
        _, last_value = net.apply(params, obs, larm)

        def gae_step(nxt, r):
            next_adv, next_value = nxt
            delta = r["reward"] + gamma * next_value * (1 - r["terminated"]) - r["value"]
            adv = delta + gamma * lam * (1 - r["ended"]) * next_adv
            return (adv, r["value"]), adv

        _, adv = jax.lax.scan(gae_step, (jnp.zeros(n), last_value), rows, reverse=True)
        mask = rows["valid"].astype(jnp.float32)
        mean = (adv * mask).sum() / mask.sum()
        std = jnp.sqrt((((adv - mean) * mask) ** 2).sum() / mask.sum())
        flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), {
            "obs": rows["obs"], "larm": rows["larm"], "action": rows["action"],
            "logp": rows["logp"], "adv": (adv - mean) / jnp.maximum(std, 1e-4),
            "target": adv + rows["value"], "mask": mask})

        def epoch(carry_, _):
            params, opt, key = carry_
            key, sub = jax.random.split(key)
            perm = jax.random.permutation(sub, rollout_steps * n)
            parts = jax.tree.map(lambda x: x[perm].reshape(minibatches, -1, *x.shape[1:]),
                                 flat)

            def update(po, b):
                params, opt = po
                grads = jax.grad(loss_fn)(params, b)
                updates, opt = tx.update(grads, opt, params)
                return (optax.apply_updates(params, updates), opt), None

            (params, opt), _ = jax.lax.scan(update, (params, opt), parts)
            return (params, opt, key), None

        (params, opt, key), _ = jax.lax.scan(epoch, (params, opt, key), None, epochs)
        success = (rows["success"] * rows["ended"]).sum() / jnp.maximum(1, rows["ended"].sum())
        return (params, opt, carry, obs, larm, done, key), success

    def init(seed: int):
        key = jax.random.key(seed)
        key, k_net, k_env = jax.random.split(key, 3)
        carry = env._reset_fn(consts, k_env)
        timestep, u, _ = carry
        obs = env._observe(timestep)
        larm = consts[5][jnp.arange(n), u]
        params = net.init(k_net, obs, larm)
        return (params, tx.init(params), carry, obs, larm, jnp.zeros(n, bool), key)

    return init, iteration


def anchor(taskset: str = "xland-10", num_envs: int = 1024, rollout_steps: int = 16,
           minibatches: int = 16, epochs: int = 1, lr: float = 1e-3, iterations: int = 20,
           seed: int = 0, env=None) -> dict:
    """Steps/s of the anchor over ``iterations`` iterations after the compiling one."""
    import jax

    env = env or build_env(taskset, num_envs)
    init, iteration = make_train(env, rollout_steps, minibatches, epochs, lr, iterations + 1)
    state = init(seed)
    state, success = iteration(state)  # compiles
    jax.block_until_ready(state)
    start = time.perf_counter()
    for _ in range(iterations):
        state, success = iteration(state)
    jax.block_until_ready(state)
    seconds = time.perf_counter() - start
    steps = iterations * rollout_steps * env.num_envs
    return {"steps_per_s": steps / seconds, "steps": steps, "seconds": seconds,
            "num_envs": env.num_envs, "success": float(success)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="xland-10")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--rollout-steps", type=int, default=16)
    p.add_argument("--iterations", type=int, default=20)
    args = p.parse_args()
    out = anchor(args.taskset, args.num_envs, args.rollout_steps, iterations=args.iterations)
    print(json.dumps({"benchmark": "ppo_anchor", "taskset": args.taskset, **out}))


if __name__ == "__main__":
    main()
