"""Run storage: one Parquet shard of episodes per run plus a JSON manifest, both written atomically.

A run is *finished* when its manifest says ``status == "finished"`` for the same spec hash and its shard is
there. The manifest is written last, so a run killed at any point leaves either nothing or a complete pair;
a failed run leaves a manifest with the traceback and no shard.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pandas as pd

# The episode table (DESIGN.md), plus the evaluation flag and mode.
COLUMNS = {
    "run_id": "object", "experiment": "object", "env_id": "object", "novelty": "object", "agent": "object",
    "seed": "int64", "scale": "object", "episode": "int64", "env_step": "int64", "phase": "object",
    "ret": "float64", "length": "int64", "policy_updates": "int64", "wall_s": "float64", "eval": "bool",
    "eval_mode": "object",
}
_PACKAGES = ("otta_lib", "torch", "stable-baselines3", "gymnasium", "minigrid", "numpy", "pandas")


def validate_table(table: pd.DataFrame, source: str) -> pd.DataFrame:
    """Check columns, dtypes and values; ``source`` (a file or run id) is named in every error."""
    missing = [c for c in COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"{source}: episode table lacks columns {missing}")
    for column, dtype in COLUMNS.items():
        if dtype != "object" and str(table[column].dtype) != dtype:
            raise ValueError(f"{source}: column {column!r} has dtype {table[column].dtype}, expected {dtype}")
    bad_phase = set(table["phase"]) - {"pre", "post"} - {f"post{k}" for k in range(1, 100)}
    if bad_phase:
        raise ValueError(f"{source}: unknown phases {sorted(bad_phase)}; allowed: 'pre', 'post', 'post1'...")
    if (table["env_step"] < 0).any() or (table["length"] < 0).any():
        raise ValueError(f"{source}: negative env_step or length")
    if table["ret"].isna().any():
        raise ValueError(f"{source}: NaN returns in {int(table['ret'].isna().sum())} episodes")
    return table


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def shard_path(out_dir: Path, run_id: str) -> Path:
    return Path(out_dir) / f"{run_id}.parquet"


def manifest_path(out_dir: Path, run_id: str) -> Path:
    return Path(out_dir) / f"{run_id}.json"


def write_run(out_dir, run_id: str, table: pd.DataFrame, manifest: dict) -> None:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    validate_table(table, run_id)
    _atomic_write_bytes(shard_path(out_dir, run_id), lambda p: table.to_parquet(p, index=False))
    write_manifest(out_dir, run_id, manifest)


def write_manifest(out_dir, run_id: str, manifest: dict) -> None:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    text = json.dumps(manifest, indent=2, sort_keys=True, default=_json_default)
    _atomic_write_bytes(manifest_path(out_dir, run_id), lambda p: p.write_text(text))


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {value!r}")


def read_manifest(out_dir, run_id: str) -> dict | None:
    path = manifest_path(out_dir, run_id)
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: corrupt manifest ({err})") from None


def is_finished(out_dir, spec) -> bool:
    manifest = read_manifest(out_dir, spec.run_id)
    return (manifest is not None and manifest.get("status") == "finished"
            and manifest.get("spec_hash") == spec.spec_hash and shard_path(out_dir, spec.run_id).exists())


def read_shard(path) -> pd.DataFrame:
    """One run's episode table, validated; a corrupt or wrong file is a ``ValueError`` naming it."""
    path = Path(path)
    try:
        table = pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise ValueError(f"{path}: not a readable Parquet shard ({type(err).__name__}: {err})") from None
    return validate_table(table, str(path))


def read_runs(out_dir) -> pd.DataFrame:
    """All finished runs in ``out_dir`` as one episode table."""
    out_dir = Path(out_dir)
    paths = sorted(out_dir.glob("*.parquet"))
    if not paths:
        raise ValueError(f"{out_dir}: no run shards (*.parquet) there")
    return pd.concat([read_shard(p) for p in paths], ignore_index=True)


def provenance() -> dict:
    """Package versions, Python, platform and the git commit, for the manifest."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                                cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"versions": versions, "python": platform.python_version(), "platform": platform.platform(),
            "git_commit": commit}
