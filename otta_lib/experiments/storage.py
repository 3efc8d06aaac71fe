"""Run storage: one Parquet shard of episodes per run plus a JSON manifest, and the one reader of results.

Writing (:func:`write_result`): the table is checked against the schema first (:func:`validate_table`: every
column's values, and what the run's spec implies), so nothing the reader would refuse is ever written. The shard is
written to a temporary name and renamed, then the manifest, which records the shard's SHA-256 (``shard_sha256``),
so a run killed at any point leaves either nothing or a complete pair; a failed run leaves a manifest with the
traceback and no shard. The writer never replaces a finished, valid run of another spec or configuration unless
told to (``replace=True``, ``otta run --replace``); a replaced run is moved to ``replaced/SPEC_HASH/`` inside the
run folder, never deleted.

Reading: a run *exists* for every reader (notebooks through :func:`read_runs`, ``otta validate`` through
:func:`scan`, a resuming sweep through :func:`run_problem`) only when its manifest is valid JSON, says
``finished``, its ``spec_hash`` is the hash of the spec it records, its ``run_id`` is its file name's and its spec's
(a copy of a run under another id is not a second run), its shard passes the schema with the values its spec
implies, its ``run_id`` column and episode count match the manifest, its bytes hash to the manifest's
``shard_sha256``, and its experiment and scale are the folder's. Anything else is an error that names every bad file
and why; nothing is silently skipped or merged. Only the folder's own files count: ``replaced/`` and any other
sub-folder are not read.

A manifest without ``shard_sha256`` (written before shards were hashed) is an error like any other: it gets the hash
once through ``otta validate --rehash DIR`` (:func:`rehash`), which records it only for runs that pass every other
check and says which.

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
import functools
import hashlib
import io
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
SHARD_HASH = "shard_sha256"  # the manifest's field holding the SHA-256 of its shard's bytes
REPLACED = "replaced"  # the sub-folder of a run folder that keeps the runs a sweep replaced
_PACKAGES = ("otta_lib", "torch", "stable-baselines3", "gymnasium", "minigrid", "numpy", "pandas")


# ------------------------------------------------------------------------------------------------- the schema
MAX_SEED = 2**32 - 1  # numpy's and SB3's global seeding takes 32-bit seeds (as RunSpec checks)
# No task here comes near: a NovGrid return is at most 1, a dm_control one at most its 1,000 steps, and a run's
# wall clock is hours. A value beyond this is garbage (a flipped exponent bit, an agent's made-up count).
MAX_MAGNITUDE = 1e9
_SLACK = 1e-6  # a float sum of per-step rewards may pass a bound by rounding
_IDENTITY = ("run_id", "experiment", "env_id", "novelty", "agent")  # one non-empty string for the whole run
_PHASES = frozenset({"pre", "post"} | {f"post{k}" for k in range(1, 100)})
_EVAL_MODES = ("deterministic", "stochastic")


class InvalidTableError(ValueError):
    """An episode table that breaks the schema of :func:`validate_table`; its one-line message names the source,
    the column, a bad value with its row, and what is allowed."""


def _refuse(source: str, column: str, values: np.ndarray, bad: np.ndarray, allowed: str) -> None:
    """Raise :class:`InvalidTableError` for the first row where ``bad`` holds, if any."""
    rows = np.flatnonzero(bad)
    if not len(rows):
        return
    value = values[rows[0]]
    value = value.item() if isinstance(value, np.generic) else value
    others = f", and {len(rows) - 1} other row(s)" if len(rows) > 1 else ""
    raise InvalidTableError(f"{source}: column {column!r} holds {value!r} (row {rows[0]}{others}); "
                            f"allowed: {allowed}")


def _goes_back(values: np.ndarray) -> np.ndarray:
    """The rows whose value is below the row before (a cumulative count or clock that went back)."""
    return np.concatenate([[False], np.diff(values) < 0]) if len(values) else np.zeros(0, bool)


def _return_range(env_id) -> tuple[str, float | None]:
    """What a return of ``env_id``'s episodes may be: ``(allowed, high)``, ``high`` the bound for a NovGrid
    episode, ``None`` for dm_control (bounded by the episode's length) and ``inf`` where the env is not known."""
    if isinstance(env_id, str) and env_id.startswith("NovGrid/"):
        # MiniGrid pays 1 - 0.9 * steps / max_steps once, at the goal, and nothing otherwise
        return "finite returns in [0, 1] (a MiniGrid episode's reward)", 1.0
    if isinstance(env_id, str) and env_id.startswith("NovControl/"):
        return "finite returns in [0, length] (dm_control rewards are in [0, 1] per step)", None
    return f"finite returns of magnitude at most {MAX_MAGNITUDE:g}", np.inf


def _check_columns(table: pd.DataFrame, source: str) -> None:
    """Every column of :data:`COLUMNS` is there, with its dtype."""
    missing = [c for c in COLUMNS if c not in table.columns]
    if missing:
        raise InvalidTableError(f"{source}: episode table lacks columns {missing}")
    for column, dtype in COLUMNS.items():
        if dtype != "object" and str(table[column].dtype) != dtype:
            raise InvalidTableError(f"{source}: column {column!r} has dtype {table[column].dtype}; allowed: {dtype}")


def _labels(table: pd.DataFrame) -> dict[str, np.ndarray]:
    """The distinct values of the string columns a run holds one of (ids, scale) and of its phases, each found once
    per table (``unique()``: hashing, not a Python loop over every episode)."""
    return {column: table[column].unique() for column in (*_IDENTITY, "scale", "phase")}


def _refuse_labels(source: str, table: pd.DataFrame, column: str, distinct, good, allowed: str) -> None:
    """Refuse the first row of ``column`` whose value is not in ``good``; only rows are looked at where one of the
    column's ``distinct`` values is bad, so a valid table costs no comparison per episode."""
    if any(v not in good for v in distinct):
        values = table[column]
        _refuse(source, column, values.to_numpy(), ~values.isin(list(good)).to_numpy(), allowed)


def _check_labels(table: pd.DataFrame, source: str, labels: dict[str, np.ndarray]) -> None:
    """The string columns: one non-empty id per run, known scales and phases, evaluation modes where evaluated."""
    for column in _IDENTITY:
        distinct = labels[column]
        _refuse_labels(source, table, column, distinct, {v for v in distinct if isinstance(v, str) and v},
                       "a non-empty string")
        if len(distinct) > 1:
            _refuse_labels(source, table, column, distinct, {table[column].iat[0]},
                           f"one value for the whole run (its first row's {table[column].iat[0]!r})")
    seed = table["seed"].to_numpy()
    _refuse(source, "seed", seed, (seed < 0) | (seed > MAX_SEED), f"one int in [0, {MAX_SEED}] for the whole run")
    _refuse(source, "seed", seed, seed != seed[0] if len(seed) else seed.astype(bool),
            "one int for the whole run")
    _refuse_labels(source, table, "scale", labels["scale"], set(SCALES), f"one of {list(SCALES)}")
    _refuse_labels(source, table, "phase", labels["phase"], _PHASES, "'pre', 'post', 'post1', ...")
    evaluated, mode = table["eval"].to_numpy(), table["eval_mode"].to_numpy()
    if set(pd.unique(mode[~evaluated])) - {""} or set(pd.unique(mode[evaluated])) - set(_EVAL_MODES):
        bad_mode = np.where(evaluated, ~pd.Series(mode).isin(_EVAL_MODES).to_numpy(), mode != "")
        _refuse(source, "eval_mode", mode, bad_mode,
                f"'' for a training episode, one of {list(_EVAL_MODES)} for an evaluation")


def _check_counts(table: pd.DataFrame, source: str) -> None:
    """The numeric columns: episode numbers, cumulative steps and updates, returns, lengths, wall clock."""
    evaluated = table["eval"].to_numpy()
    episode = table["episode"].to_numpy()
    expected = np.empty(len(table), dtype=np.int64)
    expected[~evaluated] = np.arange(int((~evaluated).sum()))
    expected[evaluated] = np.arange(int(evaluated.sum()))
    _refuse(source, "episode", episode, episode != expected,
            "training episodes numbered 0, 1, 2, ... in row order, and evaluations likewise")
    env_step = table["env_step"].to_numpy()
    _refuse(source, "env_step", env_step, (env_step < 0) | _goes_back(env_step),
            "a cumulative count of env steps: at least 0 and non-decreasing down the table")
    length, ret = table["length"].to_numpy(), table["ret"].to_numpy()
    allowed, high = _return_range(table["env_id"].iat[0] if len(table) else None)
    high = length.astype(np.float64) if high is None else high
    with np.errstate(invalid="ignore"):  # NaN compares False; ~isfinite catches it
        bad_ret = ~np.isfinite(ret) | (np.abs(ret) > MAX_MAGNITUDE) | (ret > high + _SLACK)
        if np.isfinite(high).all():
            bad_ret |= ret < -_SLACK  # every known task here pays rewards of at least 0
    _refuse(source, "ret", ret, bad_ret, allowed)
    _refuse(source, "length", length, length < 1, "an episode's step count: an integer of at least 1")
    updates = table["policy_updates"].to_numpy()
    _refuse(source, "policy_updates", updates, (updates < 0) | _goes_back(updates),
            "a cumulative count of gradient steps: at least 0 and non-decreasing down the table")
    wall = table["wall_s"].to_numpy()
    with np.errstate(invalid="ignore"):
        bad_wall = ~np.isfinite(wall) | (wall < 0) | (wall > MAX_MAGNITUDE) | _goes_back(wall)
    _refuse(source, "wall_s", wall, bad_wall,
            "seconds since the run started: finite, at least 0 and non-decreasing down the table")
    _refuse(source, "env_step", env_step, ~evaluated & (env_step < length),
            "at least its episode's length for a training episode (the steps that episode took)")
    if not (~evaluated).any():
        raise InvalidTableError(f"{source}: no training episode (" + (f"all {len(table)} rows are evaluations"
                                if len(table) else "the table is empty") + "); allowed: a run's training "
                                "episodes, with or without evaluations")


def spec_run_id(spec: dict) -> str:
    """The run id of the spec ``spec`` (a ``RunSpec.as_dict()``), from its fields alone: what ``RunSpec.run_id``
    gives it, without building the spec (a reader must not import an external agent's code to name its run)."""
    if spec["size"] is None:  # a dm_control novelty: no base env, no grid size
        return f"{spec['novelty']}-{spec['agent']}-seed{spec['seed']}"
    return f"{spec['novelty']}-{spec['env']}-{spec['size']}x{spec['size']}-{spec['agent']}-seed{spec['seed']}"


def episode_time_limit(spec: dict) -> int | None:
    """The most steps an episode of ``spec``'s env takes: its ``max_episode_steps``, else a NovGrid base env's
    ``max_steps``; ``None`` for dm_control (its limit is the suite's, known only once its physics is built)."""
    if spec.get("max_episode_steps") is not None:
        return int(spec["max_episode_steps"])
    if spec.get("size") is None or spec.get("env") is None:
        return None
    return _novgrid_max_steps(spec["env"], spec["size"])


@functools.lru_cache(maxsize=128)
def _novgrid_max_steps(env: str, size: int) -> int | None:
    from otta_lib.novgrid.envs import make_base_env  # only when a NovGrid run is checked: minigrid is not light

    try:
        return int(make_base_env(env, size).max_steps)
    except (ValueError, TypeError):  # a base env or size that no longer exists: nothing known to check against
        return None


def _check_spec(table: pd.DataFrame, source: str, spec: dict, labels: dict[str, np.ndarray]) -> None:
    """What the run's spec implies: its ids in every row, episodes within the time limit, and the novelty's
    phase reached where the spec's budget must reach it. ``labels``: :func:`_labels` of ``table``."""
    try:
        own_id = spec_run_id(spec)
    except KeyError as err:
        raise InvalidTableError(f"{source}: its spec lacks the field {err}; allowed: a RunSpec's fields") from None
    expected = {"run_id": own_id, **{c: spec.get(c) for c in ("experiment", "scale", "agent", "novelty")}}
    for column, value in expected.items():
        _refuse_labels(source, table, column, labels[column], {value}, f"its spec's {value!r}")
    seed = table["seed"].to_numpy()
    _refuse(source, "seed", seed, seed != spec.get("seed"), f"its spec's {spec.get('seed')!r}")
    length, limit = table["length"].to_numpy(), episode_time_limit(spec)
    if limit is not None:
        _refuse(source, "length", length, length > limit,
                f"at most the episode time limit of its spec's env, {limit} steps")
    # The evaluation at the injection plays post-novelty episodes, and a post phase of two time limits per
    # sub-env ends at least one training episode in it.
    evaluates = (spec.get("eval_episodes") or 0) > 0
    trains = limit is not None and spec.get("post_steps", 0) >= 2 * spec.get("n_envs", 1) * limit
    if (evaluates or trains) and set(labels["phase"]) <= {"pre"}:
        why = f"its spec evaluates at the injection (eval_episodes={spec.get('eval_episodes')})" if evaluates else \
            f"its spec trains {spec.get('post_steps')} steps after the injection"
        raise InvalidTableError(f"{source}: column 'phase' holds no post-novelty episode ('pre' in all "
                                f"{len(table)} rows); allowed: at least one, since {why}")


def validate_table(table: pd.DataFrame, source: str, spec: dict | None = None) -> pd.DataFrame:
    """Check an episode table against the schema and return it; the writer calls this before it writes, the
    reader on every shard. Anything else is an :class:`InvalidTableError` (a ``ValueError``) naming ``source``
    (a file or run id), the column, a bad value and what is allowed.

    Per column: dtypes; one non-empty ``run_id``, ``experiment``, ``env_id``, ``novelty``, ``agent``, ``seed`` (in
    [0, 2**32 - 1]) and known ``scale`` per run; known phases; evaluation modes on evaluations only; episodes
    numbered 0, 1, 2, ... (training and evaluations each); ``env_step`` and ``policy_updates`` at least 0 and
    non-decreasing; returns finite and in the env's range (NovGrid [0, 1], dm_control [0, length], else magnitude
    at most :data:`MAX_MAGNITUDE`); lengths of at least 1; ``wall_s`` finite, at least 0, non-decreasing; a
    training episode's ``env_step`` at least its length; at least one training episode. With ``spec`` (the
    manifest's): its ids in every row, lengths within its env's time limit (:func:`episode_time_limit`), and a
    post-novelty episode where the spec's evaluation or budget must play one.
    """
    _validate(table, source, spec)
    return table


def _validate(table: pd.DataFrame, source: str, spec: dict | None = None) -> dict[str, np.ndarray]:
    """:func:`validate_table`, returning the table's :func:`_labels` for the reader's further checks."""
    _check_columns(table, source)
    labels = _labels(table)
    _check_labels(table, source, labels)
    _check_counts(table, source)
    if spec is not None:
        _check_spec(table, source, spec, labels)
    return labels


# ------------------------------------------------------------------------------------------------- writing
def _temporary(path: Path) -> Path:
    """Where ``path`` is written before its rename (:func:`remove_stale_temporaries` knows the pattern)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = _temporary(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes (what a manifest's ``shard_sha256`` records of its shard)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def shard_path(out_dir: Path, run_id: str) -> Path:
    return Path(out_dir) / f"{run_id}.parquet"


def manifest_path(out_dir: Path, run_id: str) -> Path:
    return Path(out_dir) / f"{run_id}.json"


def write_run(out_dir, run_id: str, table: pd.DataFrame, manifest: dict, replace: bool = False) -> Path | None:
    """Store a finished run: its shard, then its manifest with the shard's ``shard_sha256``.

    The table is checked first (:func:`validate_table` with the manifest's spec), and so is the destination
    (:func:`check_destination`): nothing is written for a table the reader would refuse, into a folder of another
    study, or over a finished run of another spec unless ``replace``. Returns where a replaced run was moved
    (``replaced/SPEC_HASH``), else ``None``.
    """
    out_dir = Path(out_dir)
    validate_table(table, run_id, manifest.get("spec"))
    replacing = check_destination(out_dir, run_id, manifest, replace)
    out_dir.mkdir(parents=True, exist_ok=True)
    shard = shard_path(out_dir, run_id)
    tmp, moved = _temporary(shard), None
    try:
        table.to_parquet(tmp, index=False)
        digest = file_sha256(tmp)  # of the bytes that will be renamed into place
        if replacing:  # only now: a run whose new shard could not be written keeps its old one in place
            moved = _move_to_replaced(out_dir, run_id)
        os.replace(tmp, shard)
    finally:
        tmp.unlink(missing_ok=True)
    write_manifest(out_dir, run_id, {**manifest, SHARD_HASH: digest})
    return moved


def write_result(out_dir, run_id: str, table: pd.DataFrame | None, manifest: dict,
                 replace: bool = False) -> Path | None:
    """Store what a run returned: shard and manifest when it finished, the (failed) manifest alone otherwise.

    As :func:`write_run`: never over a finished run of another spec unless ``replace`` (the old run is moved to
    ``replaced/``; its folder is returned).
    """
    if manifest.get("status") == "finished":
        return write_run(out_dir, run_id, table, manifest, replace=replace)
    out_dir = Path(out_dir)
    moved = _move_to_replaced(out_dir, run_id) if check_destination(out_dir, run_id, manifest, replace) else None
    shard_path(out_dir, run_id).unlink(missing_ok=True)  # a failed rerun must not leave an older shard
    write_manifest(out_dir, run_id, manifest)
    return moved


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


# ------------------------------------------------------------------------------------------------- reading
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


def _read_shard(path: Path) -> tuple[pd.DataFrame, str, dict[str, np.ndarray]]:
    """A shard's table checked column by column, the SHA-256 of its bytes (read once, for both) and its
    :func:`_labels`."""
    try:
        data = path.read_bytes()
        table = pd.read_parquet(io.BytesIO(data))
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise ValueError(f"{path}: not a readable Parquet shard ({type(err).__name__}: {err})") from None
    labels = _validate(table, str(path))
    return table, hashlib.sha256(data).hexdigest(), labels


def read_shard(path) -> pd.DataFrame:
    """One run's episode table, checked column by column (:func:`validate_table` without a spec); a corrupt or
    wrong file is a ``ValueError`` naming it. Its hash and spec are checked by the run readers (:func:`scan`)."""
    return _read_shard(Path(path))[0]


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
_UNHASHED = (f"its manifest records no {SHARD_HASH} (written before shards were hashed); `otta validate --rehash "
             f"DIR` checks the run and records it, once")


@dataclasses.dataclass
class _Checked:
    """What :func:`_check_run` found: the valid run's ``table`` (else ``None``), the ``problem`` (bad file, why),
    the ``manifest`` when readable and the SHA-256 of the shard's bytes when read."""

    table: pd.DataFrame | None = None
    problem: tuple[Path, str] | None = None
    manifest: dict | None = None
    digest: str | None = None


def _check_run(out_dir: Path, run_id: str, spec_hash: str | None = None, agent_config_hash: str | None = None,
               resolved_config_hash: str | None = None, unhashed_ok: bool = False) -> _Checked:
    """Check the run stored as ``run_id`` in ``out_dir`` by every rule of the module docstring.

    ``spec_hash``, when given, is the hash the run must have been made for (a resuming sweep's spec), and
    ``agent_config_hash`` and ``resolved_config_hash`` the hashes of the configuration that spec resolves to now;
    a manifest that records another one is refused (one that records none predates the field and is not).
    ``unhashed_ok`` accepts a manifest without ``shard_sha256`` (for :func:`rehash`, which adds it); a recorded
    hash is checked either way.
    """
    manifest_file, shard_file = manifest_path(out_dir, run_id), shard_path(out_dir, run_id)
    try:
        manifest = read_manifest(out_dir, run_id)
    except ValueError as err:
        return _Checked(problem=(manifest_file, str(err).removeprefix(f"{manifest_file}: ")))
    if manifest is None:
        return _Checked(problem=(shard_file, "no manifest beside the shard" if shard_file.exists() else "missing"))
    found = _Checked(manifest=manifest)

    def bad(path, why):
        found.problem = (path, why)
        return found

    status = manifest.get("status")
    if status != "finished":
        return bad(manifest_file, f"manifest says status={status!r}, not 'finished'")
    spec = manifest.get("spec")
    if not isinstance(spec, dict) or manifest.get("spec_hash") != hash_spec(spec):
        return bad(manifest_file, f"spec_hash {manifest.get('spec_hash')!r} is not the hash of its own spec")
    if spec_hash is not None and manifest["spec_hash"] != spec_hash:
        return bad(manifest_file, f"finished for another spec (hash {manifest['spec_hash']}, this one's is "
                                  f"{spec_hash})")
    for field, now in (("agent_config", agent_config_hash), ("resolved_config", resolved_config_hash)):
        recorded = manifest.get(f"{field}_hash")
        if recorded is not None and recorded != hash_spec(manifest.get(field)):
            return bad(manifest_file, f"{field}_hash {recorded!r} is not the hash of its own {field}")
        if now is not None and recorded is not None and recorded != now:
            return bad(manifest_file, _CHANGED[field].format(recorded=recorded, now=now))
    if manifest.get("run_id") != run_id:
        return bad(manifest_file, f"run_id {manifest.get('run_id')!r} is not its file name's {run_id!r}")
    try:
        own_id = spec_run_id(spec)
    except KeyError as err:
        return bad(manifest_file, f"its spec lacks the field {err}")
    if own_id != run_id:  # a copy of another run under a new id would otherwise count twice
        return bad(manifest_file, f"run_id {run_id!r} is not its spec's {own_id!r}")
    if not shard_file.exists():
        return bad(manifest_file, "says finished but its shard is missing")
    try:
        table, found.digest, labels = _read_shard(shard_file)
    except ValueError as err:
        return bad(shard_file, str(err).removeprefix(f"{shard_file}: "))
    ids = sorted(labels["run_id"].tolist())
    if ids != [run_id]:
        return bad(shard_file, f"run_id column holds {ids}, not its file name's {run_id!r}")
    if len(table) != manifest.get("episodes"):
        return bad(shard_file, f"{len(table)} episodes, its manifest says {manifest.get('episodes')!r}")
    try:
        _check_spec(table, str(shard_file), spec, labels)
    except InvalidTableError as err:
        return bad(shard_file, str(err).removeprefix(f"{shard_file}: "))
    recorded = manifest.get(SHARD_HASH)
    if recorded is None and not unhashed_ok:
        return bad(manifest_file, _UNHASHED)
    if recorded is not None and recorded != found.digest:
        return bad(shard_file, f"its bytes hash to {found.digest[:16]}..., not the {SHARD_HASH} its manifest "
                               f"records ({str(recorded)[:16]}...): the shard changed after it was written")
    found.table = table
    return found


def run_problem(out_dir, spec) -> str | None:
    """Why ``spec`` has no valid finished run in ``out_dir`` (``"missing"`` if nothing is there), or ``None``."""
    problem = _check_run(Path(out_dir), spec.run_id, spec.spec_hash, hash_spec(agent_config_record(spec)),
                         hash_spec(resolved_config_record(spec))).problem
    return None if problem is None else (problem[1] if problem[1] == "missing" else f"{problem[0].name}: {problem[1]}")


def is_finished(out_dir, spec) -> bool:
    """Whether ``out_dir`` holds a valid finished run of exactly ``spec`` (same spec hash)."""
    return run_problem(out_dir, spec) is None


def _run_ids(out_dir: Path) -> list[str]:
    """The run ids of a folder's own files; hidden files are writes in progress and claims, not runs, and
    sub-folders (``replaced/``) are not read."""
    return sorted({p.stem for p in out_dir.iterdir() if p.suffix in (".parquet", ".json")
                   and not p.name.startswith(".") and p.is_file()})


def scan(out_dir, experiment: str | None = None, scale: str | None = None, unhashed_ok: bool = False
         ) -> tuple[dict[str, pd.DataFrame], dict[Path, str]]:
    """Every run in ``out_dir``: ``(valid tables by run id, {bad file: why})``; never raises for a bad file.

    ``experiment`` and ``scale`` default to the folder's (``.../EXPERIMENT/SCALE``); a folder named otherwise
    must hold one experiment at one scale, and runs of any other are bad files. ``unhashed_ok``: see
    :func:`_check_run` (for :func:`rehash` only).
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ValueError(f"{out_dir}: no such run folder")
    by_path = folder_scope(out_dir)
    experiment, scale = experiment or by_path[0], scale or by_path[1]
    runs, problems = {}, {}
    for run_id in _run_ids(out_dir):
        checked = _check_run(out_dir, run_id, unhashed_ok=unhashed_ok)
        if checked.problem is None:
            runs[run_id] = checked.table
        else:
            problems[checked.problem[0]] = checked.problem[1]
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


def rehash(out_dir, experiment: str | None = None, scale: str | None = None) -> list[str]:
    """Record ``shard_sha256`` in every manifest of ``out_dir`` that lacks it and whose run passes every other
    check of :func:`scan` (``otta validate --rehash``); returns the run ids it hashed.

    For manifests written before shards were hashed (the shipped ones). A run that fails another check is left as
    it is, to be fixed or rerun, never blessed; a recorded hash is never changed (a mismatch is damage). Each
    manifest is rewritten atomically under the run's claim, so a sweep writing that run meanwhile is not raced.
    """
    out_dir = Path(out_dir)
    runs, _ = scan(out_dir, experiment, scale, unhashed_ok=True)
    hashed = []
    for run_id in runs:
        if SHARD_HASH in (read_manifest(out_dir, run_id) or {}):
            continue
        claim = RunClaim.take(out_dir, run_id)
        if claim is None:  # a sweep is writing it: its own manifest will carry the hash
            continue
        try:
            checked = _check_run(out_dir, run_id, unhashed_ok=True)  # again, under the claim: the bytes hashed
            if checked.problem is None and SHARD_HASH not in checked.manifest:
                write_manifest(out_dir, run_id, {**checked.manifest, SHARD_HASH: checked.digest})
                hashed.append(run_id)
        except OSError as err:
            raise ValueError(f"{manifest_path(out_dir, run_id)}: cannot be rewritten ({err.strerror or err}); "
                             f"allowed: a run folder this user can write") from None
        finally:
            claim.release()
    return hashed


# ---------------------------------------------------------------------------------------- where runs may go
def _scope_text(experiment: str | None, scale: str | None) -> str:
    return f"{experiment!r} at {scale!r} scale" if experiment else f"any experiment at {scale!r} scale"


def _stored_scope(out_dir: Path) -> tuple[str, str] | None:
    """The (experiment, scale) most of the folder's finished manifests are of, or ``None`` (no such manifest)."""
    if not out_dir.is_dir():
        return None
    scopes = Counter()
    for run_id in _run_ids(out_dir):
        try:
            manifest = read_manifest(out_dir, run_id) or {}
        except ValueError:
            continue  # a corrupt manifest is named by the readers, not here
        spec = manifest.get("spec")
        if manifest.get("status") == "finished" and isinstance(spec, dict):
            scopes[(spec.get("experiment"), spec.get("scale"))] += 1
    return scopes.most_common(1)[0][0] if scopes else None


def check_scope(out_dir, specs) -> None:
    """Refuse, with a one-line ``ValueError``, to put ``specs`` in ``out_dir`` unless each belongs there.

    A folder named ``runs/EXPERIMENT/SCALE`` (or just ``.../SCALE``) takes runs of that experiment and scale (its
    name is how every reader scopes it: :func:`folder_scope`); where its name says neither, it takes the one
    experiment and scale of the finished runs it already holds, and else that of the specs, which must then share
    one. What :func:`scan` would count as a foreign run is never written.
    """
    out_dir, specs = Path(out_dir), list(specs)
    experiment, scale = folder_scope(out_dir)
    held = False  # whether the scope is that of the runs already there rather than the folder's name
    if experiment is None or scale is None:
        stored = _stored_scope(out_dir)
        if stored is not None:
            experiment, scale, held = experiment or stored[0], scale or stored[1], True
        elif specs:
            spans = sorted({(experiment or s.experiment, scale or s.scale) for s in specs})
            if len(spans) > 1:
                raise ValueError(f"the specs span {len(spans)} studies {spans}; a run folder holds one experiment "
                                 f"at one scale: sweep each into its own folder")
    for spec in specs:
        if (experiment or spec.experiment, scale or spec.scale) != (spec.experiment, spec.scale):
            allowed = _scope_text(experiment, scale)
            where = f"holds runs of {allowed}" if held else \
                f"is the folder of {allowed} by its name (runs/EXPERIMENT/SCALE)"
            raise ValueError(f"spec {spec.run_id} is of {spec.experiment!r} at {spec.scale!r} scale, but {out_dir} "
                             f"{where}; allowed there: runs of {allowed} (give this sweep a folder of its own)")


def _replaces(out_dir: Path, run_id: str, spec_hash, agent_config_hash=None, resolved_config_hash=None
              ) -> str | None:
    """Why a run of these hashes stored as ``run_id`` would replace a finished, valid run of another spec or
    configuration (a run that is valid but for a missing ``shard_sha256`` counts), or ``None``."""
    if not manifest_path(out_dir, run_id).exists():
        return None
    old = _check_run(out_dir, run_id, unhashed_ok=True)
    if old.problem is not None:  # nothing valid to keep: failed, damaged, half written
        return None
    if old.manifest["spec_hash"] != spec_hash:
        return f"finished for another spec (hash {old.manifest['spec_hash']}, this one's is {spec_hash})"
    for field, now in (("agent_config", agent_config_hash), ("resolved_config", resolved_config_hash)):
        recorded = old.manifest.get(f"{field}_hash")
        if now is not None and recorded is not None and recorded != now:
            return _CHANGED[field].format(recorded=recorded, now=now)
    return None


def replaces(out_dir, spec) -> str | None:
    """Why storing a run of ``spec`` in ``out_dir`` would replace a finished, valid run of another spec or agent
    configuration there (a sweep's reason to ask for ``replace=True``), or ``None``."""
    return _replaces(Path(out_dir), spec.run_id, spec.spec_hash, hash_spec(agent_config_record(spec)),
                     hash_spec(resolved_config_record(spec)))


def check_destination(out_dir, run_id: str, manifest: dict, replace: bool = False) -> bool:
    """Whether writing ``manifest``'s run as ``run_id`` in ``out_dir`` replaces a finished run (allowed only with
    ``replace``); a ``ValueError`` of one line if the run may not go there at all.

    Refused: a spec of another experiment or scale than the folder's name says (:func:`folder_scope`), and, without
    ``replace``, a run over a finished, valid run of another spec or configuration.
    """
    out_dir = Path(out_dir)
    spec = manifest.get("spec")
    if isinstance(spec, dict):
        experiment, scale = folder_scope(out_dir)
        if (experiment or spec.get("experiment"), scale or spec.get("scale")) != (spec.get("experiment"),
                                                                                   spec.get("scale")):
            raise ValueError(f"{run_id} is of {spec.get('experiment')!r} at {spec.get('scale')!r} scale, but "
                             f"{out_dir} is the folder of {_scope_text(experiment, scale)} by its name; allowed "
                             f"there: runs of {_scope_text(experiment, scale)}")
    why = _replaces(out_dir, run_id, manifest.get("spec_hash"), manifest.get("agent_config_hash"),
                    manifest.get("resolved_config_hash"))
    if why is not None and not replace:
        raise ValueError(f"{out_dir / run_id}: a finished run {why}; not replaced unless asked (replace=True, "
                         f"otta run --replace), which keeps it in {out_dir / REPLACED}/")
    return why is not None


def _move_to_replaced(out_dir: Path, run_id: str) -> Path:
    """Move a run's manifest and shard to ``replaced/SPEC_HASH/`` (``-2``, ``-3``, ... if taken); returns it.

    The pair stays a run folder of its own there (``otta validate`` reads it); the manifest goes first, so a kill
    in between leaves the folder's shard without a manifest, which every reader refuses and a sweep reruns.
    """
    spec_hash = (read_manifest(out_dir, run_id) or {}).get("spec_hash", "unknown")
    target, k = out_dir / REPLACED / spec_hash, 1
    while manifest_path(target, run_id).exists() or shard_path(target, run_id).exists():
        k += 1
        target = out_dir / REPLACED / f"{spec_hash}-{k}"
    target.mkdir(parents=True, exist_ok=True)
    os.replace(manifest_path(out_dir, run_id), manifest_path(target, run_id))
    if shard_path(out_dir, run_id).exists():
        os.replace(shard_path(out_dir, run_id), shard_path(target, run_id))
    return target


def _probe_write(out_dir: Path) -> None:
    """Create and delete a file in ``out_dir`` (named as a temporary, so a crash leaves nothing a sweep keeps)."""
    probe = out_dir / f".write-probe.tmp-{os.getpid()}"
    probe.write_bytes(b"")
    probe.unlink()


def prepare_folder(out_dir) -> Path:
    """Create ``out_dir`` if needed and check that files can be written there, before any run is computed; a
    one-line ``ValueError`` naming the folder if not."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"{out_dir}: not a folder (a file is in the way); allowed: a run folder, new or "
                         f"existing") from None
    except OSError as err:
        raise ValueError(f"{out_dir}: cannot be created ({err.strerror or err}); allowed: a folder this user can "
                         f"create") from None
    try:
        _probe_write(out_dir)
    except OSError as err:
        raise ValueError(f"{out_dir}: not writable ({err.strerror or err}); allowed: a run folder this user can "
                         f"write") from None
    return out_dir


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
