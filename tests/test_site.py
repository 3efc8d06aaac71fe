"""The book (`make site`) built from the committed executed notebooks and read in headless Chromium.

One module-scoped build (Jupyter Book, about a minute here) and one Chromium driven over the DevTools protocol on a
loopback HTTP server. Chromium runs with every host but 127.0.0.1 unresolvable, and every request it makes is
logged: a page that asks for anything outside the site fails, and so does any http(s) address left in the built
HTML, JS or CSS (XML namespace names and comments excepted; the vendored MathJax is read whole, against the list
of the addresses it is known to hold, none of which it is let fetch), or an error on a page's console. The search
page is also opened from ``file://``, as a reader who opens ``site/index.html`` does. Screenshots of the figures
are checked for content (pixel spread), and of each page written beside the test's temporary folder
(``OTTA_SITE_SCREENSHOTS=DIR`` keeps them in DIR; ``figures/site/`` holds the committed ones).
"""

from __future__ import annotations

import base64
import csv
import functools
import html.parser
import http.server
import io
import json
import os
import re
import shutil
import socketserver
import subprocess
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import nbformat
import numpy as np
import pytest
from PIL import Image

from otta_lib import book_format
from otta_lib.reports import CHAPTERS, REPO
from otta_lib.site import (BIBLIOGRAPHY, BOOK_CHAPTERS, EQ_TR_AUC, METRICS, THESIS_KEY, THESIS_TITLE, SiteWarnings,
                           build_site, card_notebooks, chapter_csvs, chapter_works, citation_labels, cite_id,
                           is_built, notebook_scale)
from otta_lib.verdicts import VERDICTS

CHROMIUM = shutil.which("chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-extensions", "--disable-default-apps", "--mute-audio", "--hide-scrollbars",
                  # nothing but loopback resolves: a request off the machine cannot leave it, and is logged below
                  "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
                  "--remote-debugging-port=0", "--window-size=1400,900"]
WIDTH = 1400  # the reader's desktop width of issue 38: the 772 px text column beside the sidebars
NOTEBOOKS = REPO / "notebooks"
FIGURES = REPO / "figures"
BUILT = [c for c in BOOK_CHAPTERS if is_built(c, NOTEBOOKS)]
PLANNED = [c for c in BOOK_CHAPTERS if not is_built(c, NOTEBOOKS)]
CARDS = card_notebooks(NOTEBOOKS)


def _card_csvs(card: Path) -> list[Path]:
    """A report card's CSVs, from its own papermill parameters (the agent is its data folder's parent)."""
    parameters = nbformat.read(card, as_version=4).metadata["papermill"]["parameters"]
    agent = Path(parameters["data_dir"]).parent.name
    return sorted(FIGURES.glob(f"report_card_{agent}_{parameters['scale']}_*.csv"))

# http(s) names that are identifiers, never fetched: XML namespaces of inline SVG/MathML (and SSML, MathJax's speech)
NAMESPACES = re.compile(r"https?://www\.w3\.org/(2000/svg|1999/xlink|1999/xhtml|1998/Math/MathML|XML/1998/namespace"
                        r"|2001/10/synthesis)")
# the one address in a string of vendored JS: pydata-sphinx-theme's console hint for its version switcher, which
# this book does not configure (the text of a message, never a request)
ALLOWED = {"https://pydata-sphinx-theme.readthedocs.io/en/stable/user_guide/version-dropdown.html"}
# MathJax 3.2.2's tex-svg.js, read whole (it is minified: one line, where "//" in a string would end the scan's
# comment stripping), holds these addresses besides namespaces. Its context menu's "About" links to mathjax.org; the
# speech rule engine's defaults point at a CDN for its locale data and an XPath polyfill, loaded only by the
# accessibility explorer, which only the context menu turns on. The book switches the menu off
# (mathjax3_config.options.enableMenu), and the metrics page checks that MathJax requests nothing off the site.
MATHJAX = "_static/mathjax/tex-svg.js"
MATHJAX_ADDRESSES = {"https://www.mathjax.org", "https://cdn.jsdelivr.net/npm/speech-rule-engine@",
                     "https://cdn.jsdelivr.net/npm/sre-mathmaps-ie@",
                     "https://cdn.jsdelivr.net/npm/wicked-good-xpath@1.3.0/dist/wgxpath.install.js"}
E_NOTATION = re.compile(r"\d[eE][+-]?\d")


def _strip_comments(text: str, suffix: str) -> str:
    """A JS or CSS file without its comments (licence headers name their project's site); strings stay."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    if suffix == ".js":
        # a // comment starts a line or follows a space, a semicolon or a brace; "https://" follows a colon
        text = re.sub(r"(^|[\s;{}])//[^\n]*", r"\1", text)
    return text


def external_urls(site: Path) -> dict[str, set[str]]:
    """Every absolute http(s) (or protocol-relative) address in the site's HTML, JS and CSS, by file; MathJax's
    ``tex-svg.js`` is read whole and its known addresses (:data:`MATHJAX_ADDRESSES`) left out."""
    found = {}
    for path in site.rglob("*"):
        if path.suffix not in (".html", ".js", ".css") or not path.is_file():
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        vendored = path.relative_to(site).as_posix() == MATHJAX
        if vendored:
            for address in MATHJAX_ADDRESSES:
                assert address in text, f"{MATHJAX} no longer holds {address}: update MATHJAX_ADDRESSES"
                text = text.replace(address, " ")
        elif path.suffix in (".js", ".css"):
            text = _strip_comments(text, path.suffix)
        text = NAMESPACES.sub(" ", text)
        urls = {u for u in re.findall(r"https?://[^\s\"'`<>)\\]+", text) if u not in ALLOWED}
        # protocol-relative loads: src="//cdn..." or url(//cdn...)
        urls |= set(re.findall(r"""(?:src|href)\s*=\s*["'](//[^"']+)""", text))
        urls |= set(re.findall(r"""url\(\s*["']?(//[^"')]+)""", text))
        if urls:
            found[str(path.relative_to(site))] = urls
    return found


# ------------------------------------------------------------------------------------------- the DevTools driver
class Browser:
    """Headless Chromium over the DevTools protocol: every request, console message and exception is recorded."""

    def __init__(self, profile: Path):
        import websocket

        self.proc = subprocess.Popen([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.exists() and port_file.read_text().strip()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"chromium did not start: {self.proc.stderr.read()[-2000:]}")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=10).read())
        page = next(t for t in targets if t["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=30, suppress_origin=True)
        self.next_id = 0
        self.requests, self.errors, self.events = [], [], []
        for domain in ("Page", "Network", "Runtime", "Log"):
            self.call(f"{domain}.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=900, deviceScaleFactor=1, mobile=False)

    def _handle(self, message: dict) -> None:
        method, params = message.get("method"), message.get("params", {})
        if method == "Network.requestWillBeSent":
            self.requests.append(params["request"]["url"])
        elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            self.errors.append("console: " + " ".join(str(a.get("value", a.get("description", "")))
                                                      for a in params.get("args", [])))
        elif method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            self.errors.append("exception: " + details.get("exception", {}).get("description", details["text"]))
        elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
            self.errors.append(f"log: {params['entry']['text']} {params['entry'].get('url', '')}")
        elif method == "Network.loadingFailed" and not params.get("canceled"):
            self.errors.append(f"failed load: {params.get('errorText')}")
        elif method:
            self.events.append(method)

    def call(self, method: str, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self._handle(message)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression[:80]}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def open(self, url: str, settle: float = 0.4) -> None:
        self.events.clear()
        self.call("Page.navigate", url=url)
        deadline = time.monotonic() + 30
        while "Page.loadEventFired" not in self.events:
            assert time.monotonic() < deadline, f"{url} did not load"
            self.ws.settimeout(max(0.1, deadline - time.monotonic()))
            self._handle(json.loads(self.ws.recv()))
        self.ws.settimeout(30)
        time.sleep(settle)
        self.evaluate("1")  # drain what arrived meanwhile

    def wait_for(self, expression: str, timeout: float = 15):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.2)
        return self.evaluate(expression)

    def screenshot(self, clip: dict | None = None, height: int | None = None) -> Image.Image:
        """The viewport (``height`` px tall if given), or ``clip`` (page coordinates) of it, as an RGB image."""
        if height:
            self.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=height, deviceScaleFactor=1,
                      mobile=False)
        params = {"format": "png"}
        if clip:
            params["clip"] = {**clip, "scale": 1}
        try:
            data = self.call("Page.captureScreenshot", **params)["data"]
        finally:
            if height:
                self.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=900, deviceScaleFactor=1,
                          mobile=False)
        return Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB")

    def figure_shot(self, index: int) -> tuple[Image.Image, str]:
        """The ``index``-th figure scrolled into view and shot as the reader sees it; returns it and its src."""
        box = self.evaluate(f"""(() => {{
          const img = document.querySelectorAll('figure.otta-figure img')[{index}];
          img.scrollIntoView({{block: 'start'}});
          const r = img.getBoundingClientRect();
          return {{x: r.left + scrollX, y: r.top + scrollY, width: r.width,
                   height: Math.min(r.height, innerHeight - Math.max(r.top, 0)), src: img.getAttribute('src'),
                   full: r.height}};
        }})()""")
        time.sleep(0.1)
        clip = {k: box[k] for k in ("x", "y", "width", "height")}
        return self.screenshot(clip=clip), box["src"], box["full"]

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The book built from the committed notebooks, figures and run data, as `make site` builds it."""
    tmp = tmp_path_factory.mktemp("book")
    pages = build_site(tmp / "site", build_dir=tmp / "build")
    return tmp / "site", pages


@pytest.fixture(scope="module")
def served(site):
    root, _ = site
    handler = functools.partial(_QuietHandler, directory=str(root))
    server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    assert CHROMIUM, "the site test needs Debian's chromium: `make test` installs it (apt-get install chromium)"
    chrome = Browser(tmp_path_factory.mktemp("chromium-profile"))
    yield chrome
    chrome.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    keep = os.environ.get("OTTA_SITE_SCREENSHOTS")
    out = Path(keep) if keep else tmp_path_factory.mktemp("screenshots")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _visit(browser: Browser, base: str, page: str) -> dict:
    """Open a page; returns what the reader would see, and fails on requests off the site or console errors."""
    browser.requests.clear()
    browser.errors.clear()
    browser.open(f"{base}/{page}")
    off_site = [u for u in browser.requests if not u.startswith((base + "/", "data:", "blob:", "about:"))]
    assert not off_site, f"{page} requested outside the site: {off_site}"
    assert not browser.errors, f"{page}: {browser.errors}"
    return browser.evaluate("""(() => {
      const vis = el => el.checkVisibility ? el.checkVisibility()
                                           : !!(el.offsetWidth || el.offsetHeight || el.getClientRects().length);
      const rect = el => { const r = el.getBoundingClientRect();
        return {x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height}; };
      return {
        title: document.title,
        h1: (document.querySelector('article h1, main h1') || {}).textContent || '',
        sidebar: [...document.querySelectorAll('.bd-sidebar-primary nav a')].map(a => a.textContent.trim()),
        prev: (document.querySelector('.prev-next-area a.left-prev') || {}).href || null,
        next: (document.querySelector('.prev-next-area a.right-next') || {}).href || null,
        search: !!document.querySelector('form.bd-search, .search-button, button.search-button__button'),
        cards: [...document.querySelectorAll('.otta-card')].map(c => ({text: c.textContent.replace(/\\s+/g, ' '),
                 link: (c.querySelector('a.sd-stretched-link') || {}).href || null, planned: c.classList.contains('otta-card-planned')})),
        claims: [...document.querySelectorAll('.otta-ledger-cards .otta-claim-card')].map(c => {
                 const text = sel => ((c.querySelector(sel) || {}).innerText || '').trim();
                 const r = c.getBoundingClientRect();
                 return {verdict: text('.otta-verdict'), claim: text('.otta-claim-text'), chapter: text('.otta-claim-chapter'),
                         all: c.textContent.replace(/\\s+/g, ' '),
                         thesis: text('.otta-claim-thesis'), ours: text('.otta-claim-ours'), why: text('.otta-claim-why'),
                         evidence: (c.querySelector('.otta-claim-evidence a') || {}).href || null,
                         badgeFirst: c.querySelector('.otta-claim-head > :first-child').classList.contains('otta-verdict'),
                         width: r.width, scrolls: c.scrollWidth > c.clientWidth + 1}; }),
        ledgerChapters: [...document.querySelectorAll('.otta-ledger-all .otta-ledger-chapter')].map(p => p.innerText.trim()),
        counts: [...document.querySelectorAll('#verdict-counts tbody tr')].map(
                 tr => [...tr.querySelectorAll('td')].map(td => td.innerText.trim())),
        // every element of the article that scrolls sideways, but code blocks and tables (which scroll in their box)
        sideways: [...document.querySelectorAll('article *')].filter(el => {
                 if (el.closest('.cell_input, div.highlight, .otta-table-scroll, .output.text_html table')) return false;
                 if (el.matches('.output.text_html, .cell_output') && el.querySelector('table')) return false;
                 return el.scrollWidth > el.clientWidth + 1 && el.clientWidth > 0
                        && ['auto', 'scroll'].includes(getComputedStyle(el).overflowX); })
                 .map(el => el.tagName + '.' + el.className + ': ' + (el.innerText || '').slice(0, 80)),
        // text outputs (prose, streams) never wider than the column
        wideText: [...document.querySelectorAll('.cell_output .output.stream, .cell_output .output.text_markdown, .cell_output .output.text_plain')]
                 .filter(el => el.scrollWidth > el.clientWidth + 1).map(el => (el.innerText || '').slice(0, 80)),
        column: (document.querySelector('article') || document.body).clientWidth,
        order: [...document.querySelectorAll('article section > h2, .otta-ledger-cards, .tag_otta-provenance, .otta-provenance')]
                 .map(el => el.matches('h2') ? 'h2:' + el.textContent.replace('#', '').trim()
                                         : el.className.split(' ').find(c => c.startsWith('tag_') || c.startsWith('otta-'))),
        figures: [...document.querySelectorAll('figure.otta-figure')].map(f => {
                 const img = f.querySelector('img');
                 return {alt: img.alt, caption: (f.querySelector('figcaption') || {}).textContent || '',
                         loaded: img.complete && img.naturalWidth > 0, rect: rect(img),
                         natural: img.naturalWidth, frame: f.parentElement.clientWidth,
                         zoomable: img.classList.contains('otta-zoomable')}; }),
        images: [...document.querySelectorAll('article img')].map(i => i.complete && i.naturalWidth > 0),
        codeShown: [...document.querySelectorAll('.cell .cell_input')].filter(vis).length,
        codeCells: document.querySelectorAll('.cell.tag_hide-input').length,
        toggles: document.querySelectorAll('.cell.tag_hide-input details:not([open])').length,
        downloads: [...document.querySelectorAll('a.download')].map(a => a.getAttribute('href')),
        citations: [...document.querySelectorAll('article a[href^="bibliography.html#"]')].map(a => a.getAttribute('href')),
        eqLinks: [...document.querySelectorAll('article a[href^="metrics.html#"]')].map(a => a.getAttribute('href')),
        mathjax: [...document.scripts].some(s => (s.getAttribute('src') || '').includes('mathjax/')),
        provenance: (document.querySelector('.otta-provenance') || {}).innerText || '',
        overflow: document.documentElement.scrollWidth - document.documentElement.clientWidth,
        tables: [...document.querySelectorAll('.cell_output table')].map(t => {
                 const box = t.closest('.output, .otta-table-scroll, .cell_output');
                 return {wide: t.scrollWidth > box.clientWidth + 1, scrolls: getComputedStyle(box).overflowX}; }),
      };
    })()""")


def _nonblank(image: Image.Image) -> tuple[float, float]:
    """(grey-level standard deviation, fraction of pixels that are not near-white) of a screenshot."""
    grey = np.asarray(image.convert("L"), dtype=float)
    return float(grey.std()), float((grey < 235).mean())


def test_built_pages_name_nothing_outside_the_site(site):
    root, pages = site
    assert [p.name for p in pages] == [f"{c.page}.html" for c in BUILT] + [f"{c.stem}.html" for c in CARDS]
    assert not external_urls(root), external_urls(root)
    # no notebook sources or doctrees shipped beside the pages: the only notebooks are the executed ones offered
    # for download, each as committed
    offered = {p.name: p for p in root.rglob("*.ipynb")}
    committed = [NOTEBOOKS / CHAPTERS[c.key].notebook for c in BUILT] + CARDS
    assert set(offered) == {p.name for p in committed}, sorted(offered)
    assert all(offered[p.name].read_bytes() == p.read_bytes() for p in committed)
    assert all(p.parent.parent.name == "_downloads" for p in offered.values()) and not (root / ".doctrees").exists()


def test_every_csv_of_the_book_belongs_to_exactly_one_page():
    scales = {notebook_scale(nbformat.read(NOTEBOOKS / CHAPTERS[c.key].notebook, as_version=4))
              for c in BUILT}
    owners = {}
    for chapter in BUILT:
        nb = nbformat.read(NOTEBOOKS / CHAPTERS[chapter.key].notebook, as_version=4)
        for path in chapter_csvs(chapter, notebook_scale(nb), FIGURES):
            owners.setdefault(path.name, []).append(chapter.number)
    for card in CARDS:
        for path in _card_csvs(card):
            owners.setdefault(path.name, []).append(card.stem)
    other_scales = {"smoke", "small", "paper"} - scales
    book_csvs = {p.name for p in FIGURES.glob("*.csv")
                 if not set(p.stem.split("_")) & other_scales or p.name.startswith("report_card_")}
    assert set(owners) == book_csvs, sorted(book_csvs ^ set(owners))
    assert all(len(v) == 1 for v in owners.values()), {k: v for k, v in owners.items() if len(v) > 1}


def _ledger_csv(chapter) -> list[dict]:
    nb = nbformat.read(NOTEBOOKS / CHAPTERS[chapter.key].notebook, as_version=4)
    ledger = FIGURES / f"{CHAPTERS[chapter.key].experiment}_{notebook_scale(nb)}_claims_ledger.csv"
    with ledger.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _check_claim_cards(cards: list[dict], claims: list[dict], where: str) -> None:
    """Every ledger card shows its verdict first, the claim, the thesis's number, ours as a statistic with its n,
    and a non-empty why, and fits the column (nothing in it scrolls sideways)."""
    assert [(c["claim"], c["verdict"]) for c in cards] == [(r["claim"], r["verdict"]) for r in claims], where
    for card in cards:
        assert card["badgeFirst"] and card["verdict"] in VERDICTS, (where, card)
        # numbers as the book writes them (1,070,000 env steps), never in e-notation (1.07e+06)
        assert not E_NOTATION.search(card["all"]), (where, card["all"])
        assert card["thesis"].lower().startswith("thesis") and len(card["thesis"]) > len("Thesis") + 1, (where, card)
        assert card["ours"].lower().startswith("ours") and re.search(r"\d+(?: vs \d+)? runs?\b", card["ours"]), (where, card)
        assert card["why"].lower().startswith("why") and len(card["why"]) > 20, (where, card)
        assert not card["scrolls"] and card["width"] <= 800, (where, card)


def test_landing_page_has_a_card_per_chapter_and_the_gathered_ledger(site, served, browser, shots):
    seen = _visit(browser, served, "index.html")
    browser.screenshot(height=1800).save(shots / "landing.png")
    assert THESIS_TITLE in seen["h1"] and THESIS_TITLE[:30] in seen["title"]
    assert len(seen["cards"]) == len(BOOK_CHAPTERS)
    for chapter, card in zip(BOOK_CHAPTERS, seen["cards"]):
        assert f"Chapter {chapter.number}" in card["text"]
        if chapter in PLANNED:
            assert card["planned"] and "planned" in card["text"] and card["link"] is None
        else:
            assert not card["planned"] and card["link"].endswith(f"/{chapter.page}.html")
    # the count of verdicts per chapter at the top: one row per chapter, one column per verdict and the total
    assert [row[0] for row in seen["counts"]] == [f"{c.number} — {c.short}" for c in BOOK_CHAPTERS]
    for chapter, row in zip(BOOK_CHAPTERS, seen["counts"]):
        if chapter in PLANNED:
            assert "planned" in row[1]
            continue
        claims = _ledger_csv(chapter)
        expected = [str(sum(r["verdict"] == v for r in claims) or "·") for v in VERDICTS] + [str(len(claims))]
        assert row[1:] == expected, (chapter.key, row)
    # the same cards as the chapters', chapter by chapter, each naming its chapter
    cards = seen["claims"]
    for chapter in BUILT:
        mine = [c for c in cards if c["chapter"] == f"Ch. {chapter.number}"]
        _check_claim_cards(mine, _ledger_csv(chapter), f"landing, chapter {chapter.number}")
    assert len(cards) == sum(len(_ledger_csv(c)) for c in BUILT)
    assert all(any(t.startswith(f"Chapter {c.number} ") for t in seen["ledgerChapters"]) for c in BOOK_CHAPTERS)
    assert seen["search"] and seen["overflow"] <= 0 and not seen["sideways"], seen["sideways"]
    # the thesis and rliable cited, each linking to its entry in the bibliography; the metrics page linked
    assert {f"bibliography.html#{cite_id(k)}" for k in (THESIS_KEY, "agarwal_deep_2021")} <= set(seen["citations"])
    assert 'href="metrics.html"' in (site[0] / "index.html").read_text(encoding="utf-8")
    box = browser.evaluate("""(() => { const el = document.getElementById('all-claims');
        el.scrollIntoView({block: 'start'}); return el.getBoundingClientRect().top + scrollY; })()""")
    assert box > 0
    browser.screenshot(height=1800).save(shots / "landing_ledger.png")


@pytest.mark.parametrize("chapter", BUILT, ids=lambda c: c.key)
def test_chapter_page_reads_as_a_book_chapter(site, served, browser, shots, chapter):
    root, _ = site
    seen = _visit(browser, served, f"{chapter.page}.html")
    assert seen["title"].startswith(f"Chapter {chapter.number}") and "Notebook" not in seen["title"]
    assert seen["h1"].startswith(chapter.heading), seen["h1"]  # one name: the sidebar's label, then the title
    assert len(seen["sidebar"]) >= len(BOOK_CHAPTERS) and seen["search"]
    index = BOOK_CHAPTERS.index(chapter)
    assert seen["prev"] and seen["prev"].endswith(f"/{BOOK_CHAPTERS[index - 1].page}.html" if index else "/index.html")
    if index + 1 < len(BOOK_CHAPTERS):
        assert seen["next"] and seen["next"].endswith(f"/{BOOK_CHAPTERS[index + 1].page}.html")
    # code collapsed: every code cell hidden behind its toggle, none shown
    assert seen["codeCells"] > 3 and seen["toggles"] >= seen["codeCells"] and seen["codeShown"] == 0
    # numbered, captioned figures with alt text, each one loaded and showing something
    figures = seen["figures"]
    assert figures and all(f["loaded"] for f in figures) and all(seen["images"])
    numbers = []
    for number, figure in enumerate(figures, 1):
        # numbered as the thesis numbers its figures, marked as ours, and a sentence of what to look for that does
        # not repeat the plot's title (the alt text)
        caption = " ".join(figure["caption"].split())
        found = re.match(r"(Figs?\. " + str(chapter.number) + r"\.[0-9A-Z][0-9a-z]*(?:[–,] ?(?:\d\.)?\d+)*) \(ours\)\. (.+)",
                         caption)
        assert found and len(figure["alt"]) > 3, figure
        numbers.append(found.group(1))
        sentence = found.group(2).split(" (PDF")[0].split(" (PNG")[0]
        assert sentence.endswith(".") and len(sentence) > 30 and figure["alt"][:40] not in sentence, figure
        rect = figure["rect"]
        assert rect["width"] > 200 and rect["height"] > 50, figure
        # at >= 85% of its native width, or as wide as the column it is in (no native width beyond 2x the column's)
        assert rect["width"] >= min(0.85 * figure["natural"], figure["frame"] - 40), figure
        assert figure["natural"] <= 2 * 772 and figure["zoomable"], figure
        shot, src, full_height = browser.figure_shot(number - 1)
        spread, ink = _nonblank(shot)
        assert spread > 12 and ink > 0.02, f"{chapter.key} figure {number} looks blank ({spread:.1f}, {ink:.3f})"
        # and what is on the screen there is that figure: the source PNG scaled to its box, compared by pixel
        source = Image.open(root / urllib.parse.unquote(src)).convert("L")
        source = source.resize((shot.width, round(full_height)), Image.BILINEAR).crop((0, 0, shot.width, shot.height))
        error = np.abs(np.asarray(shot.convert("L"), float) - np.asarray(source, float)).mean()
        assert error < 25, f"{chapter.key} figure {number}: the screen differs from {src} ({error:.1f} grey levels)"
    assert len(set(numbers)) == len(numbers), numbers
    # a click enlarges a figure to its full size over the page; Escape closes it
    browser.evaluate("document.querySelector('figure.otta-figure img').click()")
    big = browser.wait_for("(() => { const i = document.querySelector('.otta-lightbox img');"
                           " return i && i.complete && i.naturalWidth ? i.getBoundingClientRect().width : 0; })()")
    assert big and big >= min(figures[0]["natural"], WIDTH - 40) - 2, big
    browser.evaluate("document.dispatchEvent(new KeyboardEvent('keydown', {key: 'Escape'}))")
    assert browser.evaluate("document.querySelector('.otta-lightbox') === null")
    # wide tables scroll inside the page; the page itself never scrolls sideways at 1400 px, nor does anything on
    # it but code and tables; no line of text output is wider than the column
    assert seen["overflow"] <= 0
    assert all(t["scrolls"] in ("auto", "scroll") for t in seen["tables"] if t["wide"])
    assert not seen["sideways"], seen["sideways"]
    assert not seen["wideText"], seen["wideText"]
    # the claims ledger as cards, one per row of the chapter's ledger CSV
    _check_claim_cards(seen["claims"], _ledger_csv(chapter), chapter.key)
    assert any(c["evidence"] for c in seen["claims"]), "no card links to its evidence"
    # provenance (the runs' commits, the settings they were trained with) ends the page, after everything else
    order = seen["order"]
    assert order.index("otta-ledger-cards") < order.index("h2:Provenance") < order.index("otta-provenance"), order
    assert order[-1] == "otta-provenance" and order.index("h2:Provenance") == max(
        i for i, o in enumerate(order) if o.startswith("h2:")), order
    assert all(i > order.index("h2:Provenance") for i, o in enumerate(order) if o == "tag_otta-provenance"), order
    # the chapter's works cited at the end of the page, each linking to its entry in the bibliography (chapter 4's
    # exploration methods among them), and eq. 4.1 linked to the metrics page wherever the page names it
    cited = set(seen["citations"])
    assert {f"bibliography.html#{cite_id(key)}" for _, key in chapter_works(chapter, citation_labels())} <= cited
    assert f"bibliography.html#{cite_id(THESIS_KEY)}" in cited
    text = (root / f"{chapter.page}.html").read_text(encoding="utf-8")
    if re.search(r"eq\. ?4\.1", text):
        assert f"metrics.html#{EQ_TR_AUC}" in seen["eqLinks"], seen["eqLinks"]
    assert not seen["mathjax"], "MathJax is loaded only by a page with equations"
    # a download link for every CSV of the chapter, each served
    nb = nbformat.read(NOTEBOOKS / CHAPTERS[chapter.key].notebook, as_version=4)
    expected = {p.name: p for p in chapter_csvs(chapter, notebook_scale(nb), FIGURES)}
    csv_links = {urllib.parse.unquote(h.rsplit("/", 1)[-1]): h for h in seen["downloads"] if h.endswith(".csv")}
    assert set(csv_links) == set(expected)
    for name, href in csv_links.items():
        assert urllib.request.urlopen(f"{served}/{href}", timeout=10).read() == expected[name].read_bytes(), name
    # the provenance footer: scale, number of runs, commit and date of the data, read from the manifests
    text = " ".join(seen["provenance"].split())
    assert f"Scale {notebook_scale(nb)}" in text and re.search(r"Runs \d+ finished runs", text), text
    assert re.search(r"Commit [0-9a-f]{10}", text) and re.search(r"Date of the data \d{4}-\d{2}-\d{2}", text), text
    browser.evaluate("scrollTo(0, 0)")
    browser.screenshot(height=1800).save(shots / f"chapter_{chapter.number}.png")
    browser.evaluate("document.querySelector('.otta-ledger-cards').scrollIntoView({block: 'start'})")
    time.sleep(0.1)
    browser.screenshot(height=1800).save(shots / f"chapter_{chapter.number}_ledger.png")


@pytest.mark.skipif(not CARDS, reason="no executed report card in notebooks/")
def test_report_card_page_follows_the_chapters(site, served, browser, shots):
    root, _ = site
    card = CARDS[0]
    seen = _visit(browser, served, f"{card.stem}.html")
    assert seen["h1"].startswith("Report card") and "Notebook" not in seen["title"]
    assert any(s.startswith("Report card") for s in seen["sidebar"]) and seen["search"]
    assert seen["prev"] and seen["prev"].endswith(f"/{BOOK_CHAPTERS[-1].page}.html")
    assert seen["codeCells"] > 3 and seen["codeShown"] == 0
    figures = seen["figures"]
    assert figures and all(f["loaded"] for f in figures)
    assert all(f["caption"].strip().startswith(f"Figure {n}.") for n, f in enumerate(figures, 1))
    assert seen["overflow"] <= 0
    csv_links = {urllib.parse.unquote(h.rsplit("/", 1)[-1]) for h in seen["downloads"] if h.endswith(".csv")}
    assert csv_links == {p.name for p in _card_csvs(card)} and csv_links
    # the provenance of the agent's own runs (data/evaluate/AGENT/SCALE), as the card's summary counts them
    text = " ".join(seen["provenance"].split())
    runs = int(re.search(r"Runs (\d+) finished runs of evaluate", text).group(1))
    parameters = nbformat.read(card, as_version=4).metadata["papermill"]["parameters"]
    assert runs == len(list((NOTEBOOKS / parameters["data_dir"]).glob("*.parquet"))) > 0, text
    browser.evaluate("scrollTo(0, 0)")
    browser.screenshot(height=1800).save(shots / f"{card.stem}.png")
    assert f'href="{card.stem}.html"' in (root / "index.html").read_text(encoding="utf-8")


@pytest.mark.parametrize("chapter", PLANNED, ids=lambda c: c.key)
def test_planned_chapter_page_says_planned(served, browser, chapter):
    seen = _visit(browser, served, f"{chapter.page}.html")
    assert seen["title"].startswith(f"Chapter {chapter.number}") and "planned" in seen["h1"]


@pytest.mark.parametrize("opened", ["http", "file"])
def test_search_finds_the_chapters_with_snippets_offline(site, served, browser, shots, opened):
    """Search, served and opened from ``file://`` (where a page cannot fetch another): results link to the
    chapters, each with a snippet of its page around the word searched for, and nothing fails on the console."""
    root, _ = site
    base = served if opened == "http" else root.resolve().as_uri()
    _visit(browser, base, "search.html?q=novelty")
    hits = browser.wait_for("""(() => { const items = [...document.querySelectorAll('#search-results li')];
        return items.length && items.every(li => li.querySelector('p.context')) && items.map(li => ({
          href: li.querySelector('a').getAttribute('href'), snippet: li.querySelector('p.context').textContent,
          marked: li.querySelectorAll('p.context .highlighted').length})); })()""")
    time.sleep(0.3)
    browser.evaluate("1")
    assert not browser.errors, browser.errors
    assert hits and any(h["href"].startswith(BUILT[0].page) for h in hits), hits
    for hit in hits:
        assert len(hit["snippet"]) > 40 and "novelt" in hit["snippet"].lower() and hit["marked"], hit
    off_site = [u for u in browser.requests if not u.startswith((base + "/", "data:", "blob:", "about:"))]
    assert not off_site, off_site
    if opened == "file":
        browser.screenshot(height=1200).save(shots / "search.png")


def test_bibliography_holds_every_work_the_book_cites(site, served, browser, shots):
    """The References page lists every entry of book/references.bib under its stable id, the thesis among them;
    every citation on every page links to one of them; every method and work a chapter names is an entry."""
    from pybtex.database import parse_file

    root, _ = site
    entries = parse_file(str(BIBLIOGRAPHY), bib_format="bibtex").entries
    seen = _visit(browser, served, "bibliography.html")
    assert seen["h1"].startswith("References") and "References" in seen["sidebar"]
    ids = set(browser.evaluate("[...document.querySelectorAll('article [id^=\"cite-\"]')].map(e => e.id)"))
    assert ids == {cite_id(key) for key in entries}, sorted(ids ^ {cite_id(key) for key in entries})
    # only what is known: no address (no url or doi field), the thesis's unknown author said so, not invented
    assert not any(field in e.fields for e in entries.values() for field in ("url", "doi"))
    assert not entries[THESIS_KEY].persons and "author" in entries[THESIS_KEY].fields["note"]
    assert entries[THESIS_KEY].fields["title"] == THESIS_TITLE
    labels = browser.evaluate("[...document.querySelectorAll('article .citation .label')].map(e => e.innerText)")
    assert "[Agarwal et al., 2021]" in [" ".join(label.split()) for label in labels], labels
    cited = []
    for page in root.glob("*.html"):
        cited += re.findall(r'href="bibliography\.html#([^"]+)"', page.read_text(encoding="utf-8"))
    assert cited and set(cited) <= ids, sorted(set(cited) - ids)
    # Table 4.1's paper column links each method's paper (the book's copy; the notebook is not changed)
    if any(c.key == "exploration" for c in BUILT):
        table = (root / "02_exploration.html").read_text(encoding="utf-8")
        assert re.search(r'<td><a class="reference internal otta-cite" href="bibliography\.html#cite-[^"]+">'
                         r"Schulman et al\. 2017</a></td>", table)
    browser.screenshot(height=1400).save(shots / "bibliography.png")


def test_equations_render_from_the_site(site, served, browser, shots):
    """The metrics page shows eq. 4.1 and the metrics' definitions, typeset by MathJax loaded from the site."""
    seen = _visit(browser, served, "metrics.html")  # fails on any request off the site or console error
    typeset = browser.wait_for("""(() => {
        const shown = [...document.querySelectorAll('mjx-container[display="true"]')];
        const eq = document.getElementById('%s').closest('section');
        const box = (eq && eq.querySelector('mjx-container[display="true"] svg')) || null;
        return shown.length && box && {shown: shown.length, errors: document.querySelectorAll('mjx-merror').length,
          width: box.getBoundingClientRect().width, height: box.getBoundingClientRect().height,
          mml: eq.querySelector('mjx-assistive-mml').textContent};
    })()""" % EQ_TR_AUC, timeout=30)
    assert typeset, "no equation was typeset on the metrics page"
    assert typeset["shown"] == sum(1 for m in METRICS if m.tex) and typeset["errors"] == 0, typeset
    assert typeset["width"] > 200 and typeset["height"] > 20 and "4.1" in typeset["mml"], typeset
    assert seen["mathjax"] and any(u == f"{served}/{MATHJAX}" or u.startswith(f"{served}/{MATHJAX}?")
                                   for u in browser.requests), browser.requests
    text = browser.evaluate("document.querySelector('article').innerText")
    for metric in METRICS:
        assert metric.name in text and f"metrics.{metric.function}" in text, metric.name
    assert "Taylor and Stone" in text  # eq. 4.1's own citation, linked
    browser.evaluate(f"document.getElementById('{EQ_TR_AUC}').scrollIntoView({{block: 'start'}})")
    time.sleep(0.2)
    browser.screenshot(height=1200).save(shots / "metrics.png")


def test_every_page_offers_its_executed_notebook(site, served):
    """Each chapter's and report card's page links its executed notebook, as committed, by a relative link (it
    resolves when the site is opened from file:// too)."""
    root, _ = site
    for page, notebook in [(c.page, NOTEBOOKS / CHAPTERS[c.key].notebook) for c in BUILT] + [(c.stem, c)
                                                                                             for c in CARDS]:
        links = [h for h in _parse(root / f"{page}.html").hrefs if h.endswith(f"/{notebook.name}")]
        assert links and all(not urllib.parse.urlsplit(h).scheme and not h.startswith("/") for h in links), page
        for href in set(links):
            assert (root / urllib.parse.unquote(href)).read_bytes() == notebook.read_bytes(), href
            assert urllib.request.urlopen(f"{served}/{href}", timeout=10).read() == notebook.read_bytes(), href


def test_every_page_has_one_search_field(site):
    """One search box per page, the sidebar's (the theme also put one in the header bar above it: two boxes that
    open one dialog)."""
    root, _ = site
    for page in [c.page for c in BUILT] + [c.stem for c in CARDS] + ["index"]:
        html = (root / f"{page}.html").read_text()
        assert html.count('class="btn search-button-field') == 1, page


def test_print_hides_the_code_toggles(served, browser):
    """Printed, a chapter shows its results: the code toggles and the code they fold are hidden, the ledger cards
    and figures are not."""
    chapter = BUILT[0]
    _visit(browser, served, f"{chapter.page}.html")
    browser.call("Emulation.setEmulatedMedia", media="print")
    try:
        shown = browser.evaluate("""(() => {
          const vis = el => el.checkVisibility ? el.checkVisibility() : !!el.getClientRects().length;
          const folded = '.cell details.hide, .cell details.hide > summary, .cell_input, button.toggle-button';
          return {toggles: [...document.querySelectorAll(folded)].filter(vis).length,
                  count: document.querySelectorAll('.cell details.hide').length,
                  cards: [...document.querySelectorAll('.otta-claim-card')].filter(vis).length,
                  figures: [...document.querySelectorAll('figure.otta-figure img')].filter(vis).length}; })()""")
    finally:
        browser.call("Emulation.setEmulatedMedia", media="")
    assert shown["count"] > 3 and shown["toggles"] == 0, shown
    assert shown["cards"] == len(_ledger_csv(chapter)) and shown["figures"] > 0, shown


# ------------------------------------------------------------------------------------- links, anchors, warnings
class _Links(html.parser.HTMLParser):
    """The ids and the hrefs of one HTML page."""

    def __init__(self):
        super().__init__()
        self.ids, self.hrefs, self.twice = set(), [], set()

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if attrs.get("id"):
            if attrs["id"] in self.ids:
                self.twice.add(attrs["id"])
            self.ids.add(attrs["id"])
        if tag == "a" and attrs.get("name"):
            self.ids.add(attrs["name"])
        for key in ("href", "src"):
            if attrs.get(key) and (tag in ("a", "link", "img", "script")):
                self.hrefs.append(attrs[key])


def _parse(path: Path) -> _Links:
    links = _Links()
    links.feed(path.read_text(encoding="utf-8"))
    return links


def test_every_internal_link_and_anchor_resolves(site):
    """Every link of every page of the book points at a file of the site and, with a fragment, at an id of it."""
    root, _ = site
    pages = {p: _parse(p) for p in root.glob("*.html")}
    broken = []
    for page, links in pages.items():
        for href in links.hrefs:
            parsed = urllib.parse.urlsplit(href)
            if parsed.scheme in ("data", "mailto", "javascript") or href.startswith(("data:", "javascript:")):
                continue
            assert not parsed.scheme and not parsed.netloc, f"{page.name}: {href} leaves the site"
            target = (page.parent / urllib.parse.unquote(parsed.path)).resolve() if parsed.path else page
            if not target.is_file():
                broken.append(f"{page.name}: {href} (no such file)")
                continue
            if parsed.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else _parse(target).ids
                if urllib.parse.unquote(parsed.fragment) not in ids:
                    broken.append(f"{page.name}: {href} (no such anchor)")
    assert not broken, broken
    twice = {p.name: sorted(links.twice) for p, links in pages.items() if links.twice}
    assert not twice, f"ids used twice on a page (an anchor to them is ambiguous): {twice}"
    # the report cards are linked from the landing page as pages, never as "#report_card.md"
    assert "#report_card" not in (root / "index.html").read_text(encoding="utf-8")


def test_a_sphinx_warning_fails_the_build(tmp_path, monkeypatch):
    """`make site` fails on any Sphinx warning (the module's book above built with none): here a planned page
    with a broken reference."""
    import otta_lib.site as site_module

    planned = site_module.planned_page

    def broken_page(chapter, out_dir):
        page = planned(chapter, out_dir)
        page.write_text(page.read_text(encoding="utf-8") + "\nSee {doc}`a page that is not there <no_such_page>`.\n",
                        encoding="utf-8")
        return page

    monkeypatch.setattr(site_module, "planned_page", broken_page)
    (tmp_path / "notebooks").mkdir()
    with pytest.raises(SiteWarnings) as failed:
        build_site(tmp_path / "site", notebooks_dir=tmp_path / "notebooks", build_dir=tmp_path / "build")
    assert any("no_such_page" in w for w in failed.value.warnings), failed.value.warnings
    assert not (tmp_path / "site").exists()


# ------------------------------------------------------------------------------------- citations, without a build
@pytest.mark.parametrize("chapter", BOOK_CHAPTERS, ids=lambda c: c.key)
def test_a_chapter_has_one_name_its_notebook_title(chapter):
    """Issue 38: a chapter showed three names (the sidebar's, the notebook's own subtitle, the thesis's title on its
    card). Its notebook -- built or draft -- is titled with the one long name, whose prefix is the sidebar's label
    and whose rest is the thesis's chapter title as its LaTeX has it."""
    assert chapter.heading == f"{chapter.label}: {chapter.title}" and chapter.label.startswith("Chapter ")
    tex = "\n".join(p.read_text(encoding="utf-8") for p in (REPO.parent / "shared/thesis").rglob("*.tex")) \
        if (REPO.parent / "shared/thesis").is_dir() else None
    if tex is not None:
        assert " ".join(chapter.title.split()) in " ".join(tex.split()), chapter.title
    found = [p for p in (NOTEBOOKS / f"{chapter.page}.ipynb", NOTEBOOKS / "drafts" / f"{chapter.page}.ipynb")
             if p.exists()]
    if chapter.key in CHAPTERS:
        assert found
    for path in found:
        first = next(c.source for c in nbformat.read(path, as_version=4).cells if c.cell_type == "markdown")
        assert first.splitlines()[0] == f"# {chapter.heading}", path


def test_plain_text_citations_and_eq_4_1_become_links_outside_code_and_headings():
    from otta_lib.site import link_html, link_text

    labels = citation_labels()
    assert labels["Hafner et al. 2021"] == "hafner2020dv2"
    assert labels["Raileanu & Rocktäschel 2020"] == labels["Raileanu and Rocktäschel 2020"] == "raileanu2019ride"
    text = ("DreamerV2 (Hafner et al. 2021; `Hafner et al. 2021`) and Tr-AUC, eq. 4.1.\n## Eq. 4.1 in a heading\n"
            "```\nHafner et al. 2021\n```\n[Hafner et al. 2021](elsewhere.md)")
    assert link_text(text, labels).split("\n") == [
        f"DreamerV2 ({{cite:alp}}`hafner2020dv2`; `Hafner et al. 2021`) and Tr-AUC, {{ref}}`eq. 4.1 <{EQ_TR_AUC}>`.",
        "## Eq. 4.1 in a heading", "```", "Hafner et al. 2021", "```", "[Hafner et al. 2021](elsewhere.md)"]
    table = "<td>Raileanu &amp; Rocktäschel 2020</td><td>see Schulman et al. 2017</td>"
    assert link_html(table, labels) == (
        f'<td><a class="reference internal otta-cite" href="bibliography.html#{cite_id("raileanu2019ride")}">'
        "Raileanu &amp; Rocktäschel 2020</a></td><td>see Schulman et al. 2017</td>")


def test_every_exploration_method_cites_its_paper():
    """Chapter 4 runs eleven agents; the bibliography holds the paper each one's registry entry names."""
    from otta_lib.agents.exploration import METHODS

    exploration = next(c for c in BOOK_CHAPTERS if c.key == "exploration")
    works = chapter_works(exploration, citation_labels())
    assert len({key for _, key in works[:len(METHODS)]}) == len(METHODS)


# ------------------------------------------------------------------------------------- the committed ledgers
LEDGERS = sorted(FIGURES.glob("*_claims_ledger.csv"))


def _rows(path):
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("path", LEDGERS, ids=lambda p: p.stem)
def test_every_committed_ledger_row_has_a_statistic_with_n_and_a_why(path):
    rows = _rows(path)
    assert rows
    for row in rows:
        line = book_format.ours_line(row)
        assert re.search(r"\d+(?: vs \d+)? runs?\b", line), line  # the runs it rests on
        assert book_format.statistic_name(row) and book_format.statistic_name(row) in line
        reason = book_format.why(row)
        assert len(reason) > 20 and reason.endswith(".") and reason[0].isupper(), (row["claim"], reason)
    html = book_format.cards_html(rows)
    assert html.count('class="otta-claim-card') == len(rows)
    assert html.count('class="otta-verdict otta-verdict-') == len(rows)
