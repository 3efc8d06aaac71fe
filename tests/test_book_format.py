"""The book's formatting (otta_lib.book_format): ledger cards, prose, and the one table formatter."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from otta_lib import book_format as bf
from otta_lib import verdicts


def _row(estimate, ci, n, kind="better", value=None, statistic="poi_score", **kw):
    claim = verdicts.Claim("A beats B", kind, value, reference="Table 6.1", thesis="1 vs 2 env steps",
                           measure="P(A > B) on adaptive efficiency, runs that converged")
    return {k: str(v) for k, v in claim.check(estimate, ci, n, statistic=statistic, **kw).__dict__.items()}


def test_why_follows_the_verdict_rule_where_a_row_has_no_note():
    assert bf.why(_row(0.9, (0.7, 0.97), (10, 10))).startswith("The whole 95% interval [0.7, 0.97] satisfies")
    assert bf.why(_row(0.1, (0.02, 0.4), (10, 10))).startswith("No value in the 95% interval")
    inconclusive = bf.why(_row(0.55, (0.3, 0.8), (10, 10)))
    assert "both sides of the threshold (P(A > B) > 0.5)" in inconclusive
    few = bf.why(_row(0.75, (0.2, 0.99), (2, 2)))
    assert few.startswith("Too few runs") and "2 vs 2 runs" in few and "n = 5" in few
    none = _row(float("nan"), (float("nan"), float("nan")), (0, 0))
    assert "no estimate" in bf.why(none)
    # an untestable reason is the why; the statistic line still names the statistic and n
    told = _row(0.5, (0.2, 0.8), (5, 5), untestable="a shortcut: the old path already meets the bar")
    assert bf.why(told) == "A shortcut: the old path already meets the bar."
    assert bf.ours_line(told).startswith("P(A > B) on adaptive efficiency = 0.5 [0.2, 0.8], 5 vs 5 runs")


def test_cards_escape_and_link_their_evidence():
    row = {**_row(0.1, (0.02, 0.4), (5, 5)), "claim": "A <b>beats</b> B"}
    html = bf.cards_html([row], evidence=lambda r: ("page.html#table-6-1", "§ Table 6.1"))
    assert "&lt;b&gt;" in html and "<b>" not in html
    assert '<a href="page.html#table-6-1">§ Table 6.1</a>' in html
    assert html.index("otta-verdict-not-reproduced") < html.index("A &lt;b&gt;beats")  # the badge first
    # the notebook's display object: deterministic text, the same HTML
    cards = bf.ledger_cards(pd.DataFrame([row]))
    assert repr(cards) == repr(bf.ledger_cards(pd.DataFrame([row]))) and "[not reproduced]" in repr(cards)
    assert 'class="otta-ledger-cards"' in cards._repr_html_()


def test_prose_is_markdown_with_lists_and_escapes():
    prose = bf.Prose("First line with a_b and *x* [1] P(A > B).\n- a bullet\n  its continuation\nLast.")
    md = prose._repr_markdown_()
    assert md.split("\n\n") == ["First line with a\\_b and \\*x\\* \\[1\\] P(A \\> B).",
                                "- a bullet\n  its continuation", "Last.\n"]
    assert repr(prose) == prose.text


def test_table_prints_as_the_book_does():
    df = pd.DataFrame({"adaptive_efficiency": [494592.0, np.nan], "transfer_auc": [0.97312, 0.5],
                       "first detection (env step)": [500034.0, np.nan], "n_runs": [5, 3],
                       "converged_source": [True, False], "quantity": ["asymptotic_performance", "iqm"]},
                      index=pd.Index(["DoorKeyChange", "LavaHurts"], name="novelty"))
    t = bf.table(df, units={"adaptive_efficiency": "env steps"})
    shown = t.frame
    assert list(shown.columns) == ["novelty", "adaptive efficiency (env steps)", "Tr-AUC",
                                   "first detection (env step)", "runs", "converged on the source task", "quantity"]
    assert shown.iloc[0].tolist() == ["DoorKeyChange", "494,592", "0.973", "500,034", "5", "yes",
                                      "asymptotic performance"]
    assert shown.iloc[1].tolist() == ["LavaHurts", "—", "0.5", "never", "3", "no", "IQM"]
    html = t._repr_html_()
    assert "<th>novelty</th>" in html and "NaN" not in html and "494592.0" not in html
    assert "dataframe otta-table" in html and "<tbody>\n    <tr>\n      <th>" not in html  # no index column
    assert bf.format_number(2.25e6) == "2.25×10⁶" and bf.format_number(7) == "7"
    assert bf.table(df, collapsed=True)._repr_html_().startswith('<details class="otta-table-toggle">')
    assert isinstance(bf.table("no runs at this scale"), bf.Prose)


def test_a_number_in_a_unit_column_is_written_out():
    assert [bf.grouped(x) for x in (2250.0, 382000.0, 13.9, 0.97312, float("nan"))] == [
        "2,250", "382,000", "13.9", "0.973", "—"]


def test_numbers_in_e_notation_are_written_out_at_their_precision():
    assert bf.readable_numbers("1.07e+06 vs 2.08e+06 env steps (ratio 0.51; 8x8, 3 runs)") == (
        "1,070,000 vs 2,080,000 env steps (ratio 0.51; 8x8, 3 runs)")
    assert bf.readable_numbers("2.05e4 ± 0, 9.8e+05, 2.25E6, -1.2e+03") == "20,500 ± 0, 980,000, 2,250,000, -1,200"
    assert bf.readable_numbers("5e-03 and 1.5e-07") == "0.005 and 1.5×10⁻⁷"
    # only numbers: words, grid sizes and plain numbers stay as written
    assert bf.readable_numbers("x1e3y, 8x8, 0.475, e5, run 1e") == "x1e3y, 8x8, 0.475, e5, run 1e"


def test_a_ledger_card_writes_no_number_in_e_notation():
    row = {**_row(0.1, (0.0155, 0.475), (5, 5)), "thesis": "1.07e+06 vs 2.08e+06 env steps (ratio 0.51)",
           "note": "the thesis's 3.82e+08 counts training samples"}
    shown = re.sub(r"<[^>]+>", " ", bf.cards_html([row])) + bf.cards_text([row])
    assert "1,070,000 vs 2,080,000 env steps" in shown and "382,000,000 counts" in shown
    assert not re.search(r"\d[eE][+-]?\d", shown), shown
