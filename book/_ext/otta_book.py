"""Sphinx extension of the otta book: keeps every page free of requests to anything outside the built site.

Jupyter Book 1.x always loads sphinx-thebe, which writes the address of thebe on a CDN into every page (fetched
only when a reader launches live code, which this book never offers). Dropping its scripts from each page leaves
nothing in the pages that points off the machine.

It numbers no figures: `otta site` numbers them per chapter page ("Fig. 4.2 (ours)" in each caption), and
sphinx-jupyterbook-latex switches Sphinx's numfig on, which would number them across the whole book.

It loads on every page only the book's own scripts: Jupyter Book 1.x adds every ``.js`` file under the static
folders to every page, but MathJax's (``_static/mathjax/``) are for Sphinx to add to the pages with equations, and
the search page's for that page alone.

It labels the bibliography's entries as the text cites them ("Hafner et al., 2021"; a work without an author by
its title), where the "plain" style numbers them: the pybtex style ``otta`` (``bibtex_default_style``).

And it gives search its snippets offline. Sphinx's search shows a snippet of each result by fetching the result's
page, which a page opened from ``file://`` cannot do ("Failed to fetch"); the book switches that off
(``html_show_search_summary: false``) and this extension writes, once the pages are built, the text a reader sees
on each page (its article, without the code cells' sources) with the offsets of its sections into
``_static/otta-search-text.js``, which the search page alone loads with ``otta-search.js`` to show the snippet.
"""

from __future__ import annotations

import html.parser
import json
import re
from collections import Counter
from pathlib import Path

SEARCH_TEXT = "otta-search-text.js"
SEARCH_SCRIPT = "otta-search.js"
# HTML elements that end a line of text: their text never runs into the next element's
BLOCKS = {"p", "div", "li", "td", "th", "tr", "table", "h1", "h2", "h3", "h4", "h5", "h6", "section", "br", "dt",
          "dd", "dl", "ul", "ol", "pre", "figure", "figcaption", "details", "blockquote", "caption", "article"}
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


def _is_thebe(script) -> bool:
    filename = getattr(script, "filename", script) or ""
    body = (getattr(script, "attributes", None) or {}).get("body", "") or ""
    return "thebe" in str(filename) or "THEBE_JS_URL" in body or "thebe" in body


def drop_thebe(app, pagename, templatename, context, doctree):
    scripts = context.get("script_files")
    if scripts is not None:
        context["script_files"] = [s for s in scripts if not _is_thebe(s)]


def no_numfig(app, config):
    config.numfig = False


def own_scripts(app, config):
    """Keep in ``html_js_files`` (every page's scripts) each of the book's scripts once, and neither MathJax's
    files nor the search page's (:func:`search_assets`)."""
    kept, seen = [], set()
    for entry in config.html_js_files:
        name = entry[0] if isinstance(entry, (tuple, list)) else entry
        if name.startswith("mathjax/") or name in (SEARCH_TEXT, SEARCH_SCRIPT) or name in seen:
            continue
        seen.add(name)
        kept.append(entry)
    config.html_js_files = kept


def register_bibliography_style():
    """Register the pybtex formatting style ``otta``: the "plain" style with each entry labelled as an
    author-year citation of it reads ("Schulman et al., 2017", "Raileanu and Rocktäschel, 2020", a work without
    an author by its title, a letter after the year where two labels would be the same) and titles as written."""
    from pybtex.plugin import register_plugin
    from pybtex.richtext import Text
    from pybtex.style.formatting.plain import Style as Plain
    from pybtex.style.labels import BaseLabelStyle
    from pybtex.style.template import field, sentence

    def plain(latex: str) -> str:
        return Text.from_latex(latex).render_as("text")

    class AuthorYearLabels(BaseLabelStyle):
        def format_labels(self, sorted_entries):
            labels = [self.label(entry) for entry in sorted_entries]
            repeated, used = Counter(labels), Counter()
            for label in labels:
                if repeated[label] > 1:
                    used[label] += 1
                    label = f"{label}{'abcdefghijklmnopqrstuvwxyz'[used[label] - 1]}"
                yield label

        @staticmethod
        def label(entry) -> str:
            year = entry.fields.get("year", "n.d.")
            people = entry.persons.get("author", [])
            surnames = [plain(" ".join(p.last_names)) for p in people]
            if not surnames:
                return f"{plain(entry.fields.get('title', entry.key))}, {year}"
            if len(surnames) == 1:
                names = surnames[0]
            elif len(surnames) == 2 and surnames[1] != "others":  # BibTeX's "and others" is a person named others
                names = f"{surnames[0]} and {surnames[1]}"
            else:
                names = f"{surnames[0]} et al."
            return f"{names}, {year}"

    class AuthorYearStyle(Plain):
        default_label_style = AuthorYearLabels

        def format_title(self, e, which_field, as_sentence=True):
            # titles as the works print them: "plain" lowercases every word but the first
            title = field(which_field)
            return sentence[title] if as_sentence else title

    register_plugin("pybtex.style.formatting", "otta", AuthorYearStyle, force=True)


class PageText(html.parser.HTMLParser):
    """The text of a built page's ``<article>`` as a reader sees it, whitespace collapsed, without scripts,
    styles, heading permalinks ("#"), the code cells' sources and the toggles that fold them, an equation as its
    TeX without MathJax's delimiters; ``sections`` maps each ``<section id>`` to its ``[start, end)`` offsets in
    ``text``."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.parts: list[str] = []
        self.length = 0
        self.sections: dict[str, list[int]] = {}
        self._open: list[str | None] = []  # per open <section>: its id
        self._in_article = 0
        self._skip: tuple[str, int] | None = None  # (tag, depth) of the element being skipped
        self._math: list[bool] = []  # per open element: whether it is an equation (class "math")

    @staticmethod
    def _skipped(tag: str, attrs: dict) -> bool:
        classes = set((attrs.get("class") or "").split())
        return (tag in ("script", "style", "summary", "button") or "headerlink" in classes
                or "cell_input" in classes)

    def _emit(self, text: str) -> None:
        text = re.sub(r"\s+", " ", text)
        if not text or (text == " " and (not self.parts or self.parts[-1].endswith(" "))):
            return
        if text.startswith(" ") and self.parts and self.parts[-1].endswith(" "):
            text = text[1:]
        self.parts.append(text)
        self.length += len(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if self._skip is not None:
            if tag == self._skip[0] and tag not in VOID:
                self._skip = (tag, self._skip[1] + 1)
            return
        if tag == "article":
            self._in_article += 1
        if not self._in_article:
            return
        if self._skipped(tag, attrs) and tag not in VOID:
            self._skip = (tag, 1)
            return
        if tag in BLOCKS:
            self._emit(" ")
        if tag not in VOID:
            self._math.append("math" in (attrs.get("class") or "").split())
        if tag == "section":
            ident = attrs.get("id")
            self._open.append(ident)
            if ident:
                self.sections[ident] = [self.length, self.length]

    def handle_endtag(self, tag):
        if self._skip is not None:
            if tag == self._skip[0]:
                depth = self._skip[1] - 1
                self._skip = (tag, depth) if depth else None
            return
        if not self._in_article:
            return
        if tag not in VOID and self._math:
            self._math.pop()
        if tag == "section" and self._open:
            ident = self._open.pop()
            if ident:
                self.sections[ident][1] = self.length
        if tag in BLOCKS:
            self._emit(" ")
        if tag == "article":
            self._in_article -= 1

    def handle_data(self, data):
        if self._in_article and self._skip is None:
            if any(self._math):  # Sphinx writes \(...\) and \[...\] for MathJax to find
                data = re.sub(r"^\s*\\[(\[]|\\[)\]]\s*$", " ", data)
            self._emit(data)

    @property
    def text(self) -> str:
        return "".join(self.parts)


def page_text(path: Path) -> dict:
    """``{"text": ..., "sections": {id: [start, end]}}`` of a built page (:class:`PageText`)."""
    parser = PageText()
    parser.feed(path.read_text(encoding="utf-8"))
    parser.close()
    return {"text": parser.text, "sections": parser.sections}


def search_assets(app, pagename, templatename, context, doctree):
    """The search page, and it alone, loads the page texts and the script that shows a snippet of each result."""
    if pagename == "search":
        app.add_js_file(SEARCH_TEXT)
        app.add_js_file(SEARCH_SCRIPT)


def write_search_text(app, exception):
    """Write ``_static/otta-search-text.js``: the text of every built page, by document name (what Sphinx's
    search results link to), as ``window.OTTA_SEARCH_TEXT``."""
    if exception is not None or app.builder.format != "html":
        return
    outdir = Path(app.outdir)
    pages = {}
    for docname in sorted(app.env.found_docs):
        path = outdir / f"{docname}{app.builder.out_suffix}"
        if path.is_file():
            pages[docname] = page_text(path)
    body = json.dumps(pages, ensure_ascii=False, separators=(",", ":"))
    (outdir / "_static" / SEARCH_TEXT).write_text(
        "// The text of each page of the book, for the snippets of search results (written by book/_ext).\n"
        f"window.OTTA_SEARCH_TEXT = {body};\n", encoding="utf-8")


def setup(app):
    register_bibliography_style()
    app.connect("config-inited", own_scripts, priority=100)  # before Sphinx reads html_js_files (priority 800)
    app.connect("config-inited", no_numfig, priority=900)
    app.connect("html-page-context", drop_thebe, priority=900)
    app.connect("html-page-context", search_assets)
    app.connect("build-finished", write_search_text)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
