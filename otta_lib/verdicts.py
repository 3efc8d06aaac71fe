"""The one verdict rule every chapter's claims ledger uses.

A thesis claim is checked against our data by reading a confidence interval, never a point estimate. Every
claim is a statement about one quantity ``theta`` -- a metric (its IQM, a rate, a difference of two rates) or,
for "A is better than B", the probability of improvement ``P(A > B)`` -- of the form ``theta OP value`` with
``OP`` one of ``>``, ``>=``, ``<``, ``<=``; ``value`` is the claim's threshold, and every ledger row states it.
Given our interval ``[ci_low, ci_high]`` for ``theta`` over ``n`` runs, computed by ``statistic`` (a name of
:data:`otta_lib.coverage.INTERVALS`: ``wilson``, ``newcombe``, ``poi_score``, ``sign_wilson``, ``iqm_bootstrap``,
``poi_bootstrap``):

1. **not testable at this scale** when the data cannot answer:

   - a stated reason the metric means nothing for the task (``untestable=``: e.g. the old solution already
     meets the threshold on a shortcut novelty, or the baseline never learned the source task);
   - fewer runs on any side than the smallest n at which ``statistic``'s interval is trustworthy, as the
     committed coverage simulation measured it (:attr:`otta_lib.coverage.Interval.min_n`: Newcombe 3, Wilson 5,
     the P(A > B) score interval 5, the paired sign test 5, the IQM's percentile bootstrap 10, P(A > B)'s
     bootstrap 20; never fewer than :data:`otta_lib.stats.MIN_RUNS`). Below it an interval covers the truth in
     fewer than 90% of studies, so a "decision" read from it is one the data cannot back;
   - no interval (``nan`` bounds: the metric is undefined on every run, or :mod:`otta_lib.stats` withheld it);
   - an interval of **zero width** (``ci_low == ci_high``). This is :func:`otta_lib.stats.excludes_null`'s rule:
     an interval decides only if it has width. A zero-width interval is what the percentile bootstrap gives
     when every run on a side scored the same (0 of 29 against 0 of 10 runs found the shortcut gives
     ``[0.5, 0.5]``): it says nothing about how uncertain the estimate is, so it is read as no interval, never
     as certainty;

2. otherwise **reproduced** when *every* value in the interval satisfies the claim, **not reproduced** when
   *no* value in it does, and **inconclusive** when the interval holds values of both kinds.

So "A better than B" (``claim="better"``, i.e. ``P(A > B) > 0.5``) is reproduced when the CI of ``P(A > B)``
lies entirely above 0.5 (and so excludes it, as :func:`~otta_lib.stats.excludes_null` asks), not reproduced
when it lies at or below 0.5, inconclusive when it straddles 0.5; "A worse than B" is the mirror image; a
threshold claim "X >= v" is reproduced when the CI lies at or above ``v`` and not reproduced when it lies
entirely below; "rate A above rate B" is a threshold claim ``p_A - p_B > 0`` on Newcombe's interval. A claim
made over several tasks (or several comparisons) combines its parts' verdicts by :func:`combine`.

:class:`Claim` holds a claim as the thesis states it, and :meth:`Claim.check` gives the :class:`LedgerRow`
a notebook's ledger table is built from (:func:`ledger`); beside the verdict the row says which interval it
read and how many runs per side a decision would need at the effect we observed (:func:`runs_needed`), so that
"not testable" says whether it means "more seeds" or "this task cannot answer".
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from otta_lib import coverage
from otta_lib.stats import MIN_RUNS, format_ci

__all__ = [
    "REPRODUCED",
    "NOT_REPRODUCED",
    "INCONCLUSIVE",
    "NOT_TESTABLE",
    "VERDICTS",
    "KINDS",
    "verdict",
    "minimum_runs",
    "runs_needed",
    "INTERVAL_WORDS",
    "combine",
    "Claim",
    "LedgerRow",
    "ledger",
]

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
INCONCLUSIVE = "inconclusive"
NOT_TESTABLE = "not testable at this scale"
VERDICTS = (REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE, NOT_TESTABLE)

#: Claim kinds: the comparison operator, and the bound implied where there is one. "better"/"worse" are claims
#: on a probability of improvement P(A > B), whose "no difference" point is 0.5.
KINDS = {">": None, ">=": None, "<": None, "<=": None, "better": 0.5, "worse": 0.5}
_OPERATOR = {">": ">", ">=": ">=", "<": "<", "<=": "<=", "better": ">", "worse": "<"}


def _kind_and_value(kind: str, value) -> tuple[str, float]:
    if kind not in KINDS:
        raise ValueError(f"claim kind must be one of {list(KINDS)}, got {kind!r}")
    implied = KINDS[kind]
    if implied is not None:
        if value is not None and value != implied:
            raise ValueError(f"a {kind!r} claim is about P(A > B) against {implied}; got value={value!r}")
        value = implied
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"a {kind!r} claim needs a finite value to compare with, got {value!r}")
    return _OPERATOR[kind], float(value)


def _bounds(ci) -> tuple[float, float]:
    if isinstance(ci, (Mapping, pd.Series)):
        ci = (ci["ci_low"], ci["ci_high"])
    try:
        low, high = (math.nan if v is None else float(v) for v in ci)
    except (TypeError, ValueError):
        raise ValueError(f"ci must be a (low, high) pair or a row with ci_low/ci_high, got {ci!r}") from None
    if not (math.isnan(low) or math.isnan(high)) and low > high:
        raise ValueError(f"ci low bound {low} is above its high bound {high}")
    return low, high


def _counts(n) -> tuple[int, ...]:
    counts = tuple(n) if isinstance(n, (tuple, list)) else (n,)
    ok = bool(counts) and all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c >= 0
                              for c in counts)
    if not ok:
        raise ValueError(f"n must be a run count or a pair of run counts (one per side), got {n!r}")
    return tuple(int(c) for c in counts)


def _holds(op: str, x: float, value: float) -> bool:
    return {">": x > value, ">=": x >= value, "<": x < value, "<=": x <= value}[op]


def minimum_runs(statistic: str) -> int:
    """The fewest runs per side a verdict may read ``statistic``'s interval from: its smallest trustworthy n in
    :data:`otta_lib.coverage.INTERVALS` (never below :data:`otta_lib.stats.MIN_RUNS`). An interval trustworthy
    at no n of the simulated grid can never decide: a ``ValueError`` names it."""
    if statistic not in coverage.INTERVALS:
        raise ValueError(f"statistic must name the interval the ci was computed with, one of "
                         f"{list(coverage.INTERVALS)}; got {statistic!r}")
    min_n = coverage.INTERVALS[statistic].min_n
    if min_n is None:
        raise ValueError(f"the {statistic!r} interval is trustworthy at no n of the coverage grid: no verdict "
                         "may rest on it")
    return max(MIN_RUNS, int(min_n))


#: The words a ledger row names its interval with.
INTERVAL_WORDS = {
    "wilson": "Wilson score interval (one rate)",
    "newcombe": "Newcombe's hybrid score interval (difference of two rates)",
    "poi_score": "Newcombe's score interval (P(A > B))",
    "sign_wilson": "sign test, Wilson interval (paired seeds)",
    "iqm_bootstrap": "percentile bootstrap (IQM)",
    "poi_bootstrap": "percentile bootstrap (P(A > B))",
}


def verdict(ci, claim, n, *, statistic: str, value: float | None = None, untestable: str | None = None) -> str:
    """The verdict on one claim, by the rule in this module's docstring.

    ``ci``: our interval, a ``(low, high)`` pair or a row/dict with ``ci_low``/``ci_high`` (as the functions of
    :mod:`otta_lib.stats` return). ``claim``: a :class:`Claim`, or a kind from :data:`KINDS` with ``value`` the
    bound (``"better"``/``"worse"``: the CI is that of ``P(A > B)`` and the bound is 0.5). ``n``: the runs
    behind the interval, or a pair ``(n_a, n_b)`` for a comparison (each side needs
    :func:`minimum_runs` of ``statistic``). ``statistic``: the name in :data:`otta_lib.coverage.INTERVALS` of
    the interval ``ci`` was computed with -- required, so that no interval is read below the n at which it holds.
    ``untestable``: a reason the metric cannot answer for this task; given, the verdict is "not testable at this
    scale". Returns one of :data:`VERDICTS`.
    """
    if isinstance(claim, Claim):
        if value is not None:
            raise ValueError("value comes from the Claim; do not pass it too")
        claim, value = claim.kind, claim.value
    op, bound = _kind_and_value(claim, value)
    low, high = _bounds(ci)
    counts = _counts(n)
    needed = minimum_runs(statistic)
    if untestable is not None and not isinstance(untestable, str):
        raise ValueError(f"untestable must be a reason (str) or None, got {untestable!r}")
    if untestable or min(counts) < needed or math.isnan(low) or math.isnan(high):
        return NOT_TESTABLE
    if not high > low:  # zero width: a bootstrap whose resamples all agree decides nothing (stats.excludes_null)
        return NOT_TESTABLE
    # the set of values satisfying "theta OP bound" is a half-line, so checking the interval's two ends
    # decides whether all, none or part of the interval satisfies it
    ends = (_holds(op, low, bound), _holds(op, high, bound))
    if all(ends):
        return REPRODUCED
    if not any(ends):
        return NOT_REPRODUCED
    return INCONCLUSIVE


#: The statistic of otta_lib.coverage.runs_needed that simulates each interval, and how it reads the effect.
_NEEDED = {"wilson": "rate", "newcombe": "rate_difference", "poi_score": "poi", "sign_wilson": "paired",
           "iqm_bootstrap": "iqm"}


def _observed_effect(statistic: str, estimate: float, row) -> object | None:
    """The effect :func:`otta_lib.coverage.runs_needed` simulates, read from a row of :mod:`otta_lib.stats`
    where it can be (``None``: the row does not carry it; an IQM needs the per-run spread, passed as
    ``observed=(iqm, sd)``)."""
    if statistic in ("wilson", "poi_score"):
        return estimate
    if statistic == "newcombe" and row is not None and {"successes_x", "successes_y", "n_x", "n_y"} <= set(row.keys()):
        return (row["successes_x"] / row["n_x"], row["successes_y"] / row["n_y"])
    if statistic == "sign_wilson" and row is not None and {"ties", "n_pairs"} <= set(row.keys()):
        return (estimate, row["ties"] / row["n_pairs"])
    return None


def runs_needed(statistic: str, observed, claim: "Claim") -> str:
    """How many runs per side a decision on ``claim`` would need if the effect were what we ``observed``: the
    text of :func:`otta_lib.coverage.runs_needed` (``"10"``, or ``"> 30"`` when no n of its grid decides in 80%
    of simulated studies -- at an effect of (almost) nothing no number of seeds will), counting only the n at
    which ``statistic``'s interval is trustworthy. The claim's threshold is the "no effect" the simulated
    intervals must exclude. ``observed``: the rate (``wilson``), ``(p_a, p_b)`` (``newcombe``), P(A > B)
    (``poi_score``), ``(win, tie)`` (``sign_wilson``), ``(iqm, sd)`` of the per-run scores (``iqm_bootstrap``).
    A statistic the simulation does not cover, or an effect it cannot draw (every run the same), is said so.
    """
    minimum = minimum_runs(statistic)
    if statistic not in _NEEDED or observed is None:
        return f">= {minimum} (its interval's minimum; not simulated at this effect)"
    if statistic == "iqm_bootstrap" and not float(observed[1]) > 0:
        return f">= {minimum} (its interval's minimum; every run scored the same, so there is no spread to simulate)"
    return coverage.runs_needed(_NEEDED[statistic], observed, null=claim.value)["text"]

def combine(verdicts: Iterable[str], at_least="all") -> str:
    """The verdict on a claim made over several parts (tasks, comparisons) from its parts' verdicts.

    The claim holds when at least ``k`` parts hold: ``at_least="all"`` (every part), ``"majority"`` (more than
    half) or an integer. With ``R`` parts reproduced, ``I`` inconclusive, ``T`` not testable out of ``N``:
    **reproduced** when ``R >= k``; **not reproduced** when ``R + I + T < k`` (even if every undecided part held,
    too few would); **inconclusive** when ``R + I >= k`` (the inconclusive parts could decide it); otherwise
    **not testable at this scale** (only parts the data cannot answer could make it hold).
    """
    parts = list(verdicts)
    bad = [v for v in parts if v not in VERDICTS]
    if bad or not parts:
        raise ValueError(f"verdicts must be a non-empty list of {list(VERDICTS)}, got {bad or parts}")
    n = len(parts)
    if at_least == "all":
        k = n
    elif at_least == "majority":
        k = n // 2 + 1
    elif isinstance(at_least, int) and not isinstance(at_least, bool) and 1 <= at_least <= n:
        k = at_least
    else:
        raise ValueError(f"at_least must be 'all', 'majority' or an integer in [1, {n}], got {at_least!r}")
    r, i, t = (parts.count(v) for v in (REPRODUCED, INCONCLUSIVE, NOT_TESTABLE))
    if r >= k:
        return REPRODUCED
    if r + i + t < k:
        return NOT_REPRODUCED
    if r + i >= k:
        return INCONCLUSIVE
    return NOT_TESTABLE


@dataclass(frozen=True)
class LedgerRow:
    """One row of a claims ledger: the claim, the thesis's number, ours (estimate [CI], n), the verdict, the runs
    per side a decision would need at the observed effect (``runs_needed``), the interval read (``interval``,
    with the n from which it is trustworthy) and a note (why the task cannot answer, where it cannot)."""

    claim: str
    reference: str
    thesis: str
    measure: str
    ours: str
    n: str
    verdict: str
    runs_needed: str = ""
    interval: str = ""
    note: str = ""


@dataclass(frozen=True)
class Claim:
    """A thesis claim to check: ``text`` as a reader would state it, the thesis's ``reference`` (e.g.
    ``"Table 4.3"``) and its number as printed (``thesis``, text), what our number measures (``measure``, e.g.
    ``"P(NoisyNets > PPO) on Tr-AUC (step-weighted), runs that converged on the first task"``; with the
    threshold, which :meth:`check` also writes into the row), and the claim as ``theta <kind> value``
    (:data:`KINDS`; ``"better"``/``"worse"``: ``theta`` is ``P(A > B)``, value 0.5)."""

    text: str
    kind: str
    value: float | None = None
    reference: str = ""
    thesis: str = ""
    measure: str = ""

    def __post_init__(self):
        _, bound = _kind_and_value(self.kind, self.value)  # a malformed claim fails where it is written
        object.__setattr__(self, "value", bound)  # "better"/"worse": the implied 0.5

    @property
    def threshold(self) -> str:
        """The claim's threshold in words, as the ledger writes it: ``"P(A > B) > 0.5"`` or ``"> 0.95"``."""
        op = _OPERATOR[self.kind]
        return f"P(A > B) {op} {self.value:g}" if self.kind in ("better", "worse") else f"{op} {self.value:g}"

    def check(self, estimate, ci=None, n=None, *, statistic: str | None = None, observed=None,
              untestable: str | None = None, digits: int = 3) -> LedgerRow:
        """The ledger row for our ``estimate``, interval ``ci`` over ``n`` runs (or pass one row/dict of
        :mod:`otta_lib.stats` as ``estimate``: its ``estimate, ci_low, ci_high`` and ``n_runs`` or ``n_x, n_y``
        are read, and its ``interval``, where it names one, as ``statistic``).

        ``statistic``: the name in :data:`otta_lib.coverage.INTERVALS` of the interval (required, from the row or
        here; the two must agree). The verdict is :func:`verdict`; ``ours`` is :func:`otta_lib.stats.format_ci`,
        which prints no interval under the statistic's :func:`minimum_runs`; ``measure`` ends with the claim's
        threshold; ``runs_needed`` is :func:`runs_needed` at ``observed`` (by default read from the row: the
        rate, P(A > B), the two rates of a Newcombe row, the wins and ties of a paired row; an IQM needs
        ``observed=(iqm, sd)``), or why none applies: where ``untestable`` gives a reason the task cannot answer,
        or there is no estimate; ``note`` is ``untestable`` when given."""
        row = None
        if isinstance(estimate, (Mapping, pd.Series)):
            row = estimate
            estimate, ci = row["estimate"], (row.get("ci_low"), row.get("ci_high"))
            n = (row["n_x"], row["n_y"]) if "n_x" in row and "n_y" in row else row.get("n_runs", row.get("n"))
            named = row.get("interval")
            if isinstance(named, str):
                if statistic is not None and statistic != named:
                    raise ValueError(f"the row's interval is {named!r}, not statistic={statistic!r}")
                statistic = named
        if ci is None or n is None:
            raise ValueError("check needs the estimate, its ci and n (or one row of otta_lib.stats)")
        if statistic is None:
            raise ValueError(f"check needs statistic=, the interval the ci was computed with, one of "
                             f"{list(coverage.INTERVALS)}")
        counts = _counts(n)
        low, high = _bounds(ci)
        minimum = minimum_runs(statistic)
        est = math.nan if estimate is None else float(estimate)
        if untestable:
            needed = "none: this task cannot answer (see note)"
        elif math.isnan(est):
            needed = "— (no estimate)"
        else:
            needed = runs_needed(statistic, observed if observed is not None
                                 else _observed_effect(statistic, est, row), self)
        cell = dict(estimate=est, ci_low=low, ci_high=high,
                    **(dict(n_x=counts[0], n_y=counts[1]) if len(counts) > 1 else dict(n_runs=counts[0])))
        if row is not None:  # the runs a row left out and why (stats.efficiency_over_runs), said in the cell
            cell.update({k: row[k] for k in ("runs", "failed", "old_path", "undefined") if k in row})
        text = format_ci(cell, digits=digits, min_runs=minimum)
        measure = f"{self.measure}; threshold: {self.threshold}" if self.measure else f"threshold: {self.threshold}"
        return LedgerRow(
            claim=self.text, reference=self.reference, thesis=self.thesis, measure=measure, ours=text,
            n=" vs ".join(str(c) for c in counts),
            verdict=verdict((low, high), self, n, statistic=statistic, untestable=untestable),
            runs_needed=needed, interval=f"{INTERVAL_WORDS[statistic]}; trustworthy from n = {minimum}",
            note=untestable or "")


def ledger(rows: Sequence[LedgerRow]) -> pd.DataFrame:
    """A claims-ledger table from :class:`LedgerRow` objects, one row each, in order."""
    rows = list(rows)
    if not all(isinstance(r, LedgerRow) for r in rows):
        raise TypeError("ledger expects LedgerRow objects (from Claim.check)")
    columns = list(LedgerRow.__dataclass_fields__)
    return pd.DataFrame([asdict(r) for r in rows], columns=columns)
