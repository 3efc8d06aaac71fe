"""Import cost: ``import otta_lib`` against ``import minigrid, gymnasium``, each in a fresh interpreter.

A researcher who only wants the environments should pay about what MiniGrid itself costs, not torch's price
(target: ``import otta_lib`` within 2x the wall time and the peak memory of ``import minigrid, gymnasium``).

Every measurement is a new ``python -c`` process, so nothing is cached in ``sys.modules``; one untimed run of
each statement first warms the OS file cache, and the timed repeats alternate the two statements so that a slow
spell of the shared machine hits both alike. For each run the child reports the wall time of the import itself
(``time.perf_counter`` around the statement) and its own peak resident set size (``getrusage(RUSAGE_SELF)
.ru_maxrss``, which includes the interpreter's baseline); the parent also times the whole process, start-up
included. Medians are reported, with the ratios otta_lib / minigrid+gymnasium.

The child is started through ``/bin/sh``, which forks it: Linux carries a process's peak RSS across ``exec``, so
a child spawned straight from this (larger) Python process would report the parent's peak instead of its own.
"""

from __future__ import annotations

import json
import platform
import statistics
import subprocess
import sys
import time

from otta_lib.bench import write_result

TARGET_RATIO = 2.0
BASELINE = "import minigrid, gymnasium"
OURS = "import otta_lib"
# Modules a light ``import otta_lib`` must not load; their presence is recorded next to the timings.
HEAVY = ("torch", "stable_baselines3", "dm_control", "mujoco", "ray", "pandas")

_CHILD = """
import json, resource, sys, time
start = time.perf_counter()
{statement}
import_s = time.perf_counter() - start
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
# ru_maxrss is in KiB on Linux and in bytes on macOS.
rss_mib = rss / 2**20 if sys.platform == "darwin" else rss / 2**10
print(json.dumps({{"import_s": import_s, "max_rss_mib": rss_mib, "heavy": [m for m in {heavy!r} if m in sys.modules]}}))
"""


def measure_once(statement: str) -> dict:
    """One fresh interpreter running ``statement``: import wall time, process wall time, peak RSS, heavy modules."""
    code = _CHILD.format(statement=statement, heavy=HEAVY)
    start = time.perf_counter()
    # `"$@"; exit $?` makes the shell fork the interpreter rather than exec it (see the module docstring).
    command = ["/bin/sh", "-c", '"$@"; exit $?', "sh", sys.executable, "-c", code]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    process_s = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{statement!r} failed in a fresh interpreter:\n{done.stderr}")
    row = json.loads(done.stdout.strip().splitlines()[-1])
    row["process_s"] = process_s
    return row


def _summary(runs: list[dict]) -> dict:
    return {
        "import_s": [r["import_s"] for r in runs],
        "process_s": [r["process_s"] for r in runs],
        "max_rss_mib": [r["max_rss_mib"] for r in runs],
        "median_import_s": statistics.median(r["import_s"] for r in runs),
        "median_process_s": statistics.median(r["process_s"] for r in runs),
        "median_max_rss_mib": statistics.median(r["max_rss_mib"] for r in runs),
        "heavy_modules_loaded": sorted({m for r in runs for m in r["heavy"]}),
    }


def main(repeats: int = 5, out: str = "data/bench/imports.json") -> int:
    """Time both statements ``repeats`` times each (alternating), write the JSON table to ``out``; returns 0."""
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive int, got {repeats!r}")
    statements = {"baseline": BASELINE, "otta_lib": OURS}
    for statement in statements.values():
        measure_once(statement)  # untimed: warms the file cache for both
    runs = {name: [] for name in statements}
    for _ in range(repeats):
        for name, statement in statements.items():
            runs[name].append(measure_once(statement))
    rows = {name: {"statement": statements[name], **_summary(r)} for name, r in runs.items()}
    base, ours = rows["baseline"], rows["otta_lib"]
    ratios = {key: ours[f"median_{key}"] / base[f"median_{key}"] for key in ("import_s", "process_s", "max_rss_mib")}
    result = {
        "benchmark": "fresh-interpreter cost of `import otta_lib` vs `import minigrid, gymnasium`",
        "target_ratio": TARGET_RATIO, "repeats": repeats, "statistic": "median",
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "baseline": base, "otta_lib": ours,
        "time_ratio": ratios["import_s"], "process_time_ratio": ratios["process_s"],
        "rss_ratio": ratios["max_rss_mib"],
        "meets_target": ratios["import_s"] <= TARGET_RATIO and ratios["max_rss_mib"] <= TARGET_RATIO,
    }
    write_result(out, result)
    for row in (base, ours):
        print(f"{row['statement']:28s} import {row['median_import_s']:.3f} s, process {row['median_process_s']:.3f} s, "
              f"peak RSS {row['median_max_rss_mib']:.0f} MiB")
    print(f"ratios: import time {ratios['import_s']:.2f}x, process time {ratios['process_s']:.2f}x, "
          f"peak RSS {ratios['max_rss_mib']:.2f}x (target <= {TARGET_RATIO}x); heavy modules loaded by "
          f"import otta_lib: {ours['heavy_modules_loaded'] or 'none'}; written to {out}")
    return 0
