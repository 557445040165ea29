"""The plots people would rather look at than tables (PNG, matplotlib's Agg backend).

- :func:`learning_curves`: a metric against env steps, one line per variant (mean over seeds,
  shaded min-max when there are several), smoothed by a trailing mean;
- :func:`success_vs_tasks`: the paper's bar chart: success (IQM with its 95% interval) against
  the number of training tasks, one bar per variant;
- :func:`arm_bars`: a sweep's arms side by side, success IQM with its interval per split;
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


def no_data_note(curves: Mapping[str, Sequence[Sequence[dict]]], metric: str) -> str | None:
    """What an empty plot of ``metric`` says on its axes (None when some point has a value):
    episode metrics exist only once an episode has ended."""
    points = [p for seeds in curves.values() for c in seeds for p in c]
    if any(np.isfinite(float(p.get(metric, np.nan))) for p in points):
        return None
    steps = max((int(p.get("env_steps", 0)) for p in points), default=0)
    if metric.startswith(("success", "return", "episode")):
        return f"no episode ended in {steps:,} env steps"
    return f"no {metric.replace('_', ' ')} recorded in {steps:,} env steps"


def learning_curves(curves: Mapping[str, Sequence[Sequence[dict]]], path: str,
                    metric: str = "success", title: str = "", smooth: int = 5) -> str:
    """``curves``: variant -> one curve per seed (``harness train``'s list of per-iteration
    metric dicts, each with ``env_steps``). A variant with no value draws no line; with none
    at all, the axes say why (:func:`no_data_note`)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4))
    note = no_data_note(curves, metric)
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
        if np.isnan(mean).all():
            continue
        ax.plot(grid, mean, label=variant)
        if len(ys) > 1:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                ax.fill_between(grid, np.nanmin(ys, axis=0), np.nanmax(ys, axis=0), alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(title or f"{metric} during training")
    if note:
        ax.text(0.5, 0.5, note, ha="center", va="center", transform=ax.transAxes)
    elif ax.lines:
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
    counts = sorted({n for per in estimates.values() for n in per})
    return _grouped_bars(
        path, [str(n) for n in counts],
        {variant: {str(n): (e.point, e.low, e.high) for n, e in per.items()}
         for variant, per in estimates.items()},
        title or "success against the number of tasks", xlabel="training tasks")


def arm_bars(rows: Sequence[Mapping], path: str, title: str = "") -> str:
    """``rows``: a sweep's arm rows (``arm``, ``algo``, ``split``, ``success_iqm`` with
    point, low and high); one group of bars per arm, one bar per split."""
    labels = list(dict.fromkeys(_arm_label(r) for r in rows))
    series: dict[str, dict[str, tuple]] = {}
    for r in rows:
        e = r["success_iqm"]
        series.setdefault(r["split"], {})[_arm_label(r)] = (e["point"], e["low"], e["high"])
    return _grouped_bars(path, labels, series, title or "success per arm", rotate=True)


def _grouped_bars(path: str, groups: Sequence[str],
                  series: Mapping[str, Mapping[str, tuple[float, float, float]]], title: str,
                  xlabel: str = "", rotate: bool = False) -> str:
    """One group of bars per ``groups`` entry, one bar per series (point with its
    interval's low and high as error bars), success on a 0-1 axis."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(6.4, 1.2 * len(groups) if rotate else 6.4), 4))
    width = 0.8 / max(1, len(series))
    for i, (name, per) in enumerate(series.items()):
        xs = [j + i * width for j, g in enumerate(groups) if g in per]
        est = [per[g] for g in groups if g in per]
        ax.bar(xs, [p for p, _, _ in est], width, label=name, capsize=3,
               yerr=np.array([[p - lo for p, lo, _ in est], [hi - p for p, _, hi in est]]))
    ax.set_xticks([j + width * (len(series) - 1) / 2 for j in range(len(groups))], groups,
                  **({"rotation": 20, "ha": "right"} if rotate else {}))
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel("success (IQM, 95% CI)")
    ax.set_ylim(0, 1.05)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _arm_label(row: Mapping) -> str:
    setting = ",".join(f"{k}={v}" for k, v in sorted((row.get("hp") or {}).items()))
    return f"{row['algo']}/{row['arm']}" + (f" {setting}" if setting else "")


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
