"""The learning-curve plot on real matplotlib: an empty plot says why on its axes, and a
variant with no value draws no line."""

import math

import matplotlib.figure
import pytest

from harness.eval.plots import learning_curves, no_data_note

NAN = math.nan
NO_EPISODE = [{"env_steps": 2048, "success": NAN}, {"env_steps": 4096}]  # a smoke run's curve
LEARNING = [{"env_steps": 2048, "success": 0.25}, {"env_steps": 4096, "success": 0.5}]


@pytest.fixture
def drawn(monkeypatch):
    """The figures learning_curves saves (their axes), as well as the files."""
    figures = []
    save = matplotlib.figure.Figure.savefig

    def keep(self, *args, **kwargs):
        figures.append(self)
        return save(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return figures


def test_an_empty_plot_says_that_no_episode_ended_and_in_how_many_steps(tmp_path, drawn):
    path = learning_curves({"full": [NO_EPISODE]}, str(tmp_path / "s.png"))
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG" and path.endswith("s.png")
    ax = drawn[0].axes[0]
    assert [t.get_text() for t in ax.texts] == ["no episode ended in 4,096 env steps"]
    assert not ax.lines and ax.get_legend() is None
    assert no_data_note({"full": [NO_EPISODE]}, "learner_loss") == \
        "no learner loss recorded in 4,096 env steps"


def test_a_variant_without_values_draws_no_line_beside_one_with_them(tmp_path, drawn):
    learning_curves({"full": [LEARNING], "baseline": [NO_EPISODE]}, str(tmp_path / "s.png"))
    ax = drawn[0].axes[0]
    assert not ax.texts and len(ax.lines) == 1
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["full"]
    assert no_data_note({"full": [LEARNING]}, "success") is None
