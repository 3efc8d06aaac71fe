"""The shared figure style (otta_lib.plots) and the thesis's table units (otta_lib.reports): fast, no notebook runs."""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from otta_lib import plots, reports  # noqa: E402
from otta_lib.agents.exploration import METHODS  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
CHAPTER_FIGURES = ("novgrid_", "exploration_", "worldcloner_")


def test_every_agent_has_its_own_colour_and_marker():
    colours = [c for c, _ in plots.AGENT_STYLES.values()] + [plots.OUTSIDE_AGENT[0]]
    markers = [m for _, m in plots.AGENT_STYLES.values()] + [plots.OUTSIDE_AGENT[1]]
    assert len(set(colours)) == len(colours) >= 12
    assert len(set(markers)) == len(markers)
    for name in (*METHODS, "worldcloner", "worldcloner-real", "dreamerv2", "dreamerv3", "dreamerv3-cr", "dops", "bwm",
                 "bwm-o", "cbwm"):
        assert name in plots.AGENT_STYLES


@pytest.mark.parametrize("label, key", [("None (PPO)", "ppo"), ("PPO (5 runs)", "ppo"), ("PPO, IQM of 5 runs", "ppo"),
                                        ("NoisyNets (5)", "noisynets"), ("WorldCloner (IQM of 3)", "worldcloner"),
                                        ("WorldCloner-real (no imagination)", "worldcloner-real"),
                                        ("DreamerV3", "dreamerv3"), ("a2c_agent (3 runs)", None), ("resilience", None)])
def test_a_label_names_its_agent(label, key):
    assert plots.agent_key(label) == key
    assert plots.agent_style(label) == (plots.AGENT_STYLES[key] if key else plots.OUTSIDE_AGENT)


def test_curves_keep_their_agent_style_and_engineering_ticks():
    x = np.linspace(-500_000, 1_500_000, 41)
    fig = plots.learning_curves({"PPO (3)": (x, np.sin(x), np.sin(x) - 0.1, np.sin(x) + 0.1),
                                 "RE3 (3)": (x, np.cos(x), None, None)}, title="t", ylabel="return")
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.lines}
    assert matplotlib.colors.same_color(lines["PPO (3)"].get_color(), plots.AGENT_STYLES["ppo"][0])
    assert lines["RE3 (3)"].get_marker() == plots.AGENT_STYLES["re3"][1]
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert any(t.endswith("M") for t in labels) and any(t.endswith("k") for t in labels)
    assert all(" " not in t for t in labels)  # "500k", never "500 k" or "500000"
    plt.close(fig)


def test_save_writes_the_title_into_png_and_pdf(tmp_path):
    fig, axes, spare = plots.panel_grid(2, spare=True)
    for ax in axes:
        ax.plot([0, 1], [0, 1], label="PPO")
        ax.set(xlabel="env steps", ylabel="return")
    plots.legend_outside(fig, axes, spare_ax=spare)
    fig.suptitle("A title\nover two lines")
    png, pdf = plots.save(fig, "f", tmp_path)[::-1]
    plt.close(fig)
    assert Image.open(png).info["Title"] == "A title over two lines"
    assert b"A title over two lines" in pdf.read_bytes()


def test_committed_chapter_figures_carry_a_title_and_axis_labels():
    pngs = [p for p in (REPO / "figures").glob("*.png") if p.name.startswith(CHAPTER_FIGURES)]
    assert pngs
    untitled = [p.name for p in pngs if not Image.open(p).info.get("Title", "").strip()]
    assert not untitled, f"figures saved without a title (plots.save): {untitled}"
    # renders have no axes (an empty list); a figure saved without the metadata has none at all
    unlabelled = {p.name: axes for p in pngs if (axes := json.loads(Image.open(p).info.get("Axes", "null"))) is None
                  or any(not a["x"] or not a["y"] for a in axes)}
    assert not unlabelled, f"figures without axis labels on every panel (or saved before plots.save wrote them): " \
                           f"{unlabelled}"


def test_axis_labels_read_panels_categories_and_shared_axes(tmp_path):
    fig, axes = plt.subplots(1, 3, sharey=True)
    axes[0].plot([0, 1], [0, 1])
    axes[0].set(xlabel="env steps", ylabel="return")
    axes[1].barh(["PPO", "RND"], [1, 2])
    axes[1].set_xlabel("IQM")
    axes[2].axis("off")  # a legend cell
    png = plots.save(fig, "labels", tmp_path)[1]
    assert json.loads(Image.open(png).info["Axes"]) == [{"x": "env steps", "y": "return"},
                                                        {"x": "IQM", "y": "return"}]
    axes[0].set_xlabel("")
    assert plots.axis_labels(fig)[0]["x"] == ""
    shared, grid = plt.subplots(1, 2, sharey=True)
    for ax in grid:
        ax.barh(["PPO", "RND"], [1, 2])
        ax.set_xlabel("IQM")
    shared.canvas.draw()  # the right panel's category ticks are hidden: it is named by the left one's
    assert plots.axis_labels(shared) == [{"x": "IQM", "y": "(categories)"}] * 2
    plt.close(shared)
    plt.close(fig)


def test_table_units_as_the_thesis_prints_them():
    assert reports.unit_exponent([9.61e4, 1.41e5, np.nan]) == 5
    assert reports.unit_exponent([0.94, 0.97]) == 0 and reports.unit_exponent([]) == 0
    assert reports.unit_label(5, "env steps") == "×10⁵ env steps" and reports.unit_label(-1) == "×10⁻¹"
    assert reports.unit_label(0, "return") == "return"
    row = {"estimate": 9.61e4, "ci_low": 5.49e4, "ci_high": 1.12e5, "n_runs": 4}
    assert reports.scaled_cell(row, 5) == "0.961 [0.549, 1.12] (n=4)"
    assert reports.scaled_cell({**row, "estimate": np.nan}, 5) == "undefined (n=4)"


# ------------------------------------------------------------------------------ palette, size and legibility
def _lab(colour: str) -> np.ndarray:
    """CIE L*a*b* (D65) of an sRGB colour, by hand: sRGB -> linear -> XYZ -> Lab."""
    rgb = np.array(matplotlib.colors.to_rgb(colour))
    linear = np.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ linear
    xyz = xyz / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def delta_e(a: str, b: str) -> float:
    """CIE76 colour difference: the Euclidean distance in L*a*b*."""
    return float(np.linalg.norm(_lab(a) - _lab(b)))


MIN_DELTA_E = 20
# the agents drawn together in one figure: chapter 4's eleven, chapter 6's, and a report card's agent beside all
FIGURE_GROUPS = {
    "chapter 4": ["ppo", *METHODS],
    "chapter 6": ["worldcloner", "worldcloner-real", "ppo", "dreamerv2", "dreamerv3"],
    "chapter 5": ["dreamerv3", "dreamerv3-cr", "dops"],
    "chapter 7": ["dreamerv3", "bwm", "bwm-o", "cbwm"],
    "report card": list(plots.AGENT_STYLES),
}


def test_lab_conversion_matches_known_values():
    assert np.allclose(_lab("#FFFFFF"), [100, 0, 0], atol=0.05) and np.allclose(_lab("#000000"), [0, 0, 0])
    assert np.allclose(_lab("#FF0000"), [53.24, 80.09, 67.20], atol=0.1)
    assert delta_e("#FF0000", "#FF0000") == 0


@pytest.mark.parametrize("group", FIGURE_GROUPS)
def test_every_pair_of_agents_of_a_figure_is_far_apart_in_colour(group):
    colours = {name: plots.AGENT_STYLES[name][0] for name in FIGURE_GROUPS[group]}
    if group == "report card":
        colours["the agent under evaluation"] = plots.OUTSIDE_AGENT[0]
    close = sorted((round(delta_e(ca, cb), 1), a, b) for (a, ca), (b, cb) in
                   ((x, y) for i, x in enumerate(colours.items()) for y in list(colours.items())[i + 1:])
                   if delta_e(ca, cb) < MIN_DELTA_E)
    assert not close, f"{group}: agents whose colours are under ΔE {MIN_DELTA_E} apart: {close}"
    # readable on the page's white: no colour lighter than L* 75
    assert all(_lab(c)[0] < 75 for c in colours.values())


def _rendered_scale(png: Image.Image) -> float:
    """How many points a point of the figure is on the page: the book shows a PNG at one CSS px a pixel, no
    wider than the column (``max-width: 100%``), and a CSS inch is 96 px."""
    width_px = png.size[0]
    return min(width_px, plots.COLUMN_PX) / 96 / (width_px / png.info["dpi"][0])


def test_committed_figures_fit_the_column_with_legible_text():
    pngs = [p for p in (REPO / "figures").glob("*.png") if p.name.startswith(CHAPTER_FIGURES + ("report_card_",))]
    assert pngs
    wide = {p.name: Image.open(p).size[0] for p in pngs if Image.open(p).size[0] > plots.MAX_PNG_WIDTH}
    assert not wide, f"figures wider than the column at 2x ({plots.MAX_PNG_WIDTH} px): {wide}"
    small = {}
    for p in pngs:
        png = Image.open(p)
        assert round(png.info["dpi"][0]) == 192, p.name
        font = float(png.info.get("MinFontPt", 0))
        if font * _rendered_scale(png) < plots.MIN_FONT_PT - 0.01:
            small[p.name] = (font, round(font * _rendered_scale(png), 1))
    assert not small, f"figures with text under {plots.MIN_FONT_PT} pt as the book shows them: {small}"


def test_save_wraps_a_title_wider_than_the_panels(tmp_path):
    fig, axes, _ = plots.panel_grid(2)
    for ax in axes:
        ax.plot([0, 1], [0, 1])
        ax.set(xlabel="env steps", ylabel="return", title="a panel")
    fig.suptitle("A very long title that says everything about the figure, far wider than its two panels are " * 2)
    png = plots.save(fig, "wide", tmp_path)[1]
    width_in = fig.get_size_inches()[0]
    plt.close(fig)
    image = Image.open(png)
    assert image.size[0] <= (width_in + 0.3) * 192
    assert image.info["Title"].startswith("A very long title") and "\n" not in image.info["Title"]
    assert float(image.info["MinFontPt"]) >= plots.MIN_FONT_PT


def test_metric_illustration_levels_do_not_lie_on_one_another():
    x = np.linspace(0, 800_000, 400)
    y = np.where(x < 500_000, x / 500_000, np.minimum(1, (x - 500_000) / 100_000))
    fig = plots.metric_illustration(x, y, 500_000, pre_max=1.0, post_no_adapt=0.0, one_shot=0.0, asymptote=1.0,
                                    adapted_at=600_000, title="t")
    ax = fig.axes[0]
    levels = [c for c in ax.collections if c.get_label() in ("max pre-novelty performance",
                                                             "asymptotic adaptive performance")]
    spans = sorted((seg[:, 0].min(), seg[:, 0].max()) for c in levels for seg in c.get_segments())
    assert len(spans) == 2 and spans[0][1] <= spans[1][0]  # the first ends where the second begins
    assert all(t.get_fontsize() >= plots.MIN_FONT_PT for t in ax.get_legend().get_texts())
    plt.close(fig)
