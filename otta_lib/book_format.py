"""How the book shows a chapter's results: claims-ledger cards, conclusions as prose, and tables.

One place for what every chapter notebook and the book's pages (:mod:`otta_lib.site`) display, so that the
chapters read alike and fit the book's column (772 px) and a printed page:

- :func:`ledger_cards`: a claims ledger (:func:`otta_lib.verdicts.ledger`, or its CSV's rows) as one card per
  claim: the verdict as a badge first, the claim in the thesis's words with its reference, the thesis's number and
  ours in one line that names the statistic and the runs it rests on, one sentence of why (:func:`why`, never
  empty: the row's note, or the verdict rule's own reason read from the row) and, where the page has one, a link
  to the section that holds the evidence;
- :func:`say`: a conclusion line as Markdown (wrapped to the column) instead of a ``print()`` line;
- :func:`table`: a table as the book prints it (:class:`BookTable`): integers as integers, a missing value as
  "—" or, where it means never, "never", units in the header, readable metric names, no pandas index;
- :func:`readable_numbers`: a number written in e-notation inside a text ("1.07e+06 vs 2.08e+06 env steps", as
  the ledger's CSV and the thesis's tables write them) as the book writes numbers ("1,070,000 vs 2,080,000 env
  steps"); every text on a ledger card goes through it.

The statistics and verdicts themselves are computed elsewhere (:mod:`otta_lib.stats`, :mod:`otta_lib.verdicts`):
this module only formats what they wrote. Its display objects have a deterministic plain-text ``repr``, so an
executed notebook's outputs are the same bytes on every execution (nbval compares them).
"""

from __future__ import annotations

import html
import math
import numbers
import re

__all__ = [
    "METRIC_NAMES",
    "readable",
    "ledger_records",
    "statistic_name",
    "ours_parts",
    "ours_line",
    "why",
    "note_is_reason",
    "verdict_slug",
    "verdict_counts",
    "cards_html",
    "LedgerCards",
    "ledger_cards",
    "Prose",
    "say",
    "BookTable",
    "table",
    "format_number",
    "grouped",
    "readable_numbers",
    "NEVER",
    "display",
]

#: Verdicts in the order the book counts them (otta_lib.verdicts.VERDICTS).
VERDICT_ORDER = ("reproduced", "not reproduced", "inconclusive", "not testable at this scale")

#: Readable names of the library's metric and statistic columns (anything else snake_case: underscores to spaces).
METRIC_NAMES = {
    "adaptive_efficiency": "adaptive efficiency",
    "adaptive_efficiency_steps": "adaptive efficiency",
    "update_efficiency": "update efficiency",
    "update_efficiency_updates": "update efficiency",
    "transfer_auc": "Tr-AUC",
    "tr_auc": "Tr-AUC",
    "asymptotic_performance": "asymptotic performance",
    "pre_novelty_performance": "pre-novelty performance",
    "one_shot_performance": "one-shot performance",
    "source_asymptote": "source plateau",
    "recovery_ratio": "recovery ratio",
    "resilience": "resilience",
    "converged_source": "converged on the source task",
    "converged_target": "converged on the target task",
    "old_solution_meets_threshold": "old path meets the bar",
    "old_path_return": "old path's return",
    "detection_delay": "detection delay",
    "false_detections": "false detections",
    "updates_before_injection": "policy updates before the injection",
    "updates_after_injection": "policy updates after the injection",
    "policy_updates": "policy updates",
    "env_step": "env step",
    "n_runs": "runs",
    "n_x": "runs (A)",
    "n_y": "runs (B)",
    "ci_low": "95% CI low",
    "ci_high": "95% CI high",
    "iqm": "IQM",
    "run_id": "run",
    "runs_needed": "runs needed",
    "poi": "P(A > B)",
}
_SNAKE = re.compile(r"^[a-z][a-z0-9]*(?:_[a-z0-9]+)+$|^[a-z]+$")
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def readable(name) -> str:
    """A column's or metric's name as the book prints it: ``adaptive_efficiency`` -> "adaptive efficiency",
    ``transfer_auc`` -> "Tr-AUC"; a name that is not snake_case is kept as written."""
    if not isinstance(name, str):
        return name
    if name in METRIC_NAMES:
        return METRIC_NAMES[name]
    return name.replace("_", " ") if _SNAKE.match(name) else name


def _missing(value) -> bool:
    if value is None:
        return True
    try:
        return isinstance(value, float) and math.isnan(value) or (value != value)  # NaN, pandas NA
    except (TypeError, ValueError):
        return False


def _text(value) -> str:
    return "" if _missing(value) else str(value).strip()


# --------------------------------------------------------------------------------------------- the ledger
def ledger_records(ledger) -> list[dict]:
    """The rows of a claims ledger (a DataFrame from :func:`otta_lib.verdicts.ledger` or a list of dicts read
    from its CSV) as dicts of text, a missing cell as ``""``."""
    if hasattr(ledger, "to_dict"):
        ledger = ledger.to_dict("records")
    return [{str(k): _text(v) for k, v in dict(row).items()} for row in ledger]


def statistic_name(row: dict) -> str:
    """The statistic a row's ``ours`` is, in a few words, from its ``measure``: ``P(WorldCloner > PPO) on
    adaptive efficiency``, ``IQM resilience``, ``share of runs``."""
    measure = _text(row.get("measure"))
    if not measure:
        return "ours"
    found = re.match(r"(P\([^()]*\)(?: on [^,;(]+)?)", measure)
    if found:
        name = found.group(1).strip()
        return re.sub(r"\s+(runs|per|threshold)\b.*$", "", name).strip()
    if measure.lower().startswith("share of"):
        return "share of runs"
    if measure.lower().startswith("range of"):
        return "range of the methods' IQM"
    head = re.split(r"[:,;(]", measure, maxsplit=1)[0].strip()
    return head if len(head) <= 60 else head[:57].rsplit(" ", 1)[0] + " …"


_PART = re.compile(r"^(?:(?P<task>[A-Z][\w-]*): )?(?P<value>.*?)\s*\(n=(?P<n>[^,()]+)(?:, (?P<extra>[^()]*))?\)$")


def _top_level_split(text: str, sep: str = "; ") -> list[str]:
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        elif depth == 0 and text.startswith(sep, i):
            parts.append(text[start:i])
            start = i + len(sep)
    parts.append(text[start:])
    return [p.strip() for p in parts if p.strip()]


def _runs(n: str) -> str:
    n = n.strip()
    return f"{n} run" if n == "1" else f"{n} runs"


def ours_parts(row: dict) -> list[dict]:
    """``ours`` of a row split into its parts (one per task for a claim over several tasks): each
    ``{"task", "value", "n", "extra"}``, ``value`` the estimate and interval as written (``"0.1 [0.0155, 0.475]"``,
    ``"—"`` for none), ``n`` the runs (``"5 vs 5"``), ``extra`` what the cell adds (``"no CI"``)."""
    out = []
    for part in _top_level_split(_text(row.get("ours"))):
        found = _PART.match(part)
        if found:
            out.append({k: (found.group(k) or "").strip() for k in ("task", "value", "n", "extra")})
        else:
            out.append({"task": "", "value": part, "n": "", "extra": ""})
    if len(out) == 1 and not out[0]["n"]:
        out[0]["n"] = _text(row.get("n"))
    return out


def _part_text(part: dict, name: str | None) -> str:
    value = part["value"] or "—"
    if value in ("—", "-", "nan"):
        value = "no estimate"
        shown = f"{name}: {value}" if name else value
    else:
        shown = f"{name} = {value}" if name else value
    if part["extra"]:
        shown += f" ({part['extra']})"
    if part["n"]:
        shown += f", {_runs(part['n'])}"
    return shown


def ours_line(row: dict) -> str:
    """Ours in one line that names the statistic and n: ``P(WorldCloner > PPO) on adaptive efficiency = 0.1
    [0.0155, 0.475], 5 vs 5 runs``; a claim over several tasks names each task's part."""
    name, parts = statistic_name(row), ours_parts(row)
    if len(parts) == 1 and not parts[0]["task"]:
        return readable_numbers(_part_text(parts[0], name))
    return readable_numbers(f"{name}, per task: "
                            + "; ".join(f"{p['task'] or '?'} {_part_text(p, None)}" for p in parts))


def _threshold(row: dict) -> str:
    found = re.search(r"threshold:?\s*((?:P\([^()]*\)\s*)?[<>=]+\s*-?[\d.]+)", _text(row.get("measure")))
    return found.group(1).strip() if found else ""


def _trustworthy_from(row: dict) -> str:
    found = re.search(r"trustworthy from n = (\d+)", _text(row.get("interval")))
    return found.group(1) if found else ""


def _sentence(text: str) -> str:
    text = " ".join(text.split())
    if not text:
        return text
    text = text[:1].upper() + text[1:]
    return text if text.endswith((".", "!", "?")) else text + "."


def _needed(row: dict) -> str:
    needed = _text(row.get("runs_needed"))
    if not needed or needed.startswith(("none", "—")) or ":" in needed:
        return ""
    if needed.startswith(">") and not needed.startswith(">="):
        return f"more than {needed.lstrip('> ').strip()} runs per side would be needed to decide at the effect observed"
    if needed.startswith(">="):
        return f"at least {needed.lstrip('>= ').split(' (')[0].strip()} runs per side would be needed to decide"
    return f"about {needed} runs per side would decide at the effect observed"


def note_is_reason(row: dict) -> bool:
    """Whether a row's ``note`` is why the task cannot answer (:meth:`otta_lib.verdicts.Claim.check`'s
    ``untestable``, which also writes "none: ..." as its ``runs_needed``), rather than a remark on the claim."""
    return bool(_text(row.get("note"))) and (_text(row.get("runs_needed")).startswith("none")
                                             or _text(row.get("verdict")).startswith("not testable")
                                             and not _trustworthy_from(row))


def why(row: dict) -> str:
    """One sentence of why a ledger row has its verdict (never empty): the row's ``note`` where the note is the
    reason the task cannot answer (:func:`note_is_reason`), else the verdict rule's own reason
    (:mod:`otta_lib.verdicts`), read from the row's interval, threshold and runs."""
    if note_is_reason(row):
        return readable_numbers(_sentence(_text(row.get("note"))))
    verdict = _text(row.get("verdict")).lower()
    threshold = _threshold(row) or "its threshold"
    parts = ours_parts(row)
    intervals = [re.search(r"\[([^\]]+)\]", p["value"]) for p in parts]
    interval = intervals[0].group(0) if len(parts) == 1 and intervals[0] else ""
    needed = _needed(row)
    if len(parts) > 1:
        reason = (f"a claim over {len(parts)} tasks: its verdict combines the tasks' own verdicts (each read from "
                  f"its interval against {threshold}), and it needs a majority of the tasks")
        needed = ""
    elif verdict == "reproduced":
        reason = f"the whole 95% interval {interval} satisfies the claim's threshold ({threshold})"
    elif verdict == "not reproduced":
        reason = f"no value in the 95% interval {interval} satisfies the claim's threshold ({threshold})"
    elif verdict == "inconclusive":
        reason = f"the 95% interval {interval} holds values on both sides of the threshold ({threshold})"
    elif verdict.startswith("not testable"):
        n, minimum = (parts[0]["n"] if parts else ""), _trustworthy_from(row)
        value = parts[0]["value"] if parts else ""
        if value in ("", "—", "-", "nan"):
            reason = f"there is no estimate to read ({_runs(n) if n else 'no runs'} to compare)"
        elif interval and len(set(x.strip() for x in intervals[0].group(1).split(","))) == 1:
            reason = ("the interval has zero width (every run on a side scored the same), so it says nothing "
                      "about how uncertain the estimate is")
        elif minimum:
            reason = (f"too few runs for a trustworthy interval: {_runs(n) if n else 'the runs'}, where this "
                      f"interval holds from n = {minimum} per side")
        else:
            reason = "the data at this scale cannot answer the claim"
    else:
        reason = f"verdict {verdict or 'missing'}"
    if needed and verdict in ("inconclusive", "not testable at this scale"):
        reason += f"; {needed}"
    return readable_numbers(_sentence(reason))


def verdict_slug(verdict: str) -> str:
    return re.sub(r"[^a-z]+", "-", (verdict or "").lower()).strip("-") or "none"


def verdict_counts(rows) -> list[tuple[str, int]]:
    """``[(verdict, count)]`` of a ledger's rows, in the book's order of verdicts, only those that occur."""
    records = ledger_records(rows)
    counts = {}
    for r in records:
        counts[r.get("verdict", "")] = counts.get(r.get("verdict", ""), 0) + 1
    order = [v for v in VERDICT_ORDER if v in counts] + sorted(v for v in counts if v not in VERDICT_ORDER)
    return [(v, counts[v]) for v in order]


def _esc(text) -> str:
    return html.escape(_text(text))


def _card_text(text) -> str:
    """A text of a ledger card, escaped, its numbers as the book writes them (:func:`readable_numbers`)."""
    return html.escape(readable_numbers(_text(text)))


def badge(verdict: str) -> str:
    return f'<span class="otta-verdict otta-verdict-{verdict_slug(verdict)}">{_esc(verdict) or "no verdict"}</span>'


def cards_html(rows, *, evidence=None, chapter_label: str | None = None, element_id: str | None = None) -> str:
    """The ledger ``rows`` as HTML cards (see the module's docstring). ``evidence(row)`` gives ``(href, text)`` of
    the section holding a claim's evidence, or ``None``; ``chapter_label`` is shown on each card (the landing
    page's cards)."""
    cards = []
    for i, row in enumerate(ledger_records(rows), 1):
        reference = f'<span class="otta-claim-ref">{_esc(row.get("reference"))}</span>' if row.get("reference") else ""
        chapter = f'<span class="otta-claim-chapter">{html.escape(chapter_label)}</span>' if chapter_label else ""
        link = evidence(row) if evidence else None
        evidence_html = (f'<p class="otta-claim-evidence">Evidence: <a href="{html.escape(link[0], quote=True)}">'
                         f"{html.escape(link[1])}</a></p>" if link else "")
        note_html = ("" if note_is_reason(row) or not row.get("note") else
                     f'<p class="otta-claim-note"><span class="otta-claim-label">Note</span> {_card_text(row["note"])}</p>')
        measure = _card_text(row.get("measure"))
        extra = [f"<dt>What ours measures</dt><dd>{measure}</dd>"] if measure else []
        if row.get("interval"):
            extra.append(f"<dt>Interval</dt><dd>{_card_text(row['interval'])}</dd>")
        if row.get("runs_needed"):
            extra.append(f"<dt>Runs per side a decision would need</dt><dd>{_card_text(row['runs_needed'])}</dd>")
        details = (f'<details class="otta-claim-details"><summary>How it is measured</summary><dl>{"".join(extra)}'
                   "</dl></details>" if extra else "")
        cards.append(
            f'<div class="otta-claim-card otta-claim-{verdict_slug(row.get("verdict", ""))}">'
            f'<div class="otta-claim-head">{badge(row.get("verdict", ""))}{chapter}{reference}</div>'
            f'<p class="otta-claim-text">{_card_text(row.get("claim"))}</p>'
            f'<div class="otta-claim-numbers">'
            f'<div class="otta-claim-thesis"><span class="otta-claim-label">Thesis</span> {_card_text(row.get("thesis")) or "—"}</div>'
            f'<div class="otta-claim-ours"><span class="otta-claim-label">Ours</span> {html.escape(ours_line(row))}</div>'
            f"</div>"
            f'<p class="otta-claim-why"><span class="otta-claim-label">Why</span> {html.escape(why(row))}</p>'
            f"{note_html}{evidence_html}{details}</div>")
    ident = f' id="{html.escape(element_id, quote=True)}"' if element_id else ""
    return f'<div class="otta-ledger-cards"{ident}>\n' + "\n".join(cards) + "\n</div>"


def cards_text(rows) -> str:
    """The cards as plain text (the notebook's text/plain output)."""
    lines = []
    for row in ledger_records(rows):
        lines.append(f"[{row.get('verdict', '')}] {readable_numbers(row.get('claim', ''))} "
                     f"({row.get('reference', '')})")
        lines.append(f"  thesis: {readable_numbers(row.get('thesis', '')) or '—'}")
        lines.append(f"  ours:   {ours_line(row)}")
        lines.append(f"  why:    {why(row)}")
        if row.get("note") and not note_is_reason(row):
            lines.append(f"  note:   {readable_numbers(row['note'])}")
    return "\n".join(lines)


class LedgerCards:
    """A claims ledger shown as cards (:func:`cards_html`); its plain-text form is :func:`cards_text`."""

    def __init__(self, ledger, *, evidence=None):
        self.rows = ledger_records(ledger)
        self.evidence = evidence

    def _repr_html_(self) -> str:
        return cards_html(self.rows, evidence=self.evidence)

    def __repr__(self) -> str:
        return cards_text(self.rows)


def ledger_cards(ledger, *, evidence=None) -> LedgerCards:
    """Show a claims ledger as cards in a notebook: ``display(ledger_cards(ledger))``."""
    return LedgerCards(ledger, evidence=evidence)


# --------------------------------------------------------------------------------------------- prose
_MD_SPECIAL = re.compile(r"([\\`*_\[\]<>|#$])")


def _md_escape(line: str) -> str:
    return _MD_SPECIAL.sub(r"\\\1", line)


class Prose:
    """Text shown as Markdown (wrapped to the column); a line that starts with ``- `` is a list item, one that
    starts with spaces continues the line above, every other line is a paragraph of its own."""

    def __init__(self, text: str):
        self.text = text

    def _repr_markdown_(self) -> str:
        out = []
        for line in self.text.strip("\n").splitlines():
            if not line.strip():
                continue
            if line[:1].isspace() and out:
                out[-1] += "\n  " + _md_escape(line.strip())
            elif line.startswith("- "):
                out.append("- " + _md_escape(line[2:].strip()))
            else:
                out.append(_md_escape(line.strip()))
        return "\n\n".join(out) + "\n"

    def __repr__(self) -> str:
        return self.text


def say(*parts, sep: str = " ") -> None:
    """``print()`` for a notebook's conclusions: the text displayed as Markdown (:class:`Prose`), which wraps to
    the book's column instead of running sideways."""
    from IPython.display import display

    display(Prose(sep.join(str(p) for p in parts)))


# --------------------------------------------------------------------------------------------- tables
def format_number(value, *, digits: int = 3, integer: bool = False) -> str:
    """A number as the book prints it: an integer (or an integer-valued float in an integer column) with
    thousands separators, a float to ``digits`` significant digits, a power of ten as ×10ⁿ."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral):
        return f"{int(value):,}"
    x = float(value)
    if integer and x.is_integer():
        return f"{int(x):,}"
    if x == 0:
        return "0"
    text = f"{x:.{digits}g}"
    if "e" in text:
        mantissa, exponent = text.split("e")
        return f"{mantissa}×10{str(int(exponent)).translate(_SUPERSCRIPT)}"
    return text


def grouped(value, *, digits: int = 3) -> str:
    """A number for a column whose unit (a power of ten) is in the header: ``digits`` significant digits, and a
    number of 1,000 or more written out with thousands separators ("2,250", "382,000"), never "2.25e+03"."""
    x = float(value)
    if not math.isfinite(x):
        return "—"
    rounded = float(f"{x:.{digits}g}")
    return f"{rounded:,.0f}" if abs(rounded) >= 1000 else f"{rounded:.{digits}g}"


#: A number in e-notation inside a text: "1.07e+06", "2.05e4", "2.25E6" (not part of a word or of another number).
_E_NUMBER = re.compile(r"(?<![\w.])([-+]?)(\d+(?:\.\d*)?|\.\d+)[eE]([-+]?\d+)(?![\w.])")


def readable_numbers(text: str) -> str:
    """``text`` with every number written in e-notation written as the book writes numbers, at the precision it
    was written with: ``"1.07e+06 vs 2.08e+06 env steps"`` -> ``"1,070,000 vs 2,080,000 env steps"``,
    ``"2.05e4 ± 0"`` -> ``"20,500 ± 0"``, ``"9.8e+05"`` -> ``"980,000"`` (:func:`grouped`); a number below 10⁻⁴
    as ×10ⁿ (:func:`format_number`). Everything else in the text is kept as written."""

    def number(found: re.Match) -> str:
        sign, mantissa, exponent = found.groups()
        value = float(f"{sign}{mantissa}e{exponent}")
        digits = max(len(mantissa.replace(".", "").lstrip("0")), 1)  # the significant digits it was written with
        if value != 0 and abs(value) < 1e-4:
            return format_number(value, digits=digits)
        return grouped(value, digits=digits)

    return _E_NUMBER.sub(number, text or "")


class BookTable:
    """A table as the book prints it (:func:`table`): an HTML table without index, and a plain-text form."""

    def __init__(self, frame, caption: str | None = None, collapsed: str | None = None):
        self.frame, self.caption, self.collapsed = frame, caption, collapsed

    def _repr_html_(self) -> str:
        body = self.frame.to_html(index=False, escape=True, border=0, classes="otta-table", na_rep="—",
                                  justify="left")
        if self.caption:
            body = body.replace("<thead>", f"<caption>{html.escape(self.caption)}</caption>\n  <thead>", 1)
        body = f'<div class="otta-table-scroll">{body}</div>'
        if self.collapsed:
            body = (f'<details class="otta-table-toggle"><summary>{html.escape(self.collapsed)}</summary>'
                    f"{body}</details>")
        return body

    def __repr__(self) -> str:
        return self.frame.to_string(index=False)


#: Columns where a missing value means the event never happened (a first detection, the steps to a shortcut).
NEVER = re.compile(r"^(first |steps to |detection delay|time to )", re.I)


def table(frame, *, names: dict | None = None, units: dict | None = None, never=(), missing: str = "—",
          digits: int = 3, values=("quantity", "metric"), caption: str | None = None,
          collapsed: str | bool | None = None):
    """``frame`` (a DataFrame) as the book prints it: a :class:`BookTable`.

    A named index (or MultiIndex) becomes columns and no pandas index is shown; column names are
    :func:`readable` unless ``names`` renames them; ``units`` (column -> unit) adds the unit to the header
    ("detection delay (env steps)"); a missing value is ``missing`` ("—"), or "never" in the ``never`` columns
    (where a missing value means the event never happened); integer columns, and float columns whose values are
    all whole numbers, print as integers ("494,592", never "494592.0"); other floats to ``digits`` significant
    digits; a column named like :data:`NEVER` ("first detection", "steps to the shortcut", "detection delay")
    is a ``never`` column by default; metric names in the ``values`` columns are :func:`readable` too. ``collapsed`` puts the table under
    a toggle (``True``: "N rows"; a string: that summary). A string (a message instead of a table) is shown as
    :class:`Prose`."""
    import numpy as np
    import pandas as pd

    if isinstance(frame, str):
        return Prose(frame)
    if isinstance(frame, pd.Series):
        frame = frame.to_frame()
    df = frame.copy()
    if not isinstance(df.index, pd.RangeIndex) or any(n is not None for n in df.index.names):
        df.index = df.index.set_names([n if n is not None else "" for n in df.index.names])
        df = df.reset_index()
    names, units, never = dict(names or {}), dict(units or {}), set(never)

    def header(column):
        if isinstance(column, tuple):
            return tuple(header(c) for c in column)
        shown = names.get(column, readable(column))
        return f"{shown} ({units[column]})" if column in units else shown

    out = {}
    for column in df.columns:
        series = df[column]
        name = column[0] if isinstance(column, tuple) and column[-1] == "" else column
        label = " ".join(str(c) for c in column) if isinstance(column, tuple) else str(name)
        absent = "never" if (column in never or name in never or NEVER.match(label)) else missing
        numeric = pd.api.types.is_numeric_dtype(series) and not pd.api.types.is_bool_dtype(series)
        finite = series[pd.notna(series)] if numeric else None
        whole = bool(numeric and len(finite) and np.all(np.mod(finite.astype(float), 1) == 0))
        readable_values = name in values

        def cell(v, absent=absent, whole=whole, readable_values=readable_values):
            if _missing(v):
                return absent
            if isinstance(v, (bool, np.bool_)):
                return "yes" if v else "no"
            if isinstance(v, (numbers.Number, np.number)):
                return format_number(v, digits=digits, integer=whole)
            if isinstance(v, str):
                return readable(v) if readable_values else v
            return str(v)

        out[header(column)] = [cell(v) for v in series.tolist()]
    columns = list(out)
    shown = pd.DataFrame(out, columns=pd.MultiIndex.from_tuples(columns) if columns and
                         all(isinstance(c, tuple) for c in columns) else columns)
    if collapsed is True:
        collapsed = f"The table: {len(shown)} rows (click to show)"
    return BookTable(shown, caption=caption, collapsed=collapsed or None)


def display(*objects) -> None:
    """IPython's ``display`` for a chapter notebook: a DataFrame (or Series) is shown as the book prints tables
    (:func:`table`), a string as :class:`Prose`, anything else (a figure, a :class:`BookTable`, ledger cards) as
    IPython shows it."""
    import pandas as pd
    from IPython.display import display as ipython_display

    for obj in objects:
        if isinstance(obj, (pd.DataFrame, pd.Series, str)):
            obj = table(obj)
        ipython_display(obj)
