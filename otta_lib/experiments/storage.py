"""Run storage: one Parquet shard of episodes per run plus a JSON manifest, and the one reader of results.

Writing: the shard is written to a temporary name and renamed, then the manifest, so a run killed at any point
leaves either nothing or a complete pair; a failed run leaves a manifest with the traceback and no shard.

Reading: a run *exists* for every reader (notebooks through :func:`read_runs`, ``otta validate`` through
:func:`scan`, a resuming sweep through :func:`run_problem`) only when its manifest is valid JSON, says
``finished``, its ``spec_hash`` is the hash of the spec it records, its shard is a valid episode table whose
``run_id`` column and episode count match the manifest, and its experiment and scale are the folder's. Anything
else is an error that names every bad file and why; nothing is silently skipped or merged.

A resuming sweep also refuses a run whose manifest records an ``agent_config_hash`` other than the one its spec
resolves to today (:func:`agent_config_record`): the spec hash sees ``agent_kwargs`` but not the family's
presets, so a changed preset (say DreamerV2's ``small`` discount) would otherwise keep the old runs. Likewise a
``resolved_config_hash`` (:func:`resolved_config_record`): what the family resolves only when it builds the agent
(chapter 4's method defaults and calibrated β). Manifests written before a field existed carry no such hash and
are taken as they are.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import hashlib
import json
import os
import platform
import re
import subprocess
from collections import Counter
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pandas as pd

SCALES = ("smoke", "small", "paper")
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
    bad_phase = set(table["phase"].unique()) - {"pre", "post"} - {f"post{k}" for k in range(1, 100)}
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


def write_result(out_dir, run_id: str, table: pd.DataFrame | None, manifest: dict) -> None:
    """Store what a run returned: shard and manifest when it finished, the (failed) manifest alone otherwise."""
    if manifest.get("status") == "finished":
        write_run(out_dir, run_id, table, manifest)
    else:
        shard_path(out_dir, run_id).unlink(missing_ok=True)  # a failed rerun must not leave an older shard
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


def hash_spec(spec: dict) -> str:
    """The hash of a spec's fields (``RunSpec.as_dict()``): what a manifest's ``spec_hash`` must equal. (Any JSON
    dict hashes the same way: a manifest's ``agent_config_hash`` is this of its ``agent_config``.)"""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def agent_config_record(spec) -> dict:
    """The spec's agent configuration as its family resolves it now, presets included, as plain JSON (what a
    manifest's ``agent_config`` holds; its :func:`hash_spec` is the manifest's ``agent_config_hash``).

    Values JSON cannot hold are written as their ``repr``. What a family leaves out of its config dataclass is
    not seen here but in :func:`resolved_config_record` (chapter 4's exploration methods resolve their own
    defaults, e.g. the calibrated β, when built).
    """
    config = spec.agent_config()
    values = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else {"repr": repr(config)}
    return json.loads(json.dumps(values, sort_keys=True, default=repr))


def resolved_config_record(spec) -> dict:
    """What the spec's family resolves now when it builds the agent, beyond :func:`agent_config_record`, as plain
    JSON (a manifest's ``resolved_config``; its :func:`hash_spec` is the manifest's ``resolved_config_hash``)."""
    from otta_lib.agents import get_family

    values = get_family(spec.agent).resolved_config(spec, spec.agent_config())
    return json.loads(json.dumps(values, sort_keys=True, default=repr))


def read_manifest(out_dir, run_id: str) -> dict | None:
    """The manifest of ``run_id``, ``None`` if there is none; unreadable JSON is a ``ValueError`` naming it."""
    path = manifest_path(out_dir, run_id)
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: corrupt manifest ({err})") from None
    if not isinstance(manifest, dict):
        raise ValueError(f"{path}: corrupt manifest (a JSON {type(manifest).__name__}, expected an object)")
    return manifest


def read_shard(path) -> pd.DataFrame:
    """One run's episode table, validated; a corrupt or wrong file is a ``ValueError`` naming it."""
    path = Path(path)
    try:
        table = pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise ValueError(f"{path}: not a readable Parquet shard ({type(err).__name__}: {err})") from None
    return validate_table(table, str(path))


class InvalidRunsError(ValueError):
    """Files in a run folder that do not make a valid run; ``problems`` maps each file to why."""

    def __init__(self, out_dir, problems: dict[Path, str]):
        self.problems = dict(problems)
        lines = "\n".join(f"  {path.name}: {why}" for path, why in sorted(self.problems.items()))
        super().__init__(f"{out_dir}: {len(self.problems)} invalid run file(s); fix or delete them, or rerun "
                         f"the sweep (it re-runs invalid runs):\n{lines}")


def folder_scope(out_dir) -> tuple[str | None, str | None]:
    """The (experiment, scale) a run folder holds by its path (``runs/EXPERIMENT/SCALE``); ``None`` where unknown."""
    out_dir = Path(out_dir).resolve()
    scale = out_dir.name if out_dir.name in SCALES else None
    experiment = out_dir.parent.name if scale and out_dir.parent.parent.name == "runs" else None
    return experiment, scale


_CHANGED = {  # why a run made with another configuration than its spec resolves to now is refused
    "agent_config": "finished with another agent configuration (hash {recorded}; the spec resolves to {now} now: "
                    "a preset of its family changed)",
    "resolved_config": "finished with another resolved configuration (hash {recorded}; the spec builds with {now} "
                       "now: a default its family resolves at build changed, e.g. a method's β)",
}


def _check_run(out_dir: Path, run_id: str, spec_hash: str | None = None, agent_config_hash: str | None = None,
               resolved_config_hash: str | None = None) -> tuple[pd.DataFrame | None, tuple[Path, str] | None]:
    """``(table, None)`` for a valid run, else ``(None, (the bad file, why))``.

    ``spec_hash``, when given, is the hash the run must have been made for (a resuming sweep's spec), and
    ``agent_config_hash`` and ``resolved_config_hash`` the hashes of the configuration that spec resolves to now;
    a manifest that records another one is refused (one that records none predates the field and is not).
    """
    manifest_file, shard_file = manifest_path(out_dir, run_id), shard_path(out_dir, run_id)
    try:
        manifest = read_manifest(out_dir, run_id)
    except ValueError as err:
        return None, (manifest_file, str(err).removeprefix(f"{manifest_file}: "))
    if manifest is None:
        return None, (shard_file, "no manifest beside the shard" if shard_file.exists() else "missing")
    status = manifest.get("status")
    if status != "finished":
        return None, (manifest_file, f"manifest says status={status!r}, not 'finished'")
    spec = manifest.get("spec")
    if not isinstance(spec, dict) or manifest.get("spec_hash") != hash_spec(spec):
        return None, (manifest_file, f"spec_hash {manifest.get('spec_hash')!r} is not the hash of its own spec")
    if spec_hash is not None and manifest["spec_hash"] != spec_hash:
        return None, (manifest_file, f"finished for another spec (hash {manifest['spec_hash']}, this one's is "
                                     f"{spec_hash})")
    for field, now in (("agent_config", agent_config_hash), ("resolved_config", resolved_config_hash)):
        recorded = manifest.get(f"{field}_hash")
        if recorded is not None and recorded != hash_spec(manifest.get(field)):
            return None, (manifest_file, f"{field}_hash {recorded!r} is not the hash of its own {field}")
        if now is not None and recorded is not None and recorded != now:
            return None, (manifest_file, _CHANGED[field].format(recorded=recorded, now=now))
    if manifest.get("run_id") != run_id:
        return None, (manifest_file, f"run_id {manifest.get('run_id')!r} is not its file name's {run_id!r}")
    if not shard_file.exists():
        return None, (manifest_file, "says finished but its shard is missing")
    try:
        table = read_shard(shard_file)
    except ValueError as err:
        return None, (shard_file, str(err).removeprefix(f"{shard_file}: "))
    ids = sorted(table["run_id"].unique().tolist())  # unique(): not a Python loop over every episode
    if ids != [run_id]:
        return None, (shard_file, f"run_id column holds {ids}, not its file name's {run_id!r}")
    if len(table) != manifest.get("episodes"):
        return None, (shard_file, f"{len(table)} episodes, its manifest says {manifest.get('episodes')!r}")
    for column in ("experiment", "scale", "seed", "agent", "novelty"):
        values = sorted(table[column].unique().tolist())
        if values != [spec.get(column)]:
            return None, (shard_file, f"{column} column holds {values}, its manifest's spec says "
                                      f"{spec.get(column)!r}")
    return table, None


def run_problem(out_dir, spec) -> str | None:
    """Why ``spec`` has no valid finished run in ``out_dir`` (``"missing"`` if nothing is there), or ``None``."""
    problem = _check_run(Path(out_dir), spec.run_id, spec.spec_hash, hash_spec(agent_config_record(spec)),
                         hash_spec(resolved_config_record(spec)))[1]
    return None if problem is None else (problem[1] if problem[1] == "missing" else f"{problem[0].name}: {problem[1]}")


def is_finished(out_dir, spec) -> bool:
    """Whether ``out_dir`` holds a valid finished run of exactly ``spec`` (same spec hash)."""
    return run_problem(out_dir, spec) is None


def scan(out_dir, experiment: str | None = None, scale: str | None = None
         ) -> tuple[dict[str, pd.DataFrame], dict[Path, str]]:
    """Every run in ``out_dir``: ``(valid tables by run id, {bad file: why})``; never raises for a bad file.

    ``experiment`` and ``scale`` default to the folder's (``.../EXPERIMENT/SCALE``); a folder named otherwise
    must hold one experiment at one scale, and runs of any other are bad files.
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ValueError(f"{out_dir}: no such run folder")
    by_path = folder_scope(out_dir)
    experiment, scale = experiment or by_path[0], scale or by_path[1]
    # hidden files are writes in progress and claims, not runs
    run_ids = sorted({p.stem for p in out_dir.iterdir() if p.suffix in (".parquet", ".json")
                      and not p.name.startswith(".")})
    runs, problems = {}, {}
    for run_id in run_ids:
        table, problem = _check_run(out_dir, run_id)
        if problem is None:
            runs[run_id] = table
        else:
            problems[problem[0]] = problem[1]
    scopes = {run_id: (t["experiment"].iat[0], t["scale"].iat[0]) for run_id, t in runs.items()}
    if scopes and (experiment is None or scale is None):
        common = Counter(scopes.values()).most_common(1)[0][0]
        experiment, scale = experiment or common[0], scale or common[1]
    for run_id, (run_experiment, run_scale) in scopes.items():
        if (run_experiment, run_scale) != (experiment, scale):
            problems[shard_path(out_dir, run_id)] = (f"a run of {run_experiment!r} at {run_scale!r} scale in a "
                                                     f"folder of {experiment!r} at {scale!r}")
            del runs[run_id]
    return runs, problems


def read_runs(out_dir, experiment: str | None = None, scale: str | None = None) -> pd.DataFrame:
    """All runs in ``out_dir`` as one episode table; any invalid file is an :class:`InvalidRunsError`."""
    runs, problems = scan(out_dir, experiment, scale)
    if problems:
        raise InvalidRunsError(out_dir, problems)
    if not runs:
        raise ValueError(f"{out_dir}: no runs there (no *.parquet shards with manifests)")
    return pd.concat(list(runs.values()), ignore_index=True)


# ---------------------------------------------------------------------------------------------- sweeps' hygiene
_TEMPORARY = re.compile(r"^\..+\.tmp-(\d+)$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def checkpoint_path(out_dir, spec) -> Path:
    """Where a resumable agent checkpoints ``spec``'s run in ``out_dir``: ``.RUN_ID.HASH.ckpt``, so that a run
    whose spec changed never resumes from the old spec's checkpoint."""
    return Path(out_dir) / f".{spec.run_id}.{spec.spec_hash[:16]}.ckpt"


def remove_checkpoints(out_dir, run_id: str) -> list[Path]:
    """Delete every checkpoint of ``run_id`` in ``out_dir`` (its run is stored); returns the files removed."""
    own = re.compile(rf"^\.{re.escape(run_id)}\.[0-9a-f]{{16}}\.ckpt$")
    removed = [p for p in Path(out_dir).glob(".*.ckpt") if own.match(p.name)]
    for path in removed:
        path.unlink(missing_ok=True)
    return removed


def remove_stale_temporaries(out_dir) -> list[Path]:
    """Delete what killed processes left: temporary files of their writes, and their released claim files.

    Returns the files removed. Files of live processes (another sweep writing or holding a run) stay.
    """
    out_dir = Path(out_dir)
    stale = [p for p in out_dir.glob(".*.tmp-*") if (m := _TEMPORARY.match(p.name)) and not _pid_alive(int(m[1]))]
    for path in stale:
        path.unlink(missing_ok=True)
    for path in out_dir.glob(".*.claim"):
        claim = RunClaim.take(out_dir, path.name[1:-len(".claim")])
        if claim is not None:  # nobody holds it: a dead sweep's leftover
            claim.release()
            stale.append(path)
    return stale


class RunClaim:
    """A sweep's exclusive claim on one run, so that two sweeps into one folder never run the same spec twice.

    The claim is an exclusive ``flock`` on ``.RUN_ID.claim``: the kernel drops it when the holder dies, however
    it dies, so a killed sweep never holds a run forever. :meth:`take` returns ``None`` while another process
    holds it. The holder must re-check the run afterwards (the other sweep may have just finished it).
    """

    def __init__(self, path: Path, fd: int):
        self.path, self._fd = path, fd

    @classmethod
    def take(cls, out_dir, run_id: str) -> "RunClaim | None":
        path = Path(out_dir) / f".{run_id}.claim"
        while True:
            fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno in (errno.EAGAIN, errno.EACCES):
                    return None
                raise
            # A holder releasing unlinks the file: a lock on the unlinked inode claims nothing, so take it anew.
            try:
                if os.stat(path).st_ino == os.fstat(fd).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())  # for a person looking at the folder
        return cls(path, fd)

    def release(self) -> None:
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str | None:
    """The CPU's vendor and model name (Linux's ``cpuinfo``; elsewhere ``platform.processor()``, or None).

    A run is bit-for-bit reproducible for its seed on one kind of CPU only: torch picks its float32 kernels by
    vendor and instruction set, so a dm_control run's returns differ in the 7th significant digit within its first
    episode between an AMD EPYC and the machine tests/data/agent_seam was made on, and a long run's learning curve
    goes its own way."""
    try:
        lines = Path(cpuinfo).read_text().splitlines()
    except OSError:
        lines = []
    fields = {}
    for key, _, value in (line.partition(":") for line in lines):
        fields.setdefault(key.strip(), value.strip())  # the first processor's
    described = " ".join(fields[k] for k in ("vendor_id", "model name") if fields.get(k))
    return described or platform.processor() or None


def provenance() -> dict:
    """Package versions, Python, platform, CPU and the git commit, for the manifest."""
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
            "cpu": cpu_model(), "git_commit": commit}
