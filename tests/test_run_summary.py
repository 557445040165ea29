"""``harness run``'s summary at a narrow terminal: what it shows for one training seed and for
several, and that nothing is cut."""

import io

import pytest
from rich.console import Console

from harness.cli import run as run_cli
from harness.pipeline import RunResult
from harness.stages import SplitResult, VariantResult


def _result(n: int) -> RunResult:
    over = {"over": "training-seeds", "runs": n} if n > 1 else {"over": "evaluation", "runs": 5}

    def variant(point: float, lived):
        split = SplitResult({"point": point, "low": max(0.0, point - 0.05),
                             "high": point + 0.05, **over},
                            0.3, 0.7, {"a": 0.6, "b": 0.7},
                            success_mean_sd={"mean": point, "sd": 0.02 * (n > 1), "n": n})
        return VariantResult("e", "r", 1.0, {"train": split, "held-out": split},
                             (None, None) if lived is None else (0.082, 1.069), (None, lived))

    comparisons = {"full > baseline": {"train": {"point": 0.9, "low": 0.6, "high": 1.0}}} \
        if n > 1 else {}
    return RunResult("xland-10", "reference", "small", "ppo", "/runs/x", "sqlite:///m.db",
                     "10/10", {"fully_correct": 1.0, "structure": 1.0, "labeling": 1.0},
                     ["policy/xland-10"], {"full": variant(0.422, 0.45),
                                           "baseline": variant(0.0, None)},
                     comparisons=comparisons, seconds={"total": 732.0})


@pytest.mark.parametrize("seeds", [1, 3])
def test_the_summary_fits_80_columns_and_says_what_its_intervals_are_over(seeds, monkeypatch):
    text = io.StringIO()
    monkeypatch.setattr(run_cli, "out", Console(file=text, width=80, soft_wrap=True,
                                                emoji=False))
    run_cli.print_summary(_result(seeds))
    shown = text.getvalue()
    table = [line for line in shown.splitlines() if "  " in line.strip()]  # the tables
    assert "…" not in shown and max(len(line.rstrip()) for line in table) <= 80, shown
    table = "\n".join(table)
    assert "0.422 [0.372, 0.472]" in shown  # the interval whole, on one line
    assert "no episode ended" in shown  # the baseline's training columns say why they are empty
    if seeds == 1:
        assert "intervals over: 1 policy, 5 eval seeds" in shown and "±" not in table
        assert "P(full > baseline)" not in shown
    else:
        assert "intervals over: 3 train seeds" in shown
        assert "0.422 ± 0.020" in shown and "P(full > baseline) on train: 0.90" in shown


@pytest.mark.parametrize("seeds", [1, 3])
def test_results_md_is_a_paste_ready_table_of_the_summary(seeds):
    """results.md: one markdown row per variant and split, every column filled, with what
    produced it (steps, seeds, git); P(X > Y) only where there are several seeds."""
    result = _result(seeds)
    result.steps, result.train_seeds = 4096, list(range(seeds))
    result.provenance = {"harness_version": "0.1", "harness_git_sha": "abc123"}
    text = result.to_markdown()
    rows = [line for line in text.splitlines() if line.startswith(("| full |", "| baseline |"))]
    assert len(rows) == 2 * 2 + 2  # variant x split, then the training-episodes table
    header = next(line for line in text.splitlines() if line.startswith("| variant | split"))
    assert all(row.count("|") == header.count("|") for row in rows[:4])
    assert "| full | train | 0.422 [0.372, 0.472] |" in text
    assert "4,096 env steps per run" in text and "git abc123" in text
    assert ("P(X > Y)" in text) == (seeds > 1)
    assert "nan" not in text and "| baseline | no episode ended | no episode ended |" in text
