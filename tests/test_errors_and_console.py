"""One error root, caught by the CLI in one place; third-party chatter goes to a log."""

from __future__ import annotations

import ast
import importlib
import logging
import os
import warnings

import gymnasium as gym
import pytest
import typer
from typer.testing import CliRunner

from harness.cli.common import HarnessGroup
from harness.errors import HarnessError
from harness.quiet import LOG_NAME, quiet

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _error_classes():
    """Every class named *Error defined in the harness's packages, as (module, name)."""
    for package in ("harness", "tasksets", "leaderboards", "llm_serving"):
        for folder, _, files in os.walk(os.path.join(ROOT, package)):
            for name in files:
                if not name.endswith(".py"):
                    continue
                path = os.path.join(folder, name)
                tree = ast.parse(open(path, encoding="utf-8").read())
                mod = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                mod = mod.removesuffix(".__init__")
                for node in tree.body:
                    if isinstance(node, ast.ClassDef) and node.name.endswith("Error"):
                        yield mod, node.name


#: Internal signals that never reach a user: a solver giving up is caught by its caller.
INTERNAL = {"SolverError", "NoSolutionError", "LabelingRuntimeError"}


@pytest.mark.parametrize("mod, name", sorted(_error_classes()))
def test_every_user_facing_error_derives_from_harness_error(mod, name):
    cls = getattr(importlib.import_module(mod), name)
    assert issubclass(cls, HarnessError) or name in INTERNAL, f"{mod}.{name}"


def _app():
    app = typer.Typer(cls=HarnessGroup)

    @app.command("bad-input")
    def bad_input() -> None:
        raise HarnessError("task set x.yaml, task 3: 'env' must be an env id", exit_code=2)

    @app.command("bug")
    def bug() -> None:
        {}["missing"]

    return app


def test_a_harness_error_is_one_line_and_its_exit_code():
    result = CliRunner().invoke(_app(), ["bad-input"])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
    assert "error: task set x.yaml, task 3: 'env' must be an env id" in result.output
    assert "Traceback" not in result.output


def test_any_other_exception_is_a_bug_and_keeps_its_traceback():
    result = CliRunner().invoke(_app(), ["bug"])
    assert isinstance(result.exception, KeyError)  # not turned into "error:" and exit 2
    assert "error:" not in result.output


def test_third_party_chatter_goes_to_the_log_and_the_rest_to_the_console(tmp_path):
    rllib = logging.getLogger("ray.rllib.algorithms.algorithm_config")
    seen = []
    handler = logging.Handler()
    handler.emit = seen.append
    rllib.addHandler(handler)
    bars_before = os.environ.get("HF_HUB_DISABLE_PROGRESS_BARS")
    tune_before = (logging.getLogger("ray.tune").propagate,
                   list(logging.getLogger("ray.tune").handlers))
    try:
        with warnings.catch_warnings(record=True) as shown:
            warnings.simplefilter("always")
            with quiet(str(tmp_path / "run")) as log:
                assert not os.path.exists(log)  # made at the first message, not before
                for _ in range(2):  # gymnasium's own re-registration warning, for real
                    gym.register("ArmfmQuietCheck-v0", entry_point="gymnasium.envs.classic_"
                                 "control:CartPoleEnv")
                rllib.warning("You are running PPO on the new API stack! This is the new "
                              "default behavior for this algorithm.")
                rllib.warning("something else RLlib says")
                # Ray Tune's loggers, children included: the harness shows its own lines.
                # (An error: after ray.init(logging_level="ERROR") Ray's loggers drop the
                # rest before any handler sees it.)
                logging.getLogger("ray.tune.execution.tune_controller").error(
                    "Tune's own message about a trial")
                warnings.warn("a warning the user should see", UserWarning)
                assert os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] == "1"
    finally:
        rllib.removeHandler(handler)
        gym.registry.pop("ArmfmQuietCheck-v0", None)
    text = (tmp_path / "run" / LOG_NAME).read_text()
    assert "already in registry" in text and "on the new API stack!" in text
    assert "ray.tune.execution.tune_controller ERROR: Tune's own message" in text
    tune = logging.getLogger("ray.tune")
    assert (tune.propagate, tune.handlers) == tune_before  # put back as it was
    assert [str(w.message) for w in shown] == ["a warning the user should see"]
    assert [r.getMessage() for r in seen] == ["something else RLlib says"]
    assert os.environ.get("HF_HUB_DISABLE_PROGRESS_BARS") == bars_before  # restored


def test_a_nested_block_keeps_the_outer_log(tmp_path):
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        with quiet(str(tmp_path / "run")) as outer:
            with quiet(str(tmp_path / "run" / "train" / "seed0")) as inner:
                warnings.warn("Overriding environment X already in registry.", UserWarning)
            assert inner == outer
            warnings.warn("Overriding environment Y already in registry.", UserWarning)
    lines = (tmp_path / "run" / LOG_NAME).read_text().splitlines()
    assert len(lines) == 2 and not (tmp_path / "run" / "train").exists()
