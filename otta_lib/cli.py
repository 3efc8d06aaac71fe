"""The ``otta`` command: the NovGrid catalogue, the chapters' sweeps, their validation and reports, benchmarks.

Errors are one line on standard error (exit 2); ``otta --debug ...`` shows the full traceback instead.
"""

from __future__ import annotations

import argparse
import json
import sys

DESCRIPTION = ("otta: the NovGrid catalogue, the chapters' sweeps, their validation and reports, benchmarks. "
               "Errors are one line on standard error (exit 2); 'otta --debug COMMAND ...' shows the traceback.")


def _novelties(args) -> int:
    from otta_lib.novgrid import NOVELTIES

    rows = [n.as_dict() for n in NOVELTIES.values()]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title="NovGrid novelties (Table 3.1 exemplars and the chapters' environment novelties)")
    columns = ("name", "exemplar", "category", "arity", "solution_change", "changes", "before", "after",
               "default_env")
    for col in columns:
        table.add_column(col)
    for row in rows:
        table.add_row(*(str(row[c]) for c in columns))
    Console(width=200).print(table)
    return 0


def _envs(args) -> int:
    from otta_lib.control import registered_ids as control_ids
    from otta_lib.novgrid import registered_ids as novgrid_ids

    ids = novgrid_ids() + control_ids()
    print(json.dumps(ids, indent=2) if args.json else "\n".join(ids))
    return 0


def _bench(args) -> int:
    if args.target == "runner":
        from otta_lib.bench.runner import main as bench_runner

        return bench_runner(out=args.out or "data/bench/runner.json")
    if args.target == "exploration":
        from otta_lib.bench.exploration import main as bench_exploration

        return bench_exploration(out=args.out or "data/bench/exploration.json", progress=not args.no_progress)
    if args.target == "worldcloner":
        from otta_lib.bench.worldcloner import main as bench_worldcloner

        return bench_worldcloner(out=args.out or "data/bench/worldcloner.json")
    if args.target == "dreamer":
        from otta_lib.bench.dreamer import main as bench_dreamer

        return bench_dreamer(out=args.out or "data/bench/dreamer.json")
    if args.target == "dreamer-selectors":
        from otta_lib.bench.dreamer import selectors as bench_selectors

        return bench_selectors(out=args.out or "data/bench/dreamer_selectors.json", repeats=args.repeats or 3)
    if args.target == "cbwm":
        from otta_lib.bench.cbwm import main as bench_cbwm

        return bench_cbwm(out=args.out or "data/bench/cbwm.json", repeats=args.repeats or 3)
    if args.target == "observation":
        from otta_lib.bench.observation import main as bench_observation

        return bench_observation(steps=args.steps or 20_000, repeats=args.repeats or 3,
                                 out=args.out or "data/bench/observation.json")
    if args.target == "imports":
        from otta_lib.bench.imports import main as bench_imports

        return bench_imports(out=args.out or "data/bench/imports.json")
    from otta_lib.bench.novgrid import main as bench_novgrid

    return bench_novgrid(steps=args.steps or 2000, repeats=args.repeats or 9, out=args.out or "data/bench/novgrid.json",
                         progress=not args.no_progress)


def _csv(text: str) -> list[str]:
    return [t for t in text.split(",") if t]


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(t) for t in _csv(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated integers expected, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"at least one seed expected, got {text!r}")
    return seeds


def _names(text: str) -> list[str]:
    names = _csv(text)
    if not names:
        raise argparse.ArgumentTypeError(f"at least one comma-separated name expected, got {text!r}")
    return names


def _run_protocol(args) -> int:
    """``otta run cbwm``: the chapter-7 protocol's own runner (it resumes by phase, not by run)."""
    from otta_lib.experiments import cbwm

    unsupported = [flag for flag, given in (("--executor", args.executor != "serial"), ("--workers", args.workers != 1),
                                            ("--address", args.address), ("--envs", args.envs),
                                            ("--replace", args.replace)) if given]
    if unsupported:
        raise ValueError(f"otta run {args.experiment} takes --scale, --out, --seeds and --agents only; got "
                         f"{', '.join(unsupported)}")
    argv = ["--scale", args.scale] + (["--out", args.out] if args.out else [])
    argv += (["--seeds", *map(str, args.seeds)] if args.seeds else [])
    argv += (["--variants", *args.agents] if args.agents else [])
    return cbwm.main(argv)


def _run(args) -> int:
    from otta_lib.experiments import PROTOCOL_NAMES
    from otta_lib.experiments.executors import run_sweep
    from otta_lib.experiments.presets import sweep

    if args.experiment in PROTOCOL_NAMES:
        return _run_protocol(args)

    specs = sweep(args.experiment, args.scale, seeds=args.seeds, agents=args.agents, envs=args.envs)
    out = args.out or f"data/runs/{args.experiment}/{args.scale}"
    # Specs foreign to the folder, replacing finished runs without --replace, or a folder that cannot be written
    # raise before anything runs (one line, exit 2, from main()).
    report = run_sweep(specs, out, executor=args.executor, workers=args.workers, progress=not args.no_progress,
                       address=args.address, replace=args.replace)
    print(f"{args.experiment} at {args.scale} scale into {out}: {report}")
    if report.unstored:  # computed but not stored: an error of the machine, not of a run (exit 2, one line)
        run_id, why = next(iter(report.unstored.items()))
        print(f"otta run: error: {len(report.unstored)} run(s) could not be stored in {out}, e.g. {run_id}: {why}",
              file=sys.stderr)
        return 2
    return 1 if report.failed else 0


def _validate(args) -> int:
    """Every run in the folder through the readers' own check; lists every bad file, exit 1 if there is one.
    With ``--rehash``, first records the shard hash of every valid run whose manifest has none, and says which."""
    from otta_lib.experiments.storage import rehash, scan

    if args.rehash:
        hashed = rehash(args.dir, experiment=args.experiment, scale=args.scale)
        named = ", ".join(hashed[:5]) + (f", ... ({len(hashed) - 5} more)" if len(hashed) > 5 else "")
        print(f"{args.dir}: recorded the shard_sha256 of {len(hashed)} run(s)"
              + (f": {named} (their manifests had none; the runs pass every other check)" if hashed else
                 " (no valid run lacked one)"))
    runs, problems = scan(args.dir, experiment=args.experiment, scale=args.scale)
    for run_id, table in runs.items():
        print(f"{run_id}: {len(table)} episodes, ok")
    for path, why in sorted(problems.items()):
        print(f"{path.name}: INVALID: {why}")
    if not runs and not problems:
        print(f"{args.dir}: no runs there")
        return 1
    print(f"{args.dir}: {len(runs)} valid runs, {len(problems)} invalid files")
    return 1 if problems else 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"takes a positive integer, got {text!r}")
    return value


def _duration(text: str) -> float | None:
    from otta_lib.agents.deadline import parse_duration

    try:
        return parse_duration(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _report(args) -> int:
    from otta_lib.reports import execute_notebook

    # A bad argument, missing runs, runs of another experiment or scale, a destination that cannot be written,
    # a failed cell or a failed placement (ReportError) raise with nothing written; main() turns them into one
    # line on standard error.
    path = execute_notebook(args.chapter, args.scale, reps=args.reps, data_dir=args.data_dir,
                            figures_dir=args.figures_dir, output=args.out, progress=not args.no_progress)
    print(f"executed {path}")
    return 0


def _reproduce(args) -> int:
    from otta_lib.reports import reproduce

    reproduce(args.scale, executor=args.executor, workers=args.workers, reps=args.reps,
              progress=not args.no_progress, replace=args.replace)
    return 0


def _site(args) -> int:
    from otta_lib.site import build_site

    pages = build_site(args.out)
    print(f"built {len(pages)} chapter pages: {[str(p) for p in pages]}")
    return 0


def _evaluate(args) -> int:
    from otta_lib.evaluation import evaluate

    # A bad factory or non-agent (ValueError), failed runs (RuntimeError) or a failed card cell (ReportError)
    # raise; main() turns them into one line on standard error.
    result = evaluate(args.agent, args.suite, name=args.name, out=args.out, executor=args.executor,
                      workers=args.workers, reps=args.reps, progress=not args.no_progress, address=args.address,
                      run_timeout=args.run_timeout)
    print(result)
    return 0


class _HelpWithDefaults(argparse.HelpFormatter):
    """Appends an option's default to its help unless the help already says it or there is none to say."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" not in text and action.option_strings and action.default not in (None, False,
                                                                                       argparse.SUPPRESS):
            text += " (default: %(default)s)"
        return text


def build_parser() -> argparse.ArgumentParser:
    from otta_lib.experiments.storage import SCALES
    from otta_lib.reports import CHAPTERS

    from otta_lib.agents.deadline import DEFAULT as RUN_TIMEOUT
    from otta_lib.experiments import EXPERIMENT_NAMES, PROTOCOL_NAMES

    defaults = _HelpWithDefaults
    parser = argparse.ArgumentParser(prog="otta", description=DESCRIPTION, formatter_class=defaults)
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, help, func):
        p = sub.add_parser(name, help=help, description=help, formatter_class=defaults)
        p.set_defaults(func=func)
        return p

    def progress_flag(p):
        p.add_argument("--no-progress", action="store_true", help="no progress bars")

    p = command("novelties", "list the novelty catalogue with its ontology coordinates", _novelties)
    p.add_argument("--json", action="store_true", help="a JSON list of objects instead of a table")
    p = command("envs", "list the registered gymnasium ids (NovGrid/ and NovControl/)", _envs)
    p.add_argument("--json", action="store_true", help="a JSON list instead of one id per line")
    p = command("bench", "run a benchmark and write its JSON table", _bench)
    p.add_argument("target", choices=["novgrid", "observation", "runner", "worldcloner", "exploration", "dreamer",
                                       "dreamer-selectors", "cbwm", "imports"],
                   help="what to time")
    p.add_argument("--steps", type=int, default=None,
                   help="novgrid / observation: env steps per timed repeat (default: 2000 / 20000)")
    p.add_argument("--repeats", type=int, default=None,
                   help="novgrid / observation: timed repeats per env, the median is kept (default: 9 / 3)")
    p.add_argument("--out", default=None, help="the JSON file (default: data/bench/TARGET.json)")
    progress_flag(p)
    p = command("run", "run an experiment's sweep; runs with a valid finished shard are skipped, invalid ones "
                       "re-run", _run)
    p.add_argument("experiment", choices=EXPERIMENT_NAMES + PROTOCOL_NAMES,
                   help="which study: a chapter's, or the calibration of chapter 4's intrinsic-reward strength")
    p.add_argument("--scale", default="small", choices=SCALES, help="the preset's size")
    p.add_argument("--executor", default="serial", choices=["serial", "process", "ray"],
                   help="where runs train: this process, a pool of processes, or Ray tasks")
    p.add_argument("--workers", type=int, default=1,
                   help="runs in flight at once (process and local ray; ray with --address: the cluster's CPUs)")
    p.add_argument("--address", default=None, help="a Ray cluster's address, e.g. 127.0.0.1:6379 "
                                                   "(with --executor ray); results come back to this machine")
    p.add_argument("--seeds", type=_seeds, default=None,
                   help="comma-separated seeds replacing the preset's, e.g. 0,1,2 (repeats are run once)")
    p.add_argument("--agents", type=_names, default=None,
                   help="comma-separated agents to keep, e.g. ppo,rnd (default: all of the preset's)")
    p.add_argument("--envs", type=_names, default=None,
                   help="comma-separated novelty names to keep, e.g. DoorKeyChange,LavaProof (default: all)")
    p.add_argument("--out", default=None, help="the run folder (default: data/runs/EXPERIMENT/SCALE); specs of "
                                               "another experiment or scale than its name says are refused")
    p.add_argument("--replace", action="store_true",
                   help="rerun specs whose run id holds a finished run of another spec or agent configuration; "
                        "the old runs are moved to OUT/replaced/, not deleted (without it such a sweep is refused)")
    progress_flag(p)
    p = command("report", "execute a chapter notebook with papermill from the stored runs; on any failure the "
                          "notebook and figures are left as they were", _report)
    p.add_argument("chapter", choices=list(CHAPTERS), help="which chapter's notebook")
    p.add_argument("--scale", default="small", choices=SCALES, help="which runs to read")
    p.add_argument("--data-dir", default=None, help="the run folder (default: data/runs/EXPERIMENT/SCALE)")
    p.add_argument("--out", default=None, help="the executed notebook (default: the chapter's notebook in "
                                               "notebooks/, in place)")
    p.add_argument("--figures-dir", default=None, help="where figures and tables go (default: figures/)")
    p.add_argument("--reps", type=_positive_int, default=2000,
                   help="bootstrap resamples, a positive integer (50000 for the paper)")
    progress_flag(p)
    p = command("reproduce", "every chapter: run the missing or invalid runs of its sweep, then execute its "
                             "notebook", _reproduce)
    p.add_argument("--scale", default="small", choices=SCALES, help="the presets' size")
    p.add_argument("--executor", default="serial", choices=["serial", "process", "ray"],
                   help="where missing runs train")
    p.add_argument("--workers", type=_positive_int, default=1, help="runs in flight at once")
    p.add_argument("--reps", type=_positive_int, default=2000, help="bootstrap resamples, a positive integer")
    p.add_argument("--replace", action="store_true",
                   help="retrain runs made with another spec or agent configuration than the preset's now (a "
                        "preset changed); the old runs are moved to replaced/ (without it such a sweep is refused)")
    progress_flag(p)
    p = command("site", "build the static offline HTML site of the executed notebooks", _site)
    p.add_argument("--out", default=None, help="the site folder (default: site/)")
    p = command("evaluate", "run your agent (a factory: path/to/file.py:make or module:make) through the OTTA "
                            "suite, then build its report card beside the thesis's agents (docs/agent_protocol.md)",
                _evaluate)
    p.add_argument("agent", metavar="AGENT",
                   help="the agent's factory, 'path/to/file.py:factory' or 'package.module:factory', e.g. "
                        "examples/a2c_agent.py:make")
    p.add_argument("--suite", default="small", choices=SCALES,
                   help="the suite's scale: every task with its study's budgets and seeds at that scale")
    p.add_argument("--name", default=None, help="the agent's name on the card and its folder (default: the file's "
                                                "or module's name, e.g. a2c_agent)")
    p.add_argument("--out", default=None, help="the agent's run folder (default: data/evaluate/NAME/SUITE); the "
                                               "card is OUT/report_card.ipynb, its figures and CSVs OUT/figures/")
    p.add_argument("--executor", default="serial", choices=["serial", "process", "ray"],
                   help="where runs train: this process, a pool of processes, or Ray tasks")
    p.add_argument("--workers", type=_positive_int, default=1, help="runs in flight at once")
    p.add_argument("--address", default=None, help="a Ray cluster's address (with --executor ray)")
    p.add_argument("--reps", type=_positive_int, default=2000,
                   help="bootstrap resamples of the card, a positive integer (50000 for the paper)")
    p.add_argument("--run-timeout", type=_duration, default=RUN_TIMEOUT, metavar="DURATION",
                   help="each run's wall-clock limit, e.g. 90m or 12h (or none); a run still going then is ended "
                        f"and stored as failed with the reason (default: {RUN_TIMEOUT})")
    progress_flag(p)
    p = command("validate", "check every run in a run folder the way the notebooks read it; lists every invalid "
                            "file and exits 1 if there is one", _validate)
    p.add_argument("dir", help="a run folder, e.g. data/runs/novgrid/small")
    p.add_argument("--experiment", default=None,
                   help="the experiment its runs must belong to (default: from the path runs/EXPERIMENT/SCALE, "
                        "else the folder's most common)")
    p.add_argument("--scale", default=None, choices=SCALES, help="the scale its runs must have (default: as "
                                                                  "--experiment)")
    p.add_argument("--rehash", action="store_true",
                   help="first record the shard's SHA-256 in every manifest that lacks one (written before shards "
                        "were hashed) whose run passes every other check, and say which; once per such folder")
    return parser


# What bad input and bad data raise; anything else is a bug and keeps its traceback.
_USER_ERRORS = (ValueError, FileNotFoundError, NotADirectoryError, PermissionError, RuntimeError)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.debug:
        return args.func(args)
    try:
        return args.func(args)
    except _USER_ERRORS as err:
        print(f"otta {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
