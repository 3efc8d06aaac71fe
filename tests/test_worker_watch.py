"""A process worker watches its sweep's process before it imports anything heavy: a ``kill -9`` of the sweep that
lands while a worker imports torch ends the worker within a second, not once its imports are done.

The pool's initializer (what a spawned worker runs first) is unpickled in a fresh interpreter, as the worker does:
that must import neither torch, pandas nor otta_lib, and must start the watch.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap

from otta_lib.experiments import executors

CHILD = textwrap.dedent("""
    import pickle, sys, threading
    initializer, initargs = pickle.loads(sys.stdin.buffer.read())
    heavy = sorted(m for m in ("torch", "pandas", "otta_lib") if m in sys.modules)
    initializer(*initargs)
    watching = any(t.name == "die-with-parent" and t.daemon for t in threading.enumerate())
    print(heavy, watching)
""")


def test_the_parent_watch_starts_before_any_heavy_import(tmp_path):
    pool = executors._ProcessPool(1, None, False, tmp_path)
    try:
        payload = pickle.dumps((pool.pool._initializer, pool.pool._initargs))
    finally:
        pool.close()
    # the watch compares with the pid given: give this test's, the child's parent, so that it keeps watching
    assert pool.pool._initargs and os.getpid() in _flatten(pool.pool._initargs)
    done = subprocess.run([sys.executable, "-c", CHILD], input=payload, capture_output=True, timeout=120)
    assert done.returncode == 0, done.stderr.decode()
    assert done.stdout.decode().split("\n")[0] == "[] True", done.stdout.decode()


def test_a_worker_whose_parent_is_gone_exits(tmp_path):
    pool = executors._ProcessPool(1, None, False, tmp_path)
    try:
        payload = pickle.dumps((pool.pool._initializer, pool.pool._initargs))
    finally:
        pool.close()
    # run by a process that is not this one's child's parent: the watch sees another parent and ends it
    script = CHILD + "import time\ntime.sleep(30)\n"
    grandchild = f"import subprocess, sys\nsubprocess.run([sys.executable, '-c', {script!r}], input=sys.stdin.buffer.read())"
    done = subprocess.run([sys.executable, "-c", grandchild], input=payload, capture_output=True, timeout=25)
    assert done.returncode == 0, done.stderr.decode()


def _flatten(values):
    for value in values:
        if isinstance(value, (tuple, list)):
            yield from _flatten(value)
        elif isinstance(value, dict):
            yield from _flatten(list(value.values()))
        else:
            yield value
