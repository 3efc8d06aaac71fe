"""Chapter 7's protocol (issue 37 §4): offline pre-training of a (bottlenecked) world model on a task-agnostic
dataset, online source-task training from it, adaptation to a target task, and the task-pair protocol
M0 → M1 on T1 → M2 on T2 → M1′ on T1 again -- for DreamerV3 and the three bottleneck variants.

**The dataset** (:func:`collect_dataset`; the LIBERO-90 analogue). Many scene tasks (:class:`SceneTask`: one of
the chapter-7 scene layouts of :mod:`otta_lib.novgrid.concepts`, a target object, an agent start cell and optional
modifications -- the target in a box, walls round it, distractors, the cabinet), each played by a scripted expert
(:func:`expert_action`: a breadth-first search over the agent's cell and direction, to face the target, open its
box, pick it up and carry it into the goal) and by a uniformly random policy. No task of the protocol's fine-tuning
(every T1 and T2 of its task pairs) is among them: tasks are compared by what the agent meets -- the grid as
generated, the agent's start cell and the target's kind -- not by name (:func:`check_pretraining_tasks`). Per
step: the 56×56 RGB view (the Dreamer family's pixels), the action that led to it, the reward, the first /
terminal flags and the 42 concept labels; episodes are split 95/5 into train and validation. Stored once per seed
as ``seed{S}/dataset.npz`` (compressed) with ``dataset.json``.

**Pre-training** (:func:`pretrain`): the world model with its bottleneck -- encoder, RSSM, bottleneck, decoder,
reward and continue heads, on the agent's own loss (``DreamerAgent.world_model_step``), and with it the actor
and critic in the world model's imagination (``DreamerAgent.offline_update``) -- for ``epochs`` passes
over the train split, on sequences shifted at random (:func:`random_shift`: reflection padding by ``pad`` pixels,
then a random crop back to the image size, as the thesis's augmentation; one shift per sequence, so its frames
stay consistent with each other). The validation split is scored ``validations_per_epoch`` times per epoch (and
once before the first update): its loss, what its reward head predicts on the rewarded steps, and each concept's
accuracy (Fig. 7.3's data). The actor-critic is pre-trained with the world model, as the thesis's is ("the
actor-critic is also pre-trained in this phase"): with the world model alone (``PretrainConfig.actor_critic =
False``, the appendix's partial model transfer) the source phase's fresh critic values every state of a random
policy near 0, as the appendix's theorem predicts, and a pilot's source phase never saw a reward
(``data/pilots/cbwm-pretrain``). The pre-trained model M0 is a checkpoint the later phases start from, stored
once per seed and variant.

**Online phases** (:func:`run_online_phase`), each a fresh :class:`~otta_lib.agents.dreamer.agent.DreamerAgent`
whose networks are loaded from the phase it follows (its replay, optimiser moments and env are new):

============  =======================  ======  ===================================================================
phase         model                    task    starts from
============  =======================  ======  ===================================================================
``source``    M0 → M1                  T1      M0 (every network; its world model only, the actor and critic
                                               fresh, without ``actor_critic``); one per source scene, shared by
                                               every pair on that scene
``adapt``     M1 → M2                  T2      M1 (every network)
``return``    M2 → M1′                 T1      M2 (every network)
============  =======================  ======  ===================================================================

T1 is a pair's source task (the novelty's base scene), T2 its target (the novelty injected from the first
episode). Each phase stores its episode table (``episodes.parquet``, every run's columns; ``phase`` is ``pre`` on
T1 and ``post`` on T2; the adapt phase evaluates M1 on T2 before its first update, as every run does at an
injection, and the return phase M2 on T1 before its first update, at env step 0), its final model (``model.pt``) and the per-concept snapshot of that model on a fixed probe set of the
validation split (``embeddings.npz``, :func:`~otta_lib.agents.cbwm.probe.concept_snapshot`: each concept's mean
embedding, overall and split by its label), from which Fig. 7.4's cosine distance between models before and after
adaptation is :func:`~otta_lib.agents.cbwm.probe.cosine_distance`. M0's snapshot is in ``pretrain/``.

Layout under the output folder (``data/runs/cbwm/SCALE`` by default)::

    seed{S}/dataset.npz, dataset.json
    seed{S}/{variant}/pretrain/         model.pt  curve.csv  concept_accuracy.csv  embeddings.npz  manifest.json
    seed{S}/{variant}/{scene}/source/   episodes.parquet  model.pt  embeddings.npz  manifest.json
    seed{S}/{variant}/{novelty}/adapt/  (the same)
    seed{S}/{variant}/{novelty}/return/ (the same)

Every phase writes its ``manifest.json`` last (``dataset.json`` for the dataset), with the hash of the
configuration it was made from: a rerun skips a phase whose manifest holds the same hash, and refuses (naming
both hashes) to overwrite one made from another configuration.

**Scales** (:data:`SCALES`): ``smoke`` (seconds per variant), ``small`` (sized for this CPU; its pilots have not
yet seen it learn: see :data:`SMALL_NOTE`) and ``paper`` (the thesis: 90 tasks × 50 expert demonstrations, 5 epochs,
500k online steps, DreamerV3's ``m`` size whose MLPs are the thesis's 3 × 640).

Run it with ``python -m otta_lib.experiments.cbwm --scale smoke --out DIR`` (see :func:`main`). Its multi-phase,
checkpoint-chained shape is not one RunSpec → one run table, so it is not an entry of ``presets.EXPERIMENTS``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

VARIANTS = ("dreamerv3", "bwm", "bwm-o", "cbwm")
ONLINE_PHASES = ("source", "adapt", "return")
PHASES = ("dataset", "pretrain", *ONLINE_PHASES)
#: Where a phase is played: T1 (the pair's source task, ``pre``) or T2 (its target, ``post``).
PHASE_TASK = {"source": 0, "adapt": 1, "return": 0}
SCENE_SIZE = 8
NUM_ACTIONS = 5   # a scene's action space: concepts.SCENE_ACTIONS (left, right, forward, pickup, toggle)
_LEFT, _RIGHT, _FORWARD, _PICKUP, _TOGGLE = range(NUM_ACTIONS)
_DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))   # MiniGrid's DIR_TO_VEC: right, down, left, up
_NEVER = 10**15  # an injection step no phase reaches: a T1 phase never switches to T2


# ================================================================================================ configuration
@dataclass(frozen=True)
class SceneTask:
    """One pre-training task: a chapter-7 scene layout (``scene``, a key of
    :data:`~otta_lib.novgrid.concepts.SCENE_ENVS`), the ``target`` object's (type, colour) (``None``: the scene's
    own; otherwise another object of the scene), the agent's ``start`` cell (``None``: the scene's), and whether
    the scene's default target object starts inside a grey box (``covered``), walled on three sides
    (``enclosed``), with the scene's ``distractors``, and with its cabinet standing (``cabinet``: ``None`` as the
    scene has it, ``True`` / ``False``)."""

    scene: str
    target: tuple[str, str] | None = None
    start: tuple[int, int] | None = None
    covered: bool = False
    enclosed: bool = False
    distractors: bool = False
    cabinet: bool | None = None

    def __post_init__(self):
        from otta_lib.novgrid.concepts import SCENE_ENVS

        if self.scene not in SCENE_ENVS:
            raise ValueError(f"SceneTask.scene = {self.scene!r} is not a chapter-7 scene (an env with concept-"
                             f"labelled scene tasks); allowed: {list(SCENE_ENVS)}")
        if self.target is not None:
            object.__setattr__(self, "target", tuple(self.target))
        if self.start is not None:
            object.__setattr__(self, "start", tuple(int(v) for v in self.start))

    @property
    def name(self) -> str:
        parts = [self.scene]
        if self.target is not None:
            parts.append("target=" + "-".join(self.target))
        if self.start is not None:
            parts.append(f"start={self.start[0]},{self.start[1]}")
        parts += [flag for flag in ("covered", "enclosed", "distractors") if getattr(self, flag)]
        if self.cabinet is not None:
            parts.append(f"cabinet={self.cabinet}")
        return "/".join(parts)

    def make_base(self, max_steps: int | None = None):
        """The MiniGrid scene env of this task (not reset): the layout's own generation, then the task's edits."""
        from otta_lib.novgrid.concepts import SCENE_ENVS

        env = SCENE_ENVS[self.scene][0](max_steps=max_steps)
        env._gen_grid = _TaskGeneration(env, self)
        return env


class _TaskGeneration:
    """The scene's ``_gen_grid`` followed by a :class:`SceneTask`'s edits (NovGrid's grid rules, reused)."""

    def __init__(self, env, task: SceneTask):
        self.env, self.task = env, task

    def __call__(self, width, height):
        from otta_lib.novgrid.concepts import Cabinet, Distractors, SceneTarget, TargetCovered, TargetEnclosed

        env, task = self.env, self.task
        type(env)._gen_grid(env, width, height)
        edits = [(SceneTarget(), task.target, task.target is not None), (TargetCovered(), True, task.covered),
                 (TargetEnclosed(), True, task.enclosed), (Distractors(), True, task.distractors),
                 (Cabinet(), task.cabinet, task.cabinet is not None)]
        for rule, setting, wanted in edits:
            if wanted:
                rule.check(env, setting)
                rule.on_reset(env, setting)
        if task.start is not None:
            if env.grid.get(*task.start) is not None:
                raise ValueError(f"task {task.name}: the start cell {task.start} holds a "
                                 f"{env.grid.get(*task.start).type}; the agent must start on an empty cell")
            env.agent_pos = task.start


@dataclass(frozen=True)
class DatasetConfig:
    """The pre-training dataset: ``tasks`` scene tasks drawn per seed from :func:`candidate_tasks` (an int) or
    given (a tuple of :class:`SceneTask`), each played ``expert_episodes`` times by the scripted expert and
    ``random_episodes`` times by a uniformly random policy, episodes of at most ``max_steps`` steps;
    ``val_fraction`` of the episodes (at least one) form the validation split."""

    tasks: int | tuple = 8
    expert_episodes: int = 2
    random_episodes: int = 2
    max_steps: int = 40
    val_fraction: float = 0.05

    def __post_init__(self):
        if isinstance(self.tasks, int) and not isinstance(self.tasks, bool):
            if self.tasks < 1:
                raise ValueError(f"DatasetConfig.tasks = {self.tasks!r}: at least one task")
        else:
            object.__setattr__(self, "tasks", tuple(self.tasks))
            bad = [t for t in self.tasks if not isinstance(t, SceneTask)]
            if bad or not self.tasks:
                raise ValueError(f"DatasetConfig.tasks must be a positive int or a non-empty tuple of SceneTask, "
                                 f"got {bad[:3] or self.tasks!r}")
        for name in ("expert_episodes", "random_episodes"):
            _nonneg_int(f"DatasetConfig.{name}", getattr(self, name))
        if self.expert_episodes + self.random_episodes < 1:
            raise ValueError("DatasetConfig: expert_episodes + random_episodes must be at least 1 per task")
        _nonneg_int("DatasetConfig.max_steps", self.max_steps, minimum=1)
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"DatasetConfig.val_fraction = {self.val_fraction!r} must be in (0, 1)")


@dataclass(frozen=True)
class PretrainConfig:
    """Offline pre-training: ``epochs`` passes over the train split (an epoch replays as many steps as the split
    holds, in sequences of the agent's ``seq_len``, batches of its ``batch_size``), random shift by ``pad``
    pixels (2 or 4; 0 turns it off), ``validations_per_epoch`` scorings of the validation split, and a probe set
    of ``probe_sequences`` validation sequences for the concept snapshots. With ``actor_critic`` (the thesis's
    "the actor-critic is also pre-trained in this phase") every update also trains the actor and critic in
    imagination from the batch's posterior states, and the source phase starts from all of M0; without it only
    the world model is pre-trained and transferred (the appendix's partial model transfer)."""

    epochs: int = 1
    pad: int = 2
    validations_per_epoch: int = 4
    probe_sequences: int = 4
    actor_critic: bool = True

    def __post_init__(self):
        if not isinstance(self.actor_critic, bool):
            raise ValueError(f"PretrainConfig.actor_critic = {self.actor_critic!r}; allowed: True or False")
        _nonneg_int("PretrainConfig.epochs", self.epochs, minimum=1)
        if self.pad not in (0, 2, 4):
            raise ValueError(f"PretrainConfig.pad = {self.pad!r}; allowed: 0 (no augmentation), 2 or 4 pixels")
        _nonneg_int("PretrainConfig.validations_per_epoch", self.validations_per_epoch, minimum=1)
        _nonneg_int("PretrainConfig.probe_sequences", self.probe_sequences, minimum=1)


@dataclass(frozen=True)
class OnlineConfig:
    """The online phases: env ``steps`` of each (``source``, ``adapt``, ``return``), ``n_envs`` sub-envs, and the
    evaluation settings and episode limit every run has."""

    steps: dict = field(default_factory=lambda: {"source": 200, "adapt": 200, "return": 200})
    n_envs: int = 2
    eval_every: int = 0
    eval_episodes: int = 1
    max_episode_steps: int | None = 40

    def __post_init__(self):
        steps = dict(self.steps)
        if set(steps) != set(ONLINE_PHASES):
            raise ValueError(f"OnlineConfig.steps needs exactly the phases {list(ONLINE_PHASES)}, got {sorted(steps)}")
        for phase, value in steps.items():
            _nonneg_int(f"OnlineConfig.steps[{phase!r}]", value, minimum=1)
        object.__setattr__(self, "steps", steps)


@dataclass(frozen=True)
class ProtocolConfig:
    """The whole protocol at one scale: ``variants`` and ``seeds``, the task ``pairs`` (chapter-7 scene
    novelties: T1 their source scene, T2 the novelty), the dataset, pre-training and online settings, and the
    Dreamer ``agent_kwargs`` every variant shares (``observation`` is always ``pixels``; the ``cbwm_*`` options go
    to the bottleneck variants only)."""

    scale: str
    variants: tuple = VARIANTS
    seeds: tuple = (0,)
    pairs: tuple = ("SpatialSceneBlocked",)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    online: OnlineConfig = field(default_factory=OnlineConfig)
    agent_kwargs: dict = field(default_factory=lambda: {"preset": "smoke", "prefill": 100, "train_ratio": 16.0,
                                                        "cbwm_embed": 4})

    def __post_init__(self):
        from otta_lib.experiments.storage import SCALES as RUN_SCALES

        if self.scale not in RUN_SCALES:
            raise ValueError(f"unknown scale {self.scale!r}; allowed: {list(RUN_SCALES)}")
        object.__setattr__(self, "variants", tuple(check_variant(v) for v in self.variants))
        object.__setattr__(self, "pairs", tuple(check_pair(p) for p in self.pairs))
        object.__setattr__(self, "seeds", tuple(self.seeds))
        for seed in self.seeds:
            _nonneg_int("ProtocolConfig.seeds", seed)
        if not self.variants or not self.pairs or not self.seeds:
            raise ValueError("ProtocolConfig needs at least one variant, one pair and one seed")
        if "observation" in self.agent_kwargs and self.agent_kwargs["observation"] != "pixels":
            raise ValueError(f"chapter 7 learns from pixels; agent_kwargs observation = "
                             f"{self.agent_kwargs['observation']!r} is not allowed (leave it out)")
        if isinstance(self.dataset.tasks, tuple):
            check_pretraining_tasks(self.dataset.tasks, self.pairs)


def _nonneg_int(name, value, minimum=0):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


def check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"unknown chapter-7 variant {variant!r}; allowed: {list(VARIANTS)}")
    return variant


def check_pair(novelty: str) -> str:
    """A task pair is a chapter-7 scene novelty: the only tasks with concept labels and a scene's variants."""
    from otta_lib.control.novelties import NOVELTIES as CONTROL
    from otta_lib.novgrid.concepts import SCENE_NOVELTIES

    if novelty in CONTROL:
        raise ValueError(f"task pair {novelty!r} is a dm_control task, which has no concept labels; allowed: the "
                         f"chapter-7 scene novelties {list(SCENE_NOVELTIES)}")
    if novelty not in SCENE_NOVELTIES:
        raise ValueError(f"task pair {novelty!r} is not a chapter-7 scene novelty (concept-labelled scene tasks); "
                         f"allowed: {list(SCENE_NOVELTIES)}")
    return novelty


#: ``small``'s sizing and what its pilots found (see :func:`projected_core_hours`).
SMALL_NOTE = (
    "not yet learnt anything: 56x56 RGB views (the family's 8-px tiles of the 7x7 view; the thesis's 64x64 is "
    "not a multiple of the view), the scenes' five actions (concepts.SCENE_ACTIONS), 30 pre-training tasks x "
    "(10 expert + 10 random) episodes of at most 64 steps (about 22k frames), 60 epochs (2,460 updates) with 4-px "
    "shifts, the actor-critic pre-trained with the world model, DreamerV3 'small' (GRU 128, 8x8 latents, MLPs "
    "1x128, CNN depth 8; batch 16x32, train ratio 32) with CEM embeddings of 8, 3 seeds, 2 task pairs on one source "
    "scene (SpatialSceneBlocked: surroundings / barrier; SpatialSceneCookies: target object), so 5 online phases "
    "of 10k env steps in 4 sub-envs (500 updates each). Pilots (seed 0, dreamerv3): with MiniGrid's seven actions "
    "no phase ever saw a reward (data/pilots/cbwm-scenes, cbwm-protocol, cbwm-pretrain: a random policy picks the "
    "target up and drops it again, completing T1 in 0.5% of episodes); with the five, 4% (data/pilots/"
    "cbwm-actions), and T1's phases are rewarded, but none learnt it: from scratch 14 rewarded episodes in 30k "
    "steps, critic's largest imagined value 0.008; from M0's world model only 10 in 20k, 0.015; from all of M0 "
    "1 in 20k (its pre-trained actor succeeds in 3 of 186 real episodes of its own pre-training tasks, worse "
    "than random). M0's reward head needs ~12 epochs (0.02 on rewarded validation steps after 3, ~0.7 from 12 "
    "on). Pre-training cost 0.46 s an update for the world model alone and 0.8-0.93 s with the actor-critic, an "
    "online phase ~350-410 s per 10k steps: projected_core_hours(SCALES['small'], 0.93) ~ 19 core-hours, over "
    "the issue's ~12. The sweep waits on a source phase that learns T1.")

SCALES: dict[str, ProtocolConfig] = {
    "smoke": ProtocolConfig("smoke"),
    "small": ProtocolConfig(
        "small", seeds=(0, 1, 2), pairs=("SpatialSceneBlocked", "SpatialSceneCookies"),
        dataset=DatasetConfig(tasks=30, expert_episodes=10, random_episodes=10, max_steps=64),
        pretrain=PretrainConfig(epochs=60, pad=4, validations_per_epoch=1, probe_sequences=16),
        online=OnlineConfig(steps={"source": 10_000, "adapt": 10_000, "return": 10_000}, n_envs=4,
                            eval_every=2_500, eval_episodes=5, max_episode_steps=None),
        agent_kwargs={"preset": "small", "cbwm_embed": 8}),
    # The thesis: LIBERO-90 (90 tasks x 50 expert demonstrations) plus a random-policy dataset, 95/5 split
    # validated 4 times per epoch, 5 epochs, 500k online steps per fine-tuning, DreamerV3 'm' (MLPs of 3 x 640:
    # the thesis's layer configuration) with V3's defaults; seeds are not stated in the thesis (3 here).
    "paper": ProtocolConfig(
        "paper", seeds=(0, 1, 2), pairs=tuple(
            ("ObjectSceneTargetMilk", "ObjectSceneTargetButter", "ObjectSceneStacked", "LivingRoomInBasket",
             "LivingRoomFarther", "LivingRoomNuisance", "SpatialSceneCookies", "SpatialSceneBlocked",
             "SpatialSceneCookiesBlocked", "SpatialSceneUnblocked")),
        dataset=DatasetConfig(tasks=90, expert_episodes=50, random_episodes=50, max_steps=4 * SCENE_SIZE ** 2),
        pretrain=PretrainConfig(epochs=5, pad=4, validations_per_epoch=4, probe_sequences=64),
        online=OnlineConfig(steps={"source": 500_000, "adapt": 500_000, "return": 500_000}, n_envs=4,
                            eval_every=25_000, eval_episodes=10, max_episode_steps=None),
        agent_kwargs={"preset": "m", "cbwm_embed": 16}),
}


def protocol(scale: str) -> ProtocolConfig:
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; allowed: {list(SCALES)}")
    return SCALES[scale]


def _record(value):
    """A configuration as plain JSON (for hashes and manifests)."""
    if dataclasses.is_dataclass(value):
        return {"type": type(value).__name__, **{f.name: _record(getattr(value, f.name))
                                                  for f in dataclasses.fields(value)}}
    if isinstance(value, dict):
        return {str(k): _record(v) for k, v in sorted(value.items())}
    if isinstance(value, (tuple, list)):
        return [_record(v) for v in value]
    return value


def _hash(record) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


# ================================================================================================ tasks
def task_signature(base) -> tuple:
    """What the agent meets at a reset of the scene env ``base`` (reset already): the target's kind, the agent's
    start cell and the generated grid -- two tasks are the same task when these agree (the initial direction is
    random in every scene, so it is not part of a task)."""
    return (tuple(base.target_kind), tuple(int(v) for v in base.agent_pos), base.grid.encode().tobytes())


def finetuning_tasks(pairs) -> dict[tuple, str]:
    """Signature -> a name (``NOVELTY T1`` / ``NOVELTY T2``) of every fine-tuning task of the task ``pairs``."""
    from otta_lib.novgrid import make_novgrid_env

    out = {}
    for novelty in pairs:
        env = make_novgrid_env(check_pair(novelty), size=SCENE_SIZE, injection_episode=1)
        for which in ("T1", "T2"):
            env.reset(seed=0)
            out.setdefault(task_signature(env.unwrapped), f"{novelty} {which}")
    return out


def _signature(task: SceneTask) -> tuple:
    base = task.make_base()
    base.reset(seed=0)
    return task_signature(base)


def check_pretraining_tasks(tasks, pairs) -> None:
    """A ``ValueError`` naming the first pre-training task that is one of the fine-tuning tasks of ``pairs`` (and
    which), since the pre-training set must hold none of them; also one for a task that cannot be built."""
    fine = finetuning_tasks(pairs)
    for task in tasks:
        signature = _signature(task)
        if signature in fine:
            raise ValueError(f"pre-training task {task.name} is the fine-tuning task {fine[signature]}: the "
                             f"pre-training set must hold none of the fine-tuning tasks ({sorted(fine.values())})")


def candidate_tasks() -> list[SceneTask]:
    """Every pre-training task the default draw picks from: each scene layout x each of its objects as target x
    its modifications (none, the target in a box, and the scene's distractors or cabinet where it has them) x
    every empty start cell. Fine-tuning tasks are removed by :func:`pretraining_tasks`."""
    from otta_lib.novgrid.concepts import SCENE_ENVS

    tasks = []
    for scene, (cls, _, _) in SCENE_ENVS.items():
        variants = [{}, {"covered": True}]
        if cls.distractors:
            variants.append({"distractors": True})
        if cls.cabinet:
            variants.append({"cabinet": not cls.blocked})
        for target in dict.fromkeys(cls.objects.values()):
            for extra in variants:
                probe = SceneTask(scene, target=target, **extra).make_base()
                probe.reset(seed=0)
                free = [(x, y) for y in range(1, SCENE_SIZE - 1) for x in range(1, SCENE_SIZE - 1)
                        if probe.grid.get(x, y) is None]
                tasks += [SceneTask(scene, target=target, start=cell, **extra) for cell in free]
    return tasks


def pretraining_pool(pairs) -> list[SceneTask]:
    """The :func:`candidate_tasks` that are none of ``pairs``' fine-tuning tasks, one per distinct task."""
    fine = finetuning_tasks(pairs)
    pool, seen = [], set()
    for task in candidate_tasks():
        signature = _signature(task)
        if signature not in fine and signature not in seen:
            seen.add(signature)
            pool.append(task)
    return pool


def pretraining_tasks(count: int, pairs, seed: int) -> tuple[SceneTask, ...]:
    """``count`` distinct tasks of :func:`pretraining_pool`, drawn with ``seed`` (each seed its own draw, in the
    pool's order)."""
    pool = pretraining_pool(pairs)
    if count > len(pool):
        raise ValueError(f"{count} pre-training tasks asked for; only {len(pool)} distinct scene tasks are not "
                         f"fine-tuning tasks")
    picked = np.sort(np.random.default_rng(seed).choice(len(pool), size=count, replace=False))
    return tuple(pool[i] for i in picked)


# ================================================================================================ the expert
def _target_cell(base):
    """The cell holding the target (or a box holding it) and whether it is boxed; ``None`` if there is none."""
    kind = tuple(base.target_kind)
    for y in range(base.grid.height):
        for x in range(base.grid.width):
            obj = base.grid.get(x, y)
            if obj is None:
                continue
            if (obj.type, obj.color) == kind:
                return (x, y), False
            inner = getattr(obj, "contains", None)
            if obj.type == "box" and inner is not None and (inner.type, inner.color) == kind:
                return (x, y), True
    return None


def _first_step_to_face(base, cell) -> int | None:
    """The first action of a shortest left / right / forward path (over empty cells) to a pose facing ``cell``;
    ``None`` if no such path exists (or already facing it)."""
    start = (int(base.agent_pos[0]), int(base.agent_pos[1]), int(base.agent_dir))
    queue, seen = deque([(start, None)]), {start}
    while queue:
        (x, y, d), first = queue.popleft()
        dx, dy = _DIR_VEC[d]
        if (x + dx, y + dy) == tuple(cell):
            return first
        moves = [(_LEFT, (x, y, (d - 1) % 4)), (_RIGHT, (x, y, (d + 1) % 4))]
        if base.grid.get(x + dx, y + dy) is None:
            moves.append((_FORWARD, (x + dx, y + dy, d)))
        for action, state in moves:
            if state not in seen:
                seen.add(state)
                queue.append((state, action if first is None else first))
    return None


def expert_action(base) -> int | None:
    """The scripted expert's next action in a scene task (``base`` the MiniGrid scene env): face the target,
    open its box if it is in one, pick it up, then face the goal and step in. ``None`` when no plan exists (the
    target unreachable, or something else in hand)."""
    held = base.carrying
    if held is not None and (held.type, held.color) == tuple(base.target_kind):
        goal = tuple(base.goal)
        if tuple(base.front_pos) == goal:
            return _FORWARD
        return _first_step_to_face(base, goal)
    if held is not None:
        return None
    found = _target_cell(base)
    if found is None:
        return None
    cell, boxed = found
    if tuple(base.front_pos) == cell:
        return _TOGGLE if boxed else _PICKUP
    return _first_step_to_face(base, cell)


# ================================================================================================ the dataset
def _pixel_env(base):
    """The observation and labels the Dreamer family's chapter-7 agents get: the view as 56x56 RGB, the 42
    concept labels in info (as ``family._wrappers`` builds them for ``observation="pixels"``)."""
    from minigrid.wrappers import ImgObsWrapper, RGBImgPartialObsWrapper

    from otta_lib.agents.dreamer.family import PIXEL_TILE
    from otta_lib.novgrid.concepts import ConceptLabels

    return ConceptLabels(ImgObsWrapper(RGBImgPartialObsWrapper(base, tile_size=PIXEL_TILE)))


def collect_dataset(config: DatasetConfig, pairs, seed: int) -> dict[str, np.ndarray]:
    """The pre-training dataset of one seed, as arrays (see the module docstring): per step ``obs`` (N, 56, 56, 3)
    uint8, ``action`` (N,) int8 (the action that led to the step, -1 at an episode's first), ``reward``,
    ``is_first``, ``is_terminal``, ``concepts`` (N, 42) and ``episode``; per episode ``episode_task`` (index into
    ``task_names``), ``episode_expert`` (1: scripted expert, 0: random), ``episode_val`` (the validation split)
    and ``episode_return``."""
    from otta_lib import seeding

    tasks = (pretraining_tasks(config.tasks, pairs, seed) if isinstance(config.tasks, int) else config.tasks)
    check_pretraining_tasks(tasks, pairs)
    rng = np.random.default_rng(seeding.env_seed(seed, seeding.TRAIN, 7))
    columns = {name: [] for name in ("obs", "action", "reward", "is_first", "is_terminal", "concepts", "episode")}
    per_episode = {"episode_task": [], "episode_expert": [], "episode_return": []}
    episode = 0
    for index, task in enumerate(tasks):
        env = _pixel_env(task.make_base(max_steps=config.max_steps))
        for expert in [True] * config.expert_episodes + [False] * config.random_episodes:
            obs, info = env.reset(seed=int(rng.integers(2**31)))
            rows = [(obs, -1, 0.0, True, False, info["concepts"])]
            ret, done = 0.0, False
            while not done:
                action = expert_action(env.unwrapped) if expert else None
                action = int(rng.integers(NUM_ACTIONS)) if action is None else action
                obs, reward, terminated, truncated, info = env.step(action)
                rows.append((obs, action, float(reward), False, bool(terminated), info["concepts"]))
                ret, done = ret + float(reward), terminated or truncated
            for name, values in zip(("obs", "action", "reward", "is_first", "is_terminal", "concepts"), zip(*rows)):
                columns[name].extend(values)
            columns["episode"].extend([episode] * len(rows))
            per_episode["episode_task"].append(index)
            per_episode["episode_expert"].append(int(expert))
            per_episode["episode_return"].append(ret)
            episode += 1
        env.close()
    n_val = max(1, int(round(config.val_fraction * episode)))
    if n_val >= episode:
        raise ValueError(f"the dataset has {episode} episodes: too few for a train / validation split")
    val = np.zeros(episode, np.int8)
    val[rng.choice(episode, size=n_val, replace=False)] = 1
    dtypes = {"obs": np.uint8, "action": np.int8, "reward": np.float32, "is_first": bool, "is_terminal": bool,
              "concepts": np.float32, "episode": np.int32}
    data = {name: np.asarray(values, dtype=dtypes[name]) for name, values in columns.items()}
    data.update(episode_task=np.asarray(per_episode["episode_task"], np.int32),
                episode_expert=np.asarray(per_episode["episode_expert"], np.int8), episode_val=val,
                episode_return=np.asarray(per_episode["episode_return"], np.float32),
                task_names=np.asarray([t.name for t in tasks]))
    return data


def split(data: dict, which: str) -> dict[str, np.ndarray]:
    """The ``train`` or ``val`` steps of a dataset (whole episodes, in order)."""
    if which not in ("train", "val"):
        raise ValueError(f"split {which!r}; allowed: 'train', 'val'")
    steps = data["episode_val"][data["episode"]] == (which == "val")
    return {name: data[name][steps] for name in ("obs", "action", "reward", "is_first", "is_terminal", "concepts")}


def _write_npz(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.npz")
    np.savez_compressed(tmp, **data)
    os.replace(tmp, path)


def load_dataset(path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


# ================================================================================================ augmentation
def random_shift(obs: np.ndarray, pad: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Pad (B, T, H, W, C) images by ``pad`` pixels with reflection and crop back at a random offset per
    sequence (the same for its T frames). Returns the images (same shape and dtype) and the shifts (B, 2):
    output pixel (y, x) is input pixel (y + dy, x + dx) reflected at the border, |dy|, |dx| <= pad."""
    if pad == 0:
        return obs, np.zeros((obs.shape[0], 2), np.int64)
    b, _, h, w, _ = obs.shape
    padded = np.pad(obs, ((0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="reflect")
    shifts = rng.integers(-pad, pad + 1, size=(b, 2))
    out = np.empty_like(obs)
    for i, (dy, dx) in enumerate(shifts):
        out[i] = padded[i, :, pad + dy:pad + dy + h, pad + dx:pad + dx + w]
    return out, shifts


# ================================================================================================ models
def _agent_kwargs(config: ProtocolConfig, variant: str) -> dict:
    kwargs = {**config.agent_kwargs, "observation": "pixels"}
    if variant == "dreamerv3":
        kwargs = {k: v for k, v in kwargs.items() if not k.startswith("cbwm_")}
    return kwargs


def phase_spec(config: ProtocolConfig, variant: str, seed: int, novelty: str, phase: str):
    """The :class:`~otta_lib.experiments.spec.RunSpec` of one online phase (its task, agent and budgets; the
    phase's own env ignores its injection step and plays T1 or T2 throughout)."""
    from otta_lib.experiments.spec import RunSpec

    steps = config.online.steps[phase]
    online = config.online
    return RunSpec(experiment="cbwm", novelty=novelty, size=SCENE_SIZE, pre_steps=steps, post_steps=steps, seed=seed,
                   scale=config.scale, agent=check_variant(variant), agent_kwargs=_agent_kwargs(config, variant),
                   n_envs=online.n_envs, eval_every=online.eval_every, eval_episodes=online.eval_episodes,
                   max_episode_steps=online.max_episode_steps)


def build_agent(spec, task: int, seed: int | None = None):
    """A fresh Dreamer agent of ``spec``'s variant on its T1 (``task=0``) or T2 (``task=1``) throughout, and an
    evaluation env of the same task (its phase driven by the recorder)."""
    from otta_lib.agents import envs
    from otta_lib.agents.dreamer import family
    from otta_lib.agents.dreamer.agent import DreamerAgent
    from otta_lib.novgrid import make_novgrid_sb3_vec_env

    config = spec.agent_config()
    wrappers = family._wrappers(spec, config)
    point = {"injection_step": _NEVER} if task == 0 else {"injection_episode": 0}
    venv = make_novgrid_sb3_vec_env(spec.novelty, spec.n_envs, spec.env, spec.size, wrappers=wrappers, **point,
                                    **envs.env_kwargs(spec))
    seams = family.variant(spec.agent).seams(spec, config.dreamer, dict(config.options))
    agent = DreamerAgent(venv, config.dreamer, spec.seed if seed is None else seed, **seams)
    return agent, envs.make_eval_env(spec, wrappers)


_NETS = ("wm", "actor", "critic", "slow_critic")


def save_model(agent, path, extra: dict | None = None) -> None:
    """The agent's networks (world model with its bottleneck, actor, critic, slow critic) and return normaliser,
    written atomically; ``extra`` goes along (e.g. the variant)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {name: getattr(agent, name).state_dict() for name in _NETS}
    state.update(retnorm=agent.retnorm.state_dict(), config=agent.config.as_dict(), extra=dict(extra or {}))
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_model(agent, path, parts: tuple = _NETS) -> dict:
    """Load ``parts`` of a :func:`save_model` checkpoint into ``agent`` (the return normaliser with the critic);
    a checkpoint of another Dreamer configuration is a ``ValueError``. Returns the checkpoint's ``extra``."""
    import torch

    state = torch.load(path, weights_only=False)
    if state["config"] != agent.config.as_dict():
        raise ValueError(f"model {path} was saved with another DreamerConfig than this agent's")
    unknown = sorted(set(parts) - set(_NETS))
    if unknown:
        raise ValueError(f"unknown model parts {unknown}; allowed: {list(_NETS)}")
    for name in parts:
        try:
            getattr(agent, name).load_state_dict(state[name])
        except RuntimeError as err:   # same DreamerConfig, another bottleneck (variant): torch's mismatch
            first = str(err).strip().splitlines()[0]
            raise ValueError(f"model {path} does not fit this agent's {name} (saved from variant "
                             f"{state['extra'].get('variant', '?')!r}): {first}") from None
    if "critic" in parts:
        agent.retnorm.load_state_dict(state["retnorm"])
    return state["extra"]


# ================================================================================================ pre-training
def _batch(steps: dict, starts: np.ndarray, seq_len: int, rng, pad: int) -> dict:
    rows = starts[:, None] + np.arange(seq_len)
    obs, _ = random_shift(steps["obs"][rows], pad, rng) if rng is not None else (steps["obs"][rows], None)
    action = steps["action"][rows].astype(np.int64)
    onehot = np.zeros((*action.shape, NUM_ACTIONS), np.float32)
    valid = action >= 0
    onehot[valid, action[valid]] = 1.0
    is_first = steps["is_first"][rows].copy()
    is_first[:, 0] = True   # a sequence cut from the middle of an episode starts from the initial state
    return {"obs": obs, "action": onehot, "reward": steps["reward"][rows], "is_first": is_first,
            "is_terminal": steps["is_terminal"][rows], "concepts": steps["concepts"][rows],
            "rows": rows.astype(np.int64)}


def _chunks(steps: dict, length: int, limit: int | None = None) -> list[dict]:
    """Consecutive non-overlapping sequences of ``length`` steps (in batches of up to 16), unshifted."""
    n = len(steps["reward"])
    length = min(length, n)
    starts = np.arange(0, n - length + 1, length)[:limit]
    return [_batch(steps, starts[i:i + 16], length, None, 0) for i in range(0, len(starts), 16)]


def validate(agent, val_batches: list[dict]) -> dict[str, float]:
    """The world model's validation loss on ``val_batches`` (no update): the prediction loss (decoder + reward +
    continue + KL, as in training) plus the variant's bottleneck losses, each part also on its own. The latent is
    the bottleneck's without training-time interventions; the posterior is sampled with a fixed seed.

    Beside the losses (which sum to ``loss``) it reports what the reward head predicts: its mean prediction on
    the rewarded steps (``reward_pred_rewarded``, beside their mean true reward, ``reward_true_rewarded``) and
    on the others (``reward_pred_unrewarded``), NaN where the split has none. Rewarded steps are about 1% of
    a scene dataset, so a head predicting 0 everywhere scores a low reward loss: an actor that learns in M0's
    imagination needs the head to see the goals."""
    import torch
    import torch.nn.functional as F

    from otta_lib.agents.cbwm.cem import orthogonality
    from otta_lib.agents.dreamer.bottleneck import IMAGINE
    from otta_lib.agents.dreamer.maths import kl_loss

    c, wm = agent.config, agent.wm
    bottleneck = wm.bottleneck
    sums, count = {}, 0
    predictions, rewards = [], []
    with torch.no_grad():
        for batch in val_batches:
            obs = agent._obs_tensor(batch["obs"])
            h, z, post, prior = wm.rssm.observe(wm.encoder(obs), torch.from_numpy(batch["action"]),
                                                torch.from_numpy(batch["is_first"]), torch.Generator().manual_seed(0))
            feat = torch.cat([h, z], -1)
            latent, _ = bottleneck(feat, IMAGINE)
            cont = 1.0 - torch.from_numpy(batch["is_terminal"]).float()
            reward = torch.from_numpy(batch["reward"])
            reward_nll, reward_mean = wm.reward.nll_and_mean(latent, reward)
            predictions.append(reward_mean.numpy().ravel())
            rewards.append(reward.numpy().ravel())
            parts = {"decoder": wm.decoder_loss(latent, obs),
                     "reward": reward_nll,
                     "continue": c.cont_scale * F.binary_cross_entropy_with_logits(
                         wm.cont(latent).squeeze(-1), cont, reduction="none"),
                     "kl": kl_loss(post, prior, c.kl_dyn, c.kl_rep, c.free_bits, c.free_bits_mode)[0]}
            cem = getattr(bottleneck, "config", None)
            if cem is not None:
                k, m = cem.concepts, cem.embed
                if cem.uses_concept_loss:
                    labels = torch.from_numpy(batch["concepts"])
                    parts["concept"] = cem.beta_con * F.binary_cross_entropy_with_logits(
                        torch.logit(bottleneck.probabilities(feat), eps=1e-6), labels, reduction="none").mean(-1)
                if cem.uses_orth_loss:
                    parts["orth"] = cem.beta_orth * orthogonality(latent[..., :k * m].unflatten(-1, (k, m)),
                                                                  latent[..., k * m:])
            n = parts["decoder"].numel()
            for name, value in parts.items():
                sums[name] = sums.get(name, 0.0) + float(value.sum())
            count += n
    out = {name: value / count for name, value in sums.items()}
    out["loss"] = sum(out.values())

    predictions, rewards = np.concatenate(predictions), np.concatenate(rewards)
    hit = rewards > 0

    def mean(values):
        return float(values.mean()) if len(values) else float("nan")

    out.update(reward_pred_rewarded=mean(predictions[hit]), reward_true_rewarded=mean(rewards[hit]),
               reward_pred_unrewarded=mean(predictions[~hit]))
    return out


def concept_accuracy(agent, steps: dict, names, seq_len: int) -> list[dict]:
    """Per concept, on the given steps (the validation split): the accuracy of (p_i > 0.5) against the label,
    the majority-class rate (what a constant guess scores: many concepts are rare in any scene) and the
    positives; the bottleneck must have concepts."""
    import torch

    from otta_lib.agents.cbwm.probe import probe_latents

    bottleneck = agent.wm.bottleneck
    if not getattr(bottleneck, "concepts", 0):
        raise ValueError(f"{type(bottleneck).__name__} has no concepts to score")
    correct = np.zeros(bottleneck.concepts)
    positives = np.zeros(bottleneck.concepts)
    n = 0
    for batch in _chunks(steps, seq_len):
        feat, _ = probe_latents(agent, batch)
        with torch.no_grad():
            probs = bottleneck.probabilities(feat).numpy()
        labels = batch["concepts"].reshape(-1, bottleneck.concepts)
        correct += ((probs > 0.5) == (labels > 0.5)).sum(0)
        positives += labels.sum(0)
        n += len(labels)
    return [{"concept": name, "accuracy": correct[i] / n, "majority": max(positives[i], n - positives[i]) / n,
             "positives": int(positives[i]), "steps": n} for i, name in enumerate(names)]


def pretrain(agent, data: dict, config: PretrainConfig, seed: int, report=None) -> list[dict]:
    """Offline pre-training of ``agent``'s world model on ``data``'s train split (module docstring); returns the
    curve, one row per validation (``epoch`` as a fraction, ``update``, :func:`validate`'s values) plus, since
    the previous row, the mean training loss (``train_loss``) and, where the actor-critic is pre-trained, the
    policy's mean entropy and the critic's largest value on an imagined state (``policy_entropy``,
    ``critic_value_max``; NaN otherwise). ``report``, if given, is called with each row as it is made (a long
    pre-training's progress)."""
    c = agent.config
    train, val = split(data, "train"), split(data, "val")
    if len(train["reward"]) < c.seq_len:
        raise ValueError(f"the train split has {len(train['reward'])} steps, fewer than one sequence of seq_len = "
                         f"{c.seq_len}")
    val_batches = _chunks(val, c.seq_len)
    rng = np.random.default_rng(seed)
    n_train = len(train["reward"])
    per_epoch = max(1, -(-n_train // (c.batch_size * c.seq_len)))    # batches to replay the split once
    checks = set(np.linspace(0, per_epoch, config.validations_per_epoch + 1).round().astype(int)[1:])
    nan = float("nan")
    curve = [{"epoch": 0.0, "update": 0, "train_loss": nan, "policy_entropy": nan, "critic_value_max": nan,
              **validate(agent, val_batches)}]
    report = report or (lambda row: None)
    report(curve[0])
    losses, entropy, critic_max = [], [], []
    update = agent.offline_update if config.actor_critic else agent.world_model_step
    for epoch in range(config.epochs):
        for step in range(1, per_epoch + 1):
            starts = rng.integers(0, n_train - c.seq_len + 1, size=c.batch_size)
            update(_batch(train, starts, c.seq_len, rng, config.pad))
            losses.append(agent.last_metrics["wm_loss"])
            if config.actor_critic:
                entropy.append(agent.last_metrics["policy_entropy"])
                critic_max.append(agent.last_metrics["critic_value_max"])
            if step in checks:
                curve.append({"epoch": epoch + step / per_epoch, "update": agent.wm_updates,
                              "train_loss": float(np.mean(losses)),
                              "policy_entropy": float(np.mean(entropy)) if entropy else nan,
                              "critic_value_max": float(np.max(critic_max)) if critic_max else nan,
                              **validate(agent, val_batches)})
                report(curve[-1])
                losses, entropy, critic_max = [], [], []
    return curve


def probe_set(data: dict, config: PretrainConfig, seq_len: int) -> dict:
    """The fixed probe of one seed: the first ``probe_sequences`` sequences of the validation split, as one batch."""
    val = split(data, "val")
    batches = _chunks(val, seq_len, limit=config.probe_sequences)
    return {name: np.concatenate([b[name] for b in batches]) for name in batches[0]}


# ================================================================================================ the protocol
class Protocol:
    """One scale's protocol under ``out_dir``: :meth:`run` plays every (seed, variant) through its phases,
    skipping the finished ones (module docstring). ``log`` gets one line per phase."""

    def __init__(self, config: ProtocolConfig, out_dir, log=print):
        self.config, self.out = config, Path(out_dir)
        self.log = log or (lambda *_: None)

    # -- paths and hashes ------------------------------------------------------------------------------------
    def seed_dir(self, seed):
        return self.out / f"seed{seed}"

    def phase_dir(self, seed, variant, phase, novelty=None) -> Path:
        if phase == "dataset":
            return self.seed_dir(seed)
        if phase == "pretrain":
            return self.seed_dir(seed) / variant / "pretrain"
        if phase == "source":
            return self.seed_dir(seed) / variant / _scene_of(novelty) / "source"
        return self.seed_dir(seed) / variant / novelty / phase

    def _manifest_path(self, directory: Path, phase: str) -> Path:
        return directory / ("dataset.json" if phase == "dataset" else "manifest.json")

    def phase_hash(self, seed, variant=None, phase="dataset", novelty=None) -> str:
        from otta_lib.novgrid.concepts import SCENE_ACTIONS

        c = self.config
        record = {"seed": seed, "dataset": _record(c.dataset), "pairs": list(c.pairs),
                  "actions": [a.name for a in SCENE_ACTIONS]}
        if phase != "dataset":
            record.update(variant=variant, pretrain=_record(c.pretrain), agent_kwargs=_record(
                _agent_kwargs(c, variant)), scale=c.scale)
        if phase in ONLINE_PHASES:
            online = _record(c.online)
            record.update(online={**online, "steps": {p: c.online.steps[p] for p in ONLINE_PHASES
                                                      if ONLINE_PHASES.index(p) <= ONLINE_PHASES.index(phase)}},
                          task=_scene_of(novelty) if phase == "source" else novelty)
        return _hash(record)

    def finished(self, seed, variant=None, phase="dataset", novelty=None) -> bool:
        """Whether the phase's manifest exists with this configuration's hash; one of another configuration is
        a ``ValueError`` naming both hashes (a rerun never overwrites it)."""
        directory = self.phase_dir(seed, variant, phase, novelty)
        path = self._manifest_path(directory, phase)
        if not path.exists():
            return False
        manifest = json.loads(path.read_text())
        want = self.phase_hash(seed, variant, phase, novelty)
        if manifest.get("config_hash") != want:
            raise ValueError(f"{path} was made from another configuration (config_hash "
                             f"{manifest.get('config_hash')!r}, this one's is {want!r}); use another output folder "
                             f"or remove {directory}")
        return manifest.get("status") == "finished"

    def _finish(self, directory: Path, phase: str, manifest: dict) -> None:
        from otta_lib.experiments import storage

        directory.mkdir(parents=True, exist_ok=True)
        path = self._manifest_path(directory, phase)
        text = json.dumps({**manifest, "status": "finished", **storage.provenance()}, indent=2, sort_keys=True,
                          default=lambda v: v.item() if isinstance(v, np.generic) else repr(v))
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)

    # -- phases ----------------------------------------------------------------------------------------------
    def dataset(self, seed) -> dict:
        directory = self.seed_dir(seed)
        path = directory / "dataset.npz"
        if self.finished(seed):
            self.log(f"seed {seed}: dataset (finished, skipped)")
            return load_dataset(path)
        start = time.perf_counter()
        data = collect_dataset(self.config.dataset, self.config.pairs, seed)
        directory.mkdir(parents=True, exist_ok=True)
        _write_npz(path, data)
        val = data["episode_val"]
        self._finish(directory, "dataset", {
            "phase": "dataset", "seed": seed, "config_hash": self.phase_hash(seed), "config": _record(
                self.config.dataset), "tasks": data["task_names"].tolist(), "steps": int(len(data["reward"])),
            "episodes": int(len(val)), "val_episodes": int(val.sum()),
            "expert_episodes": int(data["episode_expert"].sum()),
            "excluded_finetuning_tasks": sorted(finetuning_tasks(self.config.pairs).values()),
            "wall_s": time.perf_counter() - start})
        self.log(f"seed {seed}: dataset of {len(data['reward'])} steps, {len(val)} episodes "
                 f"({time.perf_counter() - start:.1f} s)")
        return data

    def pretrain(self, seed, variant, data) -> None:
        import pandas as pd

        from otta_lib.agents.cbwm.probe import concept_snapshot
        from otta_lib.novgrid.concepts import CONCEPT_NAMES

        directory = self.phase_dir(seed, variant, "pretrain")
        if self.finished(seed, variant, "pretrain"):
            self.log(f"seed {seed} {variant}: pretrain (finished, skipped)")
            return
        start = time.perf_counter()
        spec = phase_spec(self.config, variant, seed, self.config.pairs[0], "source")
        agent, eval_env = build_agent(spec, 0)
        try:
            curve = pretrain(agent, data, self.config.pretrain, seed, report=lambda row: self.log(
                f"seed {seed} {variant}: pretrain epoch {row['epoch']:.2f}, update {row['update']}, val loss "
                f"{row['loss']:.1f}, reward head on rewarded steps {row['reward_pred_rewarded']:.3f} (true "
                f"{row['reward_true_rewarded']:.3f}), elsewhere {row['reward_pred_unrewarded']:.3f}; policy "
                f"entropy {row['policy_entropy']:.3f}, critic's largest imagined value {row['critic_value_max']:.3f}"))
            directory.mkdir(parents=True, exist_ok=True)
            _write_csv(directory / "curve.csv", pd.DataFrame(curve))
            files = ["model.pt", "curve.csv", "embeddings.npz"]
            if getattr(agent.wm.bottleneck, "concepts", 0):
                accuracy = concept_accuracy(agent, split(data, "val"), CONCEPT_NAMES, agent.config.seq_len)
                _write_csv(directory / "concept_accuracy.csv", pd.DataFrame(accuracy))
                files.append("concept_accuracy.csv")
            probe = probe_set(data, self.config.pretrain, agent.config.seq_len)
            _write_npz(directory / "embeddings.npz", concept_snapshot(agent, probe))
            save_model(agent, directory / "model.pt", {"variant": variant, "seed": seed, "phase": "pretrain"})
        finally:
            agent.close()
            eval_env.close()
        self._finish(directory, "pretrain", {
            "phase": "pretrain", "seed": seed, "variant": variant, "config_hash": self.phase_hash(
                seed, variant, "pretrain"), "world_model_updates": agent.wm_updates, "files": files,
            "final_val_loss": curve[-1]["loss"], "initial_val_loss": curve[0]["loss"],
            "wall_s": time.perf_counter() - start})
        self.log(f"seed {seed} {variant}: pretrain, {agent.wm_updates} updates, val loss {curve[0]['loss']:.1f} -> "
                 f"{curve[-1]['loss']:.1f} ({time.perf_counter() - start:.1f} s)")

    def online(self, seed, variant, novelty, phase, data) -> None:
        directory = self.phase_dir(seed, variant, phase, novelty)
        if self.finished(seed, variant, phase, novelty):
            self.log(f"seed {seed} {variant} {novelty}: {phase} (finished, skipped)")
            return
        parent = {"source": self.phase_dir(seed, variant, "pretrain"),
                  "adapt": self.phase_dir(seed, variant, "source", novelty),
                  "return": self.phase_dir(seed, variant, "adapt", novelty)}[phase]
        start = time.perf_counter()
        spec = phase_spec(self.config, variant, seed, novelty, phase)
        probe = probe_set(data, self.config.pretrain, spec.agent_config().dreamer.seq_len)
        result = run_online_phase(spec, phase, parent / "model.pt", directory, probe, parts=self.parts_loaded(phase),
                                  run_id=f"{_scene_of(novelty) if phase == 'source' else novelty}-{phase}-"
                                         f"{variant}-seed{seed}")
        self._finish(directory, phase, {
            "phase": phase, "seed": seed, "variant": variant, "novelty": novelty,
            "task": "T2" if PHASE_TASK[phase] else "T1", "from": str(parent / "model.pt"),
            "config_hash": self.phase_hash(seed, variant, phase, novelty), "spec": spec.as_dict(),
            "wall_s": time.perf_counter() - start, **result})
        self.log(f"seed {seed} {variant} {novelty}: {phase} on {'T2' if PHASE_TASK[phase] else 'T1'}, "
                 f"{result['env_steps']} steps, {result['episodes']} episodes ({time.perf_counter() - start:.1f} s)")

    def parts_loaded(self, phase: str) -> tuple:
        """The networks an online ``phase`` loads from the phase it follows: every one, except that the source
        phase takes M0's world model only when the actor-critic was not pre-trained."""
        if phase not in ONLINE_PHASES:
            raise ValueError(f"unknown online phase {phase!r}; allowed: {list(ONLINE_PHASES)}")
        return ("wm",) if phase == "source" and not self.config.pretrain.actor_critic else _NETS

    def run(self, variants=None, seeds=None) -> None:
        import torch

        torch.set_num_threads(1)
        variants = tuple(check_variant(v) for v in (variants or self.config.variants))
        for seed in (self.config.seeds if seeds is None else seeds):
            data = self.dataset(seed)
            for variant in variants:
                self.pretrain(seed, variant, data)
                for novelty in self.config.pairs:
                    for phase in ONLINE_PHASES:
                        self.online(seed, variant, novelty, phase, data)


def _scene_of(novelty: str) -> str:
    from otta_lib.novgrid.concepts import SCENE_NOVELTIES

    return SCENE_NOVELTIES[check_pair(novelty)].default_env


def _write_csv(path: Path, table) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)


def run_online_phase(spec, phase: str, parent_model, directory, probe: dict, run_id: str,
                     parts: tuple = _NETS) -> dict:
    """Train a fresh agent of ``spec`` on the phase's task from the networks ``parts`` of ``parent_model``
    (:meth:`Protocol.parts_loaded`) for the phase's steps; write ``episodes.parquet``, ``model.pt`` and
    ``embeddings.npz`` into ``directory``; return counts for the manifest (with ``loaded``, the parts)."""
    from otta_lib.agents.cbwm.probe import concept_snapshot
    from otta_lib.agents.dreamer.family import with_diagnostics
    from otta_lib.experiments import storage
    from otta_lib.experiments.recording import EpisodeRecorder

    if phase not in ONLINE_PHASES:
        raise ValueError(f"unknown online phase {phase!r}; allowed: {list(ONLINE_PHASES)}")
    directory = Path(directory)
    # a seed per phase, so that the source and return phases on T1 do not replay the same env and RNG streams
    agent, eval_env = build_agent(spec, PHASE_TASK[phase], seed=spec.seed + 1000 * (1 + ONLINE_PHASES.index(phase)))
    recorder = EpisodeRecorder(spec, agent, eval_env, progress=False)
    try:
        load_model(agent, parent_model, parts)
        if phase == "return":
            # M2 on T1 before any update there: what it kept of T1, the M1′ row's old-solution reading. (The adapt
            # phase's env is T2 from its first episode, so the recorder evaluates M1 there as at any injection.)
            recorder.evaluate(PHASE_TASK[phase])
        agent.learn(spec.pre_steps, recorder)
        table = with_diagnostics(recorder.table(), agent.diagnostics)
        table["run_id"] = run_id
        storage.validate_table(table, run_id)
        directory.mkdir(parents=True, exist_ok=True)
        tmp = directory / f"episodes.parquet.tmp{os.getpid()}"
        table.to_parquet(tmp, index=False)
        os.replace(tmp, directory / "episodes.parquet")
        save_model(agent, directory / "model.pt", {"variant": spec.agent, "seed": spec.seed, "phase": phase})
        _write_npz(directory / "embeddings.npz", concept_snapshot(agent, probe))
        return {"env_steps": agent.env_steps, "world_model_updates": agent.wm_updates,
                "policy_updates": agent.policy_updates, "episodes": int((~table["eval"]).sum()),
                "loaded": list(parts), "files": ["episodes.parquet", "model.pt", "embeddings.npz"]}
    finally:
        recorder.close()
        agent.close()
        eval_env.close()


def projected_core_hours(config: ProtocolConfig, update_s: float, frames_per_s: float = 200.0,
                         step_s: float = 0.004) -> float:
    """Core-hours of the whole protocol, from the time of one world-model + actor-critic update (``update_s``;
    a pre-training update is one too, or half of one where it trains the world model alone), dataset collection at
    ``frames_per_s`` and ``step_s`` per env step of acting (encoder + RSSM + actor, and the env)."""
    from otta_lib.agents.dreamer.config import DreamerConfig

    preset = config.agent_kwargs.get("preset", config.scale)
    dreamer = DreamerConfig.v3(preset, **{k: v for k, v in config.agent_kwargs.items()
                                          if k not in ("preset", "observation") and not k.startswith("cbwm_")})
    d = config.dataset
    tasks = d.tasks if isinstance(d.tasks, int) else len(d.tasks)
    frames = tasks * (d.expert_episodes * 15 + d.random_episodes * d.max_steps)    # an expert episode: ~15 steps
    pretrain_updates = config.pretrain.epochs * frames * 0.95 / (dreamer.batch_size * dreamer.seq_len)
    scenes = len({_scene_of(p) for p in config.pairs})
    online_steps = scenes * config.online.steps["source"] + len(config.pairs) * (
        config.online.steps["adapt"] + config.online.steps["return"])
    online_updates = online_steps * dreamer.updates_per_env_step()
    pretrain_share = 1.0 if config.pretrain.actor_critic else 0.5
    per_seed_variant = (pretrain_share * pretrain_updates * update_s + online_updates * update_s
                        + online_steps * step_s)
    total = len(config.seeds) * (frames / frames_per_s + len(config.variants) * per_seed_variant)
    return total / 3600.0


def main(argv=None) -> int:
    """``python -m otta_lib.experiments.cbwm --scale smoke [--out DIR] [--variants ...] [--seeds ...]``."""
    parser = argparse.ArgumentParser(prog="python -m otta_lib.experiments.cbwm", description=__doc__.split("\n")[0])
    parser.add_argument("--scale", default="smoke", choices=list(SCALES))
    parser.add_argument("--out", default=None, help="output folder (default data/runs/cbwm/SCALE)")
    parser.add_argument("--variants", nargs="+", default=None, help=f"of {list(VARIANTS)} (default: all)")
    parser.add_argument("--seeds", nargs="+", type=int, default=None)
    args = parser.parse_args(argv)
    config = protocol(args.scale)
    Protocol(config, args.out or Path("data/runs/cbwm") / args.scale).run(args.variants, args.seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
