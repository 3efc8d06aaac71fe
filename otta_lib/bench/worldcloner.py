"""WorldCloner rule model throughput: ``update`` and ``predict`` on DoorKey-8x8 features, one core.

Transitions come from a seeded random policy on ``DoorKeyChange`` (8x8, never injected). The model is trained on
them pass after pass until a pass changes nothing (*converged*); the first pass is timed per call, so the rate
of updates that change the model (creation, relaxation, collision resolution) is reported apart. On the
converged model, a pass of ``update`` over the same transitions (all the no-change case, which dominates in
steady state), single ``predict`` calls and one ``predict_batch`` are timed -- each with the match memo warm
(states already seen, the steady state) and cold (``cache_size=0``: every call matches against the index).
Rates are the median of ``repeats`` timed passes. Targets: >= 20,000 updates/s and >= 100,000 predictions/s.
"""

from __future__ import annotations

import os
import platform
import time
from collections import Counter
from contextlib import contextmanager

import numpy as np

from otta_lib.agents.worldcloner.rules import RuleModel, UpdateCase
from otta_lib.bench import write_result

UPDATE_TARGET = 20_000
PREDICT_TARGET = 100_000


@contextmanager
def _one_core():
    """Pin this process to one CPU for the block (where the OS allows it)."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before)


def collect(steps: int, seed: int = 0) -> list[tuple[np.ndarray, int, np.ndarray]]:
    """``(features, action, next features)`` of a seeded random policy on DoorKey-8x8 (episodes reset as they end)."""
    from otta_lib.novgrid import make_novgrid_env

    env = make_novgrid_env("DoorKeyChange", size=8, injection_episode=10**9)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, size=steps)
    state, out = env.symbolic_features(), []
    for a in actions.tolist():
        _, _, terminated, truncated, _ = env.step(a)
        nxt = env.symbolic_features()
        out.append((state, a, nxt))
        state = nxt
        if terminated or truncated:
            env.reset()
            state = env.symbolic_features()
    return out, list(env.symbolic_layout.names)


def _rate(fn, n: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return n / float(np.median(times))


def _set_cache(model: RuleModel, size: int) -> None:
    model.cache_size = size
    for boxes in model._boxes:   # forget memoised matches, so "cold" really matches every call
        boxes.cache = {}


def main(out: str = "data/bench/worldcloner.json", steps: int = 20_000, repeats: int = 5,
         max_passes: int = 30) -> int:
    transitions, names = collect(steps)
    states = np.stack([s for s, _, _ in transitions])
    actions = np.array([a for _, a, _ in transitions])
    nexts = np.stack([n for _, _, n in transitions])
    distinct = len({(s.tobytes(), a) for s, a, _ in transitions})

    with _one_core() as core:
        model = RuleModel.for_names(names)
        # First pass, per call: what a learning agent meets (mostly new transitions early on).
        case_time, cases = Counter(), Counter()
        start = time.perf_counter()
        for s, a, n in transitions:
            t0 = time.perf_counter()
            case = model.update(s, a, n)
            case_time[case] += time.perf_counter() - t0
            cases[case] += 1
        first_pass_s = time.perf_counter() - start
        changing = [c for c in cases if c is not UpdateCase.NO_CHANGE]
        passes, converged = 1, cases[UpdateCase.NO_CHANGE] == len(transitions)
        while not converged and passes < max_passes:
            passes += 1
            converged = all([model.update(s, a, n) is UpdateCase.NO_CHANGE for s, a, n in transitions])

        def update_pass():
            for s, a, n in transitions:
                model.update(s, a, n)

        def predict_pass():
            for s, a, _ in transitions:
                model.predict(s, a)

        rates = {}
        for label, size in (("warm", 200_000), ("cold", 0)):
            _set_cache(model, size)
            if label == "warm":
                predict_pass()   # fill the memo, as the training passes had
            rates[f"update_no_change_{label}_per_s"] = _rate(update_pass, len(transitions), repeats)
            rates[f"predict_single_{label}_per_s"] = _rate(predict_pass, len(transitions), repeats)
        _set_cache(model, 200_000)
        rates["predict_batch_per_s"] = _rate(lambda: model.predict_batch(states, actions), len(transitions), repeats)
        batch, known = model.predict_batch(states, actions)
        all_predicted = bool(known.all() and np.array_equal(batch, nexts))

    result = {
        "benchmark": "WorldCloner rule model update/predict throughput, DoorKey-8x8 random-policy features",
        "targets": {"updates_per_s": UPDATE_TARGET, "predictions_per_s": PREDICT_TARGET},
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                    "pinned_core": core, "numpy": np.__version__},
        "transitions": len(transitions), "distinct_state_actions": distinct, "features": len(names),
        "passes_to_converge": passes, "converged": converged, "all_transitions_predicted": all_predicted,
        "boxes": model.num_boxes, "rules": model.num_rules,
        "boxes_per_action": [len(b) for b in model._boxes],
        "first_pass": {"updates_per_s": len(transitions) / first_pass_s,
                       "cases": {c.name: cases[c] for c in UpdateCase},
                       "changing_updates_per_s": (sum(cases[c] for c in changing)
                                                  / max(sum(case_time[c] for c in changing), 1e-12)),
                       "per_case_per_s": {c.name: cases[c] / case_time[c] for c in UpdateCase if cases[c]}},
        "converged_model": rates, "statistic": f"median of {repeats} passes",
    }
    write_result(out, result)

    def verdict(rate, target):
        return "ok" if rate >= target else "BELOW TARGET"

    print(f"{len(transitions)} transitions ({distinct} distinct), converged after {passes} passes: "
          f"{model.num_rules} rules in {model.num_boxes} boxes; all predicted: {all_predicted}")
    fp = result["first_pass"]
    print(f"first pass: {fp['updates_per_s']:,.0f} updates/s overall, {fp['changing_updates_per_s']:,.0f}/s for "
          f"the {sum(cases[c] for c in changing)} that changed the model ({fp['cases']})")
    print(f"{'converged model':32s} {'per s':>12s} {'target':>9s}")
    for key, rate in rates.items():
        target = UPDATE_TARGET if key.startswith("update") else PREDICT_TARGET
        print(f"{key:32s} {rate:12,.0f} {target:9,d} {verdict(rate, target)}")
    print(f"written to {out}")
    return 0
