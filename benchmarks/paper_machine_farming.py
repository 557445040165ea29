"""What the verifier saves a user from, measured: the paper's printed Meta-World machine pays a
policy that grasps and drops the puck in a loop more than the expert that solves the task.

    python benchmarks/paper_machine_farming.py [--task pick-place] \
        [--episodes 5] [--gamma 0.99] [--release 3] \
        [--plot docs/results/pick-place-paper-machine-farming.png]

Two scripted policies act in the real Meta-World env, as the task set makes it: Meta-World's
own expert (``metaworld.policies``), which solves the task, and a *farmer*: the expert, except
that for ``--release`` steps after every grasp it opens the gripper, so it grasps, drops and
grasps again until the episode ends. Each trajectory is labeled twice, with the paper's printed
machine and functions (``--larms paper``; the verifier finds a +0.20 cycle in it) and with the
reference machine (verifier-clean), stepped as the product wrapper steps them. Per (policy,
machine): the RM return, its discounted value from the first step at ``--gamma`` (the SAC
table's 0.99: what a learner maximises), the env's success, mean ± sd (ddof 1) over episodes
(each reset draws another goal). A machine under which the farmer's discounted value beats the
expert's makes farming the optimal behaviour for any learner paid by it. The last line is one
JSON object; ``--plot`` writes the bars.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from harness.envs.metaworld import scripted_policy  # noqa: E402
from harness.errors import HarnessError  # noqa: E402
from harness.larm.runtime import compile_larm  # noqa: E402
from harness.rl.train import task_larms  # noqa: E402
from tasksets.registry import load_taskset  # noqa: E402

MACHINES = ("paper", "reference")
GRIP_HEIGHT = 0.036  # the hand's height above the puck's centre with the fingers around it
POLICIES = ("expert", "farmer")


def _toward(hand: np.ndarray, target: np.ndarray, grip: float) -> np.ndarray:
    """Meta-World's scripted move (p = 10, clipped) with a gripper effort."""
    return np.append(np.clip(10.0 * (target - hand), -1.0, 1.0), grip).astype(np.float32)


def expert_policy(expert):
    """Meta-World's expert as this script's policies act: (obs, last info) -> action."""
    return lambda obs, info: np.asarray(expert.get_action(obs), np.float32)


def farmer(expert, release: int):
    """The expert until the puck is first lifted; then, in a loop: open the gripper in place
    for ``release`` steps (the puck drops), lower the open fingers onto it, close them, lift
    until Meta-World says grasped, and drop again. The hand never leaves the puck."""
    phase, left = "expert", 0
    solve = expert_policy(expert)

    def act(obs: np.ndarray, info: dict | None) -> np.ndarray:
        nonlocal phase, left
        hand, puck = obs[0:3], obs[4:7] + np.array([-0.005, 0.0, 0.0])
        grasped = info is not None and float(info["grasp_success"]) > 0.5
        if phase in ("expert", "lift") and grasped:
            phase, left = "drop", release
        if phase == "drop" and left == 0:
            phase, left = "lower", 20
        if phase == "lower" and (left == 0 or hand[2] - puck[2] < GRIP_HEIGHT):
            phase, left = "close", 5
        if phase == "close" and left == 0:
            phase, left = "lift", 0
        left = max(left - 1, 0)
        if phase == "expert":
            return solve(obs, info)
        if phase == "drop":
            return _toward(hand, hand, -1.0)
        if phase == "lower":
            return _toward(hand, puck, -1.0)
        if phase == "close":
            return _toward(hand, hand, 1.0)
        return _toward(hand, puck + np.array([0.0, 0.0, 0.1]), 1.0)  # lift

    return act


def rollouts(task, policy: str, episodes: int, seed: int, release: int
             ) -> list[list[tuple[np.ndarray, dict]]]:
    """(obs, info) after every step of ``episodes`` consecutive episodes of ``policy`` in one
    env of ``task`` (each reset draws another of the task's goals)."""
    env = task.make_env()
    expert = scripted_policy(task.spec["task"])
    out = []
    for k in range(episodes):
        act = farmer(expert, release) if policy == "farmer" else expert_policy(expert)
        obs, _ = env.reset(seed=seed if k == 0 else None)
        steps, info, done = [], None, False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs, info))
            steps.append((obs, info))
            done = terminated or truncated
        out.append(steps)
    env.close()
    return out


class MachineScore:
    """One machine with its labeling functions, compiled once, scoring labeled trajectories
    with the wrapper's rule (labels after each env step, at most one transition a step)."""

    def __init__(self, task, machine):
        self.tables = compile_larm(machine.larm)
        self.labeling = task.labeling(machine.labeling_source, machine.larm.events)
        self.args_of = task.kind.label_args()
        self.env = task.make_env()  # label_args reads the env as the wrapper does; not stepped

    def __call__(self, steps, gamma: float) -> tuple[float, float, int]:
        """(RM return, its value discounted from the first step, machine transitions)."""
        tables = self.tables
        u, total, value, moves = tables.initial, 0.0, 0.0, 0
        for t, (obs, info) in enumerate(steps):
            u_next, reward, _ = tables.step(u, self.labeling.holds(
                tables.events, *self.args_of(self.env, obs, info)))
            total += reward
            value += gamma ** t * reward
            moves += int(u_next != u)
            u = u_next
        return total, value, moves

    def close(self) -> None:
        self.env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="metaworld-5")
    p.add_argument("--task", default="pick-place")
    p.add_argument("--episodes", type=int, default=5, help="episodes per policy (goals)")
    p.add_argument("--seed", type=int, default=0, help="the first reset's seed")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--release", type=int, default=3,
                   help="steps the farmer keeps the gripper open after each grasp")
    p.add_argument("--plot", default="")
    args = p.parse_args()
    if args.episodes < 1:
        p.error(f"--episodes: {args.episodes}; give 1 or more")
    if args.release < 1:
        p.error(f"--release: {args.release} steps; give 1 or more")
    if not 0.0 < args.gamma <= 1.0:
        p.error(f"--gamma: {args.gamma:g} is not in (0, 1]")
    start = time.perf_counter()
    try:
        taskset = load_taskset(args.taskset)
        machines = {src: task_larms(taskset, src, [args.task])[0] for src in MACHINES}
    except HarnessError as e:  # an unknown set or task, or one the paper prints no machine for
        p.error(str(e))
    task = machines["reference"].task
    if task.family != "metaworld":
        p.error(f"--task {args.task}: a {task.family} task; the scripted policies are "
                "Meta-World's")
    scores = {src: MachineScore(task, machines[src]) for src in MACHINES}
    rows: dict[str, dict[str, list]] = {}
    for policy in POLICIES:
        for steps in rollouts(task, policy, args.episodes, args.seed, args.release):
            success = float(any(float(info["success"]) > 0.5 for _, info in steps))
            for src in MACHINES:
                total, value, moves = scores[src](steps, args.gamma)
                row = rows.setdefault(f"{policy}/{src}", {"rm_return": [], "value": [],
                                                          "transitions": [], "success": []})
                for key, x in zip(row, (total, value, moves, success)):
                    row[key].append(x)
    for score in scores.values():
        score.close()
    summary = {name: {key: {"mean": float(np.mean(v)),
                            "sd": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                            "per_episode": [round(float(x), 4) for x in v]}
                      for key, v in row.items()} for name, row in rows.items()}
    for name, row in summary.items():
        ret, value = row["rm_return"], row["value"]
        print(f"{name:18s} RM return {ret['mean']:7.2f} ± {ret['sd']:.2f}  value@{args.gamma:g} "
              f"{value['mean']:6.2f} ± {value['sd']:.2f}  transitions "
              f"{row['transitions']['mean']:6.1f}  success {row['success']['mean']:.2f}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
        for ax, key, label in ((axes[0], "rm_return", "RM return (episode)"),
                               (axes[1], "value", f"discounted RM value, gamma {args.gamma:g}")):
            for k, src in enumerate(MACHINES):
                means = [summary[f"{pol}/{src}"][key]["mean"] for pol in POLICIES]
                sds = [summary[f"{pol}/{src}"][key]["sd"] for pol in POLICIES]
                ax.bar(np.arange(len(POLICIES)) + 0.38 * (k - 0.5), means, 0.38, yerr=sds,
                       capsize=3, label=f"{src} machine")
            ax.set_xticks(range(len(POLICIES)), ["expert (solves)", "farmer (grasp, drop)"])
            ax.set_ylabel(label)
        axes[0].legend(frameon=False)
        fig.suptitle(f"{args.task}: {args.episodes} episodes (goals), mean ± sd")
        fig.tight_layout()
        os.makedirs(os.path.dirname(os.path.abspath(args.plot)), exist_ok=True)
        fig.savefig(args.plot, dpi=120)
    print(json.dumps({"task": args.task, "episodes": args.episodes, "seed": args.seed,
                      "gamma": args.gamma,
                      "release": args.release, "summary": summary, "plot": args.plot or None,
                      "seconds": round(time.perf_counter() - start, 1)}))


if __name__ == "__main__":
    main()
