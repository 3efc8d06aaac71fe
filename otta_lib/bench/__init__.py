"""Benchmarks behind ``make bench``; each writes a JSON file under ``data/bench/``."""

from __future__ import annotations

import json
import os
from pathlib import Path


def write_result(out, result: dict, *, indent: int = 2, default=None) -> Path:
    """Write ``result`` as JSON to ``out`` all at once: to a temporary file beside it, then renamed over it, so an
    interrupted benchmark never leaves a half-written result where the last good one was."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(result, indent=indent, default=default) + "\n")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
