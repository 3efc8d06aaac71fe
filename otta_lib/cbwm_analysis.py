"""Chapter 7's analysis: the concept-bottleneck world models of the ``cbwm`` protocol
(:mod:`otta_lib.experiments.cbwm`), read from its phase folders into plain tables and arrays for notebook 05
(nothing here trains; only :func:`load_world_model` builds an agent, to decode with it).

* **What is there** (:func:`expected_phases`, :func:`protocol_coverage`, :func:`missing_phases_text`): every phase
  the protocol of a scale would write -- the dataset, then per seed and variant M0 (``pretrain``), M1 (``source``,
  one per source scene), M2 (``adapt``) and M1′ (``return``, one each per task pair) -- and whether its folder holds
  a finished phase of this scale's configuration, so that a partial protocol still tabulates and says what is
  missing.
* **Pre-training** (Fig. 7.3): per-concept validation accuracy (:func:`read_concept_accuracy`,
  :func:`accuracy_per_seed`), the validation curves (:func:`read_pretrain_curves`, :func:`final_validation`).
* **Embedding change** (Fig. 7.5, the scatter): the per-concept cosine distance between the snapshots of two models
  of one run (:func:`read_snapshots`, :func:`embedding_changes`, :func:`change_totals`), split into task-dependent and
  task-independent concepts (:func:`task_contents`, :func:`dependent_concepts`, :func:`task_dependent_concepts`).
* **Online phases** (Fig. 7.6, the thesis's empty tables): the episode tables (:func:`read_episode_tables`), one row
  per model and run with its converged reward and adaptive efficiency (:func:`phase_runs`), curves over the whole
  protocol (:func:`protocol_curve`), table cells (:func:`iqm_cells`) and the comparisons the ledger reads
  (:func:`censor_unadapted`, :func:`compare`, :func:`paired_comparison`, :func:`median_split_comparison`).
* **Decoding** (Fig. 7.4's reconstructions, the appendix's interventions): frames with each concept's region in the
  image (:func:`pixel_scene`, :func:`concept_regions`, :func:`expert_rollout`, :func:`validation_frames`), a saved world
  model to decode them with (:func:`load_world_model`, :func:`decode_frames`) and how much an intervention changed
  inside the concept's region and outside it (:func:`region_change`).
* **The study itself**: its settings at a scale beside the thesis's (:func:`setting_table`).

Figures and sections are numbered as the thesis prints them (its passages left out of print not counted).
Every function validates what it is given; bad input is a ``ValueError`` naming the value and what is allowed.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections import Counter
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from otta_lib import metrics, stats
from otta_lib.dops_analysis import _check_frame, _check_positive_int  # one wording of these errors for both chapters

__all__ = [
    "VARIANTS", "LABELS", "BOTTLENECKED", "MODELS", "MODEL_PAIRS", "THESIS_MEAN_ACCURACY", "THESIS_ACCURACY_BAR",
    "CONVERGE_THRESHOLD", "LEVEL",
    "scene_of", "expected_phases", "protocol_coverage", "missing_phases_text",
    "read_concept_accuracy", "accuracy_per_seed", "read_pretrain_curves", "final_validation",
    "read_snapshots", "embedding_changes", "change_totals",
    "task_contents", "dependent_concepts", "task_dependent_concepts", "concept_split",
    "read_episode_tables", "phase_runs", "protocol_curve", "iqm_cells", "censor_unadapted", "compare",
    "paired_comparison", "median_split_comparison",
    "pixel_scene", "concept_regions", "expert_rollout", "validation_frames", "load_world_model", "decode_frames",
    "region_change",
    "setting_table",
]

#: The protocol's variants (:data:`otta_lib.experiments.cbwm.VARIANTS`) in the order every table lists them, and the
#: words a reader sees for each.
LABELS = {"dreamerv3": "DreamerV3", "bwm": "BWM", "bwm-o": "BWM+O", "cbwm": "CBWM"}
VARIANTS = tuple(LABELS)
#: The variants with a concept layer (their snapshots have per-concept embeddings).
BOTTLENECKED = ("bwm", "bwm-o", "cbwm")
#: The thesis's name of the model each phase ends with.
MODELS = {"pretrain": "M0", "source": "M1", "adapt": "M2", "return": "M1′"}
#: The model pairs whose embeddings the chapter compares: before and after adaptation (M1, M2), the return (M2, M1′)
#: and the same task before and after two fine-tunings (M1, M1′).
MODEL_PAIRS = (("source", "adapt"), ("adapt", "return"), ("source", "return"))
#: The one number the chapter prints: the mean concept accuracy on LIBERO-90's validation split (§ 7.4.1).
THESIS_MEAN_ACCURACY = 0.919
#: The accuracy the thesis tuned its loss weights to stay above (§ 7.3.1: "to keep the final concept prediction
#: accuracy over 80%").
THESIS_ACCURACY_BAR = 0.80
#: A model converged on its task when its plateau is at least this fraction of the best plateau any run reached.
CONVERGE_THRESHOLD = 0.9
#: Adaptive efficiency: env steps from a phase's start to this fraction of the phase's own plateau.
LEVEL = 0.95
_FILES = {"dataset": ("dataset.npz", "dataset.json"),
          "pretrain": ("model.pt", "curve.csv", "embeddings.npz", "manifest.json"),
          "source": ("episodes.parquet", "model.pt", "embeddings.npz", "manifest.json")}
_FILES["adapt"] = _FILES["return"] = _FILES["source"]


def scene_of(novelty: str) -> str:
    """The source scene (T1's base env) of a chapter-7 task pair, e.g. ``SpatialScene`` for ``SpatialSceneBlocked``."""
    from otta_lib.novgrid.concepts import SCENE_NOVELTIES

    if novelty not in SCENE_NOVELTIES:
        raise ValueError(f"{novelty!r} is not a chapter-7 task pair; allowed: {list(SCENE_NOVELTIES)}")
    return SCENE_NOVELTIES[novelty].default_env


# --------------------------------------------------------------------------------------------------- coverage
def _relative_dir(seed: int, variant: str | None, phase: str, key: str | None) -> str:
    if phase == "dataset":
        return f"seed{seed}"
    if phase == "pretrain":
        return f"seed{seed}/{variant}/pretrain"
    return f"seed{seed}/{variant}/{key}/{phase}"


def expected_phases(config) -> pd.DataFrame:
    """Every phase the protocol ``config`` (a :class:`~otta_lib.experiments.cbwm.ProtocolConfig`) writes, one row
    each, in the order it runs them: ``seed, variant`` (``None`` for the dataset), ``phase``, ``model`` (M0, M1, M2,
    M1′; ``—`` for the dataset), ``key`` (the source scene for ``source``, the task pair for ``adapt`` / ``return``,
    ``None`` otherwise), ``novelty`` (a task pair the phase belongs to: the first one on its scene for ``source``),
    ``task`` (``T1`` / ``T2`` of an online phase) and ``directory`` (relative to the protocol's folder). A source
    scene shared by several pairs is one phase."""
    from otta_lib.experiments.cbwm import PHASE_TASK

    rows = []
    for seed in config.seeds:
        rows.append(dict(seed=seed, variant=None, phase="dataset", model="—", key=None, novelty=None, task=None,
                         directory=_relative_dir(seed, None, "dataset", None)))
        for variant in config.variants:
            rows.append(dict(seed=seed, variant=variant, phase="pretrain", model="M0", key=None, novelty=None,
                             task=None, directory=_relative_dir(seed, variant, "pretrain", None)))
            done = set()
            for novelty in config.pairs:
                for phase in ("source", "adapt", "return"):
                    key = scene_of(novelty) if phase == "source" else novelty
                    if (phase, key) in done:
                        continue
                    done.add((phase, key))
                    rows.append(dict(seed=seed, variant=variant, phase=phase, model=MODELS[phase], key=key,
                                     novelty=novelty, task="T2" if PHASE_TASK[phase] else "T1",
                                     directory=_relative_dir(seed, variant, phase, key)))
    return pd.DataFrame(rows, columns=["seed", "variant", "phase", "model", "key", "novelty", "task", "directory"])


def protocol_coverage(data_dir, config) -> pd.DataFrame:
    """:func:`expected_phases` with what ``data_dir`` holds of each: ``status`` is ``finished`` (its manifest says
    so, with the hash of this configuration, and every file the phase writes is there), ``missing`` (no manifest),
    ``unfinished`` (a manifest that does not say finished), ``incomplete`` (finished, but a file is gone: named in
    ``note``) or ``other configuration`` (made from another configuration than ``config``'s: its hash and this
    one's in ``note``); ``env_steps`` is an online phase's, from its manifest. Only ``finished`` phases are read by
    the functions below."""
    from otta_lib.experiments.cbwm import Protocol

    data_dir = Path(data_dir)
    protocol = Protocol(config, data_dir, log=None)
    out = expected_phases(config)
    status, notes, steps = [], [], []
    for row in out.itertuples():
        directory = data_dir / row.directory
        manifest_path = directory / ("dataset.json" if row.phase == "dataset" else "manifest.json")
        note, env_steps = "", math.nan
        if not manifest_path.exists():
            state = "missing"
        else:
            try:
                done = protocol.finished(row.seed, row.variant, row.phase, row.novelty)
            except ValueError as err:
                state, note = "other configuration", str(err)
            else:
                state = "finished" if done else "unfinished"
            if state == "finished":
                manifest = json.loads(manifest_path.read_text())
                gone = [f for f in _FILES[row.phase] if not (directory / f).exists()]
                if gone:
                    state, note = "incomplete", f"missing {', '.join(gone)}"
                env_steps = float(manifest.get("env_steps", math.nan))
        status.append(state)
        notes.append(note)
        steps.append(env_steps)
    return out.assign(status=status, note=notes, env_steps=steps)


def _phase_words(row) -> str:
    if row["phase"] == "dataset":
        return f"seed {row['seed']}'s dataset"
    what = {"pretrain": "pre-training (M0)", "source": f"source training on {row['key']} (M1)",
            "adapt": f"adaptation on {row['key']} (M2)", "return": f"return on {row['key']} (M1′)"}[row["phase"]]
    return f"seed {row['seed']} {LABELS.get(row['variant'], row['variant'])} {what}"


def missing_phases_text(coverage: pd.DataFrame, *, where: str = "data_dir") -> str:
    """One sentence on which phases of the protocol are in ``where``, from :func:`protocol_coverage`: "All 17
    phases of the protocol are in WHERE." or "14 of 17 phases ... are in WHERE; missing: seed 0 BWM pre-training
    (M0); ...; other configuration: ...". A phase another finished phase started from is still named: what was
    made from it is read, but what it would show (its accuracy, its snapshot) is not there."""
    _check_frame("coverage", coverage, "seed", "variant", "phase", "key", "status")
    n, done = len(coverage), int((coverage["status"] == "finished").sum())
    if done == n:
        return f"All {n} phases of the protocol are in {where}."
    groups = []
    for state in ("missing", "unfinished", "incomplete", "other configuration"):
        rows = coverage[coverage["status"] == state]
        if len(rows):
            groups.append(f"{state}: " + "; ".join(_phase_words(r) for _, r in rows.iterrows()))
    return (f"{done} of {n} phases of the protocol are in {where}; " + "; ".join(groups)
            + ". The tables and figures below use the phases there are.")


def _finished(coverage: pd.DataFrame, phase: str) -> pd.DataFrame:
    _check_frame("coverage", coverage, "phase", "status", "directory")
    return coverage[(coverage["phase"] == phase) & (coverage["status"] == "finished")]


# --------------------------------------------------------------------------------------------------- pre-training
def read_concept_accuracy(data_dir, coverage: pd.DataFrame) -> pd.DataFrame:
    """Every finished pre-training's ``concept_accuracy.csv`` (bottleneck variants only: DreamerV3 has no concepts),
    one row per seed, variant and concept: ``accuracy`` (p > 0.5 against the label on the validation split),
    ``majority`` (what a constant guess scores), ``positives`` and ``steps``. Empty (with those columns) when
    there is none."""
    frames = []
    for row in _finished(coverage, "pretrain").itertuples():
        path = Path(data_dir) / row.directory / "concept_accuracy.csv"
        if path.exists():
            frames.append(pd.read_csv(path).assign(seed=row.seed, variant=row.variant))
    columns = ["seed", "variant", "concept", "accuracy", "majority", "positives", "steps"]
    return pd.concat(frames, ignore_index=True)[columns] if frames else pd.DataFrame(columns=columns)


def accuracy_per_seed(accuracy: pd.DataFrame) -> pd.DataFrame:
    """One row per seed and variant of :func:`read_concept_accuracy`: ``mean_accuracy`` over the concepts (the
    thesis's "mean accuracy across all concepts"), ``mean_majority`` (the same of a constant guess), ``margin``
    (their difference: above 0 when the concepts are learnt rather than guessed), ``concepts`` and
    ``concepts_seen`` (with a positive label in the validation split)."""
    _check_frame("accuracy", accuracy, "seed", "variant", "concept", "accuracy", "majority", "positives")
    if accuracy.empty:
        return pd.DataFrame(columns=["seed", "variant", "mean_accuracy", "mean_majority", "margin", "concepts",
                                     "concepts_seen"])
    out = (accuracy.groupby(["seed", "variant"], sort=False)
           .agg(mean_accuracy=("accuracy", "mean"), mean_majority=("majority", "mean"), concepts=("concept", "size"),
                concepts_seen=("positives", lambda p: int((p > 0).sum())))
           .reset_index())
    out.insert(4, "margin", out["mean_accuracy"] - out["mean_majority"])
    return out


def read_pretrain_curves(data_dir, coverage: pd.DataFrame) -> pd.DataFrame:
    """Every finished pre-training's ``curve.csv`` (one row per validation: ``epoch``, ``update``, ``train_loss``
    and each validation loss part: ``decoder``, ``reward``, ``continue``, ``kl``, and ``concept`` / ``orth`` where
    the variant has them, and their sum ``loss``), with ``seed`` and ``variant``."""
    frames = [pd.read_csv(Path(data_dir) / row.directory / "curve.csv").assign(seed=row.seed, variant=row.variant)
              for row in _finished(coverage, "pretrain").itertuples()]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["seed", "variant", "epoch",
                                                                                        "decoder", "loss"])


def final_validation(curves: pd.DataFrame) -> pd.DataFrame:
    """The last validation of each seed and variant's pre-training (:func:`read_pretrain_curves`): its loss parts,
    with ``initial_decoder`` (before the first update) beside ``decoder``."""
    _check_frame("curves", curves, "seed", "variant", "epoch", "decoder")
    if curves.empty:
        return curves.assign(initial_decoder=[])
    ordered = curves.sort_values(["seed", "variant", "epoch"], kind="stable")
    first = ordered.groupby(["seed", "variant"], sort=False)["decoder"].first().rename("initial_decoder")
    last = ordered.groupby(["seed", "variant"], sort=False).tail(1).set_index(["seed", "variant"])
    return last.join(first).reset_index()


# --------------------------------------------------------------------------------------------------- embeddings
def read_snapshots(data_dir, coverage: pd.DataFrame) -> dict:
    """The concept snapshot (``embeddings.npz``, :func:`~otta_lib.agents.cbwm.probe.concept_snapshot`) of every
    finished model phase: ``(seed, variant, phase, key) -> {name: array}``, ``key`` as in :func:`expected_phases`."""
    out = {}
    for phase in ("pretrain", "source", "adapt", "return"):
        for row in _finished(coverage, phase).itertuples():
            with np.load(Path(data_dir) / row.directory / "embeddings.npz") as archive:
                out[(row.seed, row.variant, phase, row.key)] = {k: archive[k] for k in archive.files}
    return out


def _model_key(phase: str, novelty: str):
    return {"pretrain": None, "source": scene_of(novelty)}.get(phase, novelty)


def embedding_changes(snapshots: Mapping, pairs: Sequence[str], dependent: Mapping[str, Sequence[str]],
                      names: Sequence[str], *, model_pairs=MODEL_PAIRS) -> pd.DataFrame:
    """The per-concept cosine distance (:func:`~otta_lib.agents.cbwm.probe.cosine_distance` of the mean embeddings on
    the seed's probe) between two models of one run, for every task pair of ``pairs`` and model pair of
    ``model_pairs`` whose snapshots are both in ``snapshots`` (:func:`read_snapshots`) and have concepts. One row per
    (seed, variant, novelty, models, concept): ``models`` is ``"M1→M2"`` and so on, ``task_dependent`` whether the
    concept is in ``dependent[novelty]`` (:func:`task_dependent_concepts`). ``names``: the concepts, in the
    snapshots' order."""
    from otta_lib.agents.cbwm.probe import cosine_distance

    names = list(names)
    unknown = [(a, b) for a, b in model_pairs if a not in MODELS or b not in MODELS]
    if unknown:
        raise ValueError(f"model pairs {unknown} are not pairs of phases {list(MODELS)}")
    missing = [p for p in pairs if p not in dependent]
    if missing:
        raise ValueError(f"no task-dependent concepts given for the pair(s) {missing}")
    runs = sorted({(s, v) for s, v, _, _ in snapshots}, key=lambda sv: (sv[0], VARIANTS.index(sv[1])
                                                                          if sv[1] in VARIANTS else 99))
    rows = []
    for seed, variant in runs:
        for novelty in pairs:
            dep = set(dependent[novelty])
            for first, second in model_pairs:
                a = snapshots.get((seed, variant, first, _model_key(first, novelty)))
                b = snapshots.get((seed, variant, second, _model_key(second, novelty)))
                if a is None or b is None or not a["mean_embedding"].size:
                    continue
                if len(a["mean_embedding"]) != len(names):
                    raise ValueError(f"seed {seed} {variant}: the snapshot has {len(a['mean_embedding'])} concepts, "
                                     f"names has {len(names)}")
                distance = cosine_distance(a["mean_embedding"], b["mean_embedding"])
                label = f"{MODELS[first]}→{MODELS[second]}"
                rows += [dict(seed=seed, variant=variant, novelty=novelty, models=label, concept=c,
                              cosine_distance=float(d), task_dependent=c in dep) for c, d in zip(names, distance)]
    return pd.DataFrame(rows, columns=["seed", "variant", "novelty", "models", "concept", "cosine_distance",
                                       "task_dependent"])


def change_totals(changes: pd.DataFrame) -> pd.DataFrame:
    """One row per (seed, variant, novelty, models) of :func:`embedding_changes`: ``total`` (the sum of the cosine
    distances over every concept: the scatter's "total amount of change in an embedding space"), ``mean`` over every
    concept, ``mean_dependent`` / ``mean_independent`` over the task-dependent / task-independent ones (NaN where a
    group is empty), and how many there are of each."""
    _check_frame("changes", changes, "seed", "variant", "novelty", "models", "cosine_distance", "task_dependent")
    keys = ["seed", "variant", "novelty", "models"]
    columns = keys + ["total", "mean", "mean_dependent", "mean_independent", "n_dependent", "n_independent"]
    if changes.empty:
        return pd.DataFrame(columns=columns)
    rows = []
    for key, g in changes.groupby(keys, sort=False):
        dep, ind = g.loc[g["task_dependent"], "cosine_distance"], g.loc[~g["task_dependent"], "cosine_distance"]
        distance = g["cosine_distance"]
        rows.append(dict(zip(keys, key), total=float(distance.sum()), mean=float(distance.mean()),
                         mean_dependent=float(dep.mean()) if len(dep) else math.nan,
                         mean_independent=float(ind.mean()) if len(ind) else math.nan,
                         n_dependent=len(dep), n_independent=len(ind)))
    return pd.DataFrame(rows, columns=columns)


# --------------------------------------------------------------------------------------------------- task-dependent
def task_contents(env) -> dict:
    """What a scene task is made of, as generated (``env`` reset): ``target`` (the target's (type, colour)),
    ``objects`` (a :class:`~collections.Counter` of the (type, colour) of every object on the grid but walls --
    a box's content is inside it, not on the grid) and ``blocking`` (the cells that cannot be entered: walls and
    objects)."""
    base = env.unwrapped
    if not hasattr(base, "target_kind"):
        raise ValueError(f"{type(base).__name__} is not a chapter-7 scene env (it has no target)")
    objects, blocking = Counter(), set()
    for y in range(base.grid.height):
        for x in range(base.grid.width):
            obj = base.grid.get(x, y)
            if obj is None:
                continue
            if obj.type != "wall":
                objects[(obj.type, obj.color)] += 1
            if not obj.can_overlap():
                blocking.add((x, y))
    return {"target": tuple(base.target_kind), "objects": objects, "blocking": frozenset(blocking)}


def _concepts_of_kind(kind: tuple[str, str], names: set) -> list[str]:
    t, c = kind
    if t == "door":
        wanted = ["see_door", "see_door_open", "see_door_locked"]
    elif t in ("goal", "lava"):
        wanted = [f"see_{t}"]
    else:
        wanted = [f"see_{t}_{c}", f"carry_{t}_{c}"]
    return [w for w in wanted if w in names]


def dependent_concepts(t1: Mapping, t2: Mapping, names: Sequence[str]) -> tuple[str, ...]:
    """The task-dependent concepts of a task pair, from what its two tasks are made of (:func:`task_contents`):
    those naming the target of either task (its ``see_`` and ``carry_`` concepts), those naming a kind of object
    that one task has more of than the other (added, removed or replaced by the novelty), and ``front_blocked``
    where the cells that cannot be entered differ (a wall, an enclosure, an obstacle moved). Every other concept of
    ``names`` is task-independent: nothing it names differs between the tasks. Returned in ``names``' order."""
    for label, t in (("t1", t1), ("t2", t2)):
        if not isinstance(t, Mapping) or not {"target", "objects", "blocking"} <= set(t):
            raise ValueError(f"{label} must be a task_contents() mapping with target, objects and blocking; got {t!r}")
    names = list(names)
    pool = set(names)
    kinds = {tuple(t1["target"]), tuple(t2["target"])}
    a, b = Counter(t1["objects"]), Counter(t2["objects"])
    kinds |= set((a - b) + (b - a))
    chosen = {c for kind in kinds for c in _concepts_of_kind(kind, pool)}
    if frozenset(t1["blocking"]) != frozenset(t2["blocking"]) and "front_blocked" in pool:
        chosen.add("front_blocked")
    return tuple(n for n in names if n in chosen)


def task_dependent_concepts(novelty: str, names: Sequence[str] | None = None) -> tuple[str, ...]:
    """:func:`dependent_concepts` of a chapter-7 task pair, its T1 and T2 generated as the protocol plays them
    (the NovGrid env of ``novelty``, reset once before and once after its injection)."""
    from otta_lib.novgrid import make_novgrid_env
    from otta_lib.novgrid.concepts import CONCEPT_NAMES

    scene_of(novelty)
    env = make_novgrid_env(novelty, size=8, injection_episode=1)
    try:
        tasks = []
        for _ in ("T1", "T2"):
            env.reset(seed=0)
            tasks.append(task_contents(env))
    finally:
        env.close()
    return dependent_concepts(*tasks, names=CONCEPT_NAMES if names is None else names)


def concept_split(pairs: Sequence[str], names: Sequence[str] | None = None) -> pd.DataFrame:
    """One row per task pair: its ``change`` (the novelty's, in words), ``category`` (the chapter's), the
    ``task_dependent`` concepts (comma-separated) and how many concepts are task-independent."""
    from otta_lib.novgrid.concepts import CONCEPT_NAMES, SCENE_CATEGORIES, SCENE_NOVELTIES

    names = list(CONCEPT_NAMES if names is None else names)
    rows = []
    for novelty in pairs:
        dep = task_dependent_concepts(novelty, names)
        rows.append(dict(novelty=novelty, change=SCENE_NOVELTIES[novelty].change, category=SCENE_CATEGORIES[novelty],
                         task_dependent=", ".join(dep), n_dependent=len(dep), n_independent=len(names) - len(dep)))
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------------- online phases
def read_episode_tables(data_dir, coverage: pd.DataFrame) -> dict:
    """The episode table (``episodes.parquet``) of every finished online phase: ``(seed, variant, phase, key) ->
    DataFrame`` with its ``env_steps`` (from the manifest) in ``DataFrame.attrs["env_steps"]``."""
    out = {}
    for phase in ("source", "adapt", "return"):
        for row in _finished(coverage, phase).itertuples():
            table = pd.read_parquet(Path(data_dir) / row.directory / "episodes.parquet")
            table.attrs["env_steps"] = row.env_steps
            out[(row.seed, row.variant, phase, row.key)] = table
    return out


def _training(table: pd.DataFrame) -> pd.DataFrame:
    return table[~table["eval"].astype(bool)] if "eval" in table.columns else table


def _steps_of(table: pd.DataFrame) -> float:
    steps = table.attrs.get("env_steps", math.nan)
    if not np.isfinite(steps):
        steps = float(_training(table)["env_step"].max()) if len(table) else 0.0
    return float(steps)


def _chained(before: pd.DataFrame, after: pd.DataFrame) -> tuple[pd.DataFrame, float]:
    """``before`` as the source phase (``pre``) and ``after`` as the target (``post``), ``after``'s steps and update
    counts continued from ``before``'s (each phase is a fresh agent whose counters start at 0): one run table the
    metrics read as one adaptation."""
    offset = _steps_of(before)
    pre = _training(before).assign(phase="pre")
    post = after.assign(phase="post", env_step=after["env_step"] + offset)
    for column in ("policy_updates", "world_model_updates"):
        if column in pre.columns and column in post.columns and len(pre):
            post[column] = post[column] + pre[column].max()
    table = pd.concat([pre, post], ignore_index=True)
    table["run_id"] = "chained"
    return table, offset


def _eval_mode(table: pd.DataFrame):
    if "eval" not in table.columns or "eval_mode" not in table.columns:
        return None
    modes = list(table.loc[table["eval"].astype(bool), "eval_mode"].dropna().unique())
    if "stochastic" in modes:  # the reading every chapter's runs are compared by (the policy as it acts)
        return "stochastic"
    return modes[0] if len(modes) == 1 else None


def _plateau(table: pd.DataFrame, last_n: int) -> float:
    train = _training(table)
    return float(train.sort_values("env_step", kind="stable")["ret"].tail(last_n).mean()) if len(train) >= last_n \
        else math.nan


def phase_runs(tables: Mapping, pairs: Sequence[str], *, last_n: int, window: int) -> pd.DataFrame:
    """One row per model of every run (seed, variant) in ``tables`` (:func:`read_episode_tables`): M1 once per source
    scene, M2 and M1′ once per task pair of ``pairs``. Columns:

    * ``seed, variant, agent`` (= variant), ``model``, ``phase``, ``novelty`` (the pair; NaN for M1, which every pair
      on its scene shares), ``scene``, ``task`` (the scene for a T1 phase, ``"NOVELTY T2"`` for the target);
    * ``plateau`` -- the *converged task reward*: mean return of the phase's last ``last_n`` training episodes (NaN
      with fewer);
    * ``adaptive_efficiency`` -- env steps from the phase's start until its trailing ``window``-episode mean first
      reaches :data:`LEVEL` of the phase's own plateau. For M2 and M1′ this is
      :func:`otta_lib.metrics.adaptive_efficiency` of the model before it followed by this phase (so NaN where the
      old solution already meets the level: read from the evaluation the adapt and return phases play before
      their first update; a return phase recorded before it played one gives M1′ the training reading); for M1,
      which starts from M0 (a world model without a policy for the task), the same level read by
      :func:`otta_lib.metrics.convergence_efficiency` from the phase's start;
    * ``converged_target`` -- the model converged on its task: ``plateau`` at least :data:`CONVERGE_THRESHOLD` of the
      best plateau any row of the same task reached (False where that best is not above 0: nothing learnt; None
      with too few episodes); ``converged_source`` -- the model it started from had converged on its own task
      (for M1, whose start M0 has no task, True), read from that model's row;
    * ``old_solution_meets_threshold``, ``no_adaptation_performance`` (M2 and M1′, from
      :func:`otta_lib.metrics.run_summary`), ``episodes`` (training episodes of the phase) and ``reference`` (the
      task's best plateau).

    Sorted by model, variant (:data:`VARIANTS` order), task and seed.
    """
    last_n, window = _check_positive_int("last_n", last_n), _check_positive_int("window", window)
    rows = []
    runs = sorted({(s, v) for s, v, _, _ in tables})
    for seed, variant in runs:
        scenes = list(dict.fromkeys(scene_of(p) for p in pairs))
        for scene in scenes:
            table = tables.get((seed, variant, "source", scene))
            if table is None:
                continue
            curve = _training(table).assign(phase="pre")
            efficiency = (metrics.convergence_efficiency(curve, phase="pre", threshold=LEVEL, window=window,
                                                         last_n=last_n, start_step=0)
                          if len(curve) >= last_n else math.nan)
            rows.append(dict(seed=seed, variant=variant, model="M1", phase="source", novelty=np.nan, scene=scene,
                             task=scene, plateau=_plateau(table, last_n), adaptive_efficiency=efficiency,
                             old_solution_meets_threshold=None, no_adaptation_performance=math.nan,
                             episodes=len(curve)))
        for novelty in pairs:
            scene = scene_of(novelty)
            chain = [("source", scene), ("adapt", novelty), ("return", novelty)]
            for (p0, k0), (p1, k1) in zip(chain, chain[1:]):
                before, after = tables.get((seed, variant, p0, k0)), tables.get((seed, variant, p1, k1))
                if after is None:
                    continue
                task = f"{novelty} T2" if p1 == "adapt" else scene
                row = dict(seed=seed, variant=variant, model=MODELS[p1], phase=p1, novelty=novelty, scene=scene,
                           task=task, plateau=_plateau(after, last_n), adaptive_efficiency=math.nan,
                           old_solution_meets_threshold=None, no_adaptation_performance=math.nan,
                           episodes=len(_training(after)))
                if before is not None and len(_training(before)) >= last_n and row["episodes"] >= last_n:
                    table, offset = _chained(before, after)
                    summary = metrics.run_summary(table, last_n=last_n, window=window, threshold=LEVEL,
                                                  eval_mode=_eval_mode(table), injection_step=offset, start_step=0,
                                                  no_adapt="eval" if _eval_mode(table) else "train")
                    row.update(adaptive_efficiency=summary["adaptive_efficiency"],
                               old_solution_meets_threshold=summary["old_solution_meets_threshold"],
                               no_adaptation_performance=summary["no_adaptation_performance"])
                rows.append(row)
    columns = ["seed", "variant", "agent", "model", "phase", "novelty", "scene", "task", "plateau",
               "adaptive_efficiency", "converged_source", "converged_target", "old_solution_meets_threshold",
               "no_adaptation_performance", "episodes", "reference"]
    if not rows:
        return pd.DataFrame(columns=columns)
    out = pd.DataFrame(rows)
    out["agent"] = out["variant"]
    best = out.groupby("task")["plateau"].max()
    out["reference"] = out["task"].map(best)

    def converged(r):
        if not np.isfinite(r["plateau"]):
            return None
        return bool(r["reference"] > 0 and r["plateau"] >= CONVERGE_THRESHOLD * r["reference"])

    out["converged_target"] = [converged(r) for _, r in out.iterrows()]
    own = {(r.seed, r.variant, r.phase, r.novelty if r.phase != "source" else r.scene): r.converged_target
           for r in out.itertuples()}

    def started_converged(r):
        if r["phase"] == "source":
            return True
        previous = ("source", r["scene"]) if r["phase"] == "adapt" else ("adapt", r["novelty"])
        return own.get((r["seed"], r["variant"], *previous))

    out["converged_source"] = [started_converged(r) for _, r in out.iterrows()]
    order = {v: i for i, v in enumerate(VARIANTS)}
    model_order = {m: i for i, m in enumerate(("M1", "M2", "M1′"))}
    out = (out.assign(_m=out["model"].map(model_order), _v=out["variant"].map(lambda v: order.get(v, 99)))
           .sort_values(["_m", "_v", "task", "seed"], kind="stable").drop(columns=["_m", "_v"]).reset_index(drop=True))
    return out[columns]


def protocol_curve(phases: Sequence[pd.DataFrame], grid, *, window: int) -> np.ndarray:
    """One run's training return over consecutive phases (e.g. source, adapt, return), each smoothed with a trailing
    ``window``-episode mean that restarts at the phase's first episode, read at ``grid``: env steps counted from the
    first phase's start, each phase's from the end of the one before (its ``attrs["env_steps"]``). NaN before a
    phase's first ``window`` episodes have ended and past a phase that is not there (``None`` in ``phases``: the
    phases after it cannot be placed and are NaN too). Curves of several runs on one grid are what
    :func:`otta_lib.stats.iqm_curve` aggregates."""
    window = _check_positive_int("window", window)
    grid = np.asarray(grid, dtype=float)
    out = np.full(grid.size, np.nan)
    offset = 0.0
    for table in phases:
        if table is None:
            break
        _check_frame("phase table", table, "env_step", "ret")
        steps = _steps_of(table)
        inside = (grid >= offset) & (grid <= offset + steps)
        train = _training(table)
        if len(train) and inside.any():
            values = metrics.curve_on_grid(train, grid[inside] - offset, injection_step=0.0, window=window)
            out[inside] = np.where(np.isnan(out[inside]), values, out[inside])
        offset += steps
    return out


def iqm_cells(per_run: pd.DataFrame, value: str, by: Sequence[str], *, reps: int = 2000, seed: int = 0
              ) -> pd.DataFrame:
    """The IQM of ``value`` over the rows of each group of ``by`` with its 95% percentile-bootstrap CI
    (:func:`otta_lib.stats.aggregate`; no CI under 3 runs): columns ``by..., estimate, ci_low, ci_high, n_runs``
    (rows with a finite ``value``), ``runs`` (rows in the group) and ``cell`` (:func:`otta_lib.stats.format_ci`,
    saying "n=1 of 3" where rows were undefined). A group whose values are all NaN gets a NaN estimate."""
    by = list(by)
    _check_frame("per_run", per_run, value, *by)
    rows = []
    for key, g in per_run.groupby(by, sort=False, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        v = g[value].to_numpy(dtype=float)
        kept = v[np.isfinite(v)]
        cell = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_runs=len(kept))
        if len(kept):
            a = stats.aggregate({value: kept}, ("iqm",), reps=reps, seed=seed).iloc[0]
            cell.update(estimate=float(a["estimate"]), ci_low=float(a["ci_low"]), ci_high=float(a["ci_high"]))
        text = stats.format_ci(cell)
        if len(kept) < len(v):
            text = (text.replace(f"(n={len(kept)}", f"(n={len(kept)} of {len(v)}: {len(v) - len(kept)} undefined", 1)
                    if len(kept) else f"undefined on its {len(v)} run{'s' if len(v) > 1 else ''}")
        rows.append({**dict(zip(by, key)), **cell, "runs": len(v), "cell": text})
    return pd.DataFrame(rows, columns=by + ["estimate", "ci_low", "ci_high", "n_runs", "runs", "cell"])


def censor_unadapted(per_run: pd.DataFrame, value: str = "adaptive_efficiency", *, task: str = "task"
                     ) -> pd.DataFrame:
    """A copy of ``per_run`` (:func:`phase_runs`) in which every model that started from a converged one and never
    converged on its own task gets, on the lower-is-better ``value``, a score worse than every model of its task
    that did (:func:`otta_lib.stats.censor_unadapted`, applied to the rows whose two convergence flags are known),
    so that a failure to adapt loses a comparison instead of leaving it. Only ranks matter to P(A > B): never
    aggregate the censored values."""
    _check_frame("per_run", per_run, value, task, "converged_source", "converged_target")
    flag = lambda v: isinstance(v, (bool, np.bool_))  # noqa: E731
    known = (per_run["converged_source"].map(flag) & per_run["converged_target"].map(flag)).to_numpy(dtype=bool)
    out = per_run.copy()
    out[value] = out[value].astype(float)
    if known.any():
        part = per_run[known].assign(converged_source=lambda d: d["converged_source"].astype(bool),
                                     converged_target=lambda d: d["converged_target"].astype(bool))
        out.loc[known, value] = stats.censor_unadapted(part, value, task=task)[value].to_numpy()
    return out


def compare(per_run: pd.DataFrame, value: str, agent: str, baseline: str, *, higher_is_better: bool,
            tasks: Sequence[str], task_column: str = "novelty", on: str | None = None) -> pd.DataFrame:
    """P(``agent`` > ``baseline``) on ``value``, task by task, with Newcombe's score interval
    (:func:`otta_lib.stats.poi_score_interval`; lower values count as better where ``higher_is_better`` is False, so
    an estimate above 0.5 always means ``agent`` is better). ``on="source"`` keeps only the rows whose
    ``converged_source`` is true first; rows whose ``value`` is NaN are then left out (censor them first to count
    them). A task where a side has no row gives NaN. Columns ``novelty`` (the task), ``algorithm``, ``baseline``,
    ``metric``, ``estimate, ci_low, ci_high, n_x, n_y`` (rows compared), ``runs_x, runs_y`` (rows before the filters)
    and ``interval`` (``"poi_score"``)."""
    _check_frame("per_run", per_run, value, task_column, "agent")
    if agent == baseline:
        raise ValueError(f"agent and baseline are both {agent!r}: compare two different variants")
    if on not in (None, "source"):
        raise ValueError(f"on must be None or 'source', got {on!r}")
    kept = per_run
    if on == "source":
        _check_frame("per_run", per_run, "converged_source")
        kept = per_run[per_run["converged_source"].map(lambda v: v is True or v is np.True_)]
    sign = 1.0 if higher_is_better else -1.0
    rows = []
    for task in tasks:
        def scores(who, frame):
            v = frame.loc[(frame[task_column] == task) & (frame["agent"] == who), value].to_numpy(dtype=float)
            return v[~np.isnan(v)]
        x, y = scores(agent, kept), scores(baseline, kept)
        found = (stats.poi_score_interval(sign * x, sign * y) if len(x) and len(y)
                 else dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan))
        rows.append({"novelty": task, "algorithm": agent, "baseline": baseline, "metric": value,
                     **{k: found[k] for k in ("estimate", "ci_low", "ci_high")}, "n_x": len(x), "n_y": len(y),
                     "runs_x": int(((per_run[task_column] == task) & (per_run["agent"] == agent)).sum()),
                     "runs_y": int(((per_run[task_column] == task) & (per_run["agent"] == baseline)).sum()),
                     "interval": "poi_score"})
    return pd.DataFrame(rows, columns=["novelty", "algorithm", "baseline", "metric", "estimate", "ci_low", "ci_high",
                                       "n_x", "n_y", "runs_x", "runs_y", "interval"])


def paired_comparison(frame: pd.DataFrame, a: str, b: str, *, tasks: Sequence[str], task_column: str = "novelty"
                      ) -> pd.DataFrame:
    """Column ``a`` against column ``b`` of the same rows (one per run, higher better), task by task: the fraction of
    runs with ``a > b`` among those where they differ, with the sign test's Wilson interval
    (:func:`otta_lib.stats.paired_improvement`). Rows where either is NaN are left out. Columns ``novelty``,
    ``estimate, ci_low, ci_high, n_runs`` (untied runs), ``n_pairs``, ``wins``, ``losses``, ``ties``,
    ``sign_p_value``, ``runs`` (rows of the task before leaving NaN out) and ``interval`` (``"sign_wilson"``)."""
    _check_frame("frame", frame, a, b, task_column)
    rows = []
    for task in tasks:
        g = frame[frame[task_column] == task]
        both = g[[a, b]].to_numpy(dtype=float)
        both = both[~np.isnan(both).any(axis=1)]
        if len(both):
            r = stats.paired_improvement(both[:, 0], both[:, 1])   # every pair tied: no estimate
        else:
            r = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_runs=0, n_pairs=0, wins=0, losses=0,
                     ties=0, sign_p_value=math.nan)
        rows.append({"novelty": task, **{k: r[k] for k in ("estimate", "ci_low", "ci_high", "n_runs", "n_pairs",
                                                            "wins", "losses", "ties", "sign_p_value")},
                     "runs": len(g), "interval": "sign_wilson"})
    return pd.DataFrame(rows, columns=["novelty", "estimate", "ci_low", "ci_high", "n_runs", "n_pairs", "wins",
                                       "losses", "ties", "sign_p_value", "runs", "interval"])


def median_split_comparison(frame: pd.DataFrame, change: str, value: str, *, higher_is_better: bool) -> dict:
    """Whether the runs whose ``change`` lies below the median of all runs score better on ``value`` than those
    above it: P(low-change run > high-change run) with Newcombe's score interval (lower ``value`` better where
    ``higher_is_better`` is False). Rows with a NaN in either column are left out first; a run exactly at the
    median is in neither half. Returns the interval's row plus ``median`` and ``interval`` (``"poi_score"``)."""
    _check_frame("frame", frame, change, value)
    both = frame[[change, value]].to_numpy(dtype=float)
    both = both[~np.isnan(both).any(axis=1)]
    out = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_x=0, n_y=0, median=math.nan,
               interval="poi_score")
    if not len(both):
        return out
    median = float(np.median(both[:, 0]))
    low, high = both[both[:, 0] < median, 1], both[both[:, 0] > median, 1]
    out.update(median=median, n_x=len(low), n_y=len(high))
    if len(low) and len(high):
        sign = 1.0 if higher_is_better else -1.0
        r = stats.poi_score_interval(sign * low, sign * high)
        out.update({k: r[k] for k in ("estimate", "ci_low", "ci_high")})
    return out


# --------------------------------------------------------------------------------------------------- decoding
def pixel_scene(scene: str, max_steps: int | None = None):
    """A chapter-7 scene as the Dreamer family's pixel agents see it: the agent's 7x7 view as 56x56 RGB (8-px tiles),
    the concept labels in ``info["concepts"]`` (as :func:`otta_lib.experiments.cbwm.collect_dataset` records them)."""
    from minigrid.wrappers import ImgObsWrapper, RGBImgPartialObsWrapper

    from otta_lib.agents.dreamer.family import PIXEL_TILE
    from otta_lib.novgrid.concepts import SCENE_ENVS, ConceptLabels

    if scene not in SCENE_ENVS:
        raise ValueError(f"{scene!r} is not a chapter-7 scene; allowed: {list(SCENE_ENVS)}")
    base = SCENE_ENVS[scene][0](max_steps=max_steps)
    return ConceptLabels(ImgObsWrapper(RGBImgPartialObsWrapper(base, tile_size=PIXEL_TILE)))


def concept_regions(env, names: Sequence[str] | None = None, tile: int | None = None) -> dict[str, np.ndarray]:
    """Where each ``see_`` concept that holds in ``env``'s current state is in the agent's view image: concept ->
    ``(H, W)`` boolean mask of the 8-px tiles of the visible cells that hold its object (the agent's own cell
    aside, as the label leaves it). Tile ``(i, j)`` of MiniGrid's view grid is drawn at rows ``j·tile`` and columns
    ``i·tile``. Concepts that do not hold have no entry."""
    from otta_lib.agents.dreamer.family import PIXEL_TILE
    from otta_lib.novgrid.concepts import CONCEPT_NAMES, PICKABLE

    tile = PIXEL_TILE if tile is None else _check_positive_int("tile", tile)
    names = set(CONCEPT_NAMES if names is None else names)
    base = env.unwrapped
    grid, visible = base.gen_obs_grid()
    view = base.agent_view_size
    out: dict[str, np.ndarray] = {}
    for i in range(grid.width):
        for j in range(grid.height):
            obj = grid.get(i, j)
            if obj is None or not visible[i, j] or (i, j) == (view // 2, view - 1):
                continue
            found = []
            if obj.type in PICKABLE:
                found.append(f"see_{obj.type}_{obj.color}")
            elif obj.type == "door":
                found += ["see_door"] + (["see_door_open"] if obj.is_open else []) + (
                    ["see_door_locked"] if obj.is_locked else [])
            elif obj.type in ("goal", "lava"):
                found.append(f"see_{obj.type}")
            for name in found:
                if name in names:
                    mask = out.setdefault(name, np.zeros((grid.height * tile, grid.width * tile), bool))
                    mask[j * tile:(j + 1) * tile, i * tile:(i + 1) * tile] = True
    return out


def expert_rollout(scene: str, steps: int, *, seed: int = 0) -> dict:
    """``steps`` steps of the scripted expert (:func:`otta_lib.experiments.cbwm.expert_action`; a random action where
    it has no plan) in ``scene`` as a pixel agent sees it, from a reset with ``seed``: ``frames`` (T, 56, 56, 3)
    uint8, ``actions`` (T,) -- the action that led to each frame, -1 at the first --, ``labels`` (T, 42) and
    ``regions`` (T dicts of :func:`concept_regions`). Stops early at the episode's end."""
    from otta_lib.experiments.cbwm import NUM_ACTIONS, expert_action

    steps = _check_positive_int("steps", steps)
    env = pixel_scene(scene)
    rng = np.random.default_rng(seed)
    try:
        obs, info = env.reset(seed=seed)
        frames, actions, labels, regions = [obs], [-1], [info["concepts"]], [concept_regions(env)]
        for _ in range(steps - 1):
            action = expert_action(env.unwrapped)
            action = int(rng.integers(NUM_ACTIONS)) if action is None else int(action)
            obs, _, terminated, truncated, info = env.step(action)
            frames.append(obs)
            actions.append(action)
            labels.append(info["concepts"])
            regions.append(concept_regions(env))
            if terminated or truncated:
                break
    finally:
        env.close()
    return {"frames": np.asarray(frames, np.uint8), "actions": np.asarray(actions, np.int64),
            "labels": np.asarray(labels, np.float32), "regions": regions}


def validation_frames(data: Mapping, count: int) -> dict:
    """The first ``count`` steps of the validation split of a protocol dataset (``dataset.npz``, as
    :func:`otta_lib.experiments.cbwm.load_dataset` reads it) -- the held-out observations of pre-training, whole
    episodes in order: ``frames``, ``actions`` (-1 where an episode starts) and ``labels``."""
    from otta_lib.experiments.cbwm import split

    count = _check_positive_int("count", count)
    val = split(dict(data), "val")
    n = min(count, len(val["reward"]))
    actions = val["action"][:n].astype(np.int64)
    actions[val["is_first"][:n]] = -1
    return {"frames": val["obs"][:n], "actions": actions, "labels": val["concepts"][:n]}


@contextlib.contextmanager
def load_world_model(path, spec):
    """The world model saved at ``path`` (a phase's ``model.pt``) in a fresh agent of ``spec`` (a
    :class:`~otta_lib.experiments.spec.RunSpec` of the same variant and configuration, e.g.
    :func:`otta_lib.experiments.cbwm.phase_spec`), for decoding: yields the agent and closes it after. A checkpoint
    of another configuration or variant is :func:`~otta_lib.experiments.cbwm.load_model`'s ``ValueError``."""
    from otta_lib.experiments import cbwm

    agent, eval_env = cbwm.build_agent(spec, 0)
    eval_env.close()
    try:
        cbwm.load_model(agent, path, ("wm",))
        yield agent
    finally:
        agent.close()


def decode_frames(agent, frames: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The agent's reconstruction of each frame of a sequence (:meth:`DreamerAgent.decode`, under whatever
    :meth:`DreamerAgent.intervene` is in force), the recurrent state carried from frame to frame with the action that
    led to the next (``actions[t]``; -1 restarts from the initial state, as a new episode). Returns the decodings,
    uint8, the frames' shape."""
    import torch

    frames, actions = np.asarray(frames), np.asarray(actions)
    if frames.ndim != 4 or len(actions) != len(frames):
        raise ValueError(f"frames must be (T, H, W, C) with one action each, got {frames.shape} and {actions.shape}")
    out, state = [], None
    for frame, action in zip(frames, actions):
        if action < 0:
            state = None
        elif state is not None:
            prev = torch.zeros(1, agent.action_dim)
            prev[0, int(action)] = 1.0
            state = (state[0], state[1], prev)
        image, state = agent.decode(frame, state)
        out.append(image)
    return np.asarray(out, np.uint8)


def region_change(reference: np.ndarray, changed: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """How much ``changed`` differs from ``reference`` (two images of one shape, pixel values 0-255): the mean
    absolute difference over every pixel and channel (``overall``), inside ``mask`` (``inside``) and outside it
    (``outside``), and ``ratio`` = inside / outside (NaN without a mask, an empty side, or no change outside)."""
    a, b = np.asarray(reference, float), np.asarray(changed, float)
    if a.shape != b.shape or a.ndim != 3:
        raise ValueError(f"reference and changed must be two (H, W, C) images of one shape, got {a.shape}, {b.shape}")
    diff = np.abs(a - b).mean(-1)
    out = dict(overall=float(diff.mean()), inside=math.nan, outside=math.nan, ratio=math.nan)
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != diff.shape:
            raise ValueError(f"mask must be {diff.shape}, got {mask.shape}")
        if mask.any():
            out["inside"] = float(diff[mask].mean())
        if (~mask).any():
            out["outside"] = float(diff[~mask].mean())
        if np.isfinite(out["inside"]) and np.isfinite(out["outside"]) and out["outside"] > 0:
            out["ratio"] = out["inside"] / out["outside"]
    return out


# --------------------------------------------------------------------------------------------------- the study
def setting_table(scale: str) -> pd.DataFrame:
    """The protocol's settings at ``scale`` beside the ``paper`` preset (our reading of the thesis) and the thesis's
    own words (§ 7.3), one row per setting: read from :data:`otta_lib.experiments.cbwm.SCALES`, so it cannot drift
    from the runs."""
    from otta_lib.experiments import cbwm

    config, paper = cbwm.protocol(scale), cbwm.protocol("paper")

    def describe(c) -> dict:
        d, p, o = c.dataset, c.pretrain, c.online
        tasks = d.tasks if isinstance(d.tasks, int) else len(d.tasks)
        kwargs = c.agent_kwargs
        return {
            "observation": "the agent's 7x7 NovGrid view as 56x56 RGB",
            "pre-training data": (f"{tasks} scene tasks x ({d.expert_episodes} scripted-expert + {d.random_episodes} "
                                  f"random episodes), at most {d.max_steps} steps each"),
            "validation split": f"{1 - d.val_fraction:.0%} / {d.val_fraction:.0%} of the episodes",
            "pre-training": (f"{p.epochs} epoch{'s' if p.epochs > 1 else ''}, scored {p.validations_per_epoch}x per "
                             f"epoch; world model only"),
            "augmentation": f"random shift of {p.pad} px (reflection pad, crop)" if p.pad else "none",
            "online steps per phase": ", ".join(f"{k} {v:,}" for k, v in o.steps.items()) + f" ({o.n_envs} envs)",
            "task pairs": ", ".join(c.pairs),
            "seeds": str(len(c.seeds)),
            "model": f"DreamerV3 '{kwargs.get('preset', c.scale)}', CEM embeddings of {kwargs.get('cbwm_embed', '?')}",
            "probe (snapshots)": f"{p.probe_sequences} validation sequences",
        }

    thesis = {
        "observation": "64x64x3 'agentview' images (robosuite)",
        "pre-training data": ("LIBERO-90: 90 tasks x 50 expert demonstrations of at least 120 frames, plus 10 "
                              "random-policy sequences per task"),
        "validation split": "95% / 5%",
        "pre-training": "5 epochs, validated 4x per epoch",
        "augmentation": "random shift of 2 or 4 px (reflection pad, crop)",
        "online steps per phase": ("500,000 per fine-tuning (the left-out results table's caption: '1x10^6 training "
                                   "steps for each task')"),
        "task pairs": ("'nine sets of (M1, M2, M1′)' (left out of print); the appendix lists 8 variants of 3 LIBERO "
                       "scenes"),
        "seeds": "not stated",
        "model": "DreamerV3 'medium' with MLPs of 3 x 640 (SheepRL), DMLab defaults",
        "probe (snapshots)": "not stated",
    }
    ours, ref = describe(config), describe(paper)
    return pd.DataFrame([{"setting": k, scale: ours[k], "paper preset": ref[k], "thesis (§ 7.3)": thesis[k]}
                         for k in ours])
