"""The figure style every notebook shares, and the chapter figures built on it.

Every figure has a title, axis labels with units, and is saved as PDF (print) and PNG (site) in ``figures/`` by
:func:`save`, which writes the title into the files' metadata (the site's caption and alt text).

The style, in one place:

* one colour and marker per agent on every chapter's figures (:data:`AGENT_STYLES`, :func:`agent_style`);
* panels in a grid of at most :data:`MAX_COLUMNS` columns, sized to stay legible on a 1280 px page
  (:func:`panel_grid`), with one legend outside the data (:func:`legend_outside`);
* engineering tick labels on step axes: 100k, 1.5M (:func:`engineering_ticks`);
* a 95% CI band or bar wherever an IQM is drawn.
"""

from __future__ import annotations

import json

import re
import textwrap
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.ticker import EngFormatter, MaxNLocator

STYLE = {
    "figure.dpi": 110, "savefig.dpi": 150, "font.size": 10, "axes.titlesize": 10.5, "axes.labelsize": 10,
    "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.3,
    "legend.frameon": False, "legend.fontsize": 9,
}
INJECTION_STYLE = {"color": "black", "linestyle": ":", "linewidth": 1.2}
# Okabe-Ito's colour-blind-safe eight, then Paul Tol's muted set for the rest; used for what is not an agent.
PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255", "#000000"]
# Every agent of the thesis keeps its colour and marker on every figure. The baseline is black; an agent under
# evaluation by a report card (not one of the thesis's) is red, so it stands out beside them.
AGENT_STYLES: dict[str, tuple[str, str]] = {
    "ppo": ("#000000", "o"),
    "noisynets": ("#E69F00", "s"),
    "icm": ("#56B4E9", "^"),
    "diayn": ("#009E73", "D"),
    "rnd": ("#0072B2", "v"),
    "ngu": ("#D55E00", "P"),
    "ride": ("#CC79A7", "X"),
    "girl": ("#999933", "<"),
    "re3": ("#882255", ">"),
    "rise": ("#44AA99", "h"),
    "revd": ("#7F7F7F", "p"),
    "worldcloner": ("#332288", "*"),
    "worldcloner-real": ("#88CCEE", "x"),   # chapter 6's imagination ablation
    "dreamerv2": ("#AA4499", "d"),
    "dreamerv3": ("#B8860B", "H"),
}
OUTSIDE_AGENT = ("#E41A1C", "8")
# Labels that name an agent in other words ("None (PPO)" is chapter 4's label for plain PPO).
_ALIASES = {"none": "ppo"}
MAX_COLUMNS = 3
PANEL_SIZE = (4.0, 3.0)  # inches per panel: three panels at 150 dpi are 1800 px, read at 1280 px without squinting
MARKERS_PER_CURVE = 8


def style():
    """Apply the shared style (idempotent)."""
    plt.rcParams.update(STYLE)
    plt.rcParams["axes.prop_cycle"] = matplotlib.cycler(color=PALETTE)


def agent_key(label: str) -> str | None:
    """The agent a label names (its first word, case and punctuation aside: ``"PPO (5 runs)"`` → ``"ppo"``),
    or ``None`` when it names none of :data:`AGENT_STYLES`."""
    words = re.split(r"[\s,(]+", str(label).strip().lower(), maxsplit=1)
    key = _ALIASES.get(words[0], words[0]) if words and words[0] else None
    return key if key in AGENT_STYLES else None


def agent_style(label: str, *, outside: bool = True) -> tuple[str, str] | None:
    """``(colour, marker)`` of the agent ``label`` names (:func:`agent_key`); for any other label the
    report-card agent's :data:`OUTSIDE_AGENT` style, or ``None`` with ``outside=False``."""
    key = agent_key(label)
    if key is not None:
        return AGENT_STYLES[key]
    return OUTSIDE_AGENT if outside else None


def engineering_ticks(ax, axis: str = "x", nbins: int = 5):
    """Engineering tick labels on ``ax``'s ``axis`` (``"x"``, ``"y"`` or ``"both"``), at most ``nbins`` ticks so
    that labels never run together."""
    for name in ("x", "y") if axis == "both" else (axis,):
        target = ax.xaxis if name == "x" else ax.yaxis
        target.set_major_locator(MaxNLocator(nbins, steps=[1, 2, 2.5, 5, 10]))
        # matplotlib's EngFormatter is a ScalarFormatter: ax.ticklabel_format still works on the axis
        target.set_major_formatter(EngFormatter(sep=""))


def panel_grid(n: int, *, ncols: int = MAX_COLUMNS, panel_size=PANEL_SIZE, spare: bool = False, **kwargs):
    """A figure with ``n`` panels in rows of at most ``ncols``; returns ``(fig, axes, spare_ax)``.

    ``axes`` is the flat list of the ``n`` panels; the grid's unused cells are hidden, and with ``spare`` the
    first unused one (``spare_ax``, else ``None``; a new row if none is free) is kept, blank, for the legend.
    ``kwargs`` go to ``plt.subplots`` (``sharey=True`` ...).
    """
    style()
    cells = n + (1 if spare else 0)
    ncols = max(1, min(ncols, cells))
    nrows = -(-cells // ncols)
    fig, grid = plt.subplots(nrows, ncols, figsize=(panel_size[0] * ncols, panel_size[1] * nrows), squeeze=False,
                             **kwargs)
    flat = list(grid.flat)
    for ax in flat[n:]:
        ax.axis("off")
    return fig, flat[:n], (flat[n] if spare else None)


def legend_outside(fig, axes, *, spare_ax=None, ncol: int | None = None):
    """One legend for all ``axes`` (their labelled artists, each label once), outside the data: in ``spare_ax``
    when given, else under the panels. Any legend the panels had is removed."""
    handles, labels = {}, []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in handles and not lab.startswith("_"):
                handles[lab] = h
                labels.append(lab)
        if ax.get_legend() is not None:
            ax.get_legend().remove()
    if not labels:
        return None
    if spare_ax is not None:
        return spare_ax.legend([handles[lab] for lab in labels], labels, loc="center left", frameon=False)
    ncol = ncol or min(len(labels), 4)
    return fig.legend([handles[lab] for lab in labels], labels, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                      ncol=ncol, frameon=False)


def figure_title(fig) -> str:
    """The figure's title, on one line: its suptitle, else its axes' titles joined by ``"; "``."""
    title = fig._suptitle.get_text() if fig._suptitle is not None else ""
    if not title.strip():
        title = "; ".join(t for t in (ax.get_title() for ax in fig.axes) if t.strip())
    return " ".join(title.split())


def save(fig, name: str, figures_dir="figures", *, title: str | None = None) -> list[Path]:
    """Write ``name``.pdf and ``name``.png into ``figures_dir``; returns the paths.

    Both files carry ``title`` (default: :func:`figure_title`) as their ``Title`` metadata, which the site reads
    for the figure's caption and alt text. No creation dates or version stamps: a regenerated figure is
    byte-identical when nothing changed.
    """
    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    paths = [figures_dir / f"{name}.{ext}" for ext in ("pdf", "png")]
    title = figure_title(fig) if title is None else " ".join(title.split())
    fig.savefig(paths[0], bbox_inches="tight",
                metadata={"Title": title, "CreationDate": None, "Producer": None, "Creator": None})
    # after a draw, so that tick labels exist for axis_labels to read
    fig.savefig(paths[1], bbox_inches="tight",
                metadata={"Title": title, "Software": None, "Axes": json.dumps(axis_labels(fig))})
    return paths


def _categorical(axis) -> bool:
    """Whether an axis's tick labels are words (a categorical axis, named by its ticks) rather than numbers."""
    texts = [t.get_text().replace("\u2212", "-") for t in axis.get_ticklabels() if t.get_text().strip()]
    return bool(texts) and not any(re.fullmatch(r"[-+]?[\d.,]+(e[-+]?\d+)?[kMGµmnp%]?", t) for t in texts)


def axis_labels(fig) -> list[dict]:
    """``{"x": label, "y": label}`` of every panel that shows axes with data (renders, legend cells and hidden
    panels excluded). A categorical axis is named by its tick labels: ``"(categories)"`` unless it has a label.
    :func:`save` writes this list into the PNG's ``Axes`` text, where a test checks that no label is missing."""
    out = []
    for ax in fig.axes:
        if not ax.axison or not ax.has_data() or not ax.get_visible():
            continue
        labels = {}
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            # a shared axis is labelled (or named by its category ticks) once, on one of its panels
            shared = (ax.get_shared_x_axes() if name == "x" else ax.get_shared_y_axes()).get_siblings(ax)
            panels = [ax] + [a for a in shared if a is not ax]
            text = next((t for t in (getattr(a, f"{name}axis").get_label().get_text().strip() for a in panels)
                         if t), "")
            if not text and (not axis.get_visible() or any(_categorical(getattr(a, f"{name}axis"))
                                                           for a in panels)):
                text = "(categories)"
            labels[name] = text
        out.append(labels)
    return out


def _line_style(label: str, ax) -> dict:
    """Colour and marker of a curve: its agent's; a report card's agent ("name (n runs)") the outside agent's;
    anything else the axes' next colour and no marker."""
    found = agent_style(label, outside=False)
    if found is None and re.search(r"\(\d+ runs?\)", str(label)):
        found = OUTSIDE_AGENT
    if found is None:
        return {"color": ax._get_lines.get_next_color()}
    # a few markers per curve, each agent's at its own offset so that they do not stack
    rank = list(AGENT_STYLES).index(agent_key(label)) if agent_key(label) else len(AGENT_STYLES)
    return {"color": found[0], "marker": found[1], "markersize": 5, "rank": rank}


def learning_curves(curves: dict, title: str, ylabel: str = "episode return", xlabel: str = "env steps since injection",
                    ax=None, *, legend: bool = True):
    """Curves aligned at the injection (x = 0, dotted line), each agent in its own colour and marker.

    ``curves`` maps a label to ``(x, estimate, low, high)`` arrays (e.g. an IQM curve with its 95% CI, drawn as a
    band); ``low`` and ``high`` may be ``None`` for a single run. A label naming an agent (:func:`agent_key`)
    takes its :data:`AGENT_STYLES`; others take the axes' colour cycle. The x axis has engineering tick labels.
    With ``legend``, the legend sits outside the axes on the right; a multi-panel figure passes
    ``legend=False`` and calls :func:`legend_outside` once.
    """
    style()
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(6.4, 3.6))
    for label, (x, estimate, low, high) in curves.items():
        x = np.asarray(x)
        kw = _line_style(label, ax)
        if "marker" in kw:
            every = max(1, len(x) // MARKERS_PER_CURVE)
            kw["markevery"] = (kw.pop("rank") * 3 % every, every)
        line, = ax.plot(x, estimate, label=label, linewidth=1.4, **kw)
        if low is not None and high is not None:
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15, linewidth=0)
    ax.axvline(0, **INJECTION_STYLE, label="novelty injected")
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    engineering_ticks(ax, "x")
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def interval_plot(table, title: str, xlabel: str, ax=None, *, panel: str = "metric", ncols: int = MAX_COLUMNS,
                  order=None, reference: float | None = None, engineering: bool = False):
    """Point estimates with their 95% CIs, one row per algorithm, one panel per value of ``panel``: the
    rliable-style interval plot.

    ``table`` has columns ``algorithm, estimate, ci_low, ci_high`` and ``panel`` (as :func:`otta_lib.stats.aggregate`
    returns, with ``metric``); ``order`` fixes the rows' order top to bottom (default: first appearance). A row
    whose estimate is NaN is left blank; one without bounds is drawn as a hollow point. An algorithm naming an
    agent takes its colour and marker. ``reference`` draws a grey dotted line (e.g. 0.5 for a probability of
    improvement); ``engineering`` puts engineering tick labels on the x axis (step counts).
    """
    style()
    panels = list(dict.fromkeys(table[panel]))
    order = list(order) if order is not None else list(dict.fromkeys(table["algorithm"]))
    if ax is None:
        height = 0.9 + 0.28 * len(order)
        fig, axes, _ = panel_grid(len(panels), ncols=ncols, panel_size=(3.8, height), sharey=True)
    else:
        fig, axes = ax.figure, [ax]
    y = np.arange(len(order))[::-1]
    for ax, value in zip(axes, panels):
        rows = table[table[panel] == value].drop_duplicates("algorithm").set_index("algorithm").reindex(order)
        for yi, (algorithm, r) in zip(y, rows.iterrows()):
            if not np.isfinite(r["estimate"]):
                continue
            color, marker = agent_style(algorithm, outside=False) or (PALETTE[0], "o")
            has_ci = np.isfinite(r["ci_low"]) and np.isfinite(r["ci_high"])
            if has_ci:
                ax.plot([r["ci_low"], r["ci_high"]], [yi, yi], color=color, linewidth=4, alpha=0.45,
                        solid_capstyle="butt")
            ax.plot([r["estimate"]], [yi], marker=marker, color=color, markersize=6,
                    markerfacecolor=color if has_ci else "white", linestyle="none")
        if not np.isfinite(rows["estimate"].to_numpy(dtype=float)).any():  # say so rather than draw empty axes
            ax.text(0.5, 0.5, "no estimate\n(no kept run, or undefined\non every kept run)", ha="center",
                    va="center", transform=ax.transAxes, fontsize=8, color="0.4")
            ax.set_xticks([])
        elif engineering:
            engineering_ticks(ax, "x", nbins=4)
        if reference is not None:
            ax.axvline(reference, color="grey", linestyle=":", linewidth=1)
        ax.set_yticks(y, order)
        ax.set_ylim(-0.7, len(order) - 0.3)
        ax.set(title=str(value), xlabel=xlabel)
    fig.suptitle(title)
    fig.tight_layout(w_pad=1.5)
    return fig


def before_after(pairs, title: str, *, pairs_per_row: int = 2, image_size: float = 2.0, wrap: int = 46):
    """Renders of environments before and after their novelty, with what changed written under each pair.

    ``pairs`` is a list of ``(name, before_rgb, after_rgb, caption)``; the two images are titled "before" and
    "after", and ``name: caption`` (wrapped at ``wrap`` characters) is set under the pair. Returns the figure.
    """
    style()
    n = len(pairs)
    rows = -(-n // pairs_per_row)
    texts = [textwrap.fill(f"{name}: {caption}", wrap) for name, _, _, caption in pairs]
    text_height = 0.2 + 0.15 * max((t.count("\n") + 1 for t in texts), default=1)
    row_height = image_size + 0.25 + text_height
    height = row_height * rows + 0.4
    fig = plt.figure(figsize=(2 * image_size * pairs_per_row + 0.3 * (pairs_per_row - 1), height))
    outer = fig.add_gridspec(rows, pairs_per_row, wspace=0.12, hspace=0.05, top=1 - 0.4 / height, bottom=0.0,
                             left=0.0, right=1.0)
    for i, ((_, before, after, _), text) in enumerate(zip(pairs, texts)):
        inner = outer[i // pairs_per_row, i % pairs_per_row].subgridspec(
            2, 2, height_ratios=(image_size + 0.25, text_height), wspace=0.04, hspace=0.0)
        for j, (image, phase) in enumerate(((before, "before"), (after, "after"))):
            ax = fig.add_subplot(inner[0, j])
            ax.imshow(image)
            ax.set_axis_off()
            ax.set_title(phase, fontsize=8)
        text_ax = fig.add_subplot(inner[1, :])
        text_ax.set_axis_off()
        text_ax.text(0.5, 1.0, text, ha="center", va="top", fontsize=8, transform=text_ax.transAxes)
    fig.suptitle(title, y=1.0, va="top")
    return fig


def metric_illustration(x, y, injection: float, *, pre_max: float, post_no_adapt: float, one_shot: float,
                        asymptote: float, adapted_at: float | None, title: str, xlabel: str = "env steps",
                        ylabel: str = "episode return (smoothed)", pre_label: str = "max pre-novelty performance"):
    """Fig. 3.2 on a real curve: resilience, one-shot performance, adaptive efficiency, asymptotic performance.

    ``x, y`` is the run's smoothed training curve; the other values are the run's metrics (``adapted_at``: the
    env step where the curve first reached 95% of the asymptote, ``None`` if it never did). The quantities are
    named in the legend (outside the axes), never written over the curve; adaptive efficiency is drawn below
    the data.
    """
    style()
    fig, ax = plt.subplots(figsize=(7.2, 4.0))
    ax.plot(x, y, color=AGENT_STYLES["ppo"][0], linewidth=0.8, label="performance")
    ax.axvline(injection, **INJECTION_STYLE, label="novelty injected")
    ax.axhline(pre_max, color=PALETTE[2], linestyle="--", linewidth=1, label=pre_label)
    ax.axhline(asymptote, color=PALETTE[1], linestyle="--", linewidth=1, label="asymptotic adaptive performance")
    arrow = {"arrowstyle": "<->", "linewidth": 1.6, "shrinkA": 0, "shrinkB": 0}
    # the resilience arrow sits just left of the injection line, where the curve is at its plateau
    offset = 0.012 * (max(x) - min(x))
    ax.annotate("", xy=(injection - offset, post_no_adapt), xytext=(injection - offset, pre_max),
                arrowprops={**arrow, "color": PALETTE[3]})
    handles = [Line2D([], [], color=PALETTE[3], linewidth=1.6, label="resilience (drop at the injection, ↕)")]
    ax.plot([injection], [one_shot], "o", color=PALETTE[4], markersize=7, zorder=5,
            label="one-shot adaptive performance")
    span = max(y) - min(y) + 1e-9
    if adapted_at is not None:
        level = min(y) - 0.08 * span
        ax.annotate("", xy=(adapted_at, level), xytext=(injection, level), arrowprops={**arrow, "color": PALETTE[5]})
        handles.append(Line2D([], [], color=PALETTE[5], linewidth=1.6,
                              label="adaptive efficiency (injection → 95% of the asymptote, ↔)"))
        ax.set_ylim(min(y) - 0.14 * span, None)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    engineering_ticks(ax, "x")
    h, _ = ax.get_legend_handles_labels()
    ax.legend(handles=h + handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig
