"""WorldCloner's interval-based symbolic world model (Chapter 6, § Interval-Based Symbolic World Model, Alg. 6.1).

A *rule* is ``<state precondition, action precondition, effect>``. The state precondition is an axis-aligned
bounding interval (AABI, a box) over the integer feature vector: an interval ``[lo, hi]`` on each *continuous*
(ordinal) feature -- positions -- and a *set* of values on each *categorical* one -- directions, types, colours,
states. The action precondition is one action; the effect is ``e = s' - s``.

Representation (numpy, one block of arrays per action, since rules of different actions never interact):

- one **row per box**: ``lo``, ``hi`` (continuous features), ``mask`` (one ``uint64`` bitmask per categorical
  feature; value ``v`` is bit ``v + 1`` so that ``-1``, "absent", is bit 0 -- values must lie in ``-1..62``),
  ``effect``, ``count`` (support: transitions that confirmed the box), ``seen`` (the box is still the point rule
  it was created as, i.e. a state actually observed) and a stable integer ``id``;
- a thesis rule with *several disjoint AABIs* is the set of rows with the same action and effect (rows of one
  rule may overlap each other; that is harmless, they predict the same thing);
- several rows with *identical* preconditions and different effects form an **effect distribution**
  (stochastic transitions), weighted by ``count``.

Invariant (tested): two boxes of the same action with different effects never overlap -- except identical
observed point boxes of an effect distribution, which only ``stochastic=True`` creates.

Update (:meth:`RuleModel.update`, Algorithm 6.1; the case is returned as :class:`UpdateCase`):

1. **no change** -- a box of the action with the observed effect contains ``s``: its count goes up;
2. **rule creation** -- nothing to relax: a point box ``[s, s]`` with the observed effect is added;
3. **rule relaxation** -- boxes with the action and effect exist but none contains ``s``: the nearest (fewest
   features violated, then L1 distance on continuous ones) is expanded to the bounding box of itself and ``s``,
   provided the expanded box passes the separating-axis test against every box of the action with another
   effect; otherwise the next nearest is tried, and if none passes a point rule is created. (The thesis runs
   collision resolution when a relaxed box collides; refusing the relaxation keeps the existing, confirmed
   rules intact and reaches the same collision-free state.)
4. **collision resolution** -- boxes of the action with another effect contain ``s``: each is split by the
   *min cut* along its largest axis (most values: interval width, or set size) -- the parts strictly below and
   above ``s``'s value on a continuous axis, the set without ``s``'s value on a categorical one -- empty parts
   are discarded (a point box disappears), and ``s`` is then placed by relaxation or creation (2/3).

With ``stochastic=True``, a state that collides only with *observed point* boxes (``s`` itself was seen with
another effect) adds a sibling point box with the new effect instead of splitting, so the distribution keeps
both; ``predict`` then returns the most frequent effect. With the default ``stochastic=False`` the model is
deterministic: the latest transition always wins, so ``predict(s, a) == s'`` right after ``update(s, a, s')``
(the thesis's "guaranteed improved next-state prediction" after one update, which novelty adaptation needs).

Features are integers (NovGrid's vector is ``int32``); inputs are checked (length, integrality, categorical
range, action index) and a ``ValueError`` names what is wrong. A ``(state, action)`` that no box matches has
**no prediction** (``None``), which is different from a wrong prediction -- the novelty detector needs both.

Matching results are memoised per ``(state bytes, action)`` and dropped whenever that action's boxes change;
counts may change without dropping them (they are read at prediction time).
"""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

MAX_CATEGORY = 62  # bit v + 1 of a uint64 mask
NOVGRID_ACTIONS = ("left", "right", "forward", "pickup", "drop", "toggle", "done")
_ONE = np.uint64(1)
_FORMAT = 1


class UpdateCase(enum.Enum):
    """What :meth:`RuleModel.update` did (the four cases of Algorithm 6.1)."""

    NO_CHANGE = "no change"
    CREATED = "rule creation"
    RELAXED = "rule relaxation"
    COLLISION_RESOLVED = "rule collision resolution"


class EffectDistribution(NamedTuple):
    """Effects that the rules matching ``(s, a)`` predict, most frequent first, with their support counts."""

    effects: np.ndarray        # (k, num_features) int64
    counts: np.ndarray         # (k,) int64
    probabilities: np.ndarray  # (k,) float64, counts / counts.sum()


def categorical_features(names: Sequence[str]) -> np.ndarray:
    """Which features of a NovGrid symbolic vector are categorical: all but the positions (``*_x``, ``*_y``)."""
    return np.array([not (n.endswith("_x") or n.endswith("_y")) for n in names], dtype=bool)


def novgrid_value_name(feature: str, value: int) -> str:
    """A readable categorical value of a NovGrid feature (object types and colours by name), for rule printing."""
    from minigrid.core.constants import IDX_TO_COLOR, IDX_TO_OBJECT

    if value == -1:
        return "absent"
    if feature.endswith("_type"):
        return IDX_TO_OBJECT.get(value, str(value))
    if feature.endswith("_color"):
        return IDX_TO_COLOR.get(value, str(value))
    return str(value)


def _popcount(masks: np.ndarray) -> np.ndarray:
    return np.bitwise_count(masks).astype(np.int64)


class _Boxes:
    """The boxes of one action: parallel arrays, one row per box (see the module docstring), plus a match index.

    The index makes matching one gather and one AND: for every feature ``j`` and every value ``v`` of its
    domain it holds a bitset over boxes (bit ``r`` set iff box ``r`` admits ``s_j = v``), packed 64 boxes to a
    ``uint64`` word; the boxes containing ``s`` are the AND of the bitsets of ``s``'s values. Categorical
    domains are ``-1..62``; a continuous domain is the span of the boxes' intervals plus a margin, and a value
    outside it selects an all-zero row. A resized or added box updates its bit column; removals and a box
    outside the domain rebuild the index.
    """

    MARGIN = 4

    def __init__(self, categorical: np.ndarray):
        nf = len(categorical)
        self.categorical = categorical
        self.cont, self.cat = np.flatnonzero(~categorical), np.flatnonzero(categorical)
        # position of each feature within lo/hi (continuous) or mask (categorical)
        self.pos = np.zeros(nf, np.int64)
        self.pos[self.cont], self.pos[self.cat] = np.arange(len(self.cont)), np.arange(len(self.cat))
        self.lo = np.empty((0, len(self.cont)), np.int64)
        self.hi = np.empty((0, len(self.cont)), np.int64)
        self.mask = np.empty((0, len(self.cat)), np.uint64)
        self.effect = np.empty((0, nf), np.int64)
        self.count = np.empty(0, np.int64)
        self.seen = np.empty(0, bool)
        self.ids = np.empty(0, np.int64)
        self.cache: dict = {}
        self.rebuild()

    def __len__(self) -> int:
        return len(self.count)

    # --- the index

    def rebuild(self) -> None:
        """Recompute domains and the whole index from the box arrays; forget memoised matches."""
        nf = len(self.categorical)
        self.base = np.full(nf, -1, np.int64)
        self.size = np.full(nf, MAX_CATEGORY + 2, np.int64)
        if len(self) and len(self.cont):
            self.base[self.cont] = self.lo.min(axis=0) - self.MARGIN
            self.size[self.cont] = self.hi.max(axis=0) + self.MARGIN + 1 - self.base[self.cont]
        elif len(self.cont):
            self.size[self.cont] = 0
        self.offsets = np.concatenate([[0], np.cumsum(self.size)[:-1]])
        self.zero_row = int(self.size.sum())
        self.row_feature = np.repeat(np.arange(nf), self.size)
        self.row_value = np.arange(self.zero_row) - self.offsets[self.row_feature] + self.base[self.row_feature]
        self.row_cont = ~self.categorical[self.row_feature]
        self.row_pos = self.pos[self.row_feature]
        words = -(-(len(self) + len(self) // 2 + 64) // 64)   # headroom: appends set bits, no rebuild
        self.index = np.zeros((self.zero_row + 1, words), np.uint64)
        if len(self):
            cols = np.packbits(self.columns(np.arange(len(self))).T, axis=1, bitorder="little")
            packed = np.zeros((self.zero_row, words * 8), np.uint8)
            packed[:, :cols.shape[1]] = cols
            self.index[:-1] = packed.view("<u8")
        self.cache = {}

    def columns(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), index rows) bool: which index rows each of the boxes ``rows`` has its bit set in."""
        out = np.empty((len(rows), self.zero_row), bool)
        lo, hi, mask = self.lo[rows], self.hi[rows], self.mask[rows]
        for k, j in enumerate(self.cont):
            values = self.base[j] + np.arange(self.size[j])
            out[:, self.offsets[j]:self.offsets[j] + self.size[j]] = (
                (lo[:, k, None] <= values) & (values <= hi[:, k, None]))
        if len(self.cat):
            # bit v + 1 of a mask is value v: the little-endian bits of the mask are the rows of its feature
            bits = np.unpackbits(mask.astype("<u8").view(np.uint8).reshape(len(rows), len(self.cat), 8),
                                 axis=2, bitorder="little").reshape(len(rows), len(self.cat), 64)
            for k, j in enumerate(self.cat):
                out[:, self.offsets[j]:self.offsets[j] + self.size[j]] = bits[:, k, :self.size[j]]
        return out

    def _in_domain(self, r: int) -> bool:
        base, size = self.base[self.cont], self.size[self.cont]
        return bool((self.lo[r] >= base).all() and (self.hi[r] < base + size).all())

    def reindex(self, r: int) -> None:
        """Box ``r`` was added or resized: set its bit column (or rebuild); forget memoised matches."""
        if not self._in_domain(r) or r >= 64 * self.index.shape[1]:
            return self.rebuild()
        word, bit = r >> 6, _ONE << np.uint64(r & 63)
        self.index[:, word] &= ~bit
        self.index[np.flatnonzero(self.columns(np.array([r]))[0]), word] |= bit
        self.cache = {}

    def match(self, s: np.ndarray) -> tuple:
        """Rows of the boxes that contain ``s`` (a checked int64 state), oldest first."""
        v = s - self.base
        rows = np.where((v >= 0) & (v < self.size), self.offsets + v, self.zero_row)
        words = np.bitwise_and.reduce(self.index[rows], axis=0)
        found = []
        for w in np.flatnonzero(words).tolist():
            x = int(words[w])
            while x:
                low = x & -x
                found.append(w * 64 + low.bit_length() - 1)
                x ^= low
        return tuple(found)

    def match_many(self, states: np.ndarray) -> np.ndarray:
        """(n, len(self)) bool: which boxes contain each of ``states`` (checked int64, (n, F))."""
        v = states - self.base
        rows = np.where((v >= 0) & (v < self.size), self.offsets + v, self.zero_row)
        words = np.bitwise_and.reduce(self.index[rows], axis=1)
        bits = np.unpackbits(words.astype("<u8").view(np.uint8), axis=1, bitorder="little")
        return bits[:, :len(self)].astype(bool)

    # --- the box arrays

    def append(self, lo, hi, mask, effect, count, seen, ids, reindex: bool = True) -> None:
        self.lo = np.concatenate([self.lo, lo])
        self.hi = np.concatenate([self.hi, hi])
        self.mask = np.concatenate([self.mask, mask])
        self.effect = np.concatenate([self.effect, effect])
        self.count = np.concatenate([self.count, count])
        self.seen = np.concatenate([self.seen, seen])
        self.ids = np.concatenate([self.ids, ids])
        if reindex:
            if len(lo) == 1:
                self.reindex(len(self) - 1)
            else:
                self.rebuild()

    def keep(self, rows: np.ndarray, reindex: bool = True) -> None:
        """Keep only ``rows`` (a boolean mask or indices), in order."""
        for name in ("lo", "hi", "mask", "effect", "count", "seen", "ids"):
            setattr(self, name, getattr(self, name)[rows])
        if reindex:
            self.rebuild()


class RuleModel:
    """The WorldCloner rule model over ``num_features`` integer features and ``num_actions`` discrete actions.

    ``categorical[j]`` says whether feature ``j`` is categorical (a set precondition) or continuous (an
    interval). ``feature_names`` are used in error messages and :meth:`describe_rule`. See the module docstring
    for the representation, the update cases and ``stochastic``. ``carve`` chooses the collision split (see
    :meth:`_split`; ``False`` is the thesis's single cut, which can cycle on a fixed data set).
    ``relax_candidates`` is how many of the nearest same-effect boxes relaxation tries before it creates a
    point rule. ``cache_size`` bounds the memo of matches per action (0 disables it).
    """

    def __init__(self, num_features: int, num_actions: int, categorical: Sequence[bool], *,
                 feature_names: Sequence[str] | None = None, stochastic: bool = False, carve: bool = True,
                 relax_candidates: int = 64, cache_size: int = 200_000):
        if num_features < 1 or num_actions < 1:
            raise ValueError(f"RuleModel needs num_features >= 1 and num_actions >= 1, "
                             f"got {num_features} and {num_actions}")
        categorical = np.asarray(categorical, dtype=bool)
        if categorical.shape != (num_features,):
            raise ValueError(f"categorical has {categorical.size} entries, expected num_features={num_features}")
        if feature_names is None:
            feature_names = [f"f{j}" for j in range(num_features)]
        if len(feature_names) != num_features:
            raise ValueError(f"feature_names has {len(feature_names)} names, expected num_features={num_features}")
        self.num_features, self.num_actions = int(num_features), int(num_actions)
        self.categorical = categorical
        self.feature_names = tuple(str(n) for n in feature_names)
        self.stochastic = bool(stochastic)
        self.carve = bool(carve)
        self.relax_candidates = int(relax_candidates)
        self.cache_size = int(cache_size)
        self._cont = np.flatnonzero(~categorical)
        self._cat = np.flatnonzero(categorical)
        # Range check in one comparison: (x - low) as uint64 <= span; continuous features are unbounded.
        self._low = np.where(categorical, -1, 0).astype(np.int64)
        self._span = np.where(categorical, np.uint64(MAX_CATEGORY + 1), np.iinfo(np.uint64).max).astype(np.uint64)
        self._boxes = [_Boxes(categorical) for _ in range(num_actions)]
        self._next_id = 0

    @classmethod
    def for_names(cls, feature_names: Sequence[str], num_actions: int = len(NOVGRID_ACTIONS), **kwargs) -> "RuleModel":
        """A model over a NovGrid symbolic vector (positions continuous, the rest categorical)."""
        return cls(len(feature_names), num_actions, categorical_features(feature_names),
                   feature_names=feature_names, **kwargs)

    # ------------------------------------------------------------------ input checks

    def _state(self, x, what: str = "state") -> np.ndarray:
        """``x`` as a checked int64 feature vector, or a ValueError saying what is wrong."""
        arr = np.asarray(x)
        if arr.shape != (self.num_features,):
            given = arr.shape[0] if arr.ndim == 1 else f"shape {arr.shape}"
            raise ValueError(f"{what} has the wrong feature length: expected {self.num_features} features, "
                             f"given {given}")
        if arr.dtype.kind not in "iub":
            if arr.dtype.kind != "f":
                raise ValueError(f"{what} must hold integer features, got dtype {arr.dtype}")
            bad = np.flatnonzero(~np.isfinite(arr) | (arr != np.round(arr)))
            if len(bad):
                j = int(bad[0])
                kind = "categorical" if self.categorical[j] else "continuous"
                raise ValueError(f"{what} feature {j} ({self.feature_names[j]}, {kind}) is {arr[j]!r}, "
                                 f"not an integer; features are integers")
        arr = arr.astype(np.int64)
        if ((arr - self._low).view(np.uint64) > self._span).any():
            j = int(np.flatnonzero((arr - self._low).view(np.uint64) > self._span)[0])
            raise ValueError(f"{what} categorical feature {j} ({self.feature_names[j]}) is {arr[j]}; "
                             f"categorical values must lie in -1..{MAX_CATEGORY}")
        return arr

    def _action(self, action) -> int:
        if isinstance(action, (bool, np.bool_)):
            raise ValueError(f"action must be an integer index, got {action!r}")
        try:
            a = int(action) if isinstance(action, (int, np.integer)) else None
        except (TypeError, ValueError):
            a = None
        if a is None or not 0 <= a < self.num_actions:
            raise ValueError(f"unknown action {action!r}: expected an integer in 0..{self.num_actions - 1}")
        return a

    def _bits(self, s: np.ndarray) -> np.ndarray:
        return np.left_shift(_ONE, (s[self._cat] + 1).astype(np.uint64))

    # ------------------------------------------------------------------ matching

    def _lookup(self, state, action) -> tuple[int, _Boxes, tuple, np.ndarray]:
        """(action, its boxes, matching rows as a tuple, the state as given) with memoisation."""
        a = self._action(action)
        boxes = self._boxes[a]
        key = state.tobytes() + state.dtype.str.encode() if type(state) is np.ndarray and state.ndim == 1 else None
        rows = boxes.cache.get(key) if key is not None else None
        if rows is None:
            s = self._state(state)
            rows = boxes.match(s)
            if key is not None and self.cache_size > 0:
                if len(boxes.cache) >= self.cache_size:
                    boxes.cache.clear()
                boxes.cache[key] = rows
            state = s
        return a, boxes, rows, state

    @staticmethod
    def _best(boxes: _Boxes, rows: tuple) -> int:
        """The matching row to predict with: the most frequent effect (ties: the oldest row)."""
        if len(rows) == 1:
            return rows[0]
        return rows[int(np.argmax(boxes.count[list(rows)]))]

    # ------------------------------------------------------------------ prediction

    def predict(self, state, action) -> np.ndarray | None:
        """The predicted next state (int64) for ``(state, action)``, or ``None`` when no rule matches.

        With an effect distribution (``stochastic=True``) the most frequent effect is used; see
        :meth:`distribution` for all of them.
        """
        return self.predict_with_rule(state, action)[0]

    def predict_with_rule(self, state, action) -> tuple[np.ndarray | None, int | None]:
        """``(predicted next state, id of the rule used)``, or ``(None, None)``: what the novelty detector needs."""
        _, boxes, rows, state = self._lookup(state, action)
        if not rows:
            return None, None
        r = self._best(boxes, rows)
        return np.add(state, boxes.effect[r], dtype=np.int64), int(boxes.ids[r])

    def distribution(self, state, action) -> EffectDistribution:
        """All effects predicted for ``(state, action)`` with their counts, most frequent first (empty: unknown)."""
        _, boxes, rows, _ = self._lookup(state, action)
        rows = list(rows)
        effects, inverse = np.unique(boxes.effect[rows].reshape(len(rows), self.num_features), axis=0,
                                     return_inverse=True)
        counts = np.bincount(inverse.reshape(-1), weights=boxes.count[rows], minlength=len(effects)).astype(np.int64)
        order = np.argsort(-counts, kind="stable")
        effects, counts = effects[order], counts[order]
        total = counts.sum()
        return EffectDistribution(effects, counts, counts / total if total else counts.astype(float))

    def predict_batch(self, states, actions, chunk: int = 1 << 22) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`predict` for ``states`` (n, F) and ``actions`` (n,): ``(next_states, known)``.

        ``next_states`` is int64 (n, F); where ``known`` is False no rule matched and the row is the state
        itself (a placeholder, not a prediction). ``chunk`` bounds the elements of one intermediate array.
        """
        states = np.asarray(states)
        if states.ndim != 2 or states.shape[1] != self.num_features:
            raise ValueError(f"states has the wrong feature length: expected shape (n, {self.num_features}), "
                             f"given {states.shape}")
        actions = np.asarray(actions)
        if actions.shape != (len(states),) or actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be {len(states)} integers, given {actions.dtype} {actions.shape}")
        if len(actions) and (actions.min() < 0 or actions.max() >= self.num_actions):
            raise ValueError(f"unknown action in actions: expected integers in 0..{self.num_actions - 1}")
        if states.dtype.kind != "i" or len(states) == 0:
            states = np.stack([self._state(s) for s in states]) if len(states) else states.astype(np.int64)
        else:
            states = states.astype(np.int64)
            bad = ((states - self._low).view(np.uint64) > self._span).any(axis=1)
            if bad.any():
                self._state(states[int(np.flatnonzero(bad)[0])])  # raises with the feature named
        out, known = states.copy(), np.zeros(len(states), bool)
        for a in range(self.num_actions):
            idx = np.flatnonzero(actions == a)
            boxes = self._boxes[a]
            if len(idx) == 0 or len(boxes) == 0:
                continue
            step = max(1, chunk // (boxes.index.shape[1] * 64 + self.num_features * boxes.index.shape[1]))
            for start in range(0, len(idx), step):
                sel = idx[start:start + step]
                inside = boxes.match_many(states[sel])
                score = np.where(inside, boxes.count[None], -1)
                best = score.argmax(axis=1)
                hit = score[np.arange(len(sel)), best] >= 0
                out[sel[hit]] += boxes.effect[best[hit]]
                known[sel[hit]] = True
        return out, known

    # ------------------------------------------------------------------ learning (Algorithm 6.1)

    def update(self, state, action, next_state) -> UpdateCase:
        """Learn from one transition ``(s, a, s')``; return which of the four cases of Algorithm 6.1 happened."""
        a, boxes, rows, state = self._lookup(state, action)
        effect = np.subtract(self._state(next_state, "next_state"), state, dtype=np.int64)
        if rows:
            hit = (boxes.effect[list(rows)] == effect).all(axis=1)
            if hit.any():                                            # case 1: no change
                boxes.count[rows[int(np.argmax(hit))]] += 1
                return UpdateCase.NO_CHANGE
        s = self._state(state)
        if not rows:
            return self._place(boxes, s, effect)                    # case 2 or 3
        rows = np.array(rows)
        if self.stochastic and boxes.seen[rows].any():
            # s itself was seen with other effects: keep them all as an effect distribution. Boxes of those
            # effects that are not the point s would overlap the new point, so they are split as in case 4.
            others = rows[~boxes.seen[rows]]
            if len(others):
                self._split(boxes, others, s)
            self._create(boxes, s, effect)
            return UpdateCase.COLLISION_RESOLVED if len(others) else UpdateCase.CREATED
        self._split(boxes, rows, s)                                 # case 4
        self._place(boxes, s, effect)
        return UpdateCase.COLLISION_RESOLVED

    def _create(self, boxes: _Boxes, s: np.ndarray, effect: np.ndarray) -> UpdateCase:
        """Rule creation: the point box ``[s, s]``."""
        sc = s[self._cont]
        boxes.append(sc[None], sc[None], self._bits(s)[None], effect[None], np.ones(1, np.int64),
                     np.ones(1, bool), np.array([self._next_id]))
        self._next_id += 1
        return UpdateCase.CREATED

    def _place(self, boxes: _Boxes, s: np.ndarray, effect: np.ndarray) -> UpdateCase:
        """Relax the nearest box with this effect that can take ``s`` without a collision, else create one."""
        same = (boxes.effect == effect).all(axis=1)
        candidates = np.flatnonzero(same)
        if len(candidates) == 0:
            return self._create(boxes, s, effect)
        sc, bits = s[self._cont], self._bits(s)
        lo, hi, mask = boxes.lo[candidates], boxes.hi[candidates], boxes.mask[candidates]
        gap = np.maximum(lo - sc, 0) + np.maximum(sc - hi, 0)
        outside = (gap > 0).sum(axis=1) + ((mask & bits) == 0).sum(axis=1)
        # fewest violated features, then L1; only the nearest few are worth widening (and testing)
        order = np.lexsort((gap.sum(axis=1), outside))[:self.relax_candidates]
        others = ~same
        olo, ohi, omask = boxes.lo[others], boxes.hi[others], boxes.mask[others]
        start, batch = 0, 1
        while start < len(order):
            # Nearest first, in growing batches: usually the first candidate fits, and later ones are tested
            # many at a time.
            pick = order[start:start + batch]
            start, batch = start + batch, min(4 * batch, 256)
            nlo, nhi = np.minimum(lo[pick], sc), np.maximum(hi[pick], sc)
            nmask = mask[pick] | bits
            # Separating-axis test between boxes: they overlap iff their intervals overlap on every continuous
            # axis and their sets intersect on every categorical one.
            overlap = ((nlo[:, None] <= ohi[None]) & (olo[None] <= nhi[:, None])).all(axis=2)
            overlap &= (nmask[:, None] & omask[None]).all(axis=2)
            free = np.flatnonzero(~overlap.any(axis=1))
            if len(free):
                r = candidates[pick[free[0]]]
                boxes.lo[r], boxes.hi[r], boxes.mask[r] = nlo[free[0]], nhi[free[0]], nmask[free[0]]
                boxes.count[r] += 1
                boxes.seen[r] = False
                boxes.reindex(r)
                return UpdateCase.RELAXED
        return self._create(boxes, s, effect)

    def _split(self, boxes: _Boxes, rows: np.ndarray, s: np.ndarray) -> None:
        """Rule collision resolution: min-cut each box in ``rows`` so that it no longer contains ``s``.

        The first cut is the thesis's: across the box's longest axis at ``s``'s value, keeping the parts below and
        above (empty parts discarded). With ``carve`` (the default) the slab through ``s`` that this cut leaves
        is not dropped but cut again the same way, across its longest axis, until only the point ``s`` is left
        -- so the box loses exactly ``s`` and keeps covering every other state it covered.
        """
        sc, bits = s[self._cont], self._bits(s)
        nc = len(self._cont)
        parts = {name: [] for name in ("lo", "hi", "mask", "effect", "count", "seen", "ids")}
        for r in rows:
            lo, hi, mask = boxes.lo[r].copy(), boxes.hi[r].copy(), boxes.mask[r].copy()
            pieces = []
            while True:
                # The "length" of an axis is how many values it admits; the cut goes across the longest.
                sizes = np.concatenate([hi - lo + 1, _popcount(mask)])
                d = int(np.argmax(sizes))
                if sizes[d] <= 1:
                    break                                   # what is left is the point s: discarded
                if d < nc:
                    if lo[d] <= sc[d] - 1:                  # the part below s (empty parts are not kept)
                        below = hi.copy()
                        below[d] = sc[d] - 1
                        pieces.append((lo.copy(), below, mask.copy()))
                    if sc[d] + 1 <= hi[d]:                  # the part above s
                        above = lo.copy()
                        above[d] = sc[d] + 1
                        pieces.append((above, hi.copy(), mask.copy()))
                    lo[d] = hi[d] = sc[d]                   # the slab through s
                else:
                    rest = mask.copy()
                    rest[d - nc] &= ~bits[d - nc]
                    pieces.append((lo.copy(), hi.copy(), rest))
                    mask[d - nc] = bits[d - nc]
                if not self.carve:
                    break                                   # the thesis's single cut: the slab is dropped
            for plo, phi, pmask in pieces:
                parts["lo"].append(plo)
                parts["hi"].append(phi)
                parts["mask"].append(pmask)
                parts["effect"].append(boxes.effect[r])
                parts["count"].append(boxes.count[r])       # the parts inherit the support of the whole
                parts["seen"].append(False)
                parts["ids"].append(self._next_id)
                self._next_id += 1
        keep = np.ones(len(boxes), bool)
        keep[rows] = False
        boxes.keep(keep, reindex=False)
        if parts["lo"]:
            k = len(parts["lo"])
            boxes.append(np.array(parts["lo"], np.int64).reshape(k, nc),
                         np.array(parts["hi"], np.int64).reshape(k, nc),
                         np.array(parts["mask"], np.uint64).reshape(k, len(self._cat)),
                         np.array(parts["effect"], np.int64), np.array(parts["count"], np.int64),
                         np.array(parts["seen"], bool), np.array(parts["ids"], np.int64), reindex=False)
        boxes.rebuild()

    # ------------------------------------------------------------------ inspection

    @property
    def num_boxes(self) -> int:
        """Rows (AABIs) in the model, over all actions."""
        return sum(len(b) for b in self._boxes)

    def __len__(self) -> int:
        return self.num_boxes

    @property
    def num_rules(self) -> int:
        """Thesis rules: distinct (action, effect) pairs, each with one or more AABIs."""
        return sum(len(np.unique(b.effect, axis=0)) for b in self._boxes if len(b))

    def rule_ids(self) -> list[int]:
        """Ids of all boxes, by action then age; an id is stable while its box exists (relaxation keeps it)."""
        return [int(i) for b in self._boxes for i in b.ids]

    def _find(self, rule_id: int) -> tuple[int, int]:
        for a, b in enumerate(self._boxes):
            hit = np.flatnonzero(b.ids == rule_id)
            if len(hit):
                return a, int(hit[0])
        raise KeyError(f"no rule with id {rule_id}")

    def overlapping_pairs(self) -> list[tuple[int, int]]:
        """Id pairs of same-action boxes with different effects that overlap, identical boxes excluded.

        Empty by the model's invariant; tests and debugging use it.
        """
        pairs = []
        for b in self._boxes:
            if len(b) < 2:
                continue
            over = ((b.lo[:, None] <= b.hi[None]) & (b.lo[None] <= b.hi[:, None])).all(axis=2)
            over &= (b.mask[:, None] & b.mask[None]).all(axis=2)
            differ = ~(b.effect[:, None] == b.effect[None]).all(axis=2)
            same_box = ((b.lo[:, None] == b.lo[None]).all(axis=2) & (b.hi[:, None] == b.hi[None]).all(axis=2)
                        & (b.mask[:, None] == b.mask[None]).all(axis=2))
            for i, j in zip(*np.nonzero(np.triu(over & differ & ~same_box, 1))):
                pairs.append((int(b.ids[i]), int(b.ids[j])))
        return pairs

    def describe_rule(self, rule_id: int, feature_names: Sequence[str] | None = None,
                      action_names: Sequence[str] | None = None,
                      value_name: Callable[[str, int], str] | None = None) -> str:
        """One box as ``IF <precondition> AND action = <a> THEN Δ <feature> = <±d> ...``.

        Features whose precondition spans everything any box of the model admits are left out; ``value_name``
        renders categorical values (e.g. :func:`novgrid_value_name`).
        """
        names = tuple(feature_names) if feature_names is not None else self.feature_names
        a, r = self._find(rule_id)
        b = self._boxes[a]
        occupied = [x for x in self._boxes if len(x)]
        all_lo = np.min([x.lo.min(axis=0) for x in occupied], axis=0)
        all_hi = np.max([x.hi.max(axis=0) for x in occupied], axis=0)
        all_mask = np.bitwise_or.reduce([np.bitwise_or.reduce(x.mask, axis=0) for x in occupied], axis=0)
        value_name = value_name or (lambda feature, v: str(v))
        terms = []
        for j in range(self.num_features):
            if self.categorical[j]:
                k = int(np.searchsorted(self._cat, j))
                if b.mask[r, k] == all_mask[k]:
                    continue
                values = [v - 1 for v in range(MAX_CATEGORY + 2) if int(b.mask[r, k]) >> v & 1]
                terms.append(f"{names[j]} ∈ {{{', '.join(value_name(names[j], v) for v in values)}}}")
            else:
                k = int(np.searchsorted(self._cont, j))
                lo, hi = int(b.lo[r, k]), int(b.hi[r, k])
                if lo == all_lo[k] and hi == all_hi[k]:
                    continue
                terms.append(f"{names[j]} = {lo}" if lo == hi else f"{names[j]} ∈ [{lo}, {hi}]")
        action = action_names[a] if action_names is not None else str(a)
        effects = [f"Δ {names[j]} = {int(d):+d}" for j, d in enumerate(b.effect[r]) if d]
        return (f"IF {' AND '.join(terms + [f'action = {action}'])} THEN "
                f"{' AND '.join(effects) or 'no change'}  (support {int(b.count[r])})")

    # ------------------------------------------------------------------ persistence and equality

    def _arrays(self) -> dict[str, np.ndarray]:
        cat = lambda name: np.concatenate([getattr(b, name) for b in self._boxes])  # noqa: E731
        return {"format": np.array(_FORMAT), "num_features": np.array(self.num_features),
                "num_actions": np.array(self.num_actions), "stochastic": np.array(self.stochastic),
                "next_id": np.array(self._next_id), "categorical": self.categorical,
                "feature_names": np.array(self.feature_names, dtype=str),
                "action": np.concatenate([np.full(len(b), a, np.int64) for a, b in enumerate(self._boxes)]),
                **{name: cat(name) for name in ("lo", "hi", "mask", "effect", "count", "seen", "ids")}}

    def save(self, path) -> None:
        """Write the model to ``path`` (``.npz``, plain arrays, no pickle)."""
        with open(path, "wb") as f:   # a file object, so numpy does not append ".npz" to the name
            np.savez(f, **self._arrays())

    @classmethod
    def load(cls, path, cache_size: int = 200_000) -> "RuleModel":
        """Read a model written by :meth:`save`; it equals the saved one."""
        with np.load(Path(path), allow_pickle=False) as z:
            if int(z["format"]) != _FORMAT:
                raise ValueError(f"{path}: rule model format {int(z['format'])}, this code reads {_FORMAT}")
            model = cls(int(z["num_features"]), int(z["num_actions"]), z["categorical"],
                        feature_names=[str(n) for n in z["feature_names"]], stochastic=bool(z["stochastic"]),
                        cache_size=cache_size)
            model._next_id = int(z["next_id"])
            for a, b in enumerate(model._boxes):
                rows = z["action"] == a
                b.append(*(z[name][rows] for name in ("lo", "hi", "mask", "effect", "count", "seen", "ids")))
        return model

    def equals(self, other: "RuleModel") -> bool:
        """Same configuration and the same boxes, in the same order, with the same counts and ids."""
        if not isinstance(other, RuleModel):
            return False
        mine, theirs = self._arrays(), other._arrays()
        return all(mine[k].dtype == theirs[k].dtype and np.array_equal(mine[k], theirs[k]) for k in mine)

    def __eq__(self, other) -> bool:
        return self.equals(other) if isinstance(other, RuleModel) else NotImplemented

    __hash__ = None

    def __repr__(self) -> str:
        return (f"RuleModel({self.num_features} features, {self.num_actions} actions, {self.num_rules} rules in "
                f"{self.num_boxes} boxes, stochastic={self.stochastic})")
