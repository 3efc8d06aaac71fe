"""The ``otta`` command: ``otta novelties``, ``otta envs``, ``otta bench novgrid``."""

from __future__ import annotations

import argparse
import json
import sys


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
    from otta_lib.bench.novgrid import main as bench_novgrid

    return bench_novgrid(steps=args.steps, repeats=args.repeats, out=args.out, progress=not args.no_progress)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="otta", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("novelties", help="the novelty catalogue with its ontology coordinates")
    p.add_argument("--json", action="store_true", help="a JSON list of objects instead of a table")
    p.set_defaults(func=_novelties)
    p = sub.add_parser("envs", help="the registered gymnasium ids")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_envs)
    p = sub.add_parser("bench", help="benchmarks, written to data/bench/")
    p.add_argument("target", choices=["novgrid"])
    p.add_argument("--steps", type=int, default=2000, help="env steps per timed repeat")
    p.add_argument("--repeats", type=int, default=9, help="timed repeats per env (the median is kept)")
    p.add_argument("--out", default="data/bench/novgrid.json")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
