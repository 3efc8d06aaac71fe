"""The figure style every notebook shares, and the chapter figures built on it.

Every figure has a title, axis labels with units, and is saved as PDF (print) and PNG (site) in ``figures/`` by
:func:`save`, which writes the title into the files' metadata (the site's caption and alt text).

The style, in one place:

* one colour and marker per agent on every chapter's figures (:data:`AGENT_STYLES`, :func:`agent_style`), any two
  colours far apart (CIE76 ΔE >= 35 between every pair; a test holds them to 20);
* sized for the book's 772 px column: at most :data:`COLUMN_INCHES` wide at 192 dpi (2x), so no PNG is wider than
  :data:`MAX_PNG_WIDTH` px and no text smaller than :data:`MIN_FONT_PT` pt as the book shows it; titles wider than
  their panels are wrapped by :func:`save`;
* panels in a grid of at most :data:`MAX_COLUMNS` columns (:func:`panel_grid`), with one legend outside the data
  (:func:`legend_outside`);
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
    "figure.dpi": 110, "savefig.dpi": 192, "font.size": 10, "axes.titlesize": 10.5, "axes.labelsize": 10,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "figure.titlesize": 11,
    "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.3,
    "legend.frameon": False, "legend.fontsize": 9,
}
# The book's text column is 772 CSS px wide. A figure at most COLUMN_INCHES wide, saved at 192 dpi (2x a CSS
# inch of 96 px), is at most MAX_PNG_WIDTH px: sharp on a 2x screen and shown at no less than its own size, so
# that its text is no smaller than the point sizes it was drawn with (MIN_FONT_PT and up).
COLUMN_PX = 772
COLUMN_INCHES = COLUMN_PX / 96
MAX_PNG_WIDTH = 2 * COLUMN_PX
MIN_FONT_PT = 9
INJECTION_STYLE = {"color": "black", "linestyle": ":", "linewidth": 1.2}
# Okabe-Ito's colour-blind-safe eight, then Paul Tol's muted set for the rest; used for what is not an agent.
PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255", "#000000"]
# Every agent of the thesis keeps its colour and marker on every figure. The baseline is black; an agent under
# evaluation by a report card (not one of the thesis's) is red, so it stands out beside them.
AGENT_STYLES: dict[str, tuple[str, str]] = {
    # chosen together so that any two of them (and OUTSIDE_AGENT) are at least 35 apart in CIE76 ΔE (a test
    # requires 20): chapter 4's eleven agents share a figure, and so do chapter 6's and a report card's
    "ppo": ("#000000", "o"),
    "noisynets": ("#F38400", "s"),
    "icm": ("#1E90FF", "^"),
    "diayn": ("#228833", "D"),
    "rnd": ("#FF1493", "v"),
    "ngu": ("#800000", "P"),
    "ride": ("#33BBEE", "X"),
    "girl": ("#8DB600", "<"),
    "re3": ("#882255", ">"),
    "rise": ("#604E97", "h"),
    "revd": ("#848482", "p"),
    "worldcloner": ("#000080", "*"),
    "worldcloner-real": ("#009988", "x"),   # chapter 6's imagination ablation
    "dreamerv2": ("#F99379", "d"),
    "dreamerv3": ("#654522", "H"),
    "dreamerv3-cr": ("#FF00FF", "+"),      # chapter 5: DreamerV3 with Curious Replay
    "dops": ("#0000FF", "1"),              # chapter 5: Dual Objective Priority Sampling
    "bwm": ("#C2B280", "2"),               # chapter 7: the bottleneck, neither loss
    "bwm-o": ("#E68FAC", "3"),             # chapter 7: the bottleneck with the orthogonality loss
    "cbwm": ("#9932CC", "4"),              # chapter 7: Concept Bottleneck World Model (both losses)
}
OUTSIDE_AGENT = ("#E41A1C", "8")
# Labels that name an agent in other words ("None (PPO)" is chapter 4's label for plain PPO).
_ALIASES = {"none": "ppo"}
MAX_COLUMNS = 2
PANEL_SIZE = (3.9, 2.8)  # inches per panel: two panels and their labels fit the column (COLUMN_INCHES)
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


def fit_title(fig, width: float | None = None) -> None:
    """Wrap the figure's suptitle onto as many lines as it takes to be no wider than ``width`` inches (default:
    the figure's own width), so that a long title never widens the saved figure beyond its panels."""
    title = fig._suptitle
    if title is None or not title.get_text().strip():
        return
    renderer = fig.canvas.get_renderer()
    limit = (width or fig.get_size_inches()[0]) * fig.dpi * 0.98
    text = " ".join(title.get_text().split())
    chars = len(text)
    while chars > 20 and title.get_window_extent(renderer).width > limit:
        chars = int(chars * 0.9)
        title.set_text(textwrap.fill(text, chars))
    # a title that now runs into the panels (their titles included) moves up above them: the saved figure's
    # tight box grows to hold it
    fig.canvas.draw()
    tops = [ax.get_tightbbox(renderer).y1 for ax in fig.axes if ax.get_visible() and ax.has_data()]
    pad = 4 * fig.dpi / 72
    if tops and title.get_window_extent(renderer).y0 < max(tops) + pad:
        title.set_y((max(tops) + pad) / fig.bbox.height)
        title.set_va("bottom")


def fit_panel_titles(fig) -> None:
    """Set a panel title wider than its panel in a smaller size, down to :data:`MIN_FONT_PT`, so that it does not
    run into its neighbour's."""
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        if not ax.get_visible() or not ax.get_title().strip():
            continue
        width = ax.get_window_extent(renderer).width * 1.08
        extent = ax.title.get_window_extent(renderer).width
        if extent > width:
            ax.title.set_fontsize(max(MIN_FONT_PT, ax.title.get_fontsize() * width / extent))
            extent = ax.title.get_window_extent(renderer).width
        if extent > width:  # still too wide at the smallest size: onto more lines
            lines = ax.get_title().split("\n")
            chars = max(10, int(max(map(len, lines)) * width / extent * 0.95))
            ax.title.set_text("\n".join(textwrap.fill(line, chars) for line in lines))


def min_font_size(fig) -> float:
    """The smallest point size of any visible text the figure draws: titles, axis labels, tick labels, legends
    and notes (tick labels of hidden axes aside)."""
    fig.canvas.draw()
    texts = list(fig.texts) + ([fig._suptitle] if fig._suptitle is not None else [])
    for legend in fig.legends:
        texts += legend.get_texts()
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        texts += [ax.title, ax._left_title, ax._right_title, *ax.texts]
        if ax.get_legend() is not None:
            texts += ax.get_legend().get_texts()
        if ax.axison:
            for axis in (ax.xaxis, ax.yaxis):
                if axis.get_visible():
                    texts += [axis.label, *axis.get_ticklabels()]
    sizes = [t.get_fontsize() for t in texts if t.get_visible() and t.get_text().strip()]
    return float(min(sizes)) if sizes else float(plt.rcParams["font.size"])


def save(fig, name: str, figures_dir="figures", *, title: str | None = None) -> list[Path]:
    """Write ``name``.pdf and ``name``.png into ``figures_dir``; returns the paths.

    Both files carry ``title`` (default: :func:`figure_title`) as their ``Title`` metadata, which the site reads
    for the figure's alt text. The suptitle is wrapped to the figure's width first (:func:`fit_title`). The PNG
    also carries its panels' axis labels (``Axes``) and its smallest font size in points (``MinFontPt``), which
    a test holds to :data:`MIN_FONT_PT` at the size the book shows it. No creation dates or version stamps: a
    regenerated figure is byte-identical when nothing changed.
    """
    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    paths = [figures_dir / f"{name}.{ext}" for ext in ("pdf", "png")]
    title = figure_title(fig) if title is None else " ".join(title.split())
    fit_panel_titles(fig)
    fit_title(fig)
    fig.savefig(paths[0], bbox_inches="tight",
                metadata={"Title": title, "CreationDate": None, "Producer": None, "Creator": None})
    # after a draw, so that tick labels exist for axis_labels to read
    fig.savefig(paths[1], bbox_inches="tight",
                metadata={"Title": title, "Software": None, "Axes": json.dumps(axis_labels(fig)),
                          "MinFontPt": f"{min_font_size(fig):g}"})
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
        fig, axes, _ = panel_grid(len(panels), ncols=ncols, panel_size=(3.9, height), sharey=True)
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
                    va="center", transform=ax.transAxes, fontsize=9, color="0.4")
            ax.set_xticks([])
        elif engineering:
            engineering_ticks(ax, "x", nbins=4)
        if reference is not None:
            ax.axvline(reference, color="grey", linestyle=":", linewidth=1)
        ax.set_yticks(y, order)
        ax.set_ylim(-0.7, len(order) - 0.3)
        ax.set(title=str(value), xlabel=xlabel)
    fig.suptitle(title)
    fit_title(fig)
    fig.tight_layout(w_pad=1.5)
    return fig


def before_after(pairs, title: str, *, pairs_per_row: int = 2, image_size: float = 1.9, wrap: int | None = None):
    """Renders of environments before and after their novelty, with what changed written under each pair.

    ``pairs`` is a list of ``(name, before_rgb, after_rgb, caption)``; the two images are titled "before" and
    "after", and ``name: caption`` (wrapped at ``wrap`` characters, default: the pair's width) is set under the
    pair. Images are ``image_size`` inches, less where the row would be wider than the column. Returns the figure.
    """
    style()
    n = len(pairs)
    rows = -(-n // pairs_per_row)
    image_size = min(image_size, (COLUMN_INCHES - 0.3 - 0.3 * (pairs_per_row - 1)) / (2 * pairs_per_row))
    wrap = wrap or int(2 * image_size * 13)
    texts = [textwrap.fill(f"{name}: {caption}", wrap) for name, _, _, caption in pairs]
    text_height = 0.2 + 0.17 * max((t.count("\n") + 1 for t in texts), default=1)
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
            ax.set_title(phase, fontsize=9)
        text_ax = fig.add_subplot(inner[1, :])
        text_ax.set_axis_off()
        text_ax.text(0.5, 1.0, text, ha="center", va="top", fontsize=9, transform=text_ax.transAxes)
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
    fig, ax = plt.subplots(figsize=(7.4, 4.0))
    ax.plot(x, y, color=AGENT_STYLES["ppo"][0], linewidth=0.8, label="performance")
    ax.axvline(injection, **INJECTION_STYLE, label="novelty injected")
    # each level over the phase it belongs to, so that the two never lie on one another when they are equal:
    # the pre-novelty maximum before the injection, the asymptote after it
    ax.hlines(pre_max, min(x), injection, color=PALETTE[2], linestyle="--", linewidth=1.4, label=pre_label)
    ax.hlines(asymptote, injection, max(x), color=PALETTE[1], linestyle=(0, (6, 2, 1, 2)), linewidth=1.4,
              label="asymptotic adaptive performance")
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
    # under the axes, in two columns at the legend size: beside them it made the figure too wide for the column
    ax.legend(handles=h + handles, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    return fig
