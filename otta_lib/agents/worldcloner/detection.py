"""WorldCloner's novelty detector (Chapter 6, § Novelty Detection): two heuristics over prediction outcomes.

It watches, step by step, what the rule model predicted for ``(s, a)`` and what the environment did, and fires
when

1. **one rule is violated ``n`` consecutive times** -- its state and action preconditions matched but the
   observed next state differs from its effect, ``n`` times in a row for that rule (a correct prediction by the
   rule resets its count); or
2. **one state fails prediction on more than ``n`` consecutive visits** -- every one of more than ``n`` visits
   in a row to the same state ended in a wrong or missing prediction (a correct prediction there resets it).

The thesis uses ``n = 2``. The detector knows nothing about the model's internals: the caller passes the id of
the rule that matched (``None`` when no rule did) and the prediction (``None`` when the model has none).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RULE_VIOLATED = "rule violated n consecutive times"
STATE_FAILED = "state failed prediction on more than n consecutive visits"


@dataclass
class NoveltyDetector:
    """Counts consecutive rule violations and per-state prediction failures; see the module docstring."""

    n: int = 2
    _violations: dict = field(default_factory=dict, repr=False)
    _state_failures: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"NoveltyDetector needs n >= 1 (an int), got n={self.n!r}")

    def observe(self, state, rule_id: int | None, predicted, next_state) -> str | None:
        """Record one transition's outcome; return the heuristic that fired (a reason string) or ``None``."""
        next_state = np.asarray(next_state)
        correct = predicted is not None and np.array_equal(np.asarray(predicted), next_state)
        reason = None
        if rule_id is not None:
            count = 0 if correct else self._violations.get(rule_id, 0) + 1
            self._violations[rule_id] = count
            if count >= self.n:
                reason = RULE_VIOLATED
        key = np.asarray(state).tobytes()
        count = 0 if correct else self._state_failures.get(key, 0) + 1
        self._state_failures[key] = count
        if count > self.n and reason is None:
            reason = STATE_FAILED
        return reason

    def reset(self) -> None:
        """Forget all counts (after a detection, when the model learns again)."""
        self._violations.clear()
        self._state_failures.clear()
