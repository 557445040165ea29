"""LARM core throughput: batched stepping and verification.

    python benchmarks/larm_core.py [--machines 1024] [--steps 200] [--verify 1000]

Stepping: 1024 random machines of different sizes (2-12 states, 1-8 events), padded into one
batch, stepped with random event truth values; machine-steps/s for the numpy tables, for the same
tables under jax.jit, and for the plain reference loop (LARM.step per machine) as the baseline
in the same process, interleaved run by run (the ratio is the median of per-pair ratios).
Verification: machines/s for `verify` over 1,000 random machines.
Figures are medians of repeats; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from harness.larm.runtime import batch_step, compile_larm, stack_tables
from harness.larm.synthetic import random_larm
from harness.larm.verifier import verify


def seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def median_rate(work: float, fn, repeats: int = 5) -> float:
    return work / statistics.median(seconds(fn) for _ in range(repeats))


def paired_rates(work_a: float, fn_a, work_b: float, fn_b, repeats: int = 7,
                 spread: dict | None = None):
    """Rates of a and b, and the median of per-pair ratios a / b: a and b run back to back each
    repeat, so host drift (up to 2x here) hits both sides of every ratio alike. ``spread``,
    when given, receives the per-pair ratios' min, max and count."""
    rates_a, rates_b = [], []
    for _ in range(max(5, repeats)):  # at least 5 pairs: fewer gave misleading medians
        rates_a.append(work_a / seconds(fn_a))
        rates_b.append(work_b / seconds(fn_b))
    ratios = [a / b for a, b in zip(rates_a, rates_b)]
    if spread is not None:
        spread.update(min=min(ratios), max=max(ratios), pairs=len(ratios))
    return statistics.median(rates_a), statistics.median(rates_b), statistics.median(ratios)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--machines", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--verify", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    larms = [random_larm(rng, int(rng.integers(2, 13)), int(rng.integers(1, 9)), edge_prob=0.4)
             for _ in range(args.machines)]
    tables = [compile_larm(m) for m in larms]
    bt = stack_tables(tables)
    e_max = bt.priority.shape[2]
    holds = rng.random((args.steps, args.machines, e_max)) < 0.2
    for b, t in enumerate(tables):
        holds[:, b, len(t.events):] = False
    print(f"stepping {args.machines} machines (padded to {bt.priority.shape[1]} states x "
          f"{e_max} events) for {args.steps} steps", flush=True)

    def run_numpy():
        u = bt.initial
        for t in range(args.steps):
            u, _, _ = batch_step(bt.next_state, bt.reward, bt.priority, u, holds[t])


    import jax
    import jax.numpy as jnp

    tables_j = (jnp.asarray(bt.next_state), jnp.asarray(bt.reward), jnp.asarray(bt.priority))
    step_j = jax.jit(lambda u, h: batch_step(*tables_j, u, h, xp=jnp)[0])
    holds_j = jnp.asarray(holds)

    def run_jax():
        u = jnp.asarray(bt.initial)
        for t in range(args.steps):
            u = step_j(u, holds_j[t])
        u.block_until_ready()

    run_jax()  # compile
    jax_rate = median_rate(args.machines * args.steps, run_jax)

    ref_steps = max(1, args.steps // 10)

    def run_reference():
        for b, larm in enumerate(larms):
            events = larm.events
            u = larm.initial_state
            for t in range(ref_steps):
                row = holds[t, b]
                u = larm.step(u, lambda e: bool(row[events.index(e)]))[0]

    numpy_rate, reference_rate, ratio = paired_rates(
        args.machines * args.steps, run_numpy, args.machines * ref_steps, run_reference)

    print(f"verifying {args.verify} machines", flush=True)
    to_verify = [random_larm(rng, int(rng.integers(2, 13)), int(rng.integers(1, 9)))
                 for _ in range(args.verify)]
    verify_rate = median_rate(args.verify, lambda: [verify(m) for m in to_verify], repeats=3)

    result = {
        "machines": args.machines,
        "batch_numpy_machine_steps_per_s": round(numpy_rate),
        "batch_jax_jit_machine_steps_per_s": round(jax_rate),
        "reference_loop_machine_steps_per_s": round(reference_rate),
        "numpy_vs_reference_ratio": round(ratio, 1),
        "verify_machines_per_s": round(verify_rate, 1),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
