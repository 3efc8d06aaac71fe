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
    for name in (*METHODS, "worldcloner", "worldcloner-real", "dreamerv2", "dreamerv3"):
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
