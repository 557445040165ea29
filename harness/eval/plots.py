"""The plots people would rather look at than tables (PNG, matplotlib's Agg backend).

- :func:`learning_curves`: a metric against env steps, one line per variant (mean over seeds,
  shaded min-max when there are several), smoothed by a trailing mean;
- :func:`success_vs_tasks`: the paper's bar chart: success (IQM with its 95% interval) against
  the number of training tasks, one bar per variant;
- :func:`embedding_pca`: the state instructions' embeddings in their first two principal
  components, coloured by the state's position in its machine (start, middle, end).
"""

from __future__ import annotations

import warnings
from typing import Mapping, Sequence

import numpy as np

POSITIONS = ("start", "middle", "end")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _smooth(y: np.ndarray, k: int) -> np.ndarray:
    out = np.full_like(y, np.nan, dtype=float)
    for i in range(len(y)):
        window = y[max(0, i - k + 1):i + 1]
        window = window[~np.isnan(window)]
        out[i] = window.mean() if len(window) else np.nan
    return out


def learning_curves(curves: Mapping[str, Sequence[Sequence[dict]]], path: str,
                    metric: str = "success", title: str = "", smooth: int = 5) -> str:
    """``curves``: variant -> one curve per seed (``harness train``'s list of per-iteration
    metric dicts, each with ``env_steps``)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4))
    for variant, seeds in curves.items():
        grid = np.unique(np.concatenate([[p["env_steps"] for p in c] for c in seeds if c]
                                        or [[0.0]]))
        ys = []
        for c in seeds:
            x = np.array([p["env_steps"] for p in c], float)
            y = np.array([p.get(metric, np.nan) for p in c], float)
            y = _smooth(y, smooth)
            ok = ~np.isnan(y)
            ys.append(np.interp(grid, x[ok], y[ok], left=np.nan) if ok.any()
                      else np.full(len(grid), np.nan))
        ys = np.array(ys)
        with warnings.catch_warnings():  # steps where no seed has a value yet
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(ys, axis=0)
        ax.plot(grid, mean, label=variant)
        if len(ys) > 1:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                ax.fill_between(grid, np.nanmin(ys, axis=0), np.nanmax(ys, axis=0), alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(title or f"{metric} during training")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def success_vs_tasks(estimates: Mapping[str, Mapping[int, object]], path: str,
                     title: str = "") -> str:
    """``estimates``: variant -> {number of training tasks: Estimate}."""
    from harness.envs.product import VARIANTS

    order = {m: i for i, m in enumerate(VARIANTS)}
    estimates = dict(sorted(estimates.items(), key=lambda kv: order.get(kv[0], len(order))))
    plt = _plt()
    counts = sorted({n for per in estimates.values() for n in per})
    fig, ax = plt.subplots(figsize=(6.4, 4))
    width = 0.8 / max(1, len(estimates))
    for i, (variant, per) in enumerate(estimates.items()):
        xs = [j + i * width for j, n in enumerate(counts) if n in per]
        est = [per[n] for n in counts if n in per]
        ax.bar(xs, [e.point for e in est], width, label=variant,
               yerr=np.array([[e.point - e.low for e in est], [e.high - e.point for e in est]]),
               capsize=3)
    ax.set_xticks([j + width * (len(estimates) - 1) / 2 for j in range(len(counts))],
                  [str(n) for n in counts])
    ax.set_xlabel("training tasks")
    ax.set_ylabel("success (IQM, 95% CI)")
    ax.set_ylim(0, 1.05)
    ax.set_title(title or "success against the number of tasks")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def state_positions(larm) -> dict[str, str]:
    """start (initial), end (final) or middle, for each state of ``larm``."""
    return {u: "start" if u == larm.initial_state else
            "end" if u in larm.final_states else "middle" for u in larm.states}


def embedding_pca(larms: Sequence, embedder, path: str, title: str = "") -> str:
    """The instructions of every state of ``larms``, embedded and projected on two PCs."""
    from sklearn.decomposition import PCA

    texts, positions = [], []
    for larm in larms:
        for u, where in state_positions(larm).items():
            if u in larm.instructions:
                texts.append(larm.instructions[u])
                positions.append(where)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    if len(set(texts)) >= 2:
        xy = PCA(n_components=2, random_state=0).fit_transform(embedder.embed(texts))
        for where, colour in zip(POSITIONS, ("tab:green", "tab:blue", "tab:red")):
            idx = [i for i, p in enumerate(positions) if p == where]
            ax.scatter(xy[idx, 0], xy[idx, 1], s=18, c=colour, label=f"{where} ({len(idx)})",
                       alpha=0.75)
        ax.legend()
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.set_title(title or "state instructions (PCA of embeddings)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
