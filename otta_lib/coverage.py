"""How often the project's 95% intervals cover the truth at the n it has, and how many runs a decision needs.

Issue 34, sections 2 and 4. A nominal 95% interval is trustworthy at ``n`` runs when, over many simulated studies of
``n`` runs from a data-generating process whose truth is known, it covers the truth in at least 90% of them
(:data:`TRUSTWORTHY`) -- for every process of its kind, since the project's data come from none of them in
particular. :func:`coverage` measures that; :func:`minimum_trustworthy_n` reads off the smallest n of a grid from
which it holds; :data:`INTERVALS` declares, per statistic, that n as measured (``min_n``), and tests/test_coverage.py
pins it. :func:`runs_needed` asks the same simulation a second question: at the effect a ledger row observed, from
how many runs per side would the interval exclude "no effect" in most studies (:data:`POWER`)?

The statistics, each with the interval the project computes for it (:data:`INTERVALS`):

- ``wilson``: one rate (:func:`otta_lib.stats.wilson_interval`, :func:`otta_lib.stats.rate`);
- ``newcombe``: a difference of two rates (:func:`otta_lib.stats.newcombe_difference`);
- ``poi_score``: P(A > B), Newcombe's score interval (:func:`otta_lib.stats.poi_score_interval`);
- ``sign_wilson``: a paired comparison, Wilson's interval over the untied seeds
  (:func:`otta_lib.stats.paired_improvement`);
- ``iqm_bootstrap``: the IQM by the stratified percentile bootstrap, the project's interval until now
  (:func:`otta_lib.stats.aggregate`, run with the very kernel it uses);
- ``poi_bootstrap``: P(A > B) by the same bootstrap (:func:`otta_lib.stats.probability_of_improvement`).

A process (:class:`Process`) draws ``studies`` independent studies of ``n`` runs at once (``n`` per side for a
comparison) and knows its truth. :data:`PROCESSES` holds, per kind of data, the ones the coverage is taken over:
rates near 0 and 1 as well as in the middle (the project's rates are 0 of 29 and 5 of 5), symmetric and skewed
per-run scores and a mixture with failed runs, P(A > B) from 1/2 to 0.9 with equal and unequal spreads and with
ties. Everything is seeded: the same call gives the same table.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from otta_lib import stats as S

__all__ = [
    "GRID",
    "TRUSTWORTHY",
    "POWER",
    "KINDS",
    "Process",
    "Interval",
    "INTERVALS",
    "PROCESSES",
    "bernoulli",
    "two_bernoulli",
    "normal_scores",
    "beta_scores",
    "failure_mixture",
    "normal_shift",
    "discrete_pair",
    "paired_seeds",
    "simulate",
    "coverage",
    "minimum_trustworthy_n",
    "decision_rate",
    "runs_needed",
]

#: The runs per side the project could have: the n at which coverage is measured and runs are counted.
GRID = (3, 5, 10, 20, 30)

#: The coverage a nominal 95% interval must reach to be trusted (issue 34: ">= 90% of simulated studies").
TRUSTWORTHY = 0.90

#: The fraction of simulated studies that must decide for a number of runs to count as enough (the usual 80%).
POWER = 0.80

#: The kinds of data an interval takes, as a process draws them for ``studies`` studies of ``n`` runs:
#: ``rate``: successes ``(studies,)``; ``two_rates``: successes per side; ``scores``: ``(studies, n)``;
#: ``two_samples``: ``(studies, n)`` per side; ``paired``: wins and losses ``(studies,)`` over ``n`` seeds.
KINDS = ("rate", "two_rates", "scores", "two_samples", "paired")


# --------------------------------------------------------------------------------------------------------------
# data-generating processes of known truth


@dataclass(frozen=True)
class Process:
    """Synthetic runs of known truth: ``draw(rng, n, studies)`` returns a tuple of arrays of the process's
    ``kind`` (:data:`KINDS`) for ``studies`` independent studies of ``n`` runs (per side), and ``truth`` is the
    value of the statistic the intervals estimate (a rate, a difference of rates, the population IQM, P(A > B),
    the probability of a win on a seed where the two differ)."""

    name: str
    kind: str
    truth: float
    draw: Callable[[np.random.Generator, int, int], tuple] = field(repr=False, compare=False)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {list(KINDS)}, got {self.kind!r}")
        if not isinstance(self.truth, (int, float)) or not math.isfinite(self.truth):
            raise ValueError(f"truth must be a finite number, got {self.truth!r}")


def _probability(name: str, p, *, open_interval: bool = False) -> float:
    ok = isinstance(p, (int, float, np.integer, np.floating)) and not isinstance(p, bool) and math.isfinite(p)
    if not ok or not ((0 < p < 1) if open_interval else (0 <= p <= 1)):
        allowed = "(0, 1)" if open_interval else "[0, 1]"
        raise ValueError(f"{name} must be a probability in {allowed}, got {p!r}")
    return float(p)


def bernoulli(p: float) -> Process:
    """Runs that succeed with probability ``p``: the successes of each study; truth ``p``."""
    p = _probability("p", p)
    return Process(f"bernoulli(p={p:g})", "rate", p, lambda rng, n, studies: (rng.binomial(n, p, studies),))


def two_bernoulli(p1: float, p2: float) -> Process:
    """Two sides of runs succeeding with probabilities ``p1`` and ``p2``; truth ``p1 - p2``."""
    p1, p2 = _probability("p1", p1), _probability("p2", p2)
    return Process(f"two_bernoulli(p1={p1:g}, p2={p2:g})", "two_rates", p1 - p2,
                   lambda rng, n, studies: (rng.binomial(n, p1, studies), rng.binomial(n, p2, studies)))


def _population_iqm(pdf: Callable, ppf: Callable) -> float:
    """The interquartile mean of a continuous distribution, ``E[X | q25 <= X <= q75]``: what the sample IQM
    (the 25% trimmed mean) estimates."""
    from scipy.integrate import quad

    q25, q75 = float(ppf(0.25)), float(ppf(0.75))
    return quad(lambda v: v * pdf(v), q25, q75, limit=200)[0] / 0.5


def normal_scores(mean: float = 0.5, sd: float = 0.2) -> Process:
    """Per-run scores from a normal distribution; truth its IQM (its mean, by symmetry)."""
    if not (math.isfinite(mean) and math.isfinite(sd) and sd > 0):
        raise ValueError(f"normal_scores needs a finite mean and a positive sd, got mean={mean!r}, sd={sd!r}")
    return Process(f"normal(mean={mean:g}, sd={sd:g})", "scores", float(mean),
                   lambda rng, n, studies: (rng.normal(mean, sd, (studies, n)),))


def beta_scores(a: float, b: float) -> Process:
    """Per-run scores in [0, 1] from a Beta(a, b) distribution (skewed unless ``a == b``: Beta(8, 2) piles up
    near 1 as returns of runs that mostly converged do); truth its population IQM."""
    from scipy.stats import beta

    if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"beta_scores needs positive shapes, got a={a!r}, b={b!r}")
    dist = beta(a, b)
    return Process(f"beta(a={a:g}, b={b:g})", "scores", _population_iqm(dist.pdf, dist.ppf),
                   lambda rng, n, studies: (rng.beta(a, b, (studies, n)),))


def failure_mixture(fail: float = 0.2, good=(0.9, 0.05), bad=(0.1, 0.05)) -> Process:
    """Per-run scores of an agent whose runs fail with probability ``fail``: normal around ``good`` (mean, sd)
    for runs that learned, around ``bad`` for runs that did not; truth the mixture's population IQM."""
    from scipy.optimize import brentq
    from scipy.stats import norm

    fail = _probability("fail", fail, open_interval=True)
    (mg, sg), (mb, sb) = good, bad

    def pdf(v):
        return (1 - fail) * norm.pdf(v, mg, sg) + fail * norm.pdf(v, mb, sb)

    def cdf(v):
        return (1 - fail) * norm.cdf(v, mg, sg) + fail * norm.cdf(v, mb, sb)

    lo, hi = min(mg - 12 * sg, mb - 12 * sb), max(mg + 12 * sg, mb + 12 * sb)

    def ppf(q):
        return brentq(lambda v: cdf(v) - q, lo, hi, xtol=1e-14)

    def draw(rng, n, studies):
        failed = rng.random((studies, n)) < fail
        return (np.where(failed, rng.normal(mb, sb, (studies, n)), rng.normal(mg, sg, (studies, n))),)

    return Process(f"failure_mixture(fail={fail:g})", "scores", _population_iqm(pdf, ppf), draw)


def normal_shift(theta: float, sd_ratio: float = 1.0) -> Process:
    """Two sides of per-run scores, A ~ N(delta, sd_ratio^2) and B ~ N(0, 1), with ``delta`` chosen so that
    P(A > B) = ``theta``: ``delta = sqrt(1 + sd_ratio^2) * Phi^-1(theta)``. ``sd_ratio != 1`` is the
    Behrens-Fisher case (unequal spreads), where P(A > B) can be 1/2 while the distributions differ."""
    from scipy.stats import norm

    theta = _probability("theta", theta, open_interval=True)
    if not (sd_ratio > 0 and math.isfinite(sd_ratio)):
        raise ValueError(f"sd_ratio must be a positive number, got {sd_ratio!r}")
    delta = math.sqrt(1 + sd_ratio ** 2) * float(norm.ppf(theta))
    return Process(f"normal_shift(theta={theta:g}, sd_ratio={sd_ratio:g})", "two_samples", theta,
                   lambda rng, n, studies: (rng.normal(delta, sd_ratio, (studies, n)),
                                            rng.normal(0.0, 1.0, (studies, n))))


def discrete_pair(px: Sequence[float], py: Sequence[float], values: Sequence[float] = (0.0, 0.5, 1.0)) -> Process:
    """Two sides of per-run scores on a few ``values`` (probabilities ``px`` for A, ``py`` for B): many ties, as
    runs that all end on the old path's return or all at 0 give; truth P(A > B) + P(A = B)/2."""
    px, py, v = (np.asarray(a, dtype=float) for a in (px, py, values))
    for name, p in (("px", px), ("py", py)):
        if p.shape != v.shape or (p < 0).any() or not math.isclose(p.sum(), 1.0):
            raise ValueError(f"{name} must be probabilities over the {len(v)} values, summing to 1, got {p.tolist()}")
    gt = np.greater.outer(v, v)
    truth = float(px @ (gt + 0.5 * np.equal.outer(v, v)) @ py)
    return Process(f"discrete_pair(px={px.tolist()}, py={py.tolist()})", "two_samples", truth,
                   lambda rng, n, studies: (rng.choice(v, (studies, n), p=px), rng.choice(v, (studies, n), p=py)))


def paired_seeds(win: float, tie: float = 0.0) -> Process:
    """``n`` seeds on which A and B are identical with probability ``tie`` (by construction, as a WorldCloner
    that never froze is PPO) and otherwise A wins with probability ``win``: the wins and losses of each study;
    truth ``win``, the probability of a win on a seed where they differ."""
    win, tie = _probability("win", win), _probability("tie", tie)
    if tie >= 1:
        raise ValueError(f"tie must be below 1 (some seeds must differ), got {tie!r}")

    def draw(rng, n, studies):
        untied = rng.binomial(n, 1 - tie, studies)
        wins = rng.binomial(untied, win)
        return wins, untied - wins

    return Process(f"paired_seeds(win={win:g}, tie={tie:g})", "paired", win, draw)


def _default_processes() -> dict[str, tuple[Process, ...]]:
    return {
        "rate": tuple(bernoulli(p) for p in (0.05, 0.2, 0.5, 0.8, 0.95)),
        "two_rates": tuple(two_bernoulli(a, b) for a, b in
                           ((0.05, 0.05), (0.5, 0.5), (0.95, 0.95), (0.3, 0.05), (0.8, 0.5), (0.95, 0.5))),
        "scores": (normal_scores(0.5, 0.2), beta_scores(8, 2), beta_scores(2, 5), failure_mixture(0.2)),
        "two_samples": (normal_shift(0.5), normal_shift(0.7), normal_shift(0.9), normal_shift(0.7, sd_ratio=3.0),
                        discrete_pair((0.2, 0.2, 0.6), (0.6, 0.2, 0.2)),
                        discrete_pair((0.0, 0.3, 0.7), (0.0, 0.3, 0.7))),
        "paired": tuple(paired_seeds(w, t) for w in (0.5, 0.8, 0.95) for t in (0.0, 0.4)),
    }


#: Per kind of data, the processes coverage is taken over (the worst of them decides).
PROCESSES: dict[str, tuple[Process, ...]] = _default_processes()


# --------------------------------------------------------------------------------------------------------------
# the intervals, each computed for many studies at once


def _bootstrap_seed(seed: int) -> int:
    return int(np.random.SeedSequence(seed).generate_state(1)[0])


def _iqm_of_each_column(resamples: np.ndarray) -> np.ndarray:
    """stats' IQM kernel applied to each column (study) of ``(resamples, runs, studies)``: the same partition,
    slice and mean over runs."""
    low = int(0.25 * resamples.shape[1])
    part = np.partition(resamples, (low, resamples.shape[1] - low - 1), axis=1)
    return np.mean(part[:, low:resamples.shape[1] - low], axis=1)


def _poi_of_each_column(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """stats' P(X > Y) kernel for each column (study) of ``(resamples, runs, studies)``, before its mean over
    tasks."""
    gt = (x[:, :, None, :] > y[:, None, :, :]).mean(axis=(1, 2))
    eq = (x[:, :, None, :] == y[:, None, :, :]).mean(axis=(1, 2))
    return gt + 0.5 * eq


#: Resampled values held at once by the bootstraps here (bounds their memory: about 8 bytes each).
_CELLS = 4_000_000


def _bootstrap_by_columns(arrays: list[np.ndarray], statistic, cells_per_study: int, *, confidence, seed, reps):
    """The project's stratified percentile bootstrap (:func:`otta_lib.stats._percentile_interval`, the kernel
    :func:`~otta_lib.stats.aggregate` and :func:`~otta_lib.stats.probability_of_improvement` run) of many studies
    at once: each study is a column, i.e. a stratum, so its runs are resampled on their own, exactly as that
    study alone would be. Chunks of studies bound the memory."""
    studies = arrays[0].shape[0]
    chunk = max(1, _CELLS // max(1, S._BLOCK * cells_per_study))
    lows, highs = [], []
    with S._seeded(_bootstrap_seed(seed)):
        for start in range(0, studies, chunk):
            cols = [a[start:start + chunk].T for a in arrays]  # (runs, studies)
            lo, hi = S._percentile_interval(cols, statistic, int(reps), confidence)
            lows.append(lo)
            highs.append(hi)
    return np.concatenate(lows), np.concatenate(highs)


def _wilson_studies(data, n, *, confidence, seed, reps):
    return S.wilson_interval(data[0], n, confidence)


def _newcombe_studies(data, n, *, confidence, seed, reps):
    r = S.newcombe_difference(data[0], n, data[1], n, confidence)
    return r["ci_low"], r["ci_high"]


def _poi_score_studies(data, n, *, confidence, seed, reps):
    x, y = data
    theta = S._poi_along(x, y, axis=-1)  # the estimate of poi_score_interval, per study
    return S._poi_score_bounds(theta, x.shape[1], y.shape[1], S._z(confidence))


def _sign_wilson_studies(data, n, *, confidence, seed, reps):
    wins, losses = data
    untied = wins + losses
    low, high = np.full(wins.shape, np.nan), np.full(wins.shape, np.nan)
    some = untied > 0  # every seed tied: no interval, as paired_improvement gives none
    if some.any():
        low[some], high[some] = S.wilson_interval(wins[some], untied[some], confidence)
    return low, high


def _iqm_bootstrap_studies(data, n, *, confidence, seed, reps):
    return _bootstrap_by_columns([data[0]], _iqm_of_each_column, n, confidence=confidence, seed=seed, reps=reps)


def _poi_bootstrap_studies(data, n, *, confidence, seed, reps):
    return _bootstrap_by_columns(list(data), _poi_of_each_column, 2 * n + n * n, confidence=confidence, seed=seed,
                                 reps=reps)


@dataclass(frozen=True)
class Interval:
    """A statistic's interval as the project computes it, for many studies at once: ``bounds(data, n, *,
    confidence, seed, reps)`` returns ``(low, high)`` arrays ``(studies,)`` for data of ``kind``. ``min_n``
    is the smallest n of :data:`GRID` from which the simulation found coverage >= :data:`TRUSTWORTHY` for every
    process of :data:`PROCESSES` (``None``: at no n of the grid), and ``null`` the value of "no effect" a
    decision excludes (``None``: a threshold the claim states)."""

    name: str
    kind: str
    bounds: Callable = field(repr=False, compare=False)
    min_n: int | None
    null: float | None
    reference: str


#: The project's intervals, with the smallest n at which each is trustworthy, as measured by
#: ``minimum_trustworthy_n(coverage(name, studies=..., seed=12345))`` over :data:`PROCESSES` (20,000 studies per
#: n for the rates, 10,000 for ``poi_score``, 1,000 of 2,000 resamples for the bootstraps) and pinned by
#: tests/test_coverage.py. Worst coverage over the processes at n = 3, 5, 10, 20, 30:
#:
#: - ``wilson`` 0.854, 0.935, 0.915, 0.922, 0.939 (exact: 0.857 at n = 3, p = 0.05: 1 of 3 excludes 0.05);
#: - ``newcombe`` 0.933, 0.942, 0.947, 0.950, 0.947;
#: - ``poi_score`` 0.903, 0.946, 0.934, 0.932, 0.928. Declared 5, not 3: at 3 vs 3 its coverage at P = 1/2 is
#:   exactly 0.900 (2 of the 20 orders of 6 runs separate completely and exclude 1/2), on the bar and not over
#:   it, and a "decision" there is made in 10% of studies where the exact test cannot reject (p = 0.1);
#: - ``sign_wilson`` 0.839, 0.908, 0.916, 0.923, 0.939 (over the seeds that differ; 40% ties at n = 5 is the
#:   worst case, exact 0.909);
#: - ``iqm_bootstrap`` 0.741, 0.871, 0.931, 0.948, 0.943;
#: - ``poi_bootstrap`` 0.464, 0.703, 0.861, 0.911, 0.928 (P = 0.9: at 3 runs 57% of its intervals are [1, 1]).
INTERVALS: dict[str, Interval] = {i.name: i for i in (
    Interval("wilson", "rate", _wilson_studies, 5, None, "stats.wilson_interval / stats.rate (Wilson 1927)"),
    Interval("newcombe", "two_rates", _newcombe_studies, 3, 0.0,
             "stats.newcombe_difference (Newcombe 1998, method 10)"),
    Interval("poi_score", "two_samples", _poi_score_studies, 5, 0.5,
             "stats.poi_score_interval (Newcombe 2006, method 5)"),
    Interval("sign_wilson", "paired", _sign_wilson_studies, 5, 0.5,
             "stats.paired_improvement (Wilson's interval over the seeds where the two differ)"),
    Interval("iqm_bootstrap", "scores", _iqm_bootstrap_studies, 10, None,
             "stats.aggregate(metrics='iqm'): stratified percentile bootstrap (rliable)"),
    Interval("poi_bootstrap", "two_samples", _poi_bootstrap_studies, 20, 0.5,
             "stats.probability_of_improvement: stratified percentile bootstrap (rliable)"),
)}


# --------------------------------------------------------------------------------------------------------------
# simulation


def _interval(interval) -> Interval:
    if isinstance(interval, Interval):
        return interval
    if interval not in INTERVALS:
        raise ValueError(f"unknown interval {interval!r}; choose from {list(INTERVALS)} or pass an Interval")
    return INTERVALS[interval]


def _check_run_args(ns, studies, seed, confidence, reps) -> tuple[int, ...]:
    ns = (ns,) if isinstance(ns, (int, np.integer)) and not isinstance(ns, bool) else tuple(ns)
    if not ns or any(isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1 for n in ns):
        raise ValueError(f"ns must be run counts >= 1, got {ns!r}")
    if list(ns) != sorted(set(ns)):
        raise ValueError(f"ns must be increasing and without repeats, got {ns!r}")
    for name, value, low in (("studies", studies, 1), ("reps", reps, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not (0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    S._z(confidence)
    return tuple(int(n) for n in ns)


def _stream(seed: int, process: Process, n: int) -> np.random.SeedSequence:
    # one stream per (seed, process, n), named by stable checksums (hash() of a str changes between processes)
    return np.random.SeedSequence([int(seed), zlib.crc32(process.name.encode()), int(n)])


def simulate(interval, process: Process, n: int, *, studies: int = 400, seed: int = 0, confidence: float = 0.95,
             reps: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """The intervals of ``studies`` simulated studies of ``n`` runs (per side) from ``process``: ``(low, high)``,
    each ``(studies,)``. ``interval``: a name from :data:`INTERVALS` or an :class:`Interval`; its kind must be
    the process's. ``reps``: bootstrap resamples (the project's default, 2,000). Seeded by ``seed``, the
    process's name and ``n``."""
    iv = _interval(interval)
    if not isinstance(process, Process):
        raise ValueError(f"process must be a Process (e.g. coverage.bernoulli(0.5)), got {type(process).__name__}")
    if iv.kind != process.kind:
        raise ValueError(f"interval {iv.name!r} takes {iv.kind!r} data; process {process.name!r} draws "
                         f"{process.kind!r}")
    (n,) = _check_run_args(n, studies, seed, confidence, reps)
    data_seed, boot_seed = _stream(seed, process, n).spawn(2)
    data = process.draw(np.random.default_rng(data_seed), n, int(studies))
    low, high = iv.bounds(data, n, confidence=confidence, seed=int(boot_seed.generate_state(1)[0]), reps=int(reps))
    return np.asarray(low, dtype=float), np.asarray(high, dtype=float)


def coverage(interval, processes: Sequence[Process] | None = None, ns: Sequence[int] = GRID, *, studies: int = 400,
             seed: int = 0, confidence: float = 0.95, reps: int = 2000) -> pd.DataFrame:
    """The real coverage of ``interval``'s nominal ``confidence`` interval at each ``n`` of ``ns``, for each of
    ``processes`` (default: :data:`PROCESSES` of its kind).

    One row per (process, n): ``interval, process, truth, n, studies, coverage`` (the fraction of studies whose
    interval holds the truth, ends included; a missing interval does not), ``mc_se`` (its Monte Carlo standard
    error, ``sqrt(c (1 - c) / studies)``), ``degenerate`` (the fraction of zero-width intervals) and
    ``median_width``.
    """
    iv = _interval(interval)
    procs = PROCESSES[iv.kind] if processes is None else tuple(processes)
    if not procs:
        raise ValueError("processes is empty: give at least one Process")
    ns = _check_run_args(ns, studies, seed, confidence, reps)
    rows = []
    for proc in procs:
        for n in ns:
            low, high = simulate(iv, proc, n, studies=studies, seed=seed, confidence=confidence, reps=reps)
            covered = (low <= proc.truth) & (proc.truth <= high)
            c = float(covered.mean())
            rows.append(dict(interval=iv.name, process=proc.name, truth=proc.truth, n=n, studies=int(studies),
                             coverage=c, mc_se=math.sqrt(c * (1 - c) / studies),
                             degenerate=float((high == low).mean()), median_width=float(np.nanmedian(high - low))))
    return pd.DataFrame(rows, columns=["interval", "process", "truth", "n", "studies", "coverage", "mc_se",
                                       "degenerate", "median_width"])


def minimum_trustworthy_n(table: pd.DataFrame, level: float = TRUSTWORTHY) -> dict[str, int | None]:
    """Per interval of a :func:`coverage` table (several concatenated are fine), the smallest n of the table's
    grid from which its coverage is at least ``level`` for every process and every larger n of the grid:
    ``None`` where no n qualifies (trustworthy at more runs than the grid's largest, if at all). Requiring the
    larger n too keeps a lucky dip of a discrete interval's coverage from declaring it trustworthy early."""
    need = {"interval", "process", "n", "coverage"}
    if not isinstance(table, pd.DataFrame) or not need <= set(table.columns):
        raise ValueError(f"table must be a coverage() DataFrame with columns {sorted(need)}")
    if len(table) == 0:
        raise ValueError("table is empty: run coverage() first")
    if not (0 < level < 1):
        raise ValueError(f"level must be a coverage in (0, 1), got {level!r}")
    out = {}
    for name, g in table.groupby("interval", sort=False):
        worst = g.groupby("n")["coverage"].min().sort_index()
        holds = (worst >= level).to_numpy()
        # the first n from which every larger n also holds
        tail_holds = np.flip(np.logical_and.accumulate(np.flip(holds)))
        first = np.flatnonzero(tail_holds)
        out[name] = int(worst.index[first[0]]) if first.size else None
    return out


# --------------------------------------------------------------------------------------------------------------
# runs a decision needs


def decision_rate(interval, process: Process, n: int, null: float, *, studies: int = 400, seed: int = 0,
                  confidence: float = 0.95, reps: int = 2000) -> float:
    """The fraction of simulated studies of ``n`` runs from ``process`` whose interval decides against ``null``
    (:func:`otta_lib.stats.excludes_null`: strictly on one side, with width): the power of the interval at
    that effect, or its false-decision rate where the truth is ``null``."""
    low, high = simulate(interval, process, n, studies=studies, seed=seed, confidence=confidence, reps=reps)
    return float(np.mean(S.excludes_null(low, high, null)))


#: Observed P(A > B) of 0 or 1 (complete separation) are taken as this far inside (0, 1): a normal shift of
#: infinite size is no data-generating process, and 3 runs per side separate often at 0.99 already.
_SEPARATION = 0.01


def _process_for(statistic: str, observed) -> Process:
    """The data-generating process at the effect a ledger row observed."""
    if statistic == "rate":
        return bernoulli(_probability("observed rate", observed))
    if statistic == "rate_difference":
        try:
            p1, p2 = observed
        except (TypeError, ValueError):
            raise ValueError(f"rate_difference needs observed=(p1, p2), the two rates, got {observed!r}") from None
        return two_bernoulli(p1, p2)
    if statistic == "poi":
        theta = _probability("observed P(A > B)", observed)
        return normal_shift(min(max(theta, _SEPARATION), 1 - _SEPARATION))
    if statistic == "paired":
        try:
            win, tie = observed
        except (TypeError, ValueError):
            raise ValueError(f"paired needs observed=(win, tie): the fraction of untied seeds A won and the "
                             f"fraction of seeds tied, got {observed!r}") from None
        return paired_seeds(win, tie)
    if statistic == "iqm":
        try:
            location, spread = (float(v) for v in observed)
        except (TypeError, ValueError):
            raise ValueError(f"iqm needs observed=(iqm, sd) of the per-run scores, got {observed!r}") from None
        return normal_scores(location, spread)
    raise ValueError(f"statistic must be one of {list(_STATISTICS)}, got {statistic!r}")


#: Per statistic of a ledger row, the interval the project decides it with.
_STATISTICS = {"rate": "wilson", "rate_difference": "newcombe", "poi": "poi_score", "paired": "sign_wilson",
               "iqm": "iqm_bootstrap"}


def runs_needed(statistic: str, observed, null: float | None = None, *, ns: Sequence[int] = GRID,
                power: float = POWER, studies: int = 400, seed: int = 0, confidence: float = 0.95,
                reps: int = 2000) -> dict:
    """How many runs per side a decision would need at the effect a ledger row observed: the smallest ``n`` of
    ``ns`` at which the project's interval for ``statistic`` excludes ``null`` in at least ``power`` of simulated
    studies drawn at that effect, counting only the n at which that interval is trustworthy
    (:attr:`Interval.min_n`: below it a "decision" is one the interval cannot back).

    ``statistic`` and ``observed``: ``"rate"`` (the observed rate; ``null`` the claim's threshold, required),
    ``"rate_difference"`` (``(p1, p2)``; ``null`` 0), ``"poi"`` (the observed P(A > B); ``null`` 1/2; 0 and 1
    are taken as 0.01 and 0.99, and the runs are normal with that shift), ``"paired"`` (``(win, tie)``: the
    fraction of untied seeds A won, and of seeds tied; ``null`` 1/2), ``"iqm"`` (``(iqm, sd)`` of the per-run
    scores, taken as normal; ``null`` the threshold, required).

    Returns ``{"statistic", "interval", "runs", "text", "power", "null", "grid"}``: ``runs`` the number, or
    ``None`` when no n of the grid decides often enough -- then ``text`` is ``"> 30"`` (the grid's largest):
    at this effect more seeds than the grid would be needed, and at an effect of (almost) nothing, as
    0 of 29 against 0 of 10, no number of seeds will do; ``power`` is the decision rate at ``runs`` (or at the
    grid's largest n). This is power at the observed effect, which is itself an estimate: read it as "the runs
    a decision would need if the effect were what we saw", not as a guarantee.
    """
    if statistic not in _STATISTICS:
        raise ValueError(f"statistic must be one of {list(_STATISTICS)}, got {statistic!r}")
    iv = INTERVALS[_STATISTICS[statistic]]
    if null is None:
        if iv.null is None:
            raise ValueError(f"a {statistic!r} claim compares with a threshold: pass null=<the claim's value>")
        null = iv.null
    if isinstance(null, bool) or not isinstance(null, (int, float)) or not math.isfinite(null):
        raise ValueError(f"null must be a finite number, got {null!r}")
    if isinstance(power, bool) or not isinstance(power, (int, float)) or not (0 < power < 1):
        raise ValueError(f"power must be a number in (0, 1), got {power!r}")
    ns = _check_run_args(ns, studies, seed, confidence, reps)
    process = _process_for(statistic, observed)
    out = dict(statistic=statistic, interval=iv.name, runs=None, text=f"> {ns[-1]}", power=math.nan,
               null=float(null), grid=ns)
    usable = [n for n in ns if iv.min_n is not None and n >= iv.min_n]
    for n in usable:
        rate = decision_rate(iv, process, n, null, studies=studies, seed=seed, confidence=confidence, reps=reps)
        out["power"] = rate
        if rate >= power:
            out.update(runs=n, text=str(n))
            break
    return out
