"""benchmarks/report.py: every table of the docs is rendered from its kept record, cites one,
or says it has none, and a hand edit to a rendered figure fails the check."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import report  # noqa: E402


def test_the_docs_agree_with_their_kept_records():
    proc = subprocess.run(
        [sys.executable, "benchmarks/report.py", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-1000:]
    *_, said, last = proc.stdout.strip().splitlines()
    assert said == "report: 0 problems"
    assert json.loads(last)["problems"] == 0 and json.loads(last)["pages"] > 10


def _learning_check(over=None):
    ev = {
        "success_iqm": 0.5,
        "ci95": [0.25, 0.75],
        "mean": 0.5,
        "sd": 0.1,
        "per_seed": [0.4, 0.5, 0.6],
    }
    if over:
        ev.update(over=over, runs=3 if over == "training-seeds" else 1)
    return {
        "benchmark": "learning_check",
        "task": "doorkey-8x8",
        "seeds": [0, 1, 2],
        "final": {"success": {"full": [1.0, 0.5, 0.0]}, "return_rm": {"full": [1, 1, 1]}},
        "evaluated": {"full": ev},
        "steps_to_success_0.9": {"full": [50_000, None, None]},
    }


@pytest.fixture
def docs(tmp_path):
    """A copy of the README and the docs, with one kept record and a page showing it."""
    shutil.copy(ROOT / "README.md", tmp_path)
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    (tmp_path / "docs" / "results" / "tiny.json").write_text(
        json.dumps(_learning_check("training-seeds"))
    )
    page = tmp_path / "docs" / "tiny.md"
    page.write_text("# Tiny\n\n<!-- data: docs/results/tiny.json -->\n<!-- /data -->\n")
    report.write(str(tmp_path))
    assert report.problems(str(tmp_path)) == []
    return tmp_path, page


def test_a_rendered_table_says_what_its_interval_is_over(docs):
    _, page = docs
    text = page.read_text()
    assert "| `full` | 0.50 ± 0.50 (1.00, 0.50, 0.00) |" in text
    assert "0.500 [0.250, 0.750] | 3 training seeds | 0.50 ± 0.10 | 50k, -, - |" in text
    assert "one policy: evaluation interval" in report.render_learning_check(
        _learning_check("evaluation")
    )
    old = report.render_learning_check(_learning_check())  # a record from before "over"
    assert "evaluation seeds (recorded before intervals were over training seeds)" in old


def test_a_hand_edit_to_a_rendered_figure_fails_the_check(docs):
    root, page = docs
    page.write_text(page.read_text().replace("0.500 [0.250, 0.750]", "0.600 [0.250, 0.750]"))
    (found,) = report.problems(str(root))
    assert found.startswith("docs/tiny.md: a table differs from its record")
    assert "-| `full`" in found and "+| `full`" in found  # the diff shows both lines


def test_a_table_without_its_record_is_named_and_a_marked_one_passes(docs):
    root, page = docs
    table = "\n| a | b |\n|---|---|\n| 1 | 2 |\n"
    page.write_text(page.read_text() + "\nMeasured by hand." + table)
    (found,) = report.problems(str(root))
    line = page.read_text().splitlines().index("| a | b |") + 1
    assert found.startswith(f"docs/tiny.md:{line}: a table with no kept record named beside")
    for said in (
        "From `tiny.json`.",
        "Plot `tiny.png`.",
        "No data was kept for this one.",
        "<!-- not a measurement -->",
    ):
        page.write_text("# Tiny\n\n" + said + table)
        assert report.problems(str(root)) == [], said


def test_a_record_named_by_path_must_exist_and_the_catalogue_follow_the_records(docs):
    root, page = docs
    page.write_text(page.read_text() + "\nSee `docs/results/gone.json`.\n")
    (found,) = report.problems(str(root))
    line = page.read_text().splitlines().index("See `docs/results/gone.json`.") + 1
    assert found == f"docs/tiny.md:{line}: gone.json is not in docs/results/"
    page.write_text("# Tiny\n")
    (root / "docs" / "results" / "new.json").write_text(json.dumps({"what": "a new record"}))
    (found,) = report.problems(str(root))
    assert found.startswith("docs/results.md: out of date")
    report.write(str(root))
    assert "| a new record | not recorded |" in (root / "docs" / "results.md").read_text()


def test_a_record_that_cannot_be_rendered_names_its_file(docs):
    root, page = docs
    (root / "docs" / "results" / "tiny.json").write_text("{not json")
    found = report.problems(str(root))
    assert found[0].startswith("docs/tiny.md: docs/results/tiny.json: not JSON"), found
    assert found[-1].startswith("docs/results.md: docs/results/tiny.json: not JSON"), found


def test_a_run_summary_renders_per_variant_and_per_task(docs):
    root, page = docs
    split = {
        "success": {"point": 0.5, "low": 0.4, "high": 0.6, "over": "training-seeds", "runs": 2},
        "success_mean_sd": {"mean": 0.5, "sd": 0.1, "n": 2},
        "return_env": 0.4,
        "return_rm": 0.9,
        "progress": {"T1": 0.75},
        "task_success": {"T1": [0.25, 0.75]},
    }
    summary = {
        "budget": "small",
        "variants": {"full": {"train": split, "train_seconds": 9, "train_return_rm": {}}},
    }
    (root / "docs" / "results" / "run.json").write_text(json.dumps(summary))
    page.write_text(
        "<!-- data: docs/results/run.json -->\n<!-- /data -->\n\n"
        "<!-- data: docs/results/run.json#tasks -->\n<!-- /data -->\n"
    )
    report.write(str(root))
    text = page.read_text()
    assert (
        "| full | train | 0.500 [0.400, 0.600] | 2 training seeds | 0.500 ± 0.100 (n=2) |" in text
    )
    assert "| full | train | T1 | 0.25, 0.75 | 0.50 ± 0.35 | 0.75 |" in text
    page.write_text("<!-- data: docs/results/run.json#nope -->\n<!-- /data -->\n")
    found = report.problems(str(root))
    assert found[0].startswith(
        "docs/tiny.md: docs/results/run.json: no table is rendered "
        "from this kind of record as 'nope'"
    ), found


def test_a_craftax_chain_record_renders_its_links_and_the_diamond_s_interval(docs):
    root, page = docs
    runs = [
        {"variant": v, "seed": s, "chain": {"collect_wood": w, "collect_diamond": 0.0}}
        for v, shares in (("full", (1.0, 0.5)), ("baseline", (0.25, 0.25)))
        for s, w in enumerate(shares)
    ]
    interval = {"over": "training-seeds", "runs": 2, "mean": 0.0, "sd": 0.0}
    record = {
        "what": "chain",
        "result": {
            "benchmark": "craftax_chain",
            "runs": runs,
            "success": {
                "full": {"iqm": 0.0, "ci95": [0.0, 0.1], **interval},
                "baseline": {"iqm": 0.0, "ci95": [0.0, 0.0], **interval},
            },
        },
    }
    (root / "docs" / "results" / "chain.json").write_text(json.dumps(record))
    page.write_text("<!-- data: docs/results/chain.json -->\n<!-- /data -->\n")
    report.write(str(root))
    text = page.read_text()
    assert "| link | `full` (2 seeds) | `baseline` (2 seeds) |" in text
    assert "| collect wood | 0.75 ± 0.25 | 0.25 ± 0.00 |" in text
    assert (
        "| diamond (success): IQM [95% CI] | 0.000 [0.000, 0.100] (2 training seeds) "
        "| 0.000 [0.000, 0.000] (2 training seeds) |" in text
    )
    assert report.problems(str(root)) == []
