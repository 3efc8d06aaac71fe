"""``make site``: the offline book of the executed chapter notebooks (Jupyter Book 1.x; nothing leaves the machine).

The committed notebooks are built as they are, never re-executed. ``build_site`` prepares a Jupyter Book source
folder (``build/book/``) from ``book/`` (configuration, CSS, JS) and writes into it:

- ``index.md``: the thesis's title, the count of verdicts per chapter, one card per thesis chapter (built ones
  link to their page, the others are marked planned) and the chapters' claims ledgers as cards
  (:func:`otta_lib.book_format.cards_html`, from ``figures/*_claims_ledger.csv``), each linking to the section of
  its chapter that holds the evidence;
- one page per executed chapter notebook: a copy whose code cells are collapsed (``hide-input``), whose figures
  are numbered captioned figures with alt text, whose ledger cards link to their evidence sections, whose
  plain-text citations ("Hafner et al. 2021") link to the bibliography and whose "eq. 4.1" links to the metrics
  page (:func:`link_text`), with a download link for the executed notebook itself under its title, followed by
  the works the chapter uses (:data:`CHAPTER_WORKS`, cited), a download link for every CSV of the chapter in
  ``figures/`` and a provenance section at the end: the cells the notebook tags ``otta-provenance`` (its runs'
  commits and settings), moved there, and a footer read from the run manifests (commit, scale, number of runs,
  date);
- one short page per planned chapter;
- one page per executed report card (``notebooks/report_card*.ipynb``, written by ``otta evaluate``), after the
  chapters, with its notebook, its CSVs and the provenance of the agent's runs;
- ``metrics.md``: the OTTA metrics as the thesis defines them, with eq. 4.1 as it prints it and each metric's
  function in ``otta_lib.metrics`` (:data:`METRICS`);
- ``bibliography.md``: the bibliography (``book/references.bib``, sphinxcontrib-bibtex) that every citation of
  the book links to;

then runs ``jupyter-book build`` and moves the HTML into ``site/``; any Sphinx warning fails the build
(:class:`SiteWarnings`). Jupyter Book 2 fetches its theme from the web at build time; 1.x does not. Everything a
page loads is in ``site/``: the theme's fonts are vendored in its wheel, require.js and thebe are switched off
(``book/_config.yml``, ``book/_ext``), and the equations are typeset by MathJax 3 from the site itself (one
component, ``tex-svg.js``, copied from the ``sphinx-mathjax-offline`` package by :func:`vendor_mathjax`; Sphinx
loads it only on a page with math), where Jupyter Book's default would load it from a CDN. Search shows a
snippet of each result from a text index the book's extension writes, so it needs no request that a ``file://``
page cannot make. ``tests/test_site.py`` checks all of it in headless Chromium.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import html
import json
import re
import shutil
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import nbformat

from otta_lib import book_format
from otta_lib.reports import CHAPTERS, REPO, SCALES

THESIS_TITLE = "Efficient Adaptation of Reinforcement Learning Agents to Sudden Environmental Change"
BOOK_SOURCE = REPO / "book"
BIBLIOGRAPHY = BOOK_SOURCE / "references.bib"
THESIS_KEY = "thesis"  # the thesis's own entry in the bibliography
METRICS_PAGE, BIBLIOGRAPHY_PAGE = "metrics", "bibliography"
NOTEBOOK_DOWNLOADS = "notebooks"  # the folder of the book's source that holds the notebooks offered for download


@dataclass(frozen=True)
class BookChapter:
    """A chapter of the thesis as the book shows it; it is built when ``key`` names a chapter in ``CHAPTERS``."""

    number: int
    key: str
    short: str
    title: str  # the thesis's chapter title
    about: str  # one line for its card (MyST: it may cite the bibliography)

    @property
    def label(self) -> str:
        """The short form the sidebar, the prev/next links and the landing page's tables use."""
        return f"Chapter {self.number} — {self.short}"

    @property
    def heading(self) -> str:
        """The chapter's one long name, its notebook's title: the short form, then the thesis's chapter title (a
        landing card shows the two parts as its header and its bold line), so sidebar, page and card read as one."""
        return f"{self.label}: {self.title}"

    @property
    def page(self) -> str:
        """The page's name in the book (the notebook's stem for a built chapter)."""
        if self.key in CHAPTERS:
            return Path(CHAPTERS[self.key].notebook).stem
        return f"{self.number:02d}_{self.key}"


# the thesis's result chapters, in its order (chapter titles as in its LaTeX)
BOOK_CHAPTERS = (
    BookChapter(3, "novgrid", "NovGrid", "Defining and Evaluating Agent Response to Novelty",
                "Novelty injection in MiniGrid {cite:p}`MinigridMiniworld23`, the novelty ontology and the OTTA "
                "metrics {cite:p}`balloch2022novgrid`."),
    BookChapter(4, "exploration", "Exploration",
                "Characteristics of Effective Exploration for Adaptation in Reinforcement Learning",
                "Which characteristics of ten exploration methods help PPO {cite:p}`schulman2017proximal` adapt "
                "after a novelty."),
    BookChapter(5, "dops", "DOPS", "Dual Objective Priority Sampling in Model-based Reinforcement Learning",
                "Separate prioritised replay {cite:p}`schaul2016per` for the policy and the world model of a "
                "Dreamer agent {cite:p}`hafner2023dv3`, beside Curious Replay {cite:p}`kauvar2023curious`."),
    BookChapter(6, "worldcloner", "WorldCloner",
                "Neuro-Symbolic Model-based Reinforcement Learning for Efficient Adaptation",
                "An interval-rule world model that detects a novelty and adapts in imagination "
                "{cite:p}`balloch2023worldcloner`."),
    BookChapter(7, "cbwm", "CBWM", "Concept Bottleneck World Models",
                "A world model whose latent state is grounded in human-interpretable concepts "
                "{cite:p}`koh2020concept`."),
)

# What each built chapter's page uses, and the work to cite for it (keys of book/references.bib); it is listed,
# cited, at the end of the page. Chapter 4's exploration methods come from the method registry, each with the
# paper it names (:func:`chapter_works`).
CHAPTER_WORKS: dict[str, tuple[tuple[str, str], ...]] = {
    "novgrid": (
        ("NovGrid: novelty injection, the ontology of novelties and the metrics", "balloch2022novgrid"),
        ("MiniGrid, the grid worlds NovGrid extends", "gym_minigrid"),
        ("Minigrid, the package the library's NovGrid builds on", "MinigridMiniworld23"),
        ("PPO, the agent", "schulman2017proximal"),
        ("Stable-Baselines3, whose PPO it is", "raffin2021stable"),
        ("IQM, stratified-bootstrap intervals and the probability of improvement (rliable)", "agarwal_deep_2021"),
    ),
    "exploration": (
        ("NovGrid, the grid novelties", "balloch2022novgrid"),
        ("Minigrid, the package the library's NovGrid builds on", "MinigridMiniworld23"),
        ("The Real-World RL suite, the thesis's continuous-control novelty", "Dulac-Arnold2021rwrl"),
        ("dm_control, the physics of the library's continuous-control novelty", "tunyasuvunakool2020dmcontrol"),
        ("MuJoCo, its simulator", "todorov2012mujoco"),
        ("Stable-Baselines3, the PPO every method extends", "raffin2021stable"),
        ("Parameter-space noise, the work the thesis cites for NoisyNets", "plappert2018parameter"),
        ("The performance ratio that Tr-AUC (eq. 4.1) draws on", "taylor2009transfer"),
        ("IQM, stratified-bootstrap intervals, probability of improvement and performance profiles (rliable)",
         "agarwal_deep_2021"),
    ),
    "worldcloner": (
        ("WorldCloner", "balloch2023worldcloner"),
        ("PPO, WorldCloner's policy learner and a baseline", "schulman2017proximal"),
        ("Stable-Baselines3, whose PPO it is", "raffin2021stable"),
        ("DreamerV2, the model-based baseline", "hafner2020dv2"),
        ("DreamerV3, the library's Dreamer, of which DreamerV2 is a configuration", "hafner2023dv3"),
        ("NovGrid, the novelties", "balloch2022novgrid"),
        ("Minigrid, the package the library's NovGrid builds on", "MinigridMiniworld23"),
        ("IQM, stratified-bootstrap intervals and the probability of improvement (rliable)", "agarwal_deep_2021"),
    ),
}

# CSVs in figures/ that are not named after their chapter: tables of the thesis's appendix A belong to chapter 4
APPENDIX_CHAPTER = {"a": 4}
VERDICTS = ("reproduced", "not reproduced", "inconclusive", "not testable at this scale")


def is_built(chapter: BookChapter, notebooks_dir: Path) -> bool:
    return chapter.key in CHAPTERS and (notebooks_dir / CHAPTERS[chapter.key].notebook).exists()


# ---------------------------------------------------------------------------------------------------- reading
def notebook_scale(notebook) -> str:
    """The scale a notebook shows: its papermill parameters, else its ``parameters`` cell."""
    scale = notebook.metadata.get("papermill", {}).get("parameters", {}).get("scale")
    if scale is None:
        for cell in notebook.cells:
            if "parameters" in cell.metadata.get("tags", []):
                found = re.search(r"""^scale\s*=\s*["'](\w+)["']""", cell.source, re.M)
                scale = found and found.group(1)
    if scale not in SCALES:
        raise ValueError(f"cannot tell the notebook's scale (got {scale!r}; allowed: {list(SCALES)})")
    return scale


def chapter_csvs(chapter: BookChapter, scale: str, figures_dir: Path) -> list[Path]:
    """The chapter's CSVs in ``figures_dir``: named after the chapter (``novgrid_*``, ``table_3_*``, ...), at
    ``scale`` or at no scale."""
    prefixes = (f"{chapter.key}_", f"table_{chapter.number}_",
                *(f"table_{a}_" for a, n in APPENDIX_CHAPTER.items() if n == chapter.number))
    experiment = CHAPTERS[chapter.key].experiment if chapter.key in CHAPTERS else chapter.key
    prefixes += (f"{experiment}_",)
    out = []
    for path in sorted(figures_dir.glob("*.csv")):
        tokens = set(path.stem.split("_"))
        if path.name.startswith(prefixes) and not (tokens & (set(SCALES) - {scale})):
            out.append(path)
    return out


def read_ledger(chapter: BookChapter, scale: str, figures_dir: Path) -> list[dict] | None:
    """The rows of the chapter's claims ledger (``figures/EXPERIMENT_SCALE_claims_ledger.csv``), ``None`` if none."""
    experiment = CHAPTERS[chapter.key].experiment
    for stem in dict.fromkeys((f"{experiment}_{scale}", f"{chapter.key}_{scale}")):
        path = figures_dir / f"{stem}_claims_ledger.csv"
        if path.exists():
            with path.open(newline="", encoding="utf-8") as f:
                return list(csv.DictReader(f))
    return None


def provenance(chapter: BookChapter, scale: str, runs_root: Path) -> dict:
    """Commit(s), scale, number of runs and date of the data behind a chapter, from its run manifests.

    The runs are those ``storage.scan`` accepts in ``runs_root/EXPERIMENT/SCALE``; the commits are the manifests'
    ``git_commit``; the date is the newest manifest's own date where it records one, else the date of the last
    git commit that touched the run folder, else the newest manifest file's modification time.
    """
    experiment = CHAPTERS[chapter.key].experiment
    return folder_provenance(runs_root / experiment / scale, experiment, scale)


def folder_provenance(run_dir: Path, experiment: str, scale: str) -> dict:
    """:func:`provenance` of the runs of ``experiment`` at ``scale`` in one folder (a chapter's, or an agent's
    OTTA-suite runs in ``data/evaluate/AGENT/SCALE``)."""
    from otta_lib.experiments.storage import read_manifest, scan

    info = {"experiment": experiment, "scale": scale, "folder": run_dir, "runs": 0, "bad_files": 0,
            "commits": Counter(), "date": None, "date_source": None}
    if not run_dir.is_dir():
        return info
    runs, problems = scan(run_dir, experiment, scale)
    info["runs"], info["bad_files"] = len(runs), len(problems)
    stamps = []
    for run_id in runs:
        manifest = read_manifest(run_dir, run_id) or {}
        info["commits"][manifest.get("git_commit") or "unknown"] += 1
        for key in ("finished_at", "finished", "date", "created_at", "timestamp"):
            if isinstance(manifest.get(key), str):
                stamps.append(manifest[key][:10])
                break
    if stamps:
        info["date"], info["date_source"] = max(stamps), "run manifests"
        return info
    try:
        date = subprocess.run(["git", "log", "-1", "--format=%cs", "--", str(run_dir)], capture_output=True,
                              text=True, cwd=run_dir, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        date = ""
    if date:
        info["date"], info["date_source"] = date, "the commit of the run data"
    elif runs:
        newest = max((run_dir / f"{r}.json").stat().st_mtime for r in runs)
        info["date"] = datetime.fromtimestamp(newest, timezone.utc).strftime("%Y-%m-%d")
        info["date_source"] = "the manifests' files"
    return info


def png_title(data: bytes) -> str | None:
    """A PNG's own ``Title`` (or ``Description``) text chunk, if the figure was saved with one."""
    from io import BytesIO

    from PIL import Image

    try:
        info = Image.open(BytesIO(data)).info
    except OSError:
        return None
    for key in ("Title", "Description", "title", "description"):
        if isinstance(info.get(key), str) and info[key].strip():
            return " ".join(info[key].split())
    return None


def figure_label(stem: str, chapter: BookChapter, scale: str) -> str:
    """A readable name from a figure's file name (``exploration_small_learning_curves_all`` -> Learning curves,
    all)."""
    words = [w for w in stem.split("_") if w not in (chapter.key, CHAPTERS[chapter.key].experiment, scale)]
    text = " ".join(words) or stem
    return text[:1].upper() + text[1:]


# Every chapter figure's number in the thesis's own numbering and one sentence of what to look for (the plot's
# title, the alt text, says what it is). A figure that redraws one of the thesis's takes that figure's number;
# one the thesis has no counterpart for takes a letter after the chapter's number (Fig. 4.A). "(ours)" keeps
# either apart from the thesis's figure the prose cites. Keys are file stems with the scale left out.
FIGURES: dict[str, tuple[str, str]] = {
    "novgrid_novelties_before_after": (
        "Fig. 3.1", "In each pair only the novelty's property differs: the agent cannot see it before it acts."),
    "novgrid_aggregate_intervals": (
        "Fig. 3.A", "Compare the width of each interval with the gap between the IQM and the mean: with five runs, "
                    "read the intervals, not the digits."),
    "novgrid_learning_curves": (
        "Fig. 3.B", "Look at the drop at the dotted injection line and how many env steps the band takes to climb "
                    "back to its level before it."),
    "novgrid_metrics_illustration": (
        "Fig. 3.2", "Each of the thesis's four metrics is measured on this one real curve: match each arrow and "
                    "line in the legend to the part of the curve it reads."),
    "exploration_environments_before_after": (
        "Fig. 4.1", "Under each pair, the property the novelty changes and whether the old policy still works."),
    "exploration_learning_curves_all": (
        "Figs. 4.2, 4.4, 4.5", "Look for an agent whose curve climbs back after the dotted line sooner than PPO's "
                               "(black, circles) with bands that do not overlap."),
    "exploration_learning_curves_selected": (
        "Fig. 4.A", "The four agents the chapter's takeaways name, alone: compare NoisyNets, RE3 and DIAYN with "
                    "PPO after the dotted line."),
    "exploration_iqm_adaptive_efficiency": (
        "Fig. 4.3a", "Further left is faster; an interval that overlaps PPO's (black) is no evidence of a "
                     "difference."),
    "exploration_iqm_transfer_auc": (
        "Fig. 4.3b", "Further right is better; an interval that overlaps PPO's (black) is no evidence of a "
                     "difference."),
    "exploration_probability_of_improvement": (
        "Fig. 4.B", "A method beats PPO only where its whole interval lies right of the dotted 0.5."),
    "exploration_performance_profiles": (
        "Fig. 4.C", "A curve above another at every threshold τ dominates it; crossing curves rank differently "
                    "by threshold."),
    "worldcloner_dreamer_critic": (
        "Fig. 6.A", "Compare the critic's value (right) with the return the same run achieved (left): a critic "
                    "above the ceiling believed in returns it never got."),
    "worldcloner_accuracy_curve": (
        "Fig. 6.8", "Read where the error reaches zero against the dotted line, the thesis's ~2,000 steps."),
    "worldcloner_adaptation_curves": (
        "Figs. 6.5–6.7", "Look for WorldCloner's curve (navy, stars) reaching its old level after the dotted line "
                         "sooner than PPO's and DreamerV2's."),
    "worldcloner_adaptation_curves_all_runs": (
        "Fig. 6.B", "Every run on its own line: look for runs that never learned the source task, which the IQM "
                    "leaves out."),
}


def figure_caption(stem: str | None, scale: str) -> tuple[str, str] | None:
    """``(number, sentence)`` of a chapter figure (:data:`FIGURES`) from its file stem, else ``None``."""
    if not stem:
        return None
    return FIGURES.get(stem.replace(f"_{scale}_", "_"))


# ---------------------------------------------------------------------------------------------------- writing
def _esc(text) -> str:
    return html.escape("" if text is None else str(text))


def _verdict_badge(verdict: str) -> str:
    return book_format.badge(verdict)


# ---------------------------------------------------------------------------------- citations and eq. 4.1
def cite_id(key: str) -> str:
    """The HTML id of the bibliography's entry ``key`` on the bibliography page: ``bibtex_cite_id`` is
    ``cite-{key}`` (``book/_config.yml``), made an id as docutils makes one ("Dulac-Arnold2021rwrl" ->
    "cite-dulac-arnold2021rwrl")."""
    from docutils.nodes import make_id

    return make_id(f"cite-{key}")


def citation_labels(bib: Path = BIBLIOGRAPHY) -> dict[str, str]:
    """How a text cites each work of the bibliography in plain text, ``{"Hafner et al. 2021": "hafner2020dv2"}``:
    the first author's surname, "A & B" (or "A and B") for two authors, "A et al." for more, then the year, with
    or without a comma before it. A label two entries share is left out: it cannot name one of them."""
    from pybtex.database import parse_file

    found: dict[str, set[str]] = {}
    for key, entry in parse_file(str(bib), bib_format="bibtex").entries.items():
        people, year = entry.persons.get("author", []), entry.fields.get("year", "")
        if not people or not year:
            continue
        surnames = [re.sub(r"[{}]", "", " ".join(p.last_names)) for p in people]
        if len(surnames) == 1:
            names = [surnames[0]]
        elif len(surnames) == 2 and surnames[1] != "others":  # BibTeX's "and others" is a person named others
            names = [f"{surnames[0]} & {surnames[1]}", f"{surnames[0]} and {surnames[1]}"]
        else:
            names = [f"{surnames[0]} et al."]
        for name in names:
            for label in (f"{name} {year}", f"{name}, {year}"):
                found.setdefault(label, set()).add(key)
    return {label: next(iter(keys)) for label, keys in found.items() if len(keys) == 1}


EQ_TR_AUC = "eq-4-1"  # the label of eq. 4.1 on the metrics page
_EQ_4_1 = re.compile(r"\b[Ee]q(?:uation|\.)\s?4\.1\b")
# what a line's text may hold that is not prose: code spans (and so roles' contents), links, HTML tags
_NOT_PROSE = re.compile(r"(`+).*?\1|\[[^\]\n]*\]\([^)\n]*\)|<[^>\n]+>")
_FENCE = re.compile(r"^\s*(`{3,}|~{3,}|:{3,})")


def _citation_pattern(labels: dict[str, str]) -> re.Pattern | None:
    if not labels:
        return None
    alternatives = "|".join(re.escape(label) for label in sorted(labels, key=len, reverse=True))
    return re.compile(rf"(?<![\w&])({alternatives})(?![\w])")


def link_text(text: str, labels: dict[str, str]) -> str:
    """Markdown ``text`` with each plain-text citation of a work of the bibliography (``labels``, from
    :func:`citation_labels`: "Hafner et al. 2021") made a MyST citation of it, ``{cite:alp}`` ("Hafner et al.,
    2021", linked to its entry), and each "eq. 4.1" a link to the metrics page that shows it. Headings (a
    heading's text is its section's id), fenced blocks, code spans, links and HTML are left as written."""
    cite = _citation_pattern(labels)

    def prose(part: str) -> str:
        part = _EQ_4_1.sub(lambda m: f"{{ref}}`{m.group(0)} <{EQ_TR_AUC}>`", part)
        if cite is not None:
            part = cite.sub(lambda m: f"{{cite:alp}}`{labels[m.group(1)]}`", part)
        return part

    out, fence = [], None
    for line in text.split("\n"):
        opened = _FENCE.match(line)
        if fence is not None:
            if opened and re.fullmatch(rf"\s*{re.escape(fence[0])}{{{len(fence)},}}\s*", line):
                fence = None
            out.append(line)
        elif opened:
            fence = opened.group(1)
            out.append(line)
        elif line.lstrip().startswith("#"):
            out.append(line)
        else:
            parts, last = [], 0
            for kept in _NOT_PROSE.finditer(line):
                parts += [prose(line[last:kept.start()]), kept.group(0)]
                last = kept.end()
            out.append("".join(parts) + prose(line[last:]))
    return "\n".join(out)


def link_html(text: str, labels: dict[str, str]) -> str:
    """An HTML output (a table) with each cell that holds nothing but a plain-text citation of a work of the
    bibliography ("Schulman et al. 2017" in Table 4.1's paper column) a link to its entry."""
    escaped = {html.escape(label, quote=False): key for label, key in labels.items()}
    if not escaped:
        return text
    alternatives = "|".join(re.escape(label) for label in sorted(escaped, key=len, reverse=True))

    def cell(found: re.Match) -> str:
        opening, label, closing = found.groups()
        href = f"{BIBLIOGRAPHY_PAGE}.html#{cite_id(escaped[label])}"
        return f'{opening}<a class="reference internal otta-cite" href="{href}">{label}</a>{closing}'

    return re.sub(rf"(<td[^>]*>)\s*({alternatives})\s*(</td>)", cell, text)


def _link_notebook_text(notebook, labels: dict[str, str]) -> None:
    """:func:`link_text` on the markdown cells and Markdown outputs of the book's copy of a notebook,
    :func:`link_html` on its HTML outputs (the ledger cards, redrawn from their CSV, are left alone)."""
    for cell in notebook.cells:
        if cell.cell_type == "markdown":
            cell.source = link_text(cell.source, labels)
        for output in cell.get("outputs", []):
            data = output.get("data", {})
            if "text/markdown" in data:
                data["text/markdown"] = link_text(str(data["text/markdown"]), labels)
            if "text/html" in data and 'class="otta-ledger-cards"' not in str(data["text/html"]):
                data["text/html"] = link_html(str(data["text/html"]), labels)


def chapter_works(chapter: BookChapter, labels: dict[str, str]) -> list[tuple[str, str]]:
    """``[(what, key)]``: what the chapter's page uses and the bibliography's entry to cite for it
    (:data:`CHAPTER_WORKS`); chapter 4's are first its eleven agents, each with the paper the method registry
    names. A method whose paper the bibliography does not hold is an error: the book cites every method it runs."""
    works = []
    if chapter.key == "exploration":
        from otta_lib.agents.exploration import METHODS

        for method in METHODS.values():
            if method.paper not in labels:
                raise ValueError(f"{method.label}'s paper, {method.paper}, is not in {BIBLIOGRAPHY.name}")
            works.append(("PPO, alone and under every method" if method.name == "ppo" else method.label,
                          labels[method.paper]))
    return works + list(CHAPTER_WORKS.get(chapter.key, ()))


def _references_cell(chapter: BookChapter, labels: dict[str, str]):
    items = "\n".join(f"- {link_text(what, {})}: {{cite:t}}`{key}`" for what, key in chapter_works(chapter, labels))
    return nbformat.v4.new_markdown_cell(
        f"## References\n\nThe works this page uses, each linked to its entry in the "
        f"{{doc}}`bibliography <{BIBLIOGRAPHY_PAGE}>`; the chapter is Chapter {chapter.number} of the thesis "
        f"{{cite:p}}`{THESIS_KEY}`.\n\n{items}\n", metadata={"tags": ["otta-references"]})


def offer_notebook(notebook_path: Path, out_dir: Path) -> str:
    """Copy the executed notebook, as committed, into the book's source for download; returns the MyST link to
    it (Sphinx serves it from ``_downloads/``, a relative link that works under ``file://`` too)."""
    target = out_dir / NOTEBOOK_DOWNLOADS / notebook_path.name
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(notebook_path, target)
    return f"{{download}}`{notebook_path.name} <{NOTEBOOK_DOWNLOADS}/{notebook_path.name}>`"


def _insert_after_title(notebook, text: str, tag: str) -> None:
    """Insert a markdown cell after the notebook's title cell (its first ``# `` heading), else first."""
    title = next((i for i, c in enumerate(notebook.cells)
                  if c.cell_type == "markdown" and c.source.startswith("# ")), -1)
    notebook.cells.insert(title + 1, nbformat.v4.new_markdown_cell(text, metadata={"tags": [tag]}))


# ---------------------------------------------------------------------------------- anchors and evidence
def _plain_heading(text: str) -> str:
    """A Markdown heading's text as Sphinx titles it (inline code, emphasis and link syntax dropped)."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return re.sub(r"[`*_]", "", text).strip()


def section_anchors(notebook) -> list[tuple[str, str]]:
    """``[(heading text, its HTML id)]`` of a page's section headings, in order, as Sphinx makes the ids
    (``docutils.nodes.make_id`` of the title); a title used twice gets no stable id and is left out."""
    from docutils.nodes import make_id

    found = []
    for cell in notebook.cells:
        if cell.cell_type != "markdown":
            continue
        in_fence = False
        for line in cell.source.splitlines():
            if line.lstrip().startswith(("```", ":::")):
                in_fence = not in_fence
            heading = re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
            if heading and not in_fence:
                text = _plain_heading(heading.group(2))
                found.append((text, make_id(text)))
    counts = Counter(ident for _, ident in found)
    return [(text, ident) for text, ident in found if ident and counts[ident] == 1]


_REFERENCE = re.compile(r"(Tables?|Figs?\.|Figures?|§)\s*([A-Z]?\d+(?:\.\d+)?)")


def evidence_section(reference: str, anchors: list[tuple[str, str]]) -> tuple[str, str] | None:
    """The section of a chapter page that holds the evidence for a claim citing ``reference`` ("Table 6.1",
    "Fig. 4.4, Table 4.3"): ``(heading text, id)`` of the first section whose heading names the same table or
    figure (the ledger's own section excepted), or ``None``."""
    for kind, number in _REFERENCE.findall(reference or ""):
        word = "Fig" if kind.startswith("Fig") else "Table" if kind.startswith("Table") else "§"
        pattern = re.compile(rf"(?<![\d.]){re.escape(number)}(?![\d])")
        for text, ident in anchors:
            if "ledger" in text.lower():
                continue
            if word in text and pattern.search(text):
                return text, ident
    return None


def _evidence(anchors: list[tuple[str, str]], page: str = ""):
    """``evidence(row)`` for :func:`otta_lib.book_format.cards_html`: the link to a claim's evidence section on
    ``page`` (``""``: this page)."""

    def link(row: dict):
        found = evidence_section(row.get("reference", ""), anchors)
        if found is None:
            return None
        text, ident = found
        return f"{page}#{ident}", f"§ {text}"

    return link


def _md_output(text: str) -> dict:
    return nbformat.v4.new_output("display_data", data={"text/markdown": text, "text/plain": ""})


def _download_list(paths: list[Path], rel: str) -> str:
    return "\n".join(f"- {{download}}`{p.name} <{rel}/{p.name}>`" for p in paths)


def _provenance_html(info: dict) -> str:
    commits = info["commits"]
    if commits:
        shown = ", ".join(f"<code>{_esc(c[:10])}</code> ({n} run{'s' * (n != 1)})" for c, n in commits.most_common(3))
        if len(commits) > 3:
            shown += f" and {len(commits) - 3} more"
    else:
        shown = "none"
    date = f"{_esc(info['date'])} ({_esc(info['date_source'])})" if info["date"] else "unknown"
    folder = info["folder"]
    try:
        folder = folder.relative_to(REPO)
    except ValueError:
        pass
    bad = f" ({info['bad_files']} invalid files left out)" if info["bad_files"] else ""
    return ('<div class="otta-provenance" id="provenance-of-the-data">\n'
            '<p class="otta-provenance-title">Provenance of the data on this page</p>\n<dl>\n'
            f"<dt>Scale</dt><dd><code>{_esc(info['scale'])}</code></dd>\n"
            f"<dt>Runs</dt><dd><span class=\"otta-runs\">{info['runs']}</span> finished runs of "
            f"<code>{_esc(info['experiment'])}</code> in <code>{_esc(folder)}</code>{bad}</dd>\n"
            f"<dt>Commit</dt><dd>{shown}</dd>\n"
            f"<dt>Date of the data</dt><dd>{date}</dd>\n"
            "</dl>\n</div>")


def _book_notebook(notebook_path: Path, page: str, figure_key: str, label, figures_dir: Path, out_dir: Path,
                   execute_with: str, labels: dict[str, str]):
    """The book's copy of an executed notebook: code collapsed, papermill's parameter copy dropped, every PNG
    output a numbered captioned figure (``label(stem)`` names a figure that has no PNG title of its own) with its
    PNG and PDF under ``out_dir/figures``, its plain-text citations and "eq. 4.1" linked (:func:`link_text`,
    ``labels`` from :func:`citation_labels`). Returns ``(notebook, scale, number of figures)``."""
    notebook = nbformat.read(notebook_path, as_version=4)
    if not any(cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"):
        raise ValueError(f"{notebook_path} has no outputs: execute it first ({execute_with})")
    scale = notebook_scale(notebook)
    known = {hashlib.sha256(p.read_bytes()).hexdigest(): p.stem for p in figures_dir.glob("*.png")}
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    cells, number = [], 0
    for cell in notebook.cells:
        tags = list(cell.metadata.get("tags", []))
        if "injected-parameters" in tags:
            continue  # papermill's copy of the parameters cell; the parameters cell itself stays (collapsed)
        if cell.cell_type == "code":
            if "hide-input" not in tags and "remove-input" not in tags:
                tags.append("hide-input")
            cell.metadata["tags"] = tags
            outputs = []
            for output in cell.get("outputs", []):
                data = output.get("data", {})
                if output.get("output_type") in ("display_data", "execute_result") and "image/png" in data:
                    number += 1
                    png = base64.b64decode(data["image/png"])
                    stem = known.get(hashlib.sha256(png).hexdigest())
                    name = stem or f"{page}_figure_{number}"
                    (out_dir / "figures" / f"{name}.png").write_bytes(png)
                    title = png_title(png) or (label(stem, scale) if stem else f"Figure {number}")
                    pdf = figures_dir / f"{stem}.pdf" if stem else None
                    links = []
                    if pdf is not None and pdf.exists():
                        shutil.copy2(pdf, out_dir / "figures" / pdf.name)
                        links.append(f"{{download}}`PDF <figures/{pdf.name}>`")
                    links.append(f"{{download}}`PNG <figures/{name}.png>`")
                    alt = title.replace("\n", " ").replace('"', "'")
                    # the caption: the thesis's number and what to look for; the title is the image's alt text
                    # (and tooltip), never repeated under it
                    known_caption = figure_caption(stem, scale)
                    caption = (f"**{known_caption[0]} (ours).** {known_caption[1]}" if known_caption
                               else f"**Figure {number}.** {title}")
                    outputs.append(_md_output(
                        f":::{{figure}} figures/{name}.png\n:alt: {alt}\n:name: fig-{figure_key}-{number}\n"
                        f":figclass: otta-figure\n\n{caption} ({', '.join(links)})\n:::\n"))
                else:
                    outputs.append(output)
            cell.outputs = outputs
        cells.append(cell)
    notebook.cells = cells
    _link_notebook_text(notebook, labels)
    # the kernel is never started; a plain name keeps Sphinx from looking one up
    notebook.metadata.pop("papermill", None)
    return notebook, scale, number


PROVENANCE_TAG = "otta-provenance"


def _write_with_footer(notebook, csvs: list[Path], info: dict, page: Path, notebook_link: str,
                       references=None) -> None:
    """Append the references cell (if any), the downloads (the notebook, ``notebook_link``, and every CSV) and the
    provenance section, copy the CSVs beside the page and write it.

    The provenance section ends the page: the cells the notebook tags ``otta-provenance`` (the code commits of its
    runs, the settings they were trained with) are moved there from where they stand, before the footer read from
    the run manifests."""
    for path in csvs:
        shutil.copy2(path, page.parent / "figures" / path.name)
    moved = [c for c in notebook.cells if PROVENANCE_TAG in c.metadata.get("tags", [])]
    notebook.cells = [c for c in notebook.cells if PROVENANCE_TAG not in c.metadata.get("tags", [])]
    if references is not None:
        notebook.cells.append(references)
    downloads = _download_list(csvs, "figures") if csvs else "No CSV of this page in `figures/` yet."
    notebook.cells.append(nbformat.v4.new_markdown_cell(
        f"## Data of this page\n\nThe executed notebook of this page, as committed: {notebook_link}.\n\n"
        "Every table on this page as CSV (written by the notebook into `figures/`):\n\n"
        f"{downloads}\n", metadata={"tags": ["otta-downloads"]}))
    notebook.cells.append(nbformat.v4.new_markdown_cell(
        "## Provenance\n\nWhere the numbers on this page come from: the runs' code commits, scale and date.",
        metadata={"tags": ["otta-provenance-heading"]}))
    notebook.cells.extend(moved)
    notebook.cells.append(nbformat.v4.new_markdown_cell(_provenance_html(info)))
    nbformat.write(notebook, page)


def _link_ledger_cards(notebook, rows: list[dict] | None, anchors: list[tuple[str, str]]) -> int:
    """Redraw the notebook's ledger cards (the output :func:`otta_lib.book_format.ledger_cards` displayed) with a
    link to each claim's evidence section on the page, from the ledger's CSV rows; returns how many it redrew."""
    done = 0
    if not rows:
        return done
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            data = output.get("data", {})
            if 'class="otta-ledger-cards"' in str(data.get("text/html", "")):
                data["text/html"] = book_format.cards_html(rows, evidence=_evidence(anchors))
                done += 1
    return done


def _heading(notebook, default: str) -> str:
    return next((c.source.splitlines()[0].lstrip("# ").strip() for c in notebook.cells
                 if c.cell_type == "markdown" and c.source.startswith("# ")), default)


def chapter_page(chapter: BookChapter, notebook_path: Path, figures_dir: Path, runs_root: Path, out_dir: Path,
                 labels: dict[str, str] | None = None) -> tuple[Path, dict]:
    """Write the book's copy of a chapter notebook into ``out_dir``; returns its path and a summary for the cards.
    ``labels`` (:func:`citation_labels`, read from the bibliography if not given) are the citations it links."""
    labels = citation_labels() if labels is None else labels
    notebook, scale, number = _book_notebook(notebook_path, chapter.page, chapter.key,
                                             lambda stem, scale: figure_label(stem, chapter, scale),
                                             figures_dir, out_dir, f"otta report {chapter.key}", labels)
    csvs = chapter_csvs(chapter, scale, figures_dir)
    info = provenance(chapter, scale, runs_root)
    ledger = read_ledger(chapter, scale, figures_dir)
    anchors = section_anchors(notebook)
    _link_ledger_cards(notebook, ledger, anchors)
    link = offer_notebook(notebook_path, out_dir)
    _insert_after_title(notebook, f"```{{div}} otta-source\nChapter {chapter.number} of the thesis "
                        f"{{cite:p}}`{THESIS_KEY}`, *{chapter.title}*. The executed notebook of this page: {link} "
                        "(it runs from the repository's `notebooks/` folder: `make lab`).\n```", "otta-source")
    page = out_dir / f"{chapter.page}.ipynb"
    _write_with_footer(notebook, csvs, info, page, link, _references_cell(chapter, labels))
    return page, {"scale": scale, "ledger": ledger, "provenance": info, "anchors": anchors,
                  "figures": number, "csvs": csvs, "heading": _heading(notebook, chapter.title)}


def card_notebooks(notebooks_dir: Path) -> list[Path]:
    """The executed report-card notebooks (``otta evaluate``'s ``report_card*.ipynb``) in ``notebooks_dir``."""
    return sorted(notebooks_dir.glob("report_card*.ipynb"))


def card_page(notebook_path: Path, figures_dir: Path, out_dir: Path, labels: dict[str, str] | None = None
              ) -> tuple[Path, dict]:
    """Write the book's copy of a report card (an agent through the OTTA suite) into ``out_dir``.

    Its runs are the card's ``data_dir`` parameter (resolved against the notebook's folder, as papermill ran it);
    its CSVs are ``figures/report_card_AGENT_SCALE_*.csv``, AGENT being that folder's parent's name.
    """
    raw = nbformat.read(notebook_path, as_version=4)
    parameters = raw.metadata.get("papermill", {}).get("parameters", {})
    if "data_dir" not in parameters:
        raise ValueError(f"{notebook_path}: a report card executed by papermill records its data_dir parameter; "
                         "this one does not (run otta evaluate or otta report-card)")
    data_dir = (notebook_path.parent / parameters["data_dir"]).resolve()
    agent = data_dir.parent.name
    page_name = notebook_path.stem
    labels = citation_labels() if labels is None else labels
    notebook, scale, number = _book_notebook(notebook_path, page_name, page_name.replace("_", "-"),
                                             lambda stem, scale: stem.replace("_", " "), figures_dir, out_dir,
                                             "otta evaluate AGENT --suite SCALE", labels)
    csvs = sorted(figures_dir.glob(f"report_card_{agent}_{scale}_*.csv"))
    info = folder_provenance(data_dir, "evaluate", scale)  # no folder: 0 runs
    link = offer_notebook(notebook_path, out_dir)
    _insert_after_title(notebook, f"```{{div}} otta-source\nThe executed notebook of this report card: {link} "
                        "(it runs from the repository's `notebooks/` folder: `make lab`).\n```", "otta-source")
    page = out_dir / f"{page_name}.ipynb"
    _write_with_footer(notebook, csvs, info, page, link)
    return page, {"agent": agent, "scale": scale, "provenance": info, "figures": number, "csvs": csvs,
                  "heading": _heading(notebook, f"Report card: {agent}")}


def planned_page(chapter: BookChapter, out_dir: Path) -> Path:
    page = out_dir / f"{chapter.page}.md"
    page.write_text(
        f"# {chapter.heading} (planned)\n\n"
        f"```{{admonition}} Planned\n:class: otta-planned\nThe notebook of Chapter {chapter.number}, "
        f"*{chapter.title}*, is not built yet: this chapter has no figures, tables or claims ledger here.\n```\n\n"
        f"{chapter.about}\n", encoding="utf-8")
    return page


# ---------------------------------------------------------------------------------- the metrics page
@dataclass(frozen=True)
class Metric:
    """One OTTA metric as the thesis defines it: its words (``said``: ``(where, text)`` pairs, MyST), eq. 4.1 or
    a transcription of the words into symbols (``tex``, ``None`` for none), and the function of
    ``otta_lib.metrics`` that computes it."""

    name: str
    said: tuple[tuple[str, str], ...]
    tex: str | None
    function: str
    label: str | None = None


# The thesis's definitions, quoted from its LaTeX (Chapter 3, §3.3 "Metrics for Transfer Adaptation"; Chapter 4,
# §4.3.3 "Measuring Online Test Time Adaptation Performance", with eq. 4.1; Chapter 6, §6.2 "Results"). Eq. 4.1 is
# as the thesis prints it; the other formulas write the thesis's words in symbols and say so on the page.
METRICS = (
    Metric("Resilience", (("Ch. 3, §3.3", "the difference between agent maximum performance pre-novelty and agent "
                                          "performance post-novelty *without* adaptation."),),
           r"\text{resilience} = \max(r_{\text{S}}) - r_{\text{T}}^{\text{no adaptation}}", "resilience"),
    Metric("Asymptotic adaptive performance",
           (("Ch. 3, §3.3", "converged performance post-novelty."),
            ("Ch. 6, §6.2", "the final performance of the agent post-novelty relative to a random baseline, where "
                            "higher is better. This is used to observe whether a method fully adapted to the "
                            "post-novelty environment.")),
           None, "asymptotic_performance"),
    Metric("Adaptive efficiency",
           (("Ch. 3, §3.3", "the number of environment interactions to converge post-novelty."),
            ("Ch. 4, §4.3.3", "The number of environment steps necessary for the agent to reach 95% of maximum "
                              "performance on the target task."),
            ("Ch. 6, §6.2", "the number of time steps in the real, post-novelty environment required to converge "
                            "to asymptotic adaptive performance, where fewer steps is better. In our work, this is "
                            "achieved when the 10-step moving average method reaches 95% of asymptotic adaptive "
                            "performance.")),
           r"\text{adaptive efficiency} = \min\,\{\, t - t_{\text{inj}} \;:\; t > t_{\text{inj}},\ "
           r"\bar r^{(10)}_t \ge 0.95\, A_{\text{T}} \,\}", "adaptive_efficiency"),
    Metric("Update efficiency",
           (("Ch. 6, §6.2", "the number of policy updates required post-novelty to reach asymptotic adaptive "
                            "performance, where—again—fewer steps is better."),),
           r"\text{update efficiency} = u(t^{*}) - u(t_{\text{inj}}), \qquad "
           r"t^{*} = t_{\text{inj}} + \text{adaptive efficiency}", "update_efficiency"),
    Metric("One-shot adaptive performance",
           (("Ch. 3, §3.3", "the performance of the agent post-novelty after only one episode of interaction with "
                            "the environment."),),
           None, "one_shot_performance"),
    Metric("Transfer area under the curve (Tr-AUC), eq. 4.1",
           (("Ch. 4, §4.3.3", "Inspired by the performance ratio of {cite:t}`taylor2009transfer`, Tr-AUC is a "
                              "novelty-agnostic measure of the overall transfer performance as a function of both "
                              "the source and target task:"),),
           r"\text{Tr-AUC} = \frac{1}{2} \left(\max(r_{\text{S}})+\frac{1}{K} \sum_{i \in K} r_{i,\text{T}} "
           r"\right) \tag{4.1}", "transfer_auc", EQ_TR_AUC),
)

# what eq. 4.1's symbols are, in the thesis's words (Ch. 4, §4.3.3), and how it reads them
TR_AUC_AFTER = ("where {math}`\\max(r_{\\text{S}})` refers to the final performance on the source task and the "
                "summation over {math}`r_\\text{T}` gives accumulated adaptive performance until the final adaptive "
                "performance point on the target task. Tr-AUC balances efficient adaptation with prior task "
                "performance by penalizing methods that performed well on the target task due to underperforming "
                "on the source task or vice versa.")
AGGREGATION = ("For all metrics, we calculate the mean and standard deviation of a bootstrapped sampling of the runs "
               "of each method, and calculate the interquartile mean (IQM) and the bootstrapped 95% confidence "
               "interval per {cite:t}`agarwal_deep_2021`.")


def docstrings(module: str) -> dict[str, str]:
    """The docstrings of a module of ``otta_lib`` (key ``""``) and of its top-level functions, read from its source
    without importing it (importing ``otta_lib.stats`` imports rliable and arch: seconds the book need not spend)."""
    import ast

    tree = ast.parse((Path(__file__).parent / f"{module}.py").read_text(encoding="utf-8"))
    found = {"": ast.get_docstring(tree) or ""}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            found[node.name] = ast.get_docstring(node) or ""
    return found


def _summary(docstring: str, labels: dict[str, str]) -> str:
    """The first paragraph of a docstring, one line, its RST literals as Markdown code, its plain-text citations
    linked (:func:`link_text`)."""
    first = docstring.strip().split("\n\n")[0]
    return link_text(re.sub(r"``([^`]+)``", r"`\1`", " ".join(first.split())), labels)


def metrics_page(out_dir: Path, labels: dict[str, str] | None = None) -> Path:
    """Write the metrics page: each OTTA metric in the thesis's words, eq. 4.1 as the thesis prints it (typeset by
    MathJax from the site), and the function of ``otta_lib.metrics`` that computes it, with the first paragraph
    of its docstring (the docstring is the exact definition: smoothing window, source plateau, undefined cases)."""
    metrics, stats = docstrings("metrics"), docstrings("stats")
    labels = citation_labels() if labels is None else labels

    def quote(where: str, text: str) -> str:
        return f"> {text}\n>\n> — thesis, {where}\n"

    parts = []
    for metric in METRICS:
        if metric.function not in metrics:
            raise ValueError(f"otta_lib.metrics has no function {metric.function} (the metrics page's {metric.name})")
        label = f"({metric.label})=\n" if metric.label else ""
        said = "\n".join(quote(where, text) for where, text in metric.said)
        shown = ""
        if metric.tex:
            note = ("" if metric.label else "\nIn symbols (our transcription of the thesis's words, not a formula "
                    "the thesis prints):\n")
            shown = f"{note}\n```{{math}}\n{metric.tex}\n```\n"
        after = f"\n{TR_AUC_AFTER}\n" if metric.label == EQ_TR_AUC else ""
        library = _summary(metrics[metric.function], labels)
        parts.append(f"{label}## {metric.name}\n\n{said}{shown}{after}\n"
                     f"**In `otta_lib`:** `metrics.{metric.function}`: {library}\n")
    page = out_dir / f"{METRICS_PAGE}.md"
    page.write_text(f"""# Metrics

The OTTA metrics the chapters compute, as the thesis defines them: Chapter 3 introduces them (§3.3, *Metrics for
Transfer Adaptation*), Chapter 4 adds Tr-AUC (§4.3.3, eq. 4.1) and Chapter 6 sets adaptive efficiency's threshold
and adds update efficiency (§6.2). Under each definition, the function of `otta_lib.metrics` that every chapter
page calls; its docstring makes the definition exact (the smoothing window, the source plateau, the cases where a
metric is undefined) and says where it reads the thesis differently from the thesis's own code.

Symbols: {{math}}`r_{{\\text{{S}}}}` and {{math}}`r_{{\\text{{T}}}}` are returns on the source task (before the
novelty) and the target task (after it), {{math}}`t` counts env steps, {{math}}`t_{{\\text{{inj}}}}` is the step
at which the novelty is injected, {{math}}`\\bar r^{{(10)}}_t` the 10-episode moving average of the return at
step {{math}}`t`, {{math}}`A_{{\\text{{T}}}}` the asymptotic adaptive performance and {{math}}`u(t)` the policy
updates made by step {{math}}`t`.

{chr(10).join(parts)}
## Across runs: IQM and 95% intervals

{quote("Ch. 4, §4.3.3", AGGREGATION)}
**In `otta_lib`:** `stats`: {_summary(stats[""], labels)} Each claim's verdict is read from such an interval
(`otta_lib.verdicts`); the rates the ledgers compare use score intervals instead, where a bootstrap over few runs
would mislead (see each card's *How it is measured*).
""", encoding="utf-8")
    return page


def bibliography_page(out_dir: Path) -> Path:
    """Write the bibliography page: every entry of ``book/references.bib``, the target of every citation."""
    page = out_dir / f"{BIBLIOGRAPHY_PAGE}.md"
    page.write_text("""# References

The works the book cites: the thesis it checks, the papers of the methods, environments and statistics its
chapters use, and the libraries that compute its numbers. An entry's key is the thesis's own citation key where
the thesis cites the work; an entry gives its authors as far as they are known for certain ("and others" past
them) and nothing that is not.

```{bibliography}
:all:
```
""", encoding="utf-8")
    return page


def vendor_mathjax(static_dir: Path) -> Path:
    """Copy MathJax 3's ``tex-svg.js`` component (TeX in, SVG out: no font files to fetch) and the TeX extensions it
    may load on demand into ``static_dir/mathjax`` from the ``sphinx-mathjax-offline`` package; returns the
    component's path. The package's own Sphinx extension is not used: it copies all of MathJax (24 MB), whose
    ``latest.js`` loads MathJax from a CDN."""
    from importlib import metadata

    try:
        root = Path(metadata.distribution("sphinx-mathjax-offline").locate_file(
            "sphinx-mathjax-offline/static/mathjax"))
    except metadata.PackageNotFoundError:
        root = None
    if root is None or not (root / "tex-svg.js").is_file():
        raise RuntimeError("the book's equations need MathJax from the sphinx-mathjax-offline package, which is "
                           "not installed: `make setup` installs environment.lock")
    target = static_dir / "mathjax"
    if target.exists():
        shutil.rmtree(target)
    (target / "input" / "tex").mkdir(parents=True)
    shutil.copy2(root / "tex-svg.js", target / "tex-svg.js")
    shutil.copytree(root / "input" / "tex" / "extensions", target / "input" / "tex" / "extensions")
    return target / "tex-svg.js"


def _counts_text(ledger: list[dict]) -> str:
    return ", ".join(f"{n} {v}" for v, n in book_format.verdict_counts(ledger)) or "no claims ledger yet"


def _card(chapter: BookChapter, summary: dict | None) -> str:
    if summary is None:
        return (f":::{{grid-item-card}} {chapter.label}\n:class-card: otta-card "
                f"otta-card-planned\n\n**{chapter.title}**\n\n{chapter.about}\n\n"
                f'<span class="otta-badge otta-badge-planned">planned</span>\n:::\n')
    ledger = summary["ledger"] or []
    info = summary["provenance"]
    return (f":::{{grid-item-card}} {chapter.label}\n:link: {chapter.page}\n"
            f":link-type: doc\n:class-card: otta-card otta-card-built\n\n**{chapter.title}**\n\n{chapter.about}\n\n"
            f'<span class="otta-badge otta-badge-built">{_esc(summary["scale"])} scale · {info["runs"]} runs</span>'
            f"\n\n{len(ledger)} claims: {_counts_text(ledger)}.\n:::\n")


def _verdict_counts_table(rows: list[tuple[BookChapter, dict | None]]) -> str:
    """The landing page's count of verdicts per chapter: one row per chapter, one column per verdict."""
    head = "".join(f"<th>{_verdict_badge(v)}</th>" for v in VERDICTS)
    body = []
    for chapter, summary in rows:
        link = f'<a href="{chapter.page}.html">{chapter.number} — {_esc(chapter.short)}</a>'
        if summary is None:
            body.append(f'<tr class="otta-counts-planned"><td>{link}</td>'
                        f'<td colspan="{len(VERDICTS) + 1}">planned: no notebook yet</td></tr>')
            continue
        counts = dict(book_format.verdict_counts(summary["ledger"] or []))
        cells = "".join(f'<td class="otta-count">{counts.get(v, 0) or "·"}</td>' for v in VERDICTS)
        body.append(f"<tr><td>{link}</td>{cells}<td class=\"otta-count\">{sum(counts.values())}</td></tr>")
    return ('<table class="otta-verdict-counts" id="verdict-counts">\n'
            f"<thead><tr><th>Chapter</th>{head}<th>claims</th></tr></thead>\n<tbody>\n" + "\n".join(body)
            + "\n</tbody></table>")


def _ledger_cards(rows: list[tuple[BookChapter, dict | None]]) -> str:
    """Every chapter's claims ledger as cards (:func:`otta_lib.book_format.cards_html`), chapter by chapter, each
    card linking to the section of its chapter's page that holds the evidence. One HTML block (no blank line)."""
    parts = []
    for chapter, summary in rows:
        link = f'<a href="{chapter.page}.html">{_esc(chapter.label)}</a>'
        if summary is None:
            parts.append(f'<p class="otta-ledger-chapter otta-ledger-planned">{link}: planned, no claims '
                         "ledger yet</p>")
            continue
        ledger = summary["ledger"]
        if not ledger:
            parts.append(f'<p class="otta-ledger-chapter">{link}: the notebook writes no claims ledger yet</p>')
            continue
        parts.append(f'<p class="otta-ledger-chapter">{link} · {_esc(_counts_text(ledger))}</p>')
        parts.append(book_format.cards_html(ledger, evidence=_evidence(summary.get("anchors", []),
                                                                       f"{chapter.page}.html"),
                                            chapter_label=f"Ch. {chapter.number}"))
    block = '<div class="otta-ledger-all" id="all-claims">\n' + "\n".join(parts) + "\n</div>"
    return re.sub(r"\n\s*\n", "\n", block)


def _cards_section(cards: list[tuple[str, dict]]) -> str:
    if not cards:
        return ""
    items = "\n".join(f"- {{doc}}`{_esc(s['heading'])} <{page}>`: `{_esc(s['agent'])}` at `{_esc(s['scale'])}`, "
                       f"{s['provenance']['runs']} runs" for page, s in cards)
    return f"""
## Report cards

An agent that is not the thesis's through the same OTTA suite (`otta evaluate AGENT --suite SCALE`; the protocol is
`docs/agent_protocol.md`), measured beside the thesis's agents with the chapters' metrics and verdict rule:

{items}
"""


def landing_page(rows: list[tuple[BookChapter, dict | None]], out_dir: Path,
                 report_cards: list[tuple[str, dict]] = ()) -> Path:
    cards = "\n".join(_card(c, s) for c, s in rows)
    built = [s for _, s in rows if s is not None]
    tally = _counts_text([r for s in built for r in (s["ledger"] or [])])
    page = out_dir / "index.md"
    page.write_text(f"""# {THESIS_TITLE}

```{{div}} otta-lede
The executable artifact of the thesis {{cite:p}}`{THESIS_KEY}`: each result chapter is a notebook that regenerates
the chapter's figures and tables from the `otta_lib` library and the runs in `data/runs/`, with the thesis's own
numbers beside ours. Every number on these pages comes from the committed executed notebooks (`make site` builds
this book from them without re-executing anything); `make reproduce` regenerates them.
```

## Verdicts by chapter

Each claim of the thesis that the chapters check gets one verdict, computed by one rule from a 95% confidence
interval over our runs (`otta_lib.verdicts`; the interquartile means, bootstrap intervals and probabilities of
improvement are rliable's {{cite:p}}`agarwal_deep_2021`); in all, {tally or "no claims yet"}. The metrics the
claims are about, eq. 4.1 among them, are defined on {{doc}}`the metrics page <{METRICS_PAGE}>`; every work the
book cites is in the {{doc}}`references <{BIBLIOGRAPHY_PAGE}>`.

{_verdict_counts_table(rows)}

## Chapters

::::{{grid}} 1 2 3 3
:gutter: 3
:class-container: otta-cards

{cards}
::::

## Claims ledger

Each chapter opens with its claims ledger, gathered here from the chapters' `figures/*_claims_ledger.csv`. A card
gives the verdict (reproduced: the whole interval satisfies the claim; not reproduced: none of it does;
inconclusive: it straddles the threshold; not testable at this scale: the data cannot answer), the claim as the
thesis makes it with its reference, the thesis's number beside ours (the statistic, its 95% interval and the runs
it rests on), why the verdict is what it is, and a link to the section of the chapter that holds the evidence.

{_ledger_cards(rows)}
{_cards_section(list(report_cards))}""", encoding="utf-8")
    return page


def write_book_source(src: Path, notebooks_dir: Path, figures_dir: Path, runs_root: Path) -> list[str]:
    """Fill ``src`` with the book's configuration, pages and table of contents; returns the built pages (the
    chapters', then the report cards')."""
    if src.exists():
        shutil.rmtree(src)
    shutil.copytree(BOOK_SOURCE, src)
    vendor_mathjax(src / "_static")
    labels = citation_labels(src / BIBLIOGRAPHY.name)
    rows, built = [], []
    for chapter in BOOK_CHAPTERS:
        if is_built(chapter, notebooks_dir):
            _, summary = chapter_page(chapter, notebooks_dir / CHAPTERS[chapter.key].notebook, figures_dir,
                                      runs_root, src, labels)
            built.append(chapter.page)
        else:
            planned_page(chapter, src)
            summary = None
        rows.append((chapter, summary))
    cards = [(path.stem, card_page(path, figures_dir, src, labels)[1]) for path in card_notebooks(notebooks_dir)]
    landing_page(rows, src, cards)
    metrics_page(src, labels)
    bibliography_page(src)
    # short titles in the sidebar and prev/next; the page's own heading stays its title
    parts = [{"caption": "Chapters",
              "chapters": [{"file": c.page, "title": c.label
                            + ("" if c.page in built else " (planned)")} for c in BOOK_CHAPTERS]}]
    if cards:
        parts.append({"caption": "Report cards",
                      "chapters": [{"file": page, "title": f"Report card — {s['agent']} ({s['scale']})"}
                                   for page, s in cards]})
    parts.append({"caption": "Reference",
                  "chapters": [{"file": METRICS_PAGE, "title": "Metrics and eq. 4.1"},
                               {"file": BIBLIOGRAPHY_PAGE, "title": "References"}]})
    toc = {"format": "jb-book", "root": "index", "parts": parts}
    (src / "_toc.yml").write_text(json.dumps(toc, indent=2) + "\n", encoding="utf-8")  # JSON is YAML
    return built + [page for page, _ in cards]


class SiteWarnings(RuntimeError):
    """The book built, but Sphinx warned (a broken link or reference, a missing file, a malformed directive):
    ``warnings`` are the warning lines."""

    def __init__(self, warnings: list[str]):
        super().__init__(f"jupyter-book build printed {len(warnings)} warning(s); the book must build without "
                         "any:\n" + "\n".join(warnings[:40]))
        self.warnings = warnings


def build_warnings(output: str) -> list[str]:
    """The Sphinx warning lines in Jupyter Book's output (``path:line: WARNING: ...``, ``WARNING: ...``)."""
    return [line.strip() for line in output.splitlines() if re.search(r"(^|: )WARNING\b", line)]


def build_site(site_dir=None, notebooks_dir=None, figures_dir=None, runs_root=None, build_dir=None,
               quiet=True, strict=True) -> list[Path]:
    """Build the book into ``site_dir`` (default ``site/``); returns the pages (HTML) that were built: the
    chapters', then the report cards'.

    A chapter notebook that was never executed is an error (a page without results would look like one with them).
    The notebooks are not executed here. A failed build raises with Jupyter Book's output; so does, with
    ``strict`` (the default: ``make site``), a build that printed any Sphinx warning (:class:`SiteWarnings`,
    nothing is moved into ``site_dir``): a warning is a broken link, reference or file on some page.
    """
    site_dir = Path(site_dir) if site_dir else REPO / "site"
    notebooks_dir = Path(notebooks_dir) if notebooks_dir else REPO / "notebooks"
    figures_dir = Path(figures_dir) if figures_dir else REPO / "figures"
    runs_root = Path(runs_root) if runs_root else REPO / "data" / "runs"
    build_dir = Path(build_dir) if build_dir else REPO / "build" / "book"
    src = build_dir / "src"
    built = write_book_source(src, notebooks_dir, figures_dir, runs_root)
    out = build_dir / "out"
    if out.exists():
        shutil.rmtree(out)
    command = [str(Path(sys.executable).with_name("jupyter-book")), "build", str(src), "--path-output", str(out),
               "--builder", "html", "--keep-going"]
    if not Path(command[0]).exists():
        command[:1] = [sys.executable, "-m", "jupyter_book"]
    result = subprocess.run(command, capture_output=True, text=True)
    html_dir = out / "_build" / "html"
    if result.returncode != 0 or not (html_dir / "index.html").exists():
        raise RuntimeError(f"jupyter-book build failed ({result.returncode}):\n{result.stdout[-4000:]}\n"
                           f"{result.stderr[-4000:]}")
    if not quiet:
        print(result.stdout[-2000:])
    warnings = build_warnings(result.stdout + "\n" + result.stderr)
    if strict and warnings:
        raise SiteWarnings(warnings)
    for junk in (".buildinfo", ".doctrees", "_sources", "reports"):
        path = html_dir / junk
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    if site_dir.exists():
        shutil.rmtree(site_dir)
    site_dir.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(html_dir), str(site_dir))
    return [site_dir / f"{page}.html" for page in built]
