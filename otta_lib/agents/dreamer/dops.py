"""Dual Objective Priority Sampling (thesis ch. 5, Algorithm 5.2): what DOPS changes in DreamerV3.

* World-model batches are a mixture of Curious Replay (:mod:`.curious_replay`) and uniform samples in exact counts
  (80 / 20 by default): :class:`DOPSSelector`, which also keeps, per replayed row, the TD priority the behaviour
  split last wrote back for the imagined trajectory that started there (the author's code never wrote it back, so
  its split sorted zeros).
* Behaviour learning imagines from every start state of that batch and splits the trajectories by TD error:
  :class:`DOPSSplit` (the actor on the lowest, the critic on the highest, overlapping on W / (2 - W)).
* The critic learns with the Huber loss of eq. 5.2 (``DreamerConfig.critic_loss = "huber"``, the ``dops`` agent's
  default; DreamerV3's two-hot NLL stays for the ablation).

Cost: one Curious-Replay draw and write-back (O(B·T log N)) and one sort of the B·T trajectories (O(BT log BT))
per update.

What the mechanism does in a run -- the post-novelty share of the world-model batches, the |δ| of the actor's and
the critic's trajectories and their overlap, the visits of replayed steps by age -- is recorded by
:mod:`.diagnostics` (every ``dops`` run records it).
"""

from __future__ import annotations

import numpy as np
import torch

from otta_lib.agents.dreamer.behaviour import ImaginedBatch
from otta_lib.agents.dreamer.replay import MixtureSelector


def trajectory_td_error(batch: ImaginedBatch) -> torch.Tensor:
    """Each imagined trajectory's TD error, (N,): the mean over its horizon of the discount-weighted
    |R^λ_t - v(s_t)| (the thesis's δ_TD of a trajectory, eq. "background:td", from the values it bootstrapped)."""
    return (batch.weights * (batch.returns.detach() - batch.values[:-1]).abs()).mean(0)


class DOPSSplit:
    """Dual Objective Priority Sampling's behaviour split (thesis Algorithm 5.2): the actor learns on the k·N
    trajectories of lowest TD priority, the critic on the k·N of highest, k = 1 / (2 - W), so the two overlap on
    W / (2 - W) of the batch; the TD priority ``max(|δ|^α, 1)`` (eq. 5.3's numerator) of every trajectory goes back
    to the replay selector as ``"td_priority"``, for the step it started from.

    The sort is by |δ| itself: ``max(|δ|^α, 1)`` is monotone in |δ| but flat below 1, and on tasks whose returns
    are below 1 (NovGrid's) every trajectory's priority is 1, which would make min-k and max-k the batch's index
    order. The order among trajectories whose priority is above 1 is the same either way.
    """

    def __init__(self, overlap: float = 0.5, alpha: float = 0.7):
        if not 0.0 <= overlap <= 1.0:
            raise ValueError(f"DOPS overlap W = {overlap!r} must be in [0, 1]")
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"DOPS alpha = {alpha!r} must be in (0, 1]")
        self.overlap, self.alpha = float(overlap), float(alpha)

    def sizes(self, n: int) -> int:
        """k·N, the size of each of the actor's and the critic's batches."""
        return max(1, min(n, round(n / (2.0 - self.overlap))))

    def __call__(self, batch: ImaginedBatch):
        td = trajectory_td_error(batch)
        order = torch.argsort(td, stable=True)
        k = self.sizes(batch.size)
        priority = torch.clamp(td ** self.alpha, min=1.0)
        return batch.take(order[:k]), batch.take(order[-k:]), {"td_priority": priority.double().numpy()}



class DOPSSelector(MixtureSelector):
    """:class:`~.replay.MixtureSelector` of its ``selectors`` in ``counts`` that also records, for every replayed
    row (``size`` flat rows), the ``"td_priority"`` the split sent back (``td_priority``, 0 until first written)."""

    def __init__(self, selectors, counts, size: int):
        super().__init__(selectors, counts)
        self.td_priority = np.zeros(size, dtype=np.float64)

    def update(self, indices, feedback):
        if "td_priority" not in feedback:
            raise ValueError(f"DOPS needs its split's 'td_priority' feedback, got {sorted(feedback)}")
        self.td_priority[np.asarray(feedback["rows"]).ravel()] = np.asarray(feedback["td_priority"]).ravel()
        super().update(indices, feedback)

    def on_write(self, flat_rows):
        self.td_priority[np.asarray(flat_rows)] = 0.0
        super().on_write(flat_rows)

    def state_dict(self):
        return {"parts": super().state_dict(), "td_priority": self.td_priority.copy()}

    def load_state_dict(self, state):
        super().load_state_dict(state["parts"])
        self.td_priority[...] = state["td_priority"]
