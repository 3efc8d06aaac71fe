"""The dm_control suite domains the novelties apply to: stock XML, ``Physics`` class, tasks, timing.

Each task mirrors the suite's own constructor (``walker.walk()``, ``quadruped.run()``, ``cartpole.swingup()``,
``cartpole.balance()``, ...): the same XML builder, task class and arguments, control timestep and default time
limit. Only the walker task differs, and only for a changed leg: :class:`ScaledStandWalker` scales the stand
height with the body.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping

from dm_control.rl import control
from dm_control.suite import base, cartpole, quadruped, walker
from dm_control.utils import rewards
from lxml import etree


def _torso_z(xml) -> float:
    torso = etree.fromstring(xml.encode() if isinstance(xml, str) else xml).find(".//body[@name='torso']")
    return float(torso.get("pos").split()[2])


class ScaledStandWalker(walker.PlanarWalker):
    """The suite's ``PlanarWalker`` with the stand height as a parameter instead of the module's ``_STAND_HEIGHT``.

    The reward formula is the suite's, term for term; with ``stand_height=walker._STAND_HEIGHT`` it is the
    stock reward. Subclassing (rather than patching the suite module) keeps other walkers untouched.
    """

    def __init__(self, move_speed: float, stand_height: float, random=None):
        self._stand_height = float(stand_height)
        super().__init__(move_speed=move_speed, random=random)

    @property
    def stand_height(self) -> float:
        return self._stand_height

    def get_reward(self, physics):
        standing = rewards.tolerance(
            physics.torso_height(), bounds=(self._stand_height, float("inf")), margin=self._stand_height / 2
        )
        upright = (1 + physics.torso_upright()) / 2
        stand_reward = (3 * standing + upright) / 4
        if self._move_speed == 0:
            return stand_reward
        move_reward = rewards.tolerance(
            physics.horizontal_velocity(),
            bounds=(self._move_speed, float("inf")),
            margin=self._move_speed / 2,
            value_at_margin=0.5,
            sigmoid="linear",
        )
        return stand_reward * (5 * move_reward + 1) / 6


def walker_stand_height(physics) -> float:
    """Stand height for the compiled walker: the suite's 1.2 m times (torso start height / stock torso height).

    The torso's start height is the height of the fully extended body (1.3 m stock), and it grows by exactly
    the leg's extra length when the thigh is edited, so the ratio is the body's scale; the reward's margin
    (half the stand height) scales with it, as in the suite.
    """
    stock = _torso_z(walker.get_model_and_assets()[0])
    return walker._STAND_HEIGHT * float(physics.named.model.body_pos["torso", "z"]) / stock


@dataclass(frozen=True)
class SuiteTask:
    """One suite task: its stock XML and how to build the task for a compiled physics."""

    xml: Callable[[], bytes]
    make_task: Callable[[control.Physics, object], base.Task]  # (physics, np.random.RandomState) -> Task


@dataclass(frozen=True)
class Domain:
    """A suite domain: its ``Physics`` class, tasks by name, and the suite's timing for it."""

    name: str
    physics_cls: type
    tasks: Mapping[str, SuiteTask]
    time_limit: float  # seconds, the suite's _DEFAULT_TIME_LIMIT
    control_timestep: float | None  # None: one physics step per action, as the suite does for cartpole

    def __reduce__(self):
        # A domain is one of the registry's (its tasks hold the suite's constructors, which cannot be pickled):
        # a pickle or a deep copy names it and gets the same one back.
        return get_domain, (self.name,)

    def task(self, name: str) -> SuiteTask:
        if name not in self.tasks:
            raise ValueError(f"unknown {self.name} task {name!r}; allowed: {sorted(self.tasks)}")
        return self.tasks[name]


def _walker_task(move_speed: float) -> SuiteTask:
    return SuiteTask(
        xml=lambda: walker.get_model_and_assets()[0],
        make_task=lambda physics, random: ScaledStandWalker(move_speed, walker_stand_height(physics), random),
    )


def _quadruped_task(speed: float) -> SuiteTask:
    # Density changes neither the observations nor the reward terms (speed and uprightness), so the suite's
    # Move task is used as it is.
    return SuiteTask(
        xml=lambda: quadruped.make_model(floor_size=quadruped._DEFAULT_TIME_LIMIT * speed),
        make_task=lambda physics, random: quadruped.Move(desired_speed=speed, random=random),
    )


def _cartpole_task(swing_up: bool, sparse: bool) -> SuiteTask:
    # Both rewards (swing-up and balance, smooth or sparse) depend on the pole only through cos(angle) (xmat zz)
    # and its angular velocity, both independent of the pole's length, so "upright" means the same for a 2 m
    # pole: the suite task is kept. ``swing_up=False`` is the suite's balance task (``cartpole.balance()``):
    # the episode starts with the pole within 0.034 rad of upright instead of hanging down.
    return SuiteTask(
        xml=lambda: cartpole.get_model_and_assets()[0],
        make_task=lambda physics, random: cartpole.Balance(swing_up=swing_up, sparse=sparse, random=random),
    )


DOMAINS: Mapping[str, Domain] = MappingProxyType(
    {
        "walker": Domain(
            "walker",
            walker.Physics,
            MappingProxyType(
                {"stand": _walker_task(0), "walk": _walker_task(walker._WALK_SPEED), "run": _walker_task(walker._RUN_SPEED)}
            ),
            walker._DEFAULT_TIME_LIMIT,
            walker._CONTROL_TIMESTEP,
        ),
        "quadruped": Domain(
            "quadruped",
            quadruped.Physics,
            MappingProxyType({"walk": _quadruped_task(quadruped._WALK_SPEED), "run": _quadruped_task(quadruped._RUN_SPEED)}),
            quadruped._DEFAULT_TIME_LIMIT,
            quadruped._CONTROL_TIMESTEP,
        ),
        "cartpole": Domain(
            "cartpole",
            cartpole.Physics,
            MappingProxyType(
                {
                    "swingup": _cartpole_task(swing_up=True, sparse=False),
                    "swingup_sparse": _cartpole_task(swing_up=True, sparse=True),
                    "balance": _cartpole_task(swing_up=False, sparse=False),
                    "balance_sparse": _cartpole_task(swing_up=False, sparse=True),
                }
            ),
            cartpole._DEFAULT_TIME_LIMIT,
            None,
        ),
    }
)


def get_domain(name: str) -> Domain:
    if name not in DOMAINS:
        raise ValueError(f"unknown control domain {name!r}; allowed: {sorted(DOMAINS)}")
    return DOMAINS[name]
