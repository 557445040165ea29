"""Environment step rates with and without the LARM, measured in one process.

    python benchmarks/env_step.py [--minigrid-steps 3000] [--xland-envs 1024] [--xland-steps 40]

MiniGrid: MiniGrid-DoorKey-8x8-v0 with random actions, bare vs wrapped in LARMWrapper with the
reference DoorKey machine and its labeling functions (real embeddings table); target: wrapped
time per step at most 1.15x the bare one.
XLand: 1,024 sub-envs, each with its own medium ruleset and its own reference LARM, stepping
XLandVectorEnv (labels of all tasks inside the compiled step, NEXT_STEP autoreset, host
arrays out) vs the bare ``jax.jit(jax.vmap(env.step))`` on the same rulesets; target: at least
0.9x the bare throughput.
Craftax: 256 Craftax-Classic sub-envs after the diamond with its reference LARM (10 labeling
functions), stepping CraftaxVectorEnv vs the bare jitted ``vmap`` of Craftax's step and its
symbolic render on the same states; target: at least 0.9x the bare throughput.
Bare and wrapped run back to back in each repeat and the ratio is the median of per-pair
ratios, so host drift hits both sides alike. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from larm_core import paired_rates  # noqa: E402 - the shared pairing helper

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def minigrid(steps: int, seed: int) -> dict:
    from harness.envs.minigrid import make_minigrid
    from harness.envs.product import LARMWrapper
    from harness.larm.labeling import load_labeling
    from harness.larm.runtime import compile_larm
    from tasksets.registry import load_taskset

    task = load_taskset("minigrid-doorkey").task("doorkey-8x8")
    ref = task.reference()
    lab = load_labeling(ref.labeling_source, ref.larm.events)
    n = len(compile_larm(ref.larm).states)
    emb = np.random.default_rng(seed).normal(size=(n, 384)).astype(np.float32)
    bare = make_minigrid(task.env)
    wrapped = LARMWrapper(make_minigrid(task.env), ref.larm, lab, emb, task_id=task.id)
    actions = np.random.default_rng(seed).integers(0, 6, steps)

    def run(env):
        def go():
            env.reset(seed=seed)
            for a in actions:
                *_, terminated, truncated, _ = env.step(int(a))
                if terminated or truncated:
                    env.reset()
        return go

    spread: dict = {}
    bare_rate, wrapped_rate, ratio = paired_rates(steps, run(bare), steps, run(wrapped),
                                                  spread=spread)
    # rates bare / wrapped per pair = time wrapped / bare
    return {"minigrid_bare_steps_per_s": bare_rate, "minigrid_wrapped_steps_per_s": wrapped_rate,
            "minigrid_time_ratio_wrapped_over_bare": ratio,
            "minigrid_time_ratio_spread": spread}


def vector_rates(name: str, venv, actions, work: int, run_bare) -> dict:
    """Paired rates of ``venv.step`` over ``actions`` against ``run_bare`` (the same work)."""
    def run_wrapped():
        for a in actions:
            venv.step(a)

    spread: dict = {}
    bare_rate, wrapped_rate, ratio = paired_rates(work, run_bare, work, run_wrapped, repeats=7,
                                                  spread=spread)
    return {f"{name}_bare_steps_per_s": bare_rate, f"{name}_vector_env_steps_per_s": wrapped_rate,
            f"{name}_throughput_ratio_wrapped_over_bare": 1 / ratio,
            f"{name}_throughput_ratio_spread": {"min": 1 / spread["max"],
                                                "max": 1 / spread["min"],
                                                "pairs": spread["pairs"]}}


def xland(n_envs: int, steps: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp

    from harness.envs.xland import XLandTask, XLandVectorEnv
    from harness.envs.xland_rules import read_benchmark
    from harness.envs.xland_reference import compile_ruleset
    from harness.larm.runtime import compile_larm
    from tasksets.xland_generator import shipped_path

    rng = np.random.default_rng(seed)
    tasks = []
    for i, r in enumerate(read_benchmark(shipped_path("medium-2k.npz"), range(n_envs))):
        ref = compile_ruleset(r)
        n = len(compile_larm(ref.larm).states)
        tasks.append(XLandTask(f"medium-{i}", r, ref.larm, ref.labeling_source,
                               rng.normal(size=(n, 384)).astype(np.float32)))
    t0 = time.perf_counter()
    venv = XLandVectorEnv(tasks)
    venv.reset(seed=seed)
    actions = rng.integers(0, 6, (steps, n_envs))
    venv.precompile()  # every reset-slot count: none compiles inside the timed steps
    build = time.perf_counter() - t0
    bare_step = jax.jit(jax.vmap(venv.env.step))
    params, state = venv.params, [venv._carry[0]]
    jax.block_until_ready(bare_step(params, state[0], jnp.asarray(actions[0])))
    actions_j = [jnp.asarray(a) for a in actions]

    def run_bare():
        ts = state[0]
        for a in actions_j:
            ts = bare_step(params, ts, a)
        jax.block_until_ready(ts)

    return {"xland_envs": n_envs, "xland_traced_label_functions": len(venv.labels.groups),
            "xland_build_and_compile_s": build,
            **vector_rates("xland", venv, actions, steps * n_envs, run_bare)}


def craftax(n_envs: int, steps: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp

    from harness.envs.craftax import CraftaxTask, CraftaxVectorEnv, reference_larm
    from harness.larm.runtime import compile_larm

    rng = np.random.default_rng(seed)
    larm, source = reference_larm("collect_diamond")
    n = len(compile_larm(larm).states)
    task = CraftaxTask("collect-diamond", 19, larm, source,
                       rng.normal(size=(n, 384)).astype(np.float32))
    t0 = time.perf_counter()
    venv = CraftaxVectorEnv([task] * n_envs)
    venv.reset(seed=seed)
    actions = rng.integers(0, 17, (steps, n_envs))
    venv.precompile()  # every reset-slot count: none compiles inside the timed steps
    build = time.perf_counter() - t0

    def bare(state, a, key):
        keys = jax.random.split(key, n_envs)
        state = jax.vmap(lambda k, s, x: venv._step_one(k, s, x, venv.params,
                                                         venv.static)[0])(keys, state, a)
        return state, jax.vmap(venv._render)(state)

    bare_step = jax.jit(bare)
    state = venv._carry[0]
    jax.block_until_ready(bare_step(state, jnp.asarray(actions[0]), jax.random.key(0)))
    actions_j = [jnp.asarray(a) for a in actions]

    def run_bare():
        s, key = state, jax.random.key(seed)
        for a in actions_j:
            key, sub = jax.random.split(key)
            s, obs = bare_step(s, a, sub)
        jax.block_until_ready(obs)

    return {"craftax_envs": n_envs, "craftax_build_and_compile_s": build,
            **vector_rates("craftax", venv, actions, steps * n_envs, run_bare)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minigrid-steps", type=int, default=3000)
    ap.add_argument("--xland-envs", type=int, default=1024)
    ap.add_argument("--xland-steps", type=int, default=40)
    ap.add_argument("--craftax-envs", type=int, default=256)
    ap.add_argument("--craftax-steps", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", metavar="PATH", help="also keep the result as a record (command, "
                    "git sha, date, machine, protocol) at PATH")
    args = ap.parse_args()
    result = minigrid(args.minigrid_steps, args.seed)
    print(f"MiniGrid DoorKey-8x8: bare {result['minigrid_bare_steps_per_s']:.0f} steps/s, "
          f"wrapped {result['minigrid_wrapped_steps_per_s']:.0f} steps/s, time ratio "
          f"{result['minigrid_time_ratio_wrapped_over_bare']:.3f} (target <= 1.15)", flush=True)
    result |= xland(args.xland_envs, args.xland_steps, args.seed)
    print(f"XLand x{args.xland_envs}: bare {result['xland_bare_steps_per_s'] / 1e6:.3f} M/s, "
          f"vector env {result['xland_vector_env_steps_per_s'] / 1e6:.3f} M/s, ratio "
          f"{result['xland_throughput_ratio_wrapped_over_bare']:.3f} (target >= 0.9); "
          f"{result['xland_traced_label_functions']} traced labeling functions", flush=True)
    result |= craftax(args.craftax_envs, args.craftax_steps, args.seed)
    print(f"Craftax-Classic x{args.craftax_envs}: bare {result['craftax_bare_steps_per_s']:.0f} "
          f"steps/s, vector env {result['craftax_vector_env_steps_per_s']:.0f} steps/s, ratio "
          f"{result['craftax_throughput_ratio_wrapped_over_bare']:.3f} (target >= 0.9)",
          flush=True)
    print(json.dumps(result))
    from record import save

    save(args.save, what="env step rates with and without the LARM",
         protocol=f"MiniGrid DoorKey-8x8 {args.minigrid_steps} random steps; XLand "
                  f"{args.xland_envs} sub-envs x {args.xland_steps} steps; Craftax-Classic "
                  f"{args.craftax_envs} sub-envs x {args.craftax_steps} steps; random "
                  "actions, every reset-slot count compiled first; bare and wrapped back to "
                  "back, 7 pairs, the ratio the median of per-pair ratios", result=result)


if __name__ == "__main__":
    main()
