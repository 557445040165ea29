"""``harness train``: one embedding-conditioned policy over a task set's train split, with RLlib.

Every episode runs one train task with its own LARM (the reference ones or an FM's generated
artifacts) and labeling functions; the variant (``full``, ``no-rm-reward``, ``no-embedding``,
``baseline``) is the product wrapper's variant. Curves go to MLflow per iteration (x = env steps):
env return, RM return, success rate, overall and per task. Checkpoints are written every
``checkpoint_every`` iterations and at the end; ``resume`` continues from the last one.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from typing import Any, Callable, NamedTuple, Sequence

from ray.rllib.callbacks.callbacks import RLlibCallback

from .config import TrainConfig, TrainError
from .presets import PresetError, preset, rllib_config

class EpisodeMetrics(RLlibCallback):
    """Reads :class:`MultiTaskEnv`'s episode summary into RLlib's metrics."""

    def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
        info = episode.get_infos(-1)
        summary = info.get("episode") if isinstance(info, dict) else None
        if not summary or metrics_logger is None:
            return
        task = summary["task_id"]
        for key in ("return_env", "return_rm", "success"):
            metrics_logger.log_value(key, summary[key], window=100)
            metrics_logger.log_value(f"{key}/{task}", summary[key], window=100)


class TaskLARM(NamedTuple):
    """A task with the LARM it is trained or evaluated with."""

    task: Any  # tasksets.registry.Task
    larm: Any  # harness.larm.model.LARM
    labeling_source: str


def task_larms(taskset, larms: str, only: Sequence[str] = (), split: str = "train"
               ) -> list[TaskLARM]:
    """A :class:`TaskLARM` for each task of ``split``; generated artifacts must be verified,
    and a missing or broken one is an error naming the task. ``larms``: ``reference``,
    ``paper`` (the paper's printed machines, run as printed: :mod:`tasksets.paper_machines`)
    or a folder of generated artifacts."""
    from harness.generation.artifacts import ArtifactError, read_artifact
    from tasksets.paper_machines import PaperMachineError, machine_for

    pool = taskset.split(split)
    unknown = set(only) - {t.id for t in pool}
    if unknown:
        raise TrainError(f"--task {', '.join(sorted(unknown))}: not a {split} task of "
                         f"{taskset.name} ({split}: {', '.join(t.id for t in pool[:8])})")
    out = []
    for task in (t for t in pool if not only or t.id in only):
        if larms == "reference":
            ref = task.reference()
            out.append(TaskLARM(task, ref.larm, ref.labeling_source))
            continue
        if larms == "paper":
            try:
                machine = machine_for(task.id)
            except PaperMachineError as e:
                raise TrainError(str(e)) from None
            out.append(TaskLARM(task, machine.larm, machine.labeling_source))
            continue
        folder = os.path.normpath(larms)
        try:
            art = read_artifact(os.path.dirname(folder), os.path.basename(folder), task.id)
        except ArtifactError as e:  # chained: evaluation tells a missing one by its type
            raise TrainError(f"--larms {larms}: {e}") from e
        if art.status != "verified" or art.larm is None or art.labeling_source is None:
            raise TrainError(f"--larms {larms}: task {task.id}'s LARM is {art.status}; "
                             "only verified LARMs can be trained on or evaluated")
        out.append(TaskLARM(task, art.larm, art.labeling_source))
    if not out:
        raise TrainError(f"task set {taskset.name} has no {split} task")
    return out


def larm_warnings(triples: Sequence[TaskLARM], gamma: float, larms: str) -> list[str]:
    """What training should say about its LARMs: the verifier's discounted-positive-cycle
    findings at the training discount (cycles that sum to zero but still pay under it), and
    with ``--larms paper`` every finding on the printed machines, errors included (they are
    trained on as printed)."""
    from harness.larm.verifier import discounted_cycle_diagnostics
    from tasksets.paper_machines import findings_text, machine_for

    out = []
    if larms == "paper":
        machines = {m.name: m for m in (machine_for(task.id) for task, _, _ in triples)}
        for machine in machines.values():
            out += findings_text(machine)
    return out + [f"task {task.id}: {d.message}" for task, larm, _ in triples
                  for d in discounted_cycle_diagnostics(larm, gamma)]


def build_algorithm(cfg: TrainConfig, embedder=None, config_hook=None, triples=None):
    """The RLlib Algorithm for ``cfg`` (the env registered under a run-specific name);
    ``config_hook(config) -> config`` may change the RLlib config last, before the build;
    ``triples``: the :func:`task_larms` of ``cfg`` when the caller has them already."""
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    from harness.larm.embeddings import SentenceTransformerEmbedder
    from tasksets.registry import load_taskset

    from .envs import MultiTaskEnv, TableEmbedder, product_env, vector_train_env

    taskset = load_taskset(cfg.taskset)
    triples = triples or task_larms(taskset, cfg.larms, cfg.tasks)
    table = TableEmbedder.of([larm for _, larm, _ in triples],
                             embedder or SentenceTransformerEmbedder(cfg.embedder))
    variant = cfg.variant
    family = triples[0][0].kind
    vectorized = family.vectorized  # one compiled vector env for every task (XLand)
    if cfg.crm and not cfg.with_larm:
        raise TrainError("--crm needs the LARM: with_larm=False has no machine to expand")
    if cfg.shaping != "none" and vectorized:
        raise TrainError(f"--shaping {cfg.shaping} on {taskset.name}: shaping is built for envs "
                         "stepped one by one; the compiled vector envs pay the machine's rewards")
    if not cfg.with_larm and not vectorized:
        raise TrainError("with_larm=False (the bare env) exists for vectorized (XLand) task "
                         "sets only")
    if cfg.algo not in family.algos:
        raise TrainError(f"--algo {cfg.algo} on {taskset.name}: {family.title} trains with "
                         f"{' or '.join(family.algos)}")
    try:
        config = rllib_config(family.preset(cfg.algo), cfg.steps, cfg.overrides)
    except PresetError as e:
        raise TrainError(str(e)) from None
    algo = cfg.algorithm
    runner_kwargs = {"num_env_runners": algo.default_env_runners(vectorized)
                     if cfg.num_env_runners is None else cfg.num_env_runners,
                     **algo.runner_settings(config, vectorized)}
    num_envs = cfg.num_envs_per_env_runner or runner_kwargs["num_envs_per_env_runner"]
    if vectorized:  # every task gets the same number of sub-envs
        num_envs = -(-num_envs // len(triples)) * len(triples)
        runner_kwargs["gym_env_vectorize_mode"] = "vector_entry_point"
    runner_kwargs["num_envs_per_env_runner"] = num_envs
    refused = algo.fit_batch(config, num_envs)
    if refused:
        raise TrainError(refused)

    table_values = preset(family.preset(cfg.algo), cfg.overrides)
    shaping_gamma = table_values["gamma"] if cfg.shaping == "potential" else None
    crm_real = float(table_values.get("crm_real", 0.0))  # config.py refused it for Rainbow
    crm_consistent = bool(table_values.get("crm_consistent", False))

    if cfg.reward == "clip" and not family.frames:
        raise TrainError(f"--reward clip on {taskset.name}: {family.title} envs are not "
                         "rendered to frames here (MiniGrid and BabyAI are)")

    def make_env(env_config=None):
        if vectorized:
            n = int((env_config or {}).get("num_envs", num_envs))
            return vector_train_env(triples, table, variant, n, with_larm=cfg.with_larm)
        frames = {"render_mode": "rgb_array"} if cfg.reward == "clip" else {}
        envs = [product_env(t, table, variant, larm, src, all_labels=cfg.crm,
                            shaping_gamma=shaping_gamma, **frames) for t, larm, src in triples]
        if cfg.reward == "clip":
            from .clip_reward import ClipReward, ClipScorer

            scorer = ClipScorer(cfg.clip_model)  # one model per process, for every task
            envs = [ClipReward(e, scorer, t.mission, cfg.clip_baseline)
                    for e, (t, _, _) in zip(envs, triples)]
        return MultiTaskEnv(envs, [t.id for t, _, _ in triples])

    env = make_env()  # fail here, with the task named, rather than inside an env runner
    if cfg.crm:
        from .crm import CRMMachines

        config.counterfactual(CRMMachines.build(*env.env.machines()) if vectorized else
                              CRMMachines.of(env.larm_wrappers()), real=crm_real,
                              consistent=crm_consistent)
    env.close()
    env_name = f"armfm-{taskset.name}-{os.getpid()}-{time.time_ns()}"
    register_env(env_name, make_env)
    catalog = algo.catalog()
    config = (config.environment(env_name)
              .env_runners(**runner_kwargs)
              .learners(num_gpus_per_learner=cfg.num_gpus)
              .rl_module(rl_module_spec=RLModuleSpec(catalog_class=catalog),
                         model_config={**config.model_config, "fusion": cfg.fusion})
              .callbacks(EpisodeMetrics)
              .debugging(seed=cfg.seed))
    if config_hook is not None:
        config = config_hook(config)
    try:  # RLlib's own checks of the settings (--hp minibatches past the batch, ...)
        config.validate()
    except ValueError as e:
        raise TrainError(f"{taskset.name}, --algo {cfg.algo}: RLlib refuses the settings: "
                         f"{e}") from None
    return config.build_algo(), taskset


def has_remote_runners(algo) -> bool:
    group = algo.env_runner_group
    return group is not None and group.num_remote_env_runners() > 0


def env_runner_nodes(algo) -> set[str]:
    """The Ray nodes the healthy remote env runners are on now (empty without remote runners).
    A runner answers between two samples, so this waits for one sample at most."""
    if not has_remote_runners(algo):
        return set()
    from harness.cluster import where

    nodes = algo.env_runner_group.foreach_env_runner(
        lambda _: where()["ray_node"], local_env_runner=False, healthy_only=True,
        timeout_seconds=60)
    return {n for n in nodes if n}


def _scalar_metrics(result: dict, remote_runners: bool = False) -> dict[str, float]:
    runners = result.get("env_runners", {})
    # No episode ended in this iteration: RLlib reports NaN, which is no point on a curve.
    out = {k.replace("/", "."): float(v) for k, v in runners.items()
           if isinstance(v, (int, float)) and not math.isnan(v) and (
               k.startswith(("return_", "success")) or k == "episode_return_mean")}
    out["env_steps"] = float(runners.get("num_env_steps_sampled_lifetime", 0))
    out["episodes"] = float(runners.get("num_episodes_lifetime", 0))  # how full the window is
    module = result.get("learners", {}).get("default_policy", {})
    out.update({f"learner.{k}": float(v) for k, v in module.items()  # losses, Q-values, entropy
                if isinstance(v, (int, float)) and not math.isnan(v)
                and k.endswith(("loss", "qf_mean", "entropy", "intrinsic_reward_mean",
                                "intrinsic_weight"))})
    if remote_runners:  # a lost node shows here: fewer healthy runners, then a restart
        faults = result.get("fault_tolerance", {})
        out["env_runners_healthy"] = float(faults.get("num_healthy_workers", 0))
        out["env_runner_restarts"] = float(faults.get("num_remote_worker_restarts", 0))
    return out


def open_experiment(cfg: TrainConfig, taskset_name: str) -> str:
    """Point MLflow at ``cfg``'s store and its ``train/<taskset>`` experiment, made if new;
    returns the store's URI. Processes that open one new sqlite store at once take turns
    (:func:`first_use_lock`): two at once race in MLflow's schema migration and in making the
    experiment."""
    import mlflow

    from harness.runs import artifact_location

    from .tracking import first_use_lock, tolerate_outages

    # A TrainConfig without a store (a library call, a test) keeps one beside its runs; the
    # commands give the default one (harness.runs.default_uri). Not $MLFLOW_TRACKING_URI
    # here: mlflow.set_tracking_uri sets it, so in-process it names the last store opened.
    uri = cfg.tracking_uri
    if not uri:
        os.makedirs(cfg.out, exist_ok=True)
        uri = f"sqlite:///{os.path.abspath(cfg.out)}/mlflow.db"
    if uri.startswith(("http://", "https://")):
        tolerate_outages()
    mlflow.set_tracking_uri(uri)
    name = f"train/{taskset_name}"
    with first_use_lock(uri):
        if mlflow.get_experiment_by_name(name) is None:  # its artifacts beside a sqlite
            try:                                         # store, not in ./mlruns
                mlflow.create_experiment(name, artifact_location(uri, name))
            except Exception:  # noqa: BLE001 - another process made it first: theirs is fine
                pass
        mlflow.set_experiment(name)
    return uri


def train(cfg: TrainConfig, progress: bool = True,
          on_iteration: Callable[[dict], None] | None = None,
          on_checkpoint: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train; returns {run_dir, checkpoint, run_id, curve (list of metric dicts), ran_on
    (the driver's and the env runners' Ray nodes, every driver node it ran on), resumed_from
    (the env steps of each resume), seconds, policy}. ``on_checkpoint(run_dir)`` is called
    each time ``state.json`` and its checkpoint are written (a Tune trial reports them).
    Third-party chatter goes to ``<run_dir>/third-party.log`` (:mod:`harness.quiet`)."""
    from harness.quiet import quiet
    from tasksets.registry import load_taskset

    from harness.larm.embeddings import resolve_model_path

    # the LARMs and the embedder first: an error before anything is written
    triples = task_larms(load_taskset(cfg.taskset), cfg.larms, cfg.tasks)
    resolve_model_path(cfg.embedder)
    if cfg.reward == "clip":
        from .clip_reward import check_clip_model

        check_clip_model(cfg.clip_model)
    with quiet(os.path.abspath(cfg.run_dir)):
        return _train(cfg, progress, on_iteration, on_checkpoint, triples)


def read_state(state_path: str, run_dir: str) -> dict[str, Any]:
    """A ``state.json`` to resume from, checked as untrusted input: an object whose
    checkpoint is a folder inside the run's own ``checkpoints/`` (RLlib restores pickles from
    it, so a path that leads elsewhere is refused), whose curve is a list of metric records
    and whose counters are finite. Any problem is one :class:`TrainError` naming the file."""
    if not os.path.isfile(state_path):
        raise TrainError(f"--resume: no earlier run in {run_dir}")

    def refuse(why: str):
        raise TrainError(f"--resume: {state_path} is not a training state ({why}); move it "
                         "away to train this run from the start")

    try:
        if os.path.getsize(state_path) > 256 * 2**20:
            refuse("larger than 256 MB")
        with open(state_path, encoding="utf-8") as f:
            state = json.load(f)
    except (OSError, ValueError, RecursionError) as e:
        refuse(f"{type(e).__name__}: {str(e)[:200]}")
    if not isinstance(state, dict):
        refuse(f"a JSON {type(state).__name__}, not an object")
    checkpoint = state.get("checkpoint")
    if checkpoint is not None:
        root = os.path.realpath(os.path.join(run_dir, "checkpoints"))
        if not isinstance(checkpoint, str) or not checkpoint:
            refuse("'checkpoint' is not a path")
        real = os.path.realpath(os.path.join(run_dir, checkpoint))
        if os.path.commonpath([root, real]) != root or real == root:
            refuse(f"its checkpoint {checkpoint!r} is outside {root}; a run resumes only "
                   "from its own checkpoints")
        if not os.path.isdir(real):
            refuse(f"its checkpoint {checkpoint!r} does not exist")
        state["checkpoint"] = real
    curve = state.get("curve", [])
    if not isinstance(curve, list) or not all(
            isinstance(m, dict) and isinstance(m.get("env_steps"), (int, float))
            and not isinstance(m.get("env_steps"), bool) and math.isfinite(m["env_steps"])
            for m in curve):
        refuse("'curve' is not a list of metric records with finite env_steps")
    seconds = state.get("seconds", 0.0)
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or \
            not math.isfinite(seconds) or seconds < 0:
        refuse("'seconds' is not a finite, non-negative number")
    run_id = state.get("run_id")
    if run_id is not None and not (isinstance(run_id, str) and run_id.isalnum()
                                   and len(run_id) <= 64):
        refuse("'run_id' is not an MLflow run id")
    ran_on = state.get("ran_on", {})
    if not isinstance(ran_on, dict) or not isinstance(ran_on.get("env_runners", []), list):
        refuse("'ran_on' is not an object with a list of env runners")
    return state


def _train(cfg: TrainConfig, progress: bool, on_iteration, on_checkpoint, triples
           ) -> dict[str, Any]:
    import mlflow

    from harness.cluster import init_ray, where
    from harness.larm.embeddings import embedder_id
    from harness.progress import progress_bar
    from harness.provenance import provenance

    from .policy import PolicySpec, export_policy, larms_for_spec
    from .tracking import DRAIN_WAIT_S, MetricLog

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    run_dir = os.path.abspath(cfg.run_dir)
    ckpt_root = os.path.join(run_dir, "checkpoints")
    state_path = os.path.join(run_dir, "state.json")
    state = read_state(state_path, run_dir) if cfg.resume else {}
    os.makedirs(run_dir, exist_ok=True)
    init_ray(cfg.address)
    algo, taskset = build_algorithm(cfg, triples=triples)
    hp = preset(taskset.tasks[0].kind.preset(cfg.algo), cfg.overrides)
    found = larm_warnings(triples, hp["gamma"], cfg.larms)
    if found and progress:
        from rich.console import Console
        from rich.markup import escape

        console, shown = Console(stderr=True), 6
        for line in found[:shown]:
            console.print(f"[yellow]LARM warning[/]: {escape(line)}", highlight=False)
        if len(found) > shown:
            console.print(f"[yellow]LARM warning[/]: and {len(found) - shown} more "
                          "(larm-warnings.txt in the MLflow run)", highlight=False)
    if state.get("checkpoint"):
        try:
            algo.restore_from_path(state["checkpoint"])
        except Exception as e:  # noqa: BLE001 - a damaged checkpoint: any error of RLlib's
            algo.stop()
            raise TrainError(f"--resume: the checkpoint {state['checkpoint']} cannot be "
                             f"restored ({type(e).__name__}: {str(e)[:200]}); move "
                             f"{state_path} away to train this run from the start") from None
    uri = open_experiment(cfg, taskset.name)
    curve: list[dict] = list(state.get("curve", []))
    earlier_s = float(state.get("seconds", 0.0))  # training time before a resume
    start = time.perf_counter()
    # Named after its folder (MLflow's random names come from the seeded ``random``, so runs
    # of one seed, side by side, would all get the same one), and its tasks where they are
    # not the whole train split (harness run --per-task).
    tasks = [] if set(cfg.tasks) >= {t.id for t in taskset.split("train")} else cfg.tasks
    name = os.path.relpath(run_dir, os.path.abspath(cfg.out)) + (
        f" on {', '.join(tasks[:3])}" + (f" and {len(tasks) - 3} more" if len(tasks) > 3
                                         else "") if tasks else "")
    run = mlflow.start_run(run_id=state.get("run_id"),
                           run_name=None if state.get("run_id") else name)
    log = MetricLog(mlflow.MlflowClient(), run.info.run_id)
    try:
        if not state:
            mlflow.log_params({k: v for k, v in asdict(cfg).items()
                               if k not in ("overrides", "resume")})
            # The preset as applied (overrides typed and merged), not the raw override text.
            mlflow.log_params({f"hp.{k}": v for k, v in hp.items()})
            if found:
                mlflow.log_text("\n".join(found) + "\n", "larm-warnings.txt")
            mlflow.set_tags({**{k: str(v) for k, v in provenance().items()},
                             "taskset": taskset.name, "algo": cfg.algo,
                             "variant": cfg.variant})
        remote = has_remote_runners(algo)
        steps = curve[-1]["env_steps"] if curve else 0.0
        earlier = state.get("ran_on", {})
        driver = where()
        ran_on = {"driver": driver, "env_runners": sorted(
            set(earlier.get("env_runners", ())) | env_runner_nodes(algo)),
            # every node the driver trained on: a trial re-placed after a lost node has two
            "drivers": list(dict.fromkeys([*earlier.get("drivers", ()),
                                           driver["ray_node"] or driver["host"]]))}
        resumed_from = [*state.get("resumed_from", ()), *([steps] if state else [])]
        iteration = len(curve)
        checkpoint = state.get("checkpoint")
        with progress_bar(f"{cfg.algo}/{cfg.variant}", cfg.steps, progress, steps,
                          "steps") as bar:
            while steps < cfg.steps:
                t0 = time.perf_counter()
                metrics = _scalar_metrics(algo.train(), remote)
                iteration += 1
                rate = (metrics["env_steps"] - steps) / max(1e-9, time.perf_counter() - t0)
                steps = metrics["env_steps"]
                metrics["env_steps_per_s"] = rate
                curve.append(metrics)
                sent = log.log(metrics, step=int(steps))
                bar.update(steps, note=f"{rate:,.0f}/s" + (
                    "" if sent else f", MLflow unreachable: {len(log.pending):,} queued"))
                if on_iteration:
                    on_iteration(metrics)
                if iteration % cfg.checkpoint_every == 0 or steps >= cfg.steps:
                    checkpoint = algo.save_to_path(os.path.join(ckpt_root, f"iter{iteration:06d}"))
                    ran_on["env_runners"] = sorted(set(ran_on["env_runners"])
                                                   | env_runner_nodes(algo))
                    # the checkpoint relative to the run: the folder may be moved, or
                    # restored on another node from the sweep's storage
                    state = {"run_id": run.info.run_id,
                             "checkpoint": os.path.relpath(checkpoint, run_dir),
                             "curve": curve, "config": asdict(cfg), "ran_on": ran_on,
                             "resumed_from": resumed_from,
                             "seconds": earlier_s + time.perf_counter() - start}
                    tmp = state_path + ".tmp"
                    with open(tmp, "w") as f:
                        json.dump(state, f)
                    os.replace(tmp, state_path)
                    if on_checkpoint:
                        on_checkpoint(run_dir)
        policy_dir = os.path.join(run_dir, "policy")
        policy_dir = export_policy(trained_module(algo), PolicySpec(
            algo=cfg.algo, preset=taskset.tasks[0].kind.preset(cfg.algo),
            variant=cfg.variant, fusion=cfg.fusion, overrides=dict(cfg.overrides),
            taskset=taskset.name, larms=larms_for_spec(cfg.larms, policy_dir),
            seed=cfg.seed, steps=int(steps), crm=cfg.crm, shaping=cfg.shaping,
            reward=cfg.reward,
            embedder=embedder_id(cfg.embedder)), policy_dir)
        if log.pending and progress:
            from rich.console import Console

            Console(stderr=True).print(f"[yellow]MLflow[/] {uri} unreachable, "
                                       f"{len(log.pending):,} metrics queued: waiting up to "
                                       f"{DRAIN_WAIT_S:.0f} s", highlight=False)
        if not log.drain():
            raise TrainError(
                f"the MLflow tracking server at {uri} did not come back within "
                f"{DRAIN_WAIT_S:.0f} s ({log.last_error}); {len(log.pending):,} metrics did not "
                f"reach run {run.info.run_id}. Nothing else is lost: every iteration's metrics "
                f"are in {state_path}, the policy in {policy_dir}")
        if ran_on["env_runners"]:
            mlflow.set_tag("ray_nodes", ",".join(ran_on["env_runners"]))
        mlflow.log_artifact(state_path)
        mlflow.log_artifacts(policy_dir, "policy")
    finally:
        algo.stop()
        try:
            mlflow.end_run()
        except Exception:  # noqa: BLE001 - the server is gone; the error above says so
            if not log.pending:
                raise
    return {"run_dir": run_dir, "checkpoint": checkpoint, "run_id": run.info.run_id,
            "curve": curve, "ran_on": ran_on, "resumed_from": resumed_from,
            "seconds": time.perf_counter() - start,
            "seconds_total": earlier_s + time.perf_counter() - start, "policy": policy_dir}


def trained_module(algo):
    """The learner's module (the freshest weights); with remote learners, the local env
    runner's copy, which RLlib syncs after each training step."""
    from ray.rllib.core import DEFAULT_MODULE_ID

    learner = getattr(algo.learner_group, "_learner", None)
    return learner.module[DEFAULT_MODULE_ID] if learner is not None else algo.get_module()
