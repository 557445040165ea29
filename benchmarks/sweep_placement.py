"""How several runs should share one machine's cores, measured as Tune trials in one command:

    python benchmarks/sweep_placement.py [--taskset xland-10] [--steps 150000] [--runs 2]

Two ways of training the same ``--runs`` XLand PPO runs (the small budget's module, each
seed its own run), each through :func:`harness.rl.tuning.train_trials`:

- ``one_after_the_other``: one trial at a time, with every core (torch's threads = cores);
- ``tune``: all at once as Tune places them, one CPU and one torch thread each (what
  ``harness run`` and ``harness sweep`` do on one machine).

At 431f8d1 a third way pinned each trial to a core of its own; it was no faster (1.386 and
1.461 against 1.455 and 1.466 unpinned, docs/results/sweep-placement-2-cores.json), so
the harness pins nothing.

Each prints the env steps a second of the whole (every run's steps over the wall time of
its training, start-up included) and the ratios to one after the other. The last line is
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

SMALL_XLAND = {"update_epochs": 2, "memory": 128, "latent": 128}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="xland-10")
    p.add_argument("--steps", type=int, default=150_000)
    p.add_argument("--runs", type=int, default=2)
    args = p.parse_args()

    from harness.cluster import usable_cores
    from harness.provenance import provenance
    from harness.rl.train import TrainConfig
    from harness.rl.tuning import train_trials

    cores = len(usable_cores())
    root = tempfile.mkdtemp(prefix="placement-")

    def cfgs(way: str, threads: int | None = None):
        hp = dict(SMALL_XLAND, **({"torch_threads": threads} if threads else {}))
        return [TrainConfig(taskset=args.taskset, algo="ppo", variant="full", seed=seed,
                            steps=args.steps, out=os.path.join(root, way),
                            overrides=hp, checkpoint_every=10**6,
                            tracking_uri=f"sqlite:///{root}/{way}.db")
                for seed in range(args.runs)]

    out: dict = {"benchmark": "sweep_placement", "taskset": args.taskset, "steps": args.steps,
                 "runs": args.runs, "cores": cores, **provenance()}
    ways = {}
    t0 = time.perf_counter()
    for c in cfgs("one_after_the_other", cores):
        train_trials([c], os.path.join(root, "one_after_the_other"), progress=False)
    ways["one_after_the_other"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    train_trials(cfgs("tune", 1), os.path.join(root, "tune"), progress=False)
    ways["tune"] = time.perf_counter() - t0
    total = args.steps * args.runs
    out["wall_s"] = {k: round(v, 1) for k, v in ways.items()}
    out["env_steps_per_s"] = {k: round(total / v) for k, v in ways.items()}
    out["ratio_to_one_after_the_other"] = {
        k: round(ways["one_after_the_other"] / v, 3) for k, v in ways.items()}
    for k in ways:
        print(f"{k}: {out['env_steps_per_s'][k]:,} env steps/s "
              f"({out['ratio_to_one_after_the_other'][k]:.2f}x)", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
