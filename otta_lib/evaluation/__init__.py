"""Bring your own agent: run it through the OTTA suite and get a report card beside every agent of the thesis.

:func:`evaluate` (and ``otta evaluate AGENT --suite smoke|small|paper``) trains a user's agent -- a factory named
``path/to/file.py:make`` or ``package.module:make`` (:mod:`otta_lib.agents.external`; the protocol is
``docs/agent_protocol.md``) -- on the suite's tasks (:mod:`otta_lib.evaluation.suite`), stores its runs like any
study's, and executes the report card (``notebooks/report_card.ipynb``, :mod:`otta_lib.evaluation.card`).

Importing this package loads no framework.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

from otta_lib.evaluation.suite import EXPERIMENT, SUITES, TASKS, SuiteTask, suite_specs


@dataclass
class Evaluation:
    """What :func:`evaluate` did: the agent's ``name``, its run folder ``out``, the sweep's ``report`` and the
    executed ``card`` (None when not built)."""

    name: str
    suite: str
    out: Path
    report: object
    card: Path | None
    runs: int

    def __str__(self):
        card = f"; report card: {self.card}" if self.card else ""
        return f"{self.name} on the {self.suite} suite into {self.out}: {self.report}{card}"


def default_out(name: str, suite: str) -> Path:
    """Where an agent's runs go: ``data/evaluate/NAME/SUITE`` (one folder per agent, so two agents never share a
    run id: every external run's id names the agent family, not the user's agent)."""
    return Path("data") / "evaluate" / name / suite


def _check_folder_owner(out: Path, factory: str, name: str) -> None:
    """A folder holds one agent's runs: runs of another factory there are an error, not something to overwrite."""
    import json

    if not out.is_dir():
        return
    for path in sorted(out.glob("*.json")):
        if path.name.startswith("."):
            continue
        try:
            kwargs = json.loads(path.read_text()).get("spec", {}).get("agent_kwargs", {})
        except (ValueError, AttributeError):
            continue  # storage names a corrupt manifest when the sweep reads it
        if kwargs.get("factory") not in (None, factory):
            raise ValueError(f"{out} holds runs of another agent ({kwargs.get('factory')!r}, run {path.stem}); give "
                             f"this one its own --name or --out")


def _preflight(spec) -> None:
    """Build the agent once before any run: a factory returning a non-agent fails now, with its reason, rather
    than as one failed manifest per run."""
    from otta_lib.agents import base, get_family

    family = get_family(spec.agent)
    base.close(family.build(spec, spec.agent_config()))


def _check_run_timeout(run_timeout) -> float | None:
    """Seconds (or None) of ``run_timeout``: a positive number, None, "default", or a duration such as "6h"."""
    from otta_lib.agents.deadline import DEFAULT, parse_duration

    if run_timeout is None:
        return None
    if isinstance(run_timeout, str):
        return parse_duration(DEFAULT if run_timeout == "default" else run_timeout)
    if isinstance(run_timeout, bool) or not isinstance(run_timeout, (int, float)) or not 0 < run_timeout < math.inf:
        raise ValueError(f"run_timeout must be a positive number of seconds or None, got {run_timeout!r}")
    return float(run_timeout)


@contextlib.contextmanager
def _run_timeout(seconds: float | None):
    """The run limit for the processes this sweep trains in: they read it from the environment (a pool worker
    inherits it; it is not part of a run's spec, so changing it keeps finished runs). Restored afterwards."""
    from otta_lib.agents.deadline import ENV_VAR

    before = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = "none" if seconds is None else repr(seconds)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = before


def evaluate(agent: str, suite: str = "small", *, name: str | None = None, out=None, executor: str = "serial",
             workers: int = 1, reps: int = 2000, progress: bool = True, address: str | None = None,
             card: bool = True, run_timeout: float | None | str = "default") -> Evaluation:
    """Run ``agent`` (``"path/to/file.py:factory"`` or ``"module:factory"``) through the OTTA suite ``suite``
    and build its report card.

    ``name`` (default: the file's or module's name) labels the agent on the card and names its run folder
    ``out`` (default :func:`default_out`). Runs already finished there are skipped, so an interrupted evaluation
    resumes; ``executor``/``workers``/``address`` are :func:`otta_lib.experiments.executors.run_sweep`'s. A bad
    factory, or one that builds something that is not an agent, is a ``ValueError`` naming what is missing,
    before anything runs; runs that fail (e.g. an agent that reports no episodes) are a ``RuntimeError`` naming
    the first one's error, with every traceback in its manifest. The card (``reps`` bootstrap resamples) is
    ``OUT/report_card.ipynb`` with its figures and tables in ``OUT/figures/``.

    ``run_timeout`` is each run's wall-clock limit in seconds (None: none; by default
    :data:`otta_lib.agents.deadline.DEFAULT`): a run still going then is ended and stored as failed with the reason
    (:mod:`otta_lib.agents.deadline`). It covers the factory's call before the sweep too.
    """
    from otta_lib.agents.external import check_name, default_name, load_factory
    from otta_lib.evaluation.suite import _check_suite
    from otta_lib.experiments.executors import run_sweep
    from otta_lib.reports import check_reps

    _check_suite(suite)
    check_reps(reps)
    limit = _check_run_timeout(run_timeout)
    load_factory(agent)
    name = check_name(name if name is not None else default_name(agent))
    out = Path(out) if out is not None else default_out(name, suite)
    _check_folder_owner(out, agent, name)
    specs = suite_specs(suite, agent, name)
    with _run_timeout(limit):
        _preflight(specs[0])
        report = run_sweep(specs, out, executor=executor, workers=workers, progress=progress, address=address)
    if report.failed:
        run_id, last = next(iter(report.failed.items()))
        raise RuntimeError(f"{len(report.failed)} of {len(specs)} runs of {name!r} failed, e.g. {run_id}: {last} "
                           f"(tracebacks in their manifests in {out})")
    path = None
    if card:
        from otta_lib.evaluation.card import execute_card

        path = execute_card(out, suite, reps=reps, progress=progress)
    return Evaluation(name=name, suite=suite, out=out, report=report, card=path, runs=len(specs))


__all__ = ["EXPERIMENT", "SUITES", "TASKS", "Evaluation", "SuiteTask", "default_out", "evaluate", "suite_specs"]
