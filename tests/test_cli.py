"""`harness larm check|show` through the real console script: exit codes, JSON, no tracebacks."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import PAPER

HARNESS = [str(Path(sys.executable).parent / "harness")]


def run(*args, cwd=None):
    proc = subprocess.run(HARNESS + list(args), capture_output=True, text=True, cwd=cwd,
                          timeout=300)
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stdout + proc.stderr
    return proc


def test_check_sound_machine_exits_0():
    proc = run("larm", "check", str(PAPER / "doorkey.rm"))
    assert proc.returncode == 0 and "0 error(s)" in proc.stdout


def test_check_with_gamma_warns_of_cycles_that_pay_under_it():
    proc = run("larm", "check", str(PAPER / "doorkey.rm"), "--gamma", "0.99", "--json", "-")
    assert proc.returncode == 0  # a warning, not an error
    (found,) = [d for d in json.loads(proc.stdout)["files"][0]["diagnostics"]
                if d["code"] == "discounted-positive-cycle"]
    assert found["severity"] == "warning" and "u0 (has_key) -> u1" in found["message"]
    proc = run("larm", "check", str(PAPER / "doorkey.rm"), "--gamma", "1.5")
    assert proc.returncode == 2 and "--gamma 1.5: a discount is in (0, 1)" in proc.stderr


def test_check_paper_machines_reports_errors_as_json():
    proc = run("larm", "check", *sorted(map(str, PAPER.glob("*.rm"))), "--json", "-")
    assert proc.returncode == 1
    report = json.loads(proc.stdout)
    errors = {Path(f["path"]).stem: sorted({d["code"] for d in f["diagnostics"]
                                            if d["severity"] == "error"})
              for f in report["files"]}
    assert errors == {
        "blocked_unlock_pickup": [], "doorkey": [],
        "craftium": ["no-final-state", "reward-without-transition", "undeclared-state"],
        "key_corridor": ["terminal-dominance"], "metaworld": ["positive-reward-cycle"],
        "unlock_to_unlock": ["terminal-dominance"]}
    (cycle,) = [d for f in report["files"] for d in f["diagnostics"]
                if d["code"] == "positive-reward-cycle"]
    assert cycle["data"]["sum"] == pytest.approx(0.2) and cycle["line"]


def test_check_with_labels_and_env_probes_for_real():
    proc = run("larm", "check", str(PAPER / "key_corridor.rm"), "--labels",
               str(PAPER / "key_corridor_labels.py"), "--env", "MiniGrid-KeyCorridorS3R3-v0",
               "--json", "-")
    report = json.loads(proc.stdout)
    codes = {d["code"] for d in report["files"][0]["diagnostics"]}
    assert "labeling-function-without-event" in codes  # reached_goal
    assert proc.returncode == 1  # the machine's own terminal-dominance errors


def test_hostile_labels_are_diagnosed_not_run(tmp_path):
    labels = tmp_path / "labels.py"
    labels.write_text("import os\ndef has_key(env):\n    return os.system('touch pwned') == 0\n")
    proc = run("larm", "check", str(PAPER / "doorkey.rm"), "--labels", str(labels), "--env",
               "MiniGrid-DoorKey-5x5-v0", cwd=tmp_path)
    assert proc.returncode == 1 and "labeling-forbidden" in proc.stdout
    assert not (tmp_path / "pwned").exists()


def test_parse_errors_are_findings_with_line_and_column(tmp_path):
    bad = tmp_path / "bad.rm"
    bad.write_text("STATES: u0\nTRANSITION_FUNCTION:\n(u0, has key) -> u0\n")
    proc = run("larm", "check", str(bad))
    assert proc.returncode == 1
    assert f"{bad}:3:" in proc.stdout and "parse-error" in proc.stdout


@pytest.mark.parametrize("args, message", [
    (["larm", "check", "missing.rm"], "no such LARM file"),
    (["larm", "check", "{binary}"], "not UTF-8"),
    (["larm", "check", "{doorkey}", "--labels", "nope.py"], "no such labeling file"),
    (["larm", "check", "{doorkey}", "--env", "MiniGrid-DoorKey-5x5-v0"], "--labels"),
    (["larm", "check", "{doorkey}", "--labels", "{labels}", "--env", "CartPole-v1"],
     "MiniGrid"),
    (["larm", "check", "{doorkey}", "--labels", "{labels}", "--env", "MiniGrid-Nope-v0"],
     "MiniGrid-Nope-v0"),
    (["larm", "check", "{doorkey}", "--labels", "{labels}", "--env", "Meta-World/nope-v3"],
     "Meta-World/nope-v3"),
    (["larm", "show", "missing.rm"], "no such LARM file"),
])
def test_unusable_input_exits_2_with_a_message(args, message, tmp_path):
    binary = tmp_path / "b.rm"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    args = [a.format(binary=binary, doorkey=PAPER / "doorkey.rm",
                     labels=PAPER / "doorkey_labels.py") for a in args]
    proc = run(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr


def test_show_prints_summary_and_draws(tmp_path):
    png, dot = tmp_path / "m.png", tmp_path / "m.dot"
    proc = run("larm", "show", str(PAPER / "metaworld.rm"), "--png", str(png), "--dot", str(dot))
    assert proc.returncode == 0
    assert "not_grasp_success -> u0: -0.40" in proc.stdout and "1 error(s)" in proc.stdout
    assert png.read_bytes()[:4] == b"\x89PNG" and "digraph" in dot.read_text()


def test_help_reads_like_the_readme():
    proc = run("--help")
    assert proc.returncode == 0 and "larm" in proc.stdout


def test_check_probes_metaworld_labels():
    proc = run("larm", "check", str(PAPER / "metaworld.rm"), "--labels",
               str(PAPER / "metaworld_labels.py"), "--env", "Meta-World/pick-place-v3",
               "--samples", "4", "--json", "-")
    diags = json.loads(proc.stdout)["files"][0]["diagnostics"]
    errors = [d["code"] for d in diags if d["severity"] == "error"]
    assert errors == ["positive-reward-cycle"]  # the paper's machine; the labels are fine
    assert proc.returncode == 1


def test_the_command_line_keeps_jax_programs_on_disk(tmp_path):
    """Importing the CLI points JAX's compilation cache at the user's cache folder (before
    Ray starts, so its workers inherit it); a program compiled then lands there, and an
    exported JAX_COMPILATION_CACHE_DIR wins."""
    code = ("import harness.cli, os, jax, jax.numpy as jnp;"
            "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0);"
            "jax.jit(lambda x: x * 2 + 1)(jnp.ones(3)).block_until_ready();"
            "print(os.environ['JAX_COMPILATION_CACHE_DIR'])")
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == str(tmp_path / "cache" / "armfm-harness" / "jax")
    assert os.listdir(out)  # the compiled program
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == str(tmp_path / "mine") and os.listdir(out)


def _commands(command, path=()):
    """(path, click command) of every command under ``command``, groups included."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from _commands(sub, path + (name,))


def test_every_commands_help_renders_its_text_whole_with_h_or_help():
    """Help is Markdown (harness.cli.common.MARKUP): RST's double backticks would show, and an
    angle-bracket placeholder outside backticks is taken for an HTML tag and dropped."""
    import re

    import typer
    from typer.testing import CliRunner

    from harness.cli import app

    runner = CliRunner()
    root = typer.main.get_command(app)
    seen = 0
    for path, command in _commands(root):
        texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
        for text in texts:
            bare = re.sub(r"`[^`]*`", "", text)
            assert "``" not in text and not re.search(r"<[a-z_]+>", bare), (path, text)
        shown = runner.invoke(app, [*path, "-h"], prog_name="harness")  # 80 columns
        assert shown.exit_code == 0 and "Usage: harness" in shown.output, (path, shown.output)
        assert shown.output == runner.invoke(app, [*path, "--help"], prog_name="harness").output
        assert "…" not in shown.output, (path, shown.output)  # a word too long for its column
        flat = "".join(shown.output.replace("│", " ").split())  # wrapped lines joined
        for text in texts:
            for placeholder in re.findall(r"`[^`]*(<[a-z_]+>)[^`]*`", text):
                assert placeholder in flat, (path, placeholder)
        seen += 1
    assert seen > 20  # every group and command, not only the top


def _option_uses(root) -> dict[str, list[tuple[str, str, str]]]:
    """Every option name -> (command, type, help) for each command that takes it."""
    uses: dict[str, list[tuple[str, str, str]]] = {}
    for path, command in _commands(root):
        for p in command.params:
            if p.param_type_name != "option" or getattr(command, "commands", None):
                continue
            kind = f"{p.bare_type()}{'[]' if p.multiple else ''}"
            for name in p.opts:
                uses.setdefault(name, []).append((" ".join(path), kind, p.help or ""))
    return uses


def test_one_option_name_means_one_thing_in_every_command():
    """An option several commands take has one type and one help text
    (harness.cli.common.HELP), except the few whose meaning is their command's own
    (PER_COMMAND) and the board filters of `leaderboard chart`."""
    import typer

    from harness.cli import app
    from harness.cli.common import CHART_FILTERS, HELP, PER_COMMAND

    uses = _option_uses(typer.main.get_command(app))
    shared = {name: u for name, u in uses.items() if len({c for c, _, _ in u}) > 1}
    assert {"--tracking-uri", "--seeds", "--json", "--task", "--models"} <= set(shared)
    for name, found in shared.items():
        if name in PER_COMMAND:
            continue
        kept = [u for u in found if not (u[0] == "leaderboard chart" and name in CHART_FILTERS)]
        assert len({(kind, text) for _, kind, text in kept}) == 1, (name, kept)
        assert kept[0][2] == HELP[name], name
    # evaluation seeds and training seeds are each one comma-separated string
    assert {k for _, k, _ in uses["--seeds"]} == {"str"}
    assert {k for _, k, _ in uses["--train-seeds"]} == {"str"}


def test_json_writes_a_file_or_prints_with_a_dash(tmp_path):
    target = tmp_path / "check.json"
    proc = run("larm", "check", str(PAPER / "doorkey.rm"), "--json", str(target))
    assert proc.returncode == 0 and json.loads(target.read_text())["ok"] is True
    assert "doorkey.rm" in proc.stdout  # the report still shows when the JSON goes to a file
    printed = run("larm", "check", str(PAPER / "doorkey.rm"), "--json", "-")
    assert json.loads(printed.stdout) == json.loads(target.read_text())


def test_version_prints_the_package_version():
    from harness import __version__

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.startswith(f"armfm-harness {__version__}")


def test_fms_list_shows_every_model_path_and_url_whole_at_80_columns():
    from typer.testing import CliRunner

    from harness.cli import app
    from llm_serving.registry import load_registry

    shown = CliRunner().invoke(app, ["fms", "list"], env={"COLUMNS": "80"})
    assert shown.exit_code == 0 and "…" not in shown.output, shown.output
    flat = "".join(shown.output.split())
    for spec in load_registry([]).values():
        assert spec.name in flat and (spec.base_url or spec.model or "-") in flat, spec.name


def test_larm_check_probes_as_many_states_as_asked_and_names_what_env_takes():
    from harness import families
    from harness.envs import UnsupportedEnvError

    for n in (4, 16, 33):  # DoorKey 5x5 has a key and a door: fewer rare states than n // 4
        assert len(families.get("minigrid").env_samples("MiniGrid-DoorKey-5x5-v0", n, 0)) == n
    with pytest.raises(UnsupportedEnvError) as e:
        families.for_env_id("XLand-MiniGrid-R1-9x9")
    assert str(e.value).startswith("--env XLand-MiniGrid-R1-9x9: --env takes MiniGrid-*, ")
    assert "XLand-MiniGrid, Craftax-Classic labeling functions are probed on their task " \
           "sets' tasks" in str(e.value)
