"""The figure style every notebook shares, and the chapter figures built on it.

Every figure has a title, axis labels with units, and is saved as PDF (print) and PNG (site) in ``figures/``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

STYLE = {
    "figure.dpi": 110, "savefig.dpi": 150, "font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10,
    "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.3,
    "legend.frameon": False,
}
INJECTION_STYLE = {"color": "black", "linestyle": ":", "linewidth": 1.2}
PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000"]


def style():
    """Apply the shared style (idempotent)."""
    plt.rcParams.update(STYLE)
    plt.rcParams["axes.prop_cycle"] = matplotlib.cycler(color=PALETTE)


def save(fig, name: str, figures_dir="figures") -> list[Path]:
    """Write ``name``.pdf and ``name``.png into ``figures_dir``; returns the paths."""
    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    paths = [figures_dir / f"{name}.{ext}" for ext in ("pdf", "png")]
    # No creation dates or version stamps: a regenerated figure is byte-identical when nothing changed.
    fig.savefig(paths[0], bbox_inches="tight", metadata={"CreationDate": None, "Producer": None, "Creator": None})
    fig.savefig(paths[1], bbox_inches="tight", metadata={"Software": None})
    return paths


def learning_curves(curves: dict, title: str, ylabel: str = "episode return", xlabel: str = "env steps since injection",
                    ax=None):
    """Curves aligned at the injection (x = 0, dotted line).

    ``curves`` maps a label to ``(x, estimate, low, high)`` arrays (e.g. an IQM curve with its 95% CI); ``low`` and
    ``high`` may be ``None`` for a single run.
    """
    style()
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(6.4, 3.6))
    for label, (x, estimate, low, high) in curves.items():
        line, = ax.plot(x, estimate, label=label)
        if low is not None and high is not None:
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.axvline(0, **INJECTION_STYLE, label="novelty injected")
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def interval_plot(table, title: str, xlabel: str, ax=None):
    """Point estimates with their CIs, one row per (algorithm, metric): the rliable-style interval plot.

    ``table`` has columns ``algorithm, metric, estimate, ci_low, ci_high`` (as :func:`otta_lib.stats.aggregate`
    returns).
    """
    style()
    metrics = list(dict.fromkeys(table["metric"]))
    if ax is None:
        fig, axes = plt.subplots(1, len(metrics), figsize=(2.2 + 3.0 * len(metrics),
                                                            1.2 + 0.45 * table["algorithm"].nunique()),
                                 squeeze=False, sharey=True)
        axes = axes[0]
    else:
        fig, axes = ax.figure, [ax]
    for ax, metric in zip(axes, metrics):
        rows = table[table["metric"] == metric].reset_index(drop=True)
        y = np.arange(len(rows))
        ax.errorbar(rows["estimate"], y, xerr=[rows["estimate"] - rows["ci_low"], rows["ci_high"] - rows["estimate"]],
                    fmt="o", capsize=3)
        ax.set_yticks(y, rows["algorithm"])
        ax.set(title=f"{metric}", xlabel=xlabel)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def metric_illustration(x, y, injection: float, *, pre_max: float, post_no_adapt: float, one_shot: float,
                        asymptote: float, adapted_at: float | None, title: str, xlabel: str = "env steps",
                        ylabel: str = "episode return (smoothed)"):
    """Fig. 3.2 on a real curve: resilience, one-shot performance, adaptive efficiency, asymptotic performance.

    ``x, y`` is the run's smoothed training curve; the other values are the run's metrics (``adapted_at``: the
    env step where the curve first reached 95% of the asymptote, ``None`` if it never did).
    """
    style()
    fig, ax = plt.subplots(figsize=(7.2, 4.0))
    ax.plot(x, y, color=PALETTE[0], label="performance")
    ax.axvline(injection, **INJECTION_STYLE, label="novelty injected")
    ax.axhline(pre_max, color=PALETTE[2], linestyle="--", linewidth=1, label="max pre-novelty performance")
    ax.axhline(asymptote, color=PALETTE[1], linestyle="--", linewidth=1, label="asymptotic adaptive performance")
    ax.annotate("", xy=(injection, post_no_adapt), xytext=(injection, pre_max),
                arrowprops={"arrowstyle": "<->", "color": PALETTE[3]})
    ax.text(injection, (pre_max + post_no_adapt) / 2, "  resilience", color=PALETTE[3], va="center")
    ax.plot([injection], [one_shot], "o", color=PALETTE[4], label="one-shot adaptive performance")
    if adapted_at is not None:
        level = min(y) - 0.05 * (max(y) - min(y) + 1e-9)
        ax.annotate("", xy=(adapted_at, level), xytext=(injection, level),
                    arrowprops={"arrowstyle": "<->", "color": PALETTE[5]})
        ax.text((injection + adapted_at) / 2, level, "adaptive efficiency", color=PALETTE[5], ha="center",
                va="bottom")
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig
