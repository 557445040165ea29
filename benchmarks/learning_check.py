"""The learning check: ``full`` against ``baseline`` on a task or a task set, over seeds, as a PNG.

    python benchmarks/learning_check.py [--taskset minigrid-doorkey] [--task doorkey-6x6]
        [--algo ppo|dqn] [--steps 60000] [--seeds 0 1 2] [--out runs/learning-check]
    python benchmarks/learning_check.py --taskset xland-10 --task '' --algo ppo --steps 3000000 \
        --variants full no-rm-reward no-embedding baseline --eval-episodes 16

Each (variant, seed) is a real `harness train` run, a Ray Tune trial beside the others where
the cores allow (harness.rl.tuning) (RLlib, the reference LARMs or --larms, the
whole train split when ``--task`` is empty); the plot shows the success rate and the env return of
the episodes that ended in each training iteration against env steps, mean and std over seeds
(and the RM return: with ``--larms reference paper`` it shows a machine being farmed).
"Final" is the mean over the last tenth of the run's iterations (single iterations are noisy).
With ``--eval-episodes N`` (default 16) every trained policy is also evaluated as
``harness evaluate`` does (N episodes per train task and eval seed 0, 1, 2, actions sampled
for PPO, a Q-learner at the epsilon its training ended at, greedy with ``--eval-epsilon 0``):
the success IQM over (run, task) with its 95% stratified-bootstrap interval (rliable), and
mean ± sd over training seeds of each run's mean success, as the paper reports.
A variant named ``VARIANT+crm`` trains with counterfactual experience (``harness train --crm``),
``VARIANT+crm-real`` with it and ``--crm-real`` of each batch at the lived machine state
(``--hp crm_real``), ``VARIANT+crm-consistent`` with counterfactuals only from the machine
states consistent with each transition's s (``--hp crm_consistent=true``; the two combine:
``full+crm-real+crm-consistent``),
``VARIANT+potential`` with potential-based shaping (``--shaping potential``), and
``VARIANT+icm`` / ``+rnd`` / ``+disagreement`` with that exploration bonus (``--intrinsic``;
``--hp intrinsic_coef=C`` sets its weight), and ``VARIANT+memory`` with a GRU of ``--memory``
units after each encoder (``--hp memory=N``, PPO);
``steps_to_success_0.9`` gives, per run, the env steps at which training success over the last
100 episodes first reached 0.9 (:func:`steps_to`). ``--paper-table`` keeps the preset as printed.
``--reuse`` takes a run that already finished from its ``state.json`` instead of training it
again (to add seeds or variants to a plot). The last line is one JSON object with the final
figures per run and the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# One thread per process: the env runner, the learner and JAX share 2 cores here.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

# Budgets for 2 cores (the paper's tables are for 5-10M steps): shorter warm-up and exploration.
FAST = {"ppo": {"lr": 3e-4, "num_envs": 8, "rollout_steps": 64, "anneal_lr": False},
        "dqn": {"learning_starts": 5000, "exploration_fraction": 0.2,
                "target_update_freq": 1000, "buffer_size": 200_000}}
# XLand PPO takes the ppo-xland preset as it is (xland-minigrid's settings, 1,024 envs).
FAST_XLAND_PPO: dict = {}


def final(values: list[float]) -> float:
    tail = values[-max(1, len(values) // 10):]
    return float(sum(tail) / len(tail)) if tail else 0.0


def smooth(values: list[float], window: int = 5) -> list[float]:
    """Trailing mean over ``window`` points: one iteration's few episodes are a noisy read."""
    return [sum(values[max(0, i - window + 1):i + 1]) / len(values[max(0, i - window + 1):i + 1])
            for i in range(len(values))]


SUCCESS_BAR = 0.9


def steps_to(curve: list[dict], bar: float, window: int = 100) -> float | None:
    """The env steps at which training success over the last ``window`` episodes first
    reaches ``bar``; None if it never does. An iteration's success point is the mean over the
    few episodes that ended in it (a DoorKey-8x8 episode lasts up to 640 steps, an iteration
    64), so points are weighted by those episodes (the lifetime count's increase) and pooled
    back until ``window`` episodes are covered; before that many have ended, nothing counts."""
    pooled, before = [], 0.0  # (episodes, successes) per iteration, newest last
    for m in curve:
        ended = m.get("episodes", 0.0) - before
        before = m.get("episodes", before)
        if "success" not in m or ended <= 0:
            continue
        pooled.append((ended, ended * m["success"]))
        total, wins = 0.0, 0.0
        for n, s in reversed(pooled):
            total, wins = total + n, wins + s
            if total >= window:
                break
        if total >= window and wins / total >= bar:
            return m["env_steps"]
    return None


def reused(cfg) -> dict | None:
    """The finished run of ``cfg`` from its state.json, or None."""
    path = os.path.join(cfg.run_dir, "state.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        state = json.load(f)
    curve = state.get("curve", [])
    if not curve or curve[-1]["env_steps"] < cfg.steps:
        return None
    return {"curve": curve, "seconds": state.get("seconds")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="minigrid-doorkey")
    p.add_argument("--task", default="doorkey-6x6")
    p.add_argument("--algo", default="ppo")
    p.add_argument("--steps", type=int, default=60_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--variants", nargs="+", default=["full", "baseline"],
                   help="variants to compare; VARIANT+crm trains it with counterfactual "
                        "experience (harness train --crm), VARIANT+crm-real with it and "
                        "--crm-real of each batch at the lived machine state, "
                        "VARIANT+crm-consistent with it from consistent states only, "
                        "VARIANT+potential with potential "
                        "shaping (--shaping potential), VARIANT+icm|rnd|disagreement with "
                        "that exploration bonus (--intrinsic), VARIANT+memory with a GRU "
                        "(--hp memory=N)")
    p.add_argument("--paper-table", action="store_true",
                   help="the preset as printed (no shortened warm-up and exploration)")
    p.add_argument("--fusions", nargs="+", default=["concat"], choices=["concat", "film"],
                   help="z_u fusions to compare (each variant runs with each)")
    p.add_argument("--larms", nargs="+", default=["reference"],
                   help="LARM sources to compare: reference, paper (the paper's printed "
                   "machines, as printed), or artifact folders")
    p.add_argument("--out", default="runs/learning-check")
    p.add_argument("--save", metavar="PATH.json",
                   help="keep the figures as a record (command, commit, date, host, protocol) "
                        "for docs/results/, and the plot beside it (PATH.png)")
    p.add_argument("--reuse", action="store_true", help="reuse finished runs found in --out")
    p.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE",
                   help="preset overrides on top of this script's (as harness train --hp)")
    p.add_argument("--memory", type=int, default=128,
                   help="GRU units of the VARIANT+memory arms")
    p.add_argument("--crm-real", type=float, default=0.5,
                   help="the VARIANT+crm-real arms' crm_real: the fraction of each batch "
                        "drawn at the lived machine state (0: the paper's CRM)")
    p.add_argument("--eval-episodes", type=int, default=16,
                   help="evaluate each trained policy (0: curves only)")
    p.add_argument("--eval-epsilon", type=float, default=None,
                   help="a DQN / Rainbow policy's evaluation epsilon (harness evaluate "
                        "--epsilon; 0: greedy; default the epsilon its training ended at); "
                        "with --reuse, the same runs evaluated again")
    p.add_argument("--num-env-runners", type=int, default=None,
                   help="remote env runners per run (as harness train); 0 samples in the "
                        "run's own process, so DQN runs too go side by side, one per core")
    args = p.parse_args()
    if args.num_env_runners is not None and args.num_env_runners < 0:
        p.error(f"--num-env-runners: {args.num_env_runners} is negative (0 or more runners)")
    if not 0.0 <= args.crm_real <= 1.0:
        p.error(f"--crm-real: {args.crm_real:g} is not a fraction in [0, 1]")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import torch

    from harness.rl.presets import INTRINSICS
    from harness.rl.train import TrainConfig
    from harness.rl.tuning import train_trials

    metrics = ("success", "return_env", "return_rm")
    curves: dict[str, dict[str, list]] = {m: {} for m in metrics}
    finals: dict[str, dict[str, list]] = {m: {} for m in metrics}
    seconds: dict[str, list] = {}
    evals: dict[str, list] = {}  # variant -> one success matrix [eval seeds, tasks] per run
    eval_epsilons: set[float] = set()  # the epsilon each Q-learner was evaluated at
    xland = args.taskset.startswith("xland")
    overrides = {} if args.paper_table else dict(
        FAST_XLAND_PPO if xland and args.algo == "ppo" else FAST.get(args.algo, {}))
    overrides.update(item.split("=", 1) for item in args.hp)
    name = args.task or args.taskset
    start = time.perf_counter()
    runs = [(v, f, src) for v in args.variants for f in args.fusions for src in args.larms]
    reached: dict[str, list] = {}  # variant -> per run, env steps to success >= 0.9 (or None)
    planned = []  # (variant, seed, config)
    for arm, fusion, larms in runs:
        variant = arm + (f"/{fusion}" if len(args.fusions) > 1 else "") + (
            f"@{os.path.basename(os.path.normpath(larms))}" if len(args.larms) > 1 else "")
        base_variant, *extras = arm.split("+")  # full+crm, full+potential, full+crm+potential
        crm = bool({"crm", "crm-real", "crm-consistent"} & set(extras))
        shaping = "potential" if "potential" in extras else "none"
        bonus = next((e for e in extras if e in INTRINSICS), None)  # baseline+icm, ...
        arm_overrides = dict(overrides)
        if "memory" in extras:
            arm_overrides["memory"] = args.memory
        if "crm-real" in extras:
            arm_overrides["crm_real"] = args.crm_real
        if "crm-consistent" in extras:
            arm_overrides["crm_consistent"] = True
        for seed in args.seeds:
            planned.append((variant, seed, TrainConfig(
                taskset=args.taskset, tasks=[args.task] if args.task else [], larms=larms,
                algo=args.algo, variant=base_variant, steps=args.steps, seed=seed,
                out=os.path.join(args.out, fusion), checkpoint_every=10**6, fusion=fusion,
                overrides=arm_overrides, crm=crm, shaping=shaping, intrinsic=bonus,
                num_env_runners=args.num_env_runners)))
    results = [reused(cfg) if args.reuse else None for *_, cfg in planned]
    todo = [i for i, r in enumerate(results) if r is None]
    torch.set_num_threads(1)
    # Tune trials, each pinned to its share of the cores (harness.rl.tuning)
    for i, result in zip(todo, train_trials([planned[i][2] for i in todo], args.out,
                                            progress=False)):
        results[i] = result
    for (variant, seed, cfg), result in zip(planned, results):
        for metric in metrics:  # iterations in which no episode ended have no point
            points = [(m["env_steps"], m[metric]) for m in result["curve"] if metric in m]
            xs, ys = [x for x, _ in points] or [0.0], [y for _, y in points] or [0.0]
            curves[metric].setdefault(variant, []).append((xs, ys))
            finals[metric].setdefault(variant, []).append(final(ys))
        reached.setdefault(variant, []).append(steps_to(result["curve"], SUCCESS_BAR))
        if args.eval_episodes:
            from harness.eval.rollout import evaluate

            ev = evaluate(os.path.join(cfg.run_dir, "policy"), split="train",
                          seeds=(0, 1, 2), episodes=args.eval_episodes,
                          tasks=[args.task] if args.task else (), progress=False,
                          epsilon=args.eval_epsilon)
            evals.setdefault(variant, []).append(ev)
            eval_epsilons.add(ev.epsilon)
        took = result["seconds"]
        seconds.setdefault(variant, []).append(None if took is None else round(took, 1))
        print(f"{variant} seed {seed}: final success {finals['success'][variant][-1]:.2f}, "
              f"env return {finals['return_env'][variant][-1]:.2f}, RM return "
              f"{finals['return_rm'][variant][-1]:.2f}, success >= "
              f"{SUCCESS_BAR} at {reached[variant][-1]} steps "
              f"({'reused' if took is None else f'{took:.0f} s'})", flush=True)
    grid = np.linspace(0, args.steps, 60)
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.5 * len(metrics), 4))
    for ax, metric in zip(axes, metrics):
        for variant, runs in curves[metric].items():
            ys = np.array([np.interp(grid, xs, smooth(ys)) for xs, ys in runs])
            mean, std = ys.mean(0), ys.std(0)
            ax.plot(grid, mean, label=f"{variant} (n={len(runs)})")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
        ax.set_xlabel("env steps")
        ax.set_ylabel(f"{metric.replace('_', ' ')} (trailing mean of 5 iterations)")
        ax.legend()
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].axhline(SUCCESS_BAR, ls=":", c="gray", lw=1)
    fig.suptitle(f"{name}: {args.algo}, {' / '.join(map(os.path.basename, args.larms))} LARMs, "
                 f"mean ± std over seeds "
                 f"{', '.join(map(str, args.seeds))}")
    os.makedirs(args.out, exist_ok=True)
    suffix = "-fusions" if len(args.fusions) > 1 else ""
    png = (os.path.splitext(args.save)[0] + ".png" if args.save  # kept beside its record
           else os.path.join(args.out, f"{name}-{args.algo}{suffix}.png"))
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    summary = {f"{stat}_final_{metric}": {v: float(fn(s)) for v, s in finals[metric].items()}
               for metric in metrics for stat, fn in (("mean", np.mean), ("std", np.std))}
    evaluated = {}
    if evals:
        from harness.eval.rollout import EvalResult
        from harness.eval.stats import estimate, mean_sd

        for variant, evs in evals.items():
            merged = EvalResult.merge(evs)  # rows: training seeds (one policy: its eval seeds)
            est = estimate(merged)
            per_seed = merged.per_train_seed("success")
            spread = mean_sd(per_seed)  # the sample sd (ddof 1), as the boards keep it
            evaluated[variant] = {"success_iqm": est.point, "ci95": [est.low, est.high],
                                  "over": est.over, "runs": est.runs,
                                  "mean": spread.mean, "sd": spread.sd, "per_seed": per_seed}
            print(f"{variant}: evaluated success IQM {est} ({est.label}), mean ± sd over "
                  f"training seeds {spread}", flush=True)
    eval_epsilon = eval_epsilons.pop() if len(eval_epsilons) == 1 else None
    out = {"benchmark": "learning_check", "taskset": args.taskset, "task": args.task,
           "algo": args.algo, "steps": args.steps, "seeds": args.seeds, "larms": args.larms,
           "overrides": overrides, "final": finals, **summary, "evaluated": evaluated,
           "eval_epsilon": eval_epsilon, "run_seconds": seconds,
           f"steps_to_success_{SUCCESS_BAR}": reached,
           "wall_s": round(time.perf_counter() - start, 1), "plot": png}
    from record import save

    save(args.save, what=f"learning check on {name}: {', '.join(dict.fromkeys(reached))}",
         protocol=(f"{args.algo}, {args.steps} env steps a run, training seeds "
                   f"{', '.join(map(str, args.seeds))}; final = mean over the last tenth of "
                   f"iterations; evaluated on the train split, eval seeds 0, 1, 2 x "
                   f"{args.eval_episodes} episodes a task"
                   + ("" if eval_epsilon is None else f", epsilon {eval_epsilon:g}")
                   + "; IQM over (training seed, task), its interval over training seeds"),
         result=out)
    print(json.dumps(out))


if __name__ == "__main__":
    from harness.errors import HarnessError

    try:
        main()
    except HarnessError as e:  # a CRM arm with an on-policy --algo, a bad --hp value, ...
        sys.exit(f"learning_check.py: error: {e}")
