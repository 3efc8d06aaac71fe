"""Calibrating Chapter 4's intrinsic-reward strength: one β for every method's normalised reward.

Why. The appendix's per-method β values were tuned on the original code, where the intrinsic reward never reached
PPO's update, so they carry no information; with them, β · Σ r_int over an untrained policy's 360-step DoorKey
episode ranged from 0.005 (DIAYN) to 0.65 (NGU) against a task return of at most 1. The agent now divides every
method's reward by its running standard deviation (:mod:`otta_lib.agents.exploration.agent`), so the rewards share
one scale and one β sets one strength for all; this module picks that β and measures the strength it gives.

The sweep (:func:`calibration_sweep`, experiment ``"exploration-calibration"``): a log-spaced β grid × a set of
intrinsic methods × 3 seeds, on the **source task** of DoorKeyChange only (the two-key DoorKey before the key
changes), with the chapter's settings at the same scale (env, grid size, envs, PPO settings; a test keeps them equal
to :func:`~otta_lib.experiments.presets.exploration_sweep`'s DoorKeyChange). ``post_steps = 1``, the least RunSpec
allows (SB3 then collects one more rollout, of ``n_steps × n_envs`` steps, after the injection), and no evaluation
episodes: only the source task is scored. PPO runs at the same seeds as a reference (not part of the rule).

- ``smoke``: RND and RE3, β ∈ {1e-3, 1e-2}, 1 seed, 512 source steps (seconds; proves the pipeline only).
- ``small``: RND, ICM, NGU, RE3 (prediction error, forward-model curiosity, episodic + life-long novelty, k-NN
  state entropy: the families of the chapter's intrinsic rewards), β ∈ {1e-4, 1e-3, 1e-2}, 3 seeds, 300k source
  steps; 36 runs + 3 PPO runs, 11.7M env steps. Cost: a 400k-step DoorKey PPO run takes about 3.5 minutes on one
  core, and in the chapter's small runs RND, ICM, NGU and RE3 took 1.2, 1.3, 1.5 and 1.0 times PPO's wall time,
  so the sweep is about 2.1 core-hours (about 1 h 5 min with 2 workers). 300k rather than the chapter's 400k
  source steps is what keeps it there; the chapter's PPO runs learn between 100k and 400k steps (source AUC
  0.05 at 200k, 0.12 at 300k, 0.21 at 400k), so 300k still separates faster from slower learning.
- ``paper``: all nine intrinsic-reward methods, β ∈ {1e-4, 3e-4, 1e-3, 3e-3, 1e-2}, 5 seeds, the appendix's
  DoorKeyChange source budget (5M steps, 8×8, 5 envs, the thesis's PPO settings); a cluster's job.

Why this grid. Normalised rewards have standard deviation 1; on an untrained policy's source-task rollouts their
mean per step is 0.3-1.9 (RE3 and RISE to GIRL; DIAYN's, log q - log p of an untrained discriminator, is -0.16),
so β · Σ r̃ over a 360-step episode is about 100-700 β (measured at β = 1e-3: 0.10-0.69). 1e-4 is then negligible
next to a task return of at most 1 (~0.01-0.07), 1e-3 comparable but below it (~0.1-0.7), 1e-2 dominant (~1-7). A
decade apart, the three bracket the strengths at which an intrinsic reward can help without swamping the task.

Run ids. :class:`~otta_lib.experiments.spec.RunSpec`'s run id names the agent and seed, not its β, so two β of one
method at one seed would share a file. Each β therefore has its own block of seeds: replicate ``r`` of β gets seed
``100 · (i + 1) + r`` with ``i`` the β's index in :data:`BETA_LADDER` (1e-3 → seeds 500, 501, 502); PPO takes the
replicate seeds themselves. The runs of different β are independent replicates rather than common-random-number
pairs, which the rule below (a pooled IQM, not paired differences) does not need.

The rule (:func:`pick_beta`): each run is scored by its source-task return AUC (:func:`source_auc`, the
step-weighted mean return of its source-phase training episodes, the area under the return curve against env steps
divided by the steps, in return units); the chosen β is the one with the highest IQM of that score over all methods
and seeds, ties (within ``tol``, default exactly equal) going to the smaller β. It maximises how fast the source
task is learnt, the quantity the thesis's own tuning optimised (steps to a return of 0.35 on DoorKey). Then set
:data:`~otta_lib.agents.exploration.intrinsic.CALIBRATED_BETA` to it.

Start the small sweep with ``otta run exploration-calibration --scale small --executor process --workers 2`` (runs
land in ``data/runs/exploration-calibration/small``); then
``pick_beta(calibration_table("data/runs/exploration-calibration/small", "small"))``.

Effective strength (:func:`effective_strength`, :func:`strength_table`): β · mean r̃ per step and β · Σ r̃ per
episode of an untrained policy on the same source task, per method and β preset, for Chapter 4's notebook.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from otta_lib.experiments import storage
from otta_lib.experiments.spec import RunSpec

EXPERIMENT = "exploration-calibration"
NOVELTY, ENV = "DoorKeyChange", "TwoKeyDoorKey"
#: Every β a calibration grid may hold; a β's seed block is its index here (see the module docstring).
BETA_LADDER = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
SEED_BLOCK = 100
_ALL_INTRINSIC = ("icm", "diayn", "rnd", "ngu", "ride", "girl", "re3", "rise", "revd")

# Env, size, envs, episode limit and PPO settings are the exploration sweep's DoorKeyChange at the same scale.
_CALIBRATION = {
    "smoke": dict(size=6, pre_steps=512, n_envs=2, max_episode_steps=40,
                  agent_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
                  methods=("rnd", "re3"), betas=(1e-3, 1e-2), seeds=(0,)),
    "small": dict(size=6, pre_steps=300_000, n_envs=4, max_episode_steps=None, agent_kwargs={"n_steps": 512},
                  methods=("rnd", "icm", "ngu", "re3"), betas=(1e-4, 1e-3, 1e-2), seeds=(0, 1, 2)),
    "paper": dict(size=8, pre_steps=5_000_000, n_envs=5, max_episode_steps=None, agent_kwargs={},
                  methods=_ALL_INTRINSIC, betas=(1e-4, 3e-4, 1e-3, 3e-3, 1e-2), seeds=(0, 1, 2, 3, 4)),
}


def _preset(scale: str) -> dict:
    if scale not in _CALIBRATION:
        raise ValueError(f"unknown scale {scale!r}; allowed: {list(_CALIBRATION)}")
    return dict(_CALIBRATION[scale])


def beta_seed(beta: float, replicate: int) -> int:
    """The run seed of replicate ``replicate`` at ``beta`` (its seed block; see the module docstring)."""
    matches = [i for i, b in enumerate(BETA_LADDER) if math.isclose(b, beta, rel_tol=1e-9)]
    if not matches:
        raise ValueError(f"beta {beta!r} is not on the calibration ladder; allowed: {list(BETA_LADDER)}")
    if isinstance(replicate, bool) or not isinstance(replicate, int) or not 0 <= replicate < SEED_BLOCK:
        raise ValueError(f"replicate must be an int in [0, {SEED_BLOCK}), got {replicate!r}")
    return SEED_BLOCK * (matches[0] + 1) + replicate


def _spec(scale: str, preset: dict, agent: str, seed: int, settings: dict) -> RunSpec:
    return RunSpec(experiment=EXPERIMENT, novelty=NOVELTY, env=ENV, size=preset["size"], agent=agent, seed=seed,
                   scale=scale, pre_steps=preset["pre_steps"], post_steps=1, n_envs=preset["n_envs"],
                   eval_every=0, eval_episodes=0, max_episode_steps=preset["max_episode_steps"],
                   agent_kwargs={**preset["agent_kwargs"], **settings})


def calibration_sweep(scale: str) -> list[RunSpec]:
    """The calibration runs at ``scale``, replicate-major (every β and method at the first seed first, so a sweep
    cut short stays balanced): PPO, then each β × method. β is given explicitly (``agent_kwargs["beta"]``) on the
    default ``normalise="running"``."""
    preset = _preset(scale)
    specs = []
    for replicate in preset["seeds"]:
        specs.append(_spec(scale, preset, "ppo", replicate, {}))
        for beta in preset["betas"]:
            specs += [_spec(scale, preset, method, beta_seed(beta, replicate), {"beta": beta})
                      for method in preset["methods"]]
    return specs


# ---------------------------------------------------------------------------------------------------- results

def source_auc(table: pd.DataFrame) -> float:
    """Source-task return AUC of one run: ``Σ ret_i · length_i / Σ length_i`` over its training episodes of phase
    ``"pre"`` (each env step carries the return of the episode it belongs to; in return units). NaN if none."""
    missing = {"phase", "ret", "length", "eval"} - set(table.columns)
    if missing:
        raise ValueError(f"source_auc needs the episode-table columns {sorted(missing)}")
    source = table[(~table["eval"].astype(bool)) & (table["phase"] == "pre")]
    lengths = source["length"].to_numpy(dtype=float)
    if lengths.sum() <= 0:
        return math.nan
    return float((source["ret"].to_numpy(dtype=float) * lengths).sum() / lengths.sum())


def calibration_table(out_dir, scale: str, require_complete: bool = True) -> pd.DataFrame:
    """One row per finished calibration run in ``out_dir``: ``run_id, agent, beta, replicate, seed, source_auc``.

    A run counts only if it is a valid finished run of exactly this scale's spec (same spec hash). PPO rows have
    ``beta = 0``. With ``require_complete`` a missing run is a :class:`ValueError` naming every missing run id.
    """
    out_dir = Path(out_dir)
    rows, missing = [], []
    for spec in calibration_sweep(scale):
        if storage.run_problem(out_dir, spec) is not None:
            missing.append(spec.run_id)
            continue
        table = storage.read_shard(storage.shard_path(out_dir, spec.run_id))
        beta = float(spec.agent_kwargs.get("beta", 0.0))
        replicate = spec.seed if spec.agent == "ppo" else spec.seed % SEED_BLOCK
        rows.append({"run_id": spec.run_id, "agent": spec.agent, "beta": beta, "replicate": replicate,
                     "seed": spec.seed, "source_auc": source_auc(table)})
    if missing and require_complete:
        raise ValueError(f"{out_dir}: {len(missing)} of the {scale} calibration's runs are missing or invalid "
                         f"(run `otta run {EXPERIMENT} --scale {scale}`): {missing}")
    return pd.DataFrame(rows, columns=["run_id", "agent", "beta", "replicate", "seed", "source_auc"])


def _iqm(values) -> float:
    from otta_lib.stats import METRICS  # rliable's IQM, as every table of the study
    return float(METRICS["iqm"](np.asarray(values, dtype=float)[:, None]))


def _candidates(table: pd.DataFrame) -> pd.DataFrame:
    missing = {"agent", "beta", "source_auc"} - set(table.columns)
    if missing:
        raise ValueError(f"a calibration table needs the columns {sorted(missing)}")
    candidates = table[table["agent"] != "ppo"]
    if candidates.empty:
        raise ValueError("the calibration table holds no intrinsic-method runs (only PPO or nothing)")
    bad = candidates[~np.isfinite(candidates["beta"].to_numpy(dtype=float)) | (candidates["beta"] <= 0)]
    if not bad.empty:
        raise ValueError(f"calibration β must be finite and > 0; got {sorted(set(bad['beta']))}")
    if candidates["source_auc"].isna().any():
        runs = candidates.loc[candidates["source_auc"].isna(), "run_id" if "run_id" in table else "agent"]
        raise ValueError(f"runs without source-task episodes (source_auc NaN): {list(runs)}")
    cells = candidates.groupby("beta")["agent"].apply(lambda a: tuple(sorted(a)))
    if cells.nunique() != 1:
        raise ValueError("unbalanced calibration table: each β must have the same methods and run counts; got "
                         + "; ".join(f"β={b:g}: {len(a)} runs" for b, a in cells.items()))
    return candidates


def beta_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per β (and the PPO reference, β = 0): the IQM of source AUC over all its runs, their count, and each
    method's IQM (columns ``iqm_<agent>``). Sorted by β."""
    candidates = _candidates(table)
    rows = []
    for beta, group in candidates.groupby("beta", sort=True):
        row = {"beta": float(beta), "agent": "all", "n_runs": len(group), "iqm": _iqm(group["source_auc"])}
        row.update({f"iqm_{agent}": _iqm(g["source_auc"]) for agent, g in group.groupby("agent")})
        rows.append(row)
    reference = table[table["agent"] == "ppo"]
    if not reference.empty:
        rows.insert(0, {"beta": 0.0, "agent": "ppo", "n_runs": len(reference), "iqm": _iqm(reference["source_auc"])})
    return pd.DataFrame(rows)


def pick_beta(table: pd.DataFrame, tol: float = 0.0) -> float:
    """The calibration rule: the β whose runs (all methods, all seeds pooled) have the highest IQM of source AUC;
    every β within ``tol`` of that best IQM counts as tied, and ties go to the smallest β. PPO rows are ignored.

    ``table`` has columns ``agent, beta, source_auc`` (e.g. :func:`calibration_table`); every β must hold the same
    methods with the same run counts (an unbalanced table is an error, as is a NaN score or a β <= 0).
    """
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol must be a finite number >= 0, got {tol!r}")
    candidates = _candidates(table)
    scores = {float(beta): _iqm(group["source_auc"]) for beta, group in candidates.groupby("beta")}
    best = max(scores.values())
    return min(beta for beta, score in scores.items() if score >= best - tol)


# --------------------------------------------------------------------------------------------- effective strength

def strength_spec(agent: str, scale: str = "small", seed: int = 0, **settings) -> RunSpec:
    """The calibration's source-task spec for ``agent`` with ``settings`` (its config's fields, e.g.
    ``beta_preset="thesis"``): where :func:`effective_strength` measures."""
    preset = _preset(scale)
    return _spec(scale, preset, agent, seed, settings)


def effective_strength(agent: str, scale: str = "small", rollouts: int = 3, seed: int = 0, **settings) -> dict:
    """The strength of ``agent``'s intrinsic reward under an **untrained** policy on the calibration's source task.

    Builds the agent fresh (``settings`` as in its config: ``beta``, ``beta_preset``, ``normalise``, ...), plays
    ``rollouts`` rollouts without any policy update (:func:`~otta_lib.agents.exploration.agent.measure_strength`)
    and returns its dict (``strength_per_step`` = β · mean r̃, ``strength_per_episode`` = mean of β · Σ r̃ over
    the episodes that ended, ``raw_per_step``, ``scale``, ...) with ``agent``, ``beta_preset`` and ``scale_preset``.
    At ``small``, 3 rollouts are 4 envs × 1,536 steps: about 16 episodes of the untrained policy's 360 steps.
    """
    import torch

    from otta_lib.agents import get_family
    from otta_lib.agents.exploration.agent import measure_strength

    spec = strength_spec(agent, scale, seed, **settings)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as every run: one core, and numbers that do not depend on the thread count
    built = get_family(spec.agent).build(spec, spec.agent_config())
    try:
        result = measure_strength(built.model, rollouts)
    finally:
        built.close()
        torch.set_num_threads(threads)
    return {"agent": agent, "beta_preset": settings.get("beta_preset", "calibrated"), "scale_preset": scale,
            **result}


def strength_table(agents: Sequence[str] | None = None, presets: Sequence[str] = ("calibrated", "thesis"),
                   scale: str = "small", rollouts: int = 3, seed: int = 0) -> pd.DataFrame:
    """:func:`effective_strength` of every intrinsic method (or ``agents``) under each β preset, one row each.

    For Chapter 4's notebook: ``strength_table()`` at ``small`` takes about a minute per method on one core
    (``scale="smoke"`` for seconds). Columns: ``agent, beta_preset, beta, normalise, strength_per_step,
    strength_per_episode, raw_per_step, normalised_per_step, episodes, episode_length, scale, ...``.
    """
    from otta_lib.agents.exploration import METHODS

    agents = list(agents) if agents is not None else [n for n, m in METHODS.items() if m.module is not None]
    not_intrinsic = [a for a in agents if a not in METHODS or METHODS[a].module is None]
    if not_intrinsic:
        raise ValueError(f"effective strength needs intrinsic-reward methods; {not_intrinsic} are not; allowed: "
                         f"{[n for n, m in METHODS.items() if m.module is not None]}")
    rows = [effective_strength(agent, scale, rollouts, seed, beta_preset=preset)
            for agent in agents for preset in presets]
    return pd.DataFrame(rows)
