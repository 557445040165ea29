"""Where a generated LARM's time goes: the model vs the harness around it.

    python benchmarks/generation.py [--taskset xland-10] [--fm smollm2-135m] [--tasks 10]
                                    [--rounds 1] [--repairs 1] [--max-tokens 256]

Runs the generation loop in this process (no Ray) with the embedded model and measures, per
task, the seconds inside the backend's ``generate`` (prompt processing and decoding) and the
seconds in the loop itself: building prompts, parsing and verifying answers, collecting probe
states, probing labeling functions in their child processes, tracing XLand functions, and
writing the artifacts. Both are timed in the same process on the same tasks, so the share is a
ratio of two measurements of one run. Target: the harness's share below 5% of the total.
Also LARMs per minute (wall clock, artifacts written). The last line is one JSON object.

Decoding speed, free and under the LARM grammar: a short request for each of the first
tasks' reward machines (the mission alone, so prompt processing stays small beside decoding)
answered by the same backend without a constraint and then with the RM grammar. The prompt's
processing time (the faster of two one-token answers to it) is taken off each answer's
latency, so ``embedded_tokens_per_s_*`` are decoding rates; ``grammar_over_free`` is their
ratio (target at least 0.7: a grammar should cost little per token).

The first XLand task also pays for compiling the env's step (once per process); the share is
reported with and without that first task. A tiny model's labeling answers rarely get as far
as the probe, so the probe's own cost is measured too: the reference labeling functions of the
first task probed on a cold child (a fresh process importing JAX) and on the spare child that
the previous probe started ahead.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="xland-10")
    p.add_argument("--fm", default="smollm2-135m")
    p.add_argument("--tasks", type=int, default=10)
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--repairs", type=int, default=1)
    p.add_argument("--max-tokens", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed-prompts", type=int, default=3,
                   help="prompts answered free and under the grammar for the decoding rates")
    args = p.parse_args()

    from rich.progress import track

    from harness.generation.artifacts import write_result
    from harness.generation.loop import GenerationConfig, generate_tasks
    from llm_serving import get_model, make_backend
    from tasksets.registry import load_taskset

    ts = load_taskset(args.taskset)
    tasks = list(ts.tasks[:args.tasks])
    cfg = GenerationConfig(rounds=args.rounds, repairs=args.repairs, seed=args.seed,
                           **{k: args.max_tokens for k in (
                               "max_tokens_rm", "max_tokens_critic", "max_tokens_labeling",
                               "max_tokens_instructions")},
                           rm_grammar_limits=(8, 12, 8, 24))
    spec = get_model(args.fm)
    backend = make_backend(spec, args.seed)
    out = tempfile.mkdtemp(prefix="bench-generation-")
    speed = _decoding_speed(backend, tasks[:args.speed_prompts], args.max_tokens, cfg)
    rows = []
    start = time.perf_counter()
    try:
        for task in track(tasks, description=f"{args.fm} on {args.taskset}"):
            t0 = time.perf_counter()
            result = generate_tasks([task], backend, cfg)[task.id]
            w0 = time.perf_counter()
            write_result(out, args.fm, result, {"taskset": ts.name, "benchmark": True})
            write_s = time.perf_counter() - w0
            answers = [r for r in result.transcript if r["kind"] == "answer"]
            rows.append({"task": task.id, "status": result.status,
                         "fm_s": round(result.fm_seconds, 3),
                         "harness_s": round(result.harness_seconds + write_s, 3),
                         "wall_s": round(time.perf_counter() - t0, 3),
                         "requests": len(answers),
                         "completion_tokens": sum(r["completion_tokens"] for r in answers)})
    finally:
        backend.close()
        shutil.rmtree(out, ignore_errors=True)
    wall = time.perf_counter() - start
    probe_cold, probe_warm = _probe_costs(tasks[0])

    def share(rs):
        fm, harness = sum(r["fm_s"] for r in rs), sum(r["harness_s"] for r in rs)
        return round(harness / (fm + harness), 4) if fm + harness else None

    for r in rows:
        print(f"{r['task']:24s} {r['status']:9s} fm {r['fm_s']:7.2f} s  harness "
              f"{r['harness_s']:6.2f} s  {r['requests']} requests  "
              f"{r['completion_tokens']} tokens")
    summary = {
        "benchmark": "generation", "taskset": args.taskset, "fm": args.fm,
        "tasks": len(rows), "config": cfg.record(), "wall_s": round(wall, 2),
        "larms_per_minute": round(60 * len(rows) / wall, 3),
        "harness_share": share(rows), "harness_share_after_first": share(rows[1:]),
        "target_harness_share": 0.05,
        "fm_s": round(sum(r["fm_s"] for r in rows), 2),
        "harness_s": round(sum(r["harness_s"] for r in rows), 2),
        "probe_cold_s": probe_cold, "probe_warm_s": probe_warm,
        **speed, "target_grammar_over_free": 0.7,
        "statuses": {s: sum(r["status"] == s for r in rows) for s in {r["status"] for r in rows}},
        "rows": rows,
    }
    print(json.dumps(summary))


def _decoding_speed(backend, tasks, max_tokens: int, cfg) -> dict:
    """Decoding rates of the same prompts, free and under the RM grammar, prompt time apart."""
    from harness.generation import prompts
    from llm_serving import Constraint, chat

    grammar = Constraint("grammar", prompts.rm_grammar(*cfg.rm_grammar_limits))
    rates: dict[str, list[float]] = {"free": [], "grammar": []}
    for task in tasks:
        ask = ("user", f"Write a reward machine for this mission: {task.mission}")
        prefill = min(c.latency_s for c in backend.generate(
            [chat(ask, max_tokens=1, temperature=0.0)] * 2))
        for name, constraint in (("free", None), ("grammar", grammar)):
            [c] = backend.generate([chat(ask, max_tokens=max_tokens, temperature=0.0,
                                         constraint=constraint)])
            if c.completion_tokens > 1 and c.latency_s > prefill:
                rates[name].append((c.completion_tokens - 1) / (c.latency_s - prefill))
    free, constrained = (sum(v) / len(v) if v else None for v in rates.values())
    return {"embedded_tokens_per_s_free": free and round(free, 2),
            "embedded_tokens_per_s_grammar": constrained and round(constrained, 2),
            "grammar_over_free": round(constrained / free, 3) if free and constrained else None}


def _probe_costs(task) -> tuple[float, float]:
    from harness.larm import labeling

    ref = task.reference()
    samples = task.samples(16)
    labeling._close_spares()  # the first probe starts from nothing
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        labeling.load_labeling(ref.labeling_source, ref.larm.events, task.kind.policy,
                               samples=samples)
        times.append(round(time.perf_counter() - t0, 3))
        time.sleep(5)  # the model's turn: the spare child imports meanwhile
    return times[0], times[1]


if __name__ == "__main__":
    main()
