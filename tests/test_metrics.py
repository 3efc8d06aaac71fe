"""OTTA metrics against hand-computed values on synthetic curves, the undefined cases, bad input, and
property tests: invariance to row order and to shifting the whole run in time."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from otta_lib import metrics as M

L = 10  # episode length of the synthetic runs


def make_table(pre, post, *, length=L, updates_per_episode=2, update_every=1, evals=(), post_phase="post"):
    """One run: training episodes with returns ``pre`` then ``post``, each ``length`` steps; cumulative
    ``policy_updates`` grows by ``updates_per_episode`` every ``update_every`` episodes. ``evals`` are
    (after_training_episode_index, phase, mode, returns) batches logged at that episode's env_step."""
    rows, step, updates = [], 0, 0
    for i, (phase, r) in enumerate([("pre", r) for r in pre] + [(post_phase, r) for r in post]):
        step += length
        if (i + 1) % update_every == 0:
            updates += updates_per_episode
        rows.append(dict(episode=i, env_step=step, phase=phase, ret=float(r), length=length,
                         policy_updates=updates, eval=False, eval_mode=""))
    train = pd.DataFrame(rows)
    ev_rows = []
    for k, (after, phase, mode, rets) in enumerate(evals):
        src = train.iloc[after]
        for j, r in enumerate(rets):
            ev_rows.append(dict(episode=10_000 + 100 * k + j, env_step=src.env_step, phase=phase, ret=float(r),
                                length=length, policy_updates=src.policy_updates, eval=True, eval_mode=mode))
    table = pd.concat([train, pd.DataFrame(ev_rows)], ignore_index=True) if ev_rows else train
    for col, val in dict(run_id="r0", experiment="x", env_id="NovGrid/DoorKey", novelty="DoorKeyChange",
                         agent="ppo", seed=0, scale="smoke", wall_s=0.0).items():
        table[col] = val
    return table


# pre: 10 failures then 10 successes; post: 5 failures then 25 successes
PRE = [0.0] * 10 + [1.0] * 10
POST = [0.0] * 5 + [1.0] * 25


@pytest.fixture
def run():
    return make_table(PRE, POST)


# ---------------------------------------------------------------------------------------------- hand-computed


def test_injection_step_is_end_of_last_pre_training_episode(run):
    assert M.injection_step(run) == 200  # 20 pre episodes x 10 steps


def test_a_run_read_within_a_shorter_post_novelty_horizon_reads_as_the_shorter_run():
    """Over the first 100 post-novelty steps (10 episodes: 5 failures, 5 successes) the run has not yet reached
    its final asymptote; read over its whole 300 steps it has. The shortened table is the shorter run's."""
    long = make_table(PRE, POST, evals=[(19, "post", "stochastic", [0.0]), (34, "post", "stochastic", [1.0])])
    injection = 200
    short = M.within_post_steps(long, 100, injection_step=injection)
    assert short["env_step"].max() == injection + 100 and len(short) == 20 + 10 + 1   # the later evaluation dropped
    pd.testing.assert_frame_equal(short.reset_index(drop=True),
                                  make_table(PRE, POST[:10], evals=[(19, "post", "stochastic", [0.0])]))
    assert M.asymptotic_performance(short, last_n=10) == 0.5 and M.asymptotic_performance(long, last_n=10) == 1.0
    assert M.within_post_steps(long, 10**6, injection_step=injection).equals(long)
    with pytest.raises(ValueError, match="post_steps must be an integer >= 1, got 0"):
        M.within_post_steps(long, 0, injection_step=injection)
    with pytest.raises(ValueError, match="injection_step must be a finite number"):
        M.within_post_steps(long, 100, injection_step=float("nan"))
    with pytest.raises(ValueError, match="no episode of the run ends within 5 env steps after the injection at 200"):
        M.within_post_steps(long, 5, injection_step=injection)


def test_adaptive_efficiency_trailing_window(run):
    # Asymptote = 1.0, level 0.95: the trailing 10-episode mean is 1.0 first at post episode 15 (episodes
    # 6..15 all successes), which ends at 200 + 15*10 = 350. A centred window would stop 5 episodes early.
    assert M.adaptive_efficiency(run) == 150
    # with a 1-episode window it is the first success, post episode 6
    assert M.adaptive_efficiency(run, window=1) == 60
    # min_periods=1 lets the partial (expanding) window count: after 5 failures it stays below 0.95 until the
    # 10-window holds successes only, so the answer is the same here
    assert M.adaptive_efficiency(run, min_periods=1) == 150
    # ... but it does change the answer when the very first episodes succeed
    lucky = make_table(PRE, [1.0] + [0.0] * 9 + [1.0] * 20)
    assert M.adaptive_efficiency(lucky, min_periods=1) == 10
    assert M.adaptive_efficiency(lucky) == 200


def test_update_efficiency(run):
    # 2 updates per episode: 40 at injection, 70 at post episode 15
    assert M.update_efficiency(run) == 30


def test_convergence_efficiency(run):
    # pre curve: trailing mean reaches 0.95 at pre episode 20 (env_step 200), run starts at 0
    assert M.convergence_efficiency(run) == 200
    assert M.convergence_efficiency(run, window=1) == 110


def test_asymptotic_and_baseline(run):
    assert M.asymptotic_performance(run) == 1.0
    assert M.asymptotic_performance(run, baseline=0.25) == 0.75
    assert M.asymptotic_performance(run, phase="pre", last_n=20) == 0.5


def test_transfer_auc_eq_4_1(run):
    # equal episode lengths: steps and episodes weigh alike. 1/2 (source plateau 1.0 + 25/30 post successes)
    assert M.transfer_auc(run, weighting="steps") == pytest.approx(0.5 * (1.0 + 25 / 30))
    assert M.transfer_auc(run, weighting="episodes") == pytest.approx(0.5 * (1.0 + 25 / 30))
    # a source alternating 0/1: the plateau (mean of the last 10) is 0.5 whatever the smoothing window
    t = make_table([0, 1] * 10, POST)
    assert M.transfer_auc(t, weighting="steps") == pytest.approx(0.5 * (0.5 + 25 / 30))
    assert M.transfer_auc(t, window=1, weighting="steps") == pytest.approx(0.5 * (0.5 + 25 / 30))
    # the older reading, the maximum of the smoothed source curve, stays available
    legacy = dict(source_level="max_smoothed", weighting="episodes")
    assert M.transfer_auc(t, **legacy) == pytest.approx(0.5 * (0.5 + 25 / 30))
    assert M.transfer_auc(t, window=1, **legacy) == pytest.approx(0.5 * (1.0 + 25 / 30))


def test_one_shot(run):
    assert M.one_shot_performance(run) == 0.0  # second post episode
    assert M.one_shot_performance(run, after_episodes=5) == 1.0  # sixth post episode
    t = make_table(PRE, POST, evals=[(20, "post", "deterministic", [0.2, 0.4])])  # after first post episode
    assert M.one_shot_performance(t, episodes="eval") == pytest.approx(0.3)


def test_resilience_train_fallback():
    # updates after episodes 3, 7, ..., 19, 23: post episodes 20-22 still run the pre-novelty policy, so
    # Q = mean(0.3, 0.6, 0.0) = 0.3 and P = 1.0 (max of the 10-episode mean before injection)
    t = make_table(PRE, [0.3, 0.6, 0.0] + [1.0] * 27, update_every=4)
    assert M.resilience(t) == pytest.approx(0.7)
    assert M.resilience(t, max_episodes=2) == pytest.approx(1.0 - 0.45)
    # updates after every episode: only the first post episode is (nearly) unadapted
    t = make_table(PRE, [0.3, 0.6] + [1.0] * 28)
    assert M.resilience(t) == pytest.approx(0.7)


def test_resilience_prefers_pre_novelty_eval_in_post_env():
    t = make_table(PRE, POST, evals=[(19, "pre", "deterministic", [1.0, 1.0]),
                                     (19, "post", "deterministic", [0.1, 0.3])])
    assert M.resilience(t) == pytest.approx(1.0 - 0.2)
    assert M.resilience(t, no_adapt="train") == pytest.approx(1.0 - 0.0)
    # an eval batch run after post-novelty updates is not "without adaptation": auto falls back to training
    t = make_table(PRE, POST, evals=[(25, "post", "deterministic", [0.1, 0.3])])
    assert M.resilience(t) == pytest.approx(1.0)
    assert math.isnan(M.resilience(t, no_adapt="eval"))


def test_converged_and_adaptive_frequency(run):
    assert M.converged(run, "pre") is True
    assert M.converged(run, "post") is True
    bad_source = make_table([0.5] * 20, POST)
    bad_target = make_table(PRE, [0.0] * 30)
    assert M.converged(bad_source, "pre") is False
    assert M.converged(bad_source, "pre", 0.5) is True
    assert M.converged(make_table([500.0] * 20, POST), "pre", 0.9, reference=1000) is False
    tables = [run, bad_source, bad_target, make_table(PRE, POST)]
    # source-converged: run, bad_target, copy -> 2 of 3 converge on the target
    assert M.adaptive_frequency(tables) == pytest.approx(2 / 3)
    # one long table with run_id works the same
    long = pd.concat([t.assign(run_id=f"r{i}") for i, t in enumerate(tables)], ignore_index=True)
    assert M.adaptive_frequency(long) == pytest.approx(2 / 3)
    assert math.isnan(M.adaptive_frequency([bad_source]))


def test_eval_curves_need_one_mode():
    evals = [(i, "post", mode, [1.0]) for i in range(20, 50) for mode in ("deterministic", "stochastic")]
    t = make_table(PRE, POST, evals=evals)
    with pytest.raises(ValueError, match="eval_mode"):
        M.asymptotic_performance(t, episodes="eval")
    assert M.asymptotic_performance(t, episodes="eval", eval_mode="stochastic") == 1.0
    with pytest.raises(ValueError, match="'greedy'"):
        M.asymptotic_performance(t, episodes="eval", eval_mode="greedy")
    with pytest.raises(ValueError, match="no evaluation episodes"):
        M.asymptotic_performance(make_table(PRE, POST), episodes="eval")


def test_sequence_of_novelties():
    t = make_table(PRE, POST)
    t2 = make_table([1.0] * 10, [0.0] * 5 + [1.0] * 15, post_phase="post2")
    t2["env_step"] += t["env_step"].max()
    t2["episode"] += t["episode"].max() + 1
    t2["policy_updates"] += t["policy_updates"].max()
    t2["phase"] = t2["phase"].replace({"pre": "post"})
    seq = pd.concat([t, t2], ignore_index=True)
    assert M.injection_step(seq, phase="post2") == 500 + 100
    assert M.adaptive_efficiency(seq, phase="post2") == 150
    with pytest.raises(ValueError, match="phases present"):
        M.adaptive_efficiency(seq, phase="post3")


# ---------------------------------------------------------------------------------------------- undefined cases


def test_never_recovers_is_nan():
    flat = make_table(PRE, [0.0] * 30)  # asymptote 0: "95% of nothing" is undefined, not 0 steps
    for f in (M.adaptive_efficiency, M.update_efficiency):
        assert math.isnan(f(flat))
    assert math.isnan(M.adaptive_efficiency(make_table(PRE, [0.4] * 30), target=0.5))
    # a rising curve whose 10-episode mean never catches up with the mean of its last 2 episodes
    ramp = make_table(PRE, np.arange(30) / 30)
    assert math.isnan(M.adaptive_efficiency(ramp, last_n=2))
    assert not math.isnan(M.adaptive_efficiency(ramp, last_n=10))


def test_no_post_episodes_is_nan():
    t = make_table(PRE, [])
    for f in (M.adaptive_efficiency, M.update_efficiency, M.asymptotic_performance, M.one_shot_performance,
              M.resilience, M.transfer_auc):
        assert math.isnan(f(t)), f.__name__
    assert M.convergence_efficiency(t) == 200
    with pytest.raises(ValueError, match="no post-novelty episodes"):
        M.injection_step(t)
    with pytest.raises(ValueError, match="needs at least last_n=10"):
        M.converged(t, "post")
    summary = M.run_summary(t)
    assert summary["converged_target"] is None and summary["converged_source"] is True


def test_too_short_is_nan():
    t = make_table(PRE, [1.0] * 5)
    assert math.isnan(M.asymptotic_performance(t))
    assert math.isnan(M.adaptive_efficiency(t))
    assert M.adaptive_efficiency(t, last_n=5, window=5) == 50


# ---------------------------------------------------------------------------------------------- bad input


def test_nan_return_is_an_error(run):
    run.loc[3, "ret"] = np.nan
    with pytest.raises(ValueError, match=r"column 'ret'.*episodes \[3\]"):
        M.adaptive_efficiency(run)


@pytest.mark.parametrize("col", ["env_step", "ret", "phase", "policy_updates"])
def test_missing_column_is_named(run, col):
    with pytest.raises(ValueError, match=col):
        M.transfer_auc(run.drop(columns=[col]))


@pytest.mark.parametrize(
    "kwargs, name",
    [(dict(window=0), "window"), (dict(window=2.5), "window"), (dict(threshold=0.0), "threshold"),
     (dict(threshold=1.5), "threshold"), (dict(last_n=0), "last_n"), (dict(episodes="all"), "episodes"),
     (dict(min_periods=20), "min_periods"), (dict(baseline=float("nan")), "baseline"),
     (dict(injection_step=float("inf")), "injection_step")],
)
def test_bad_keyword_is_named(run, kwargs, name):
    with pytest.raises(ValueError, match=name):
        M.adaptive_efficiency(run, **kwargs)


def test_other_bad_input(run):
    with pytest.raises(ValueError, match="run_id"):
        M.transfer_auc(pd.concat([run, run.assign(run_id="r1")]))
    with pytest.raises(ValueError, match="empty"):
        M.transfer_auc(run.iloc[:0])
    with pytest.raises(ValueError, match="'eval'"):
        M.transfer_auc(run.assign(eval="yes"))
    with pytest.raises(ValueError, match="env_step"):
        M.transfer_auc(run.assign(env_step=-run["env_step"]))
    with pytest.raises(ValueError, match="threshold"):
        M.converged(run, "pre", 2.0)
    with pytest.raises(TypeError):
        M.transfer_auc(run.to_dict())


def test_table_without_eval_columns(run):
    assert M.adaptive_efficiency(run.drop(columns=["eval", "eval_mode"])) == 150


# ---------------------------------------------------------------------------------------------- properties


def _same(a: dict, b: dict) -> bool:
    """Exact equality, NaN equal to NaN: sorting makes the computation itself identical."""
    def nan(v):
        return isinstance(v, float) and math.isnan(v)
    return a.keys() == b.keys() and all((nan(a[k]) and nan(b[k])) or a[k] == b[k] for k in a)


returns = st.lists(st.sampled_from([0.0, 0.25, 0.5, 0.75, 0.9, 1.0]), min_size=1, max_size=30)


@st.composite
def runs(draw):
    pre, post = draw(returns), draw(st.lists(st.sampled_from([0.0, 0.5, 0.9, 1.0]), max_size=30))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    t = make_table(pre, post, update_every=draw(st.integers(1, 4)))
    t["length"] = rng.integers(1, 20, size=len(t))
    t["env_step"] = np.cumsum(t["length"])
    n = len(t)
    eval_at = sorted(set(rng.integers(0, n, size=draw(st.integers(0, 4))).tolist()))
    evs = [t.iloc[i].to_dict() | dict(episode=10_000 + 10 * k + j, eval=True, eval_mode="deterministic",
                                      ret=float(rng.choice([0.0, 0.5, 1.0])))
           for k, i in enumerate(eval_at) for j in range(2)]
    return pd.concat([t, pd.DataFrame(evs)], ignore_index=True) if evs else t


def _summary(t):
    out = M.run_summary(t, window=3, last_n=3)
    out["eval_one_shot"] = (M.one_shot_performance(t, episodes="eval") if t["eval"].any() and (t["phase"] == "post").any()
                            else math.nan)
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(runs(), st.randoms(use_true_random=False))
def test_invariant_to_row_order(t, rnd):
    perm = list(range(len(t)))
    rnd.shuffle(perm)
    assert _same(_summary(t), _summary(t.iloc[perm].reset_index(drop=True)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(runs(), st.integers(0, 10**9), st.integers(0, 10**6), st.integers(0, 10**6))
def test_invariant_to_time_shift(t, dstep, depisode, dupdates):
    shifted = t.assign(env_step=t["env_step"] + dstep, episode=t["episode"] + depisode,
                       policy_updates=t["policy_updates"] + dupdates)
    assert _same(_summary(t), _summary(shifted))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(runs(), st.randoms(use_true_random=False))
def test_prepared_table_gives_every_metric_the_same_value(t, rnd):
    perm = list(range(len(t)))
    rnd.shuffle(perm)
    shuffled = t.iloc[perm].reset_index(drop=True)
    prepared = M.prepare(shuffled)
    assert _same(_summary(shuffled), _summary(prepared))
    # the order of pandas' stable sort by the same keys
    expected = shuffled.assign(eval=shuffled["eval"].astype(bool)).sort_values(
        ["eval", "env_step", "episode", "ret"], kind="mergesort")
    assert prepared["episode"].tolist() == expected["episode"].tolist()
    assert prepared["ret"].tolist() == expected["ret"].tolist()
    assert M.prepare(prepared) is prepared


def test_a_prepared_mark_holds_only_for_the_frame_it_was_set_on(run):
    prepared = M.prepare(run)
    assert M.prepare(run) is not prepared  # the caller's raw frame is never marked
    # a concatenation carries the mark (pandas copies attrs); the per-run check must still fire
    other = M.prepare(run.assign(run_id="r1"))
    with pytest.raises(ValueError, match="holds 2 runs"):
        M.asymptotic_performance(pd.concat([prepared, other]), phase="post")
    broken = prepared.copy()
    broken.loc[3, "ret"] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        M.asymptotic_performance(broken, phase="post")
    with pytest.raises(ValueError, match="missing required column"):
        M.asymptotic_performance(prepared.drop(columns="ret"), phase="post")


def test_converged_names_an_unknown_phase(run):
    with pytest.raises(ValueError, match="'psot' is not in the table"):
        M.converged(run, "psot")


def test_curve_on_grid_reads_the_smoothed_curve_at_each_point():
    import pandas as pd

    from otta_lib.metrics import curve_on_grid
    table = pd.DataFrame({"episode": range(6), "env_step": [10, 20, 30, 40, 50, 60], "phase": ["pre"] * 3 + ["post"] * 3,
                          "ret": [0.0, 1.0, 2.0, 3.0, 4.0, 5.0], "length": 10, "policy_updates": 0, "eval": False})
    values = curve_on_grid(table, [-30, -10, 0, 5, 30], injection_step=30, window=2)
    # before two episodes end: NaN; then the mean of the last two returns at or before the point
    assert np.isnan(values[0]) and values[1] == 0.5 and values[2] == 1.5 and values[3] == 1.5 and values[4] == 4.5


# ---------------------------------------------------------------------------------------------- Tr-AUC weighting


def with_lengths(table, lengths):
    """The same training episodes with these lengths, env_step re-accumulated (training rows only)."""
    t = table.copy()
    t["length"] = lengths
    t["env_step"] = np.cumsum(lengths)
    return t


def long_failure_run():
    """Source: 10 successes of 10 steps (injection at env_step 100). Target: returns 0, 1, 0, 1 with lengths
    10, 10, 40, 10 (the second failure runs to a time limit), ending at env steps 110, 120, 160, 170."""
    return with_lengths(make_table([1.0] * 10, [0.0, 1.0, 0.0, 1.0]), [10] * 10 + [10, 10, 40, 10])


def test_transfer_auc_curve_term_by_hand():
    t = long_failure_run()
    # window 2, restarting at the injection: m = 0 (not (1 + 0) / 2 with the last source episode), 0.5, 0.5,
    # 0.5. Each value holds until the next episode ends: 0 over 110..120, 0.5 over 120..160 and 160..170.
    assert M.transfer_auc(t, window=2) == pytest.approx(0.5 * (1.0 + (0 * 10 + 0.5 * 40 + 0.5 * 10) / 60))
    # window 1 is the raw returns held: the long failure is drawn at the success before it, 1, for 40 steps
    assert M.transfer_auc(t, window=1) == pytest.approx(0.5 * (1.0 + (0 * 10 + 1 * 40 + 0 * 10) / 60))
    # window 10 (default): a mean over the target episodes so far, m = 0, 1/2, 1/3, 1/2
    assert M.transfer_auc(t) == pytest.approx(0.5 * (1.0 + (0 * 10 + 0.5 * 40 + 10 / 3) / 60))
    # defined from the first target episode whatever min_periods says (it is the source curve's, for
    # source_level="max_smoothed")
    assert M.transfer_auc(t, window=2, min_periods=2) == M.transfer_auc(t, window=2)


def test_transfer_auc_default_weighting_is_the_plotted_curve():
    t = long_failure_run()
    assert M.transfer_auc(t) == M.transfer_auc(t, weighting="curve")
    assert M.run_summary(t)["transfer_auc_weighting"] == "curve"
    assert M.run_summary(t)["transfer_auc"] == M.transfer_auc(t)
    assert M.transfer_auc_label() == "Tr-AUC (area under the plotted curve)"


def test_transfer_auc_weightings_differ_on_a_long_failure():
    # per episode the target mean is 2/4; per step (0*10 + 1*10 + 0*40 + 1*10) / 70 = 2/7, the long failure
    # taking 4/7 of the target phase; under the plotted curve (window 2) 25/60
    t = long_failure_run()
    got = {w: M.transfer_auc(t, window=2, weighting=w) for w in M.TRANSFER_AUC_WEIGHTINGS}
    assert got == pytest.approx({"curve": 0.5 * (1.0 + 25 / 60), "steps": 0.5 * (1.0 + 2 / 7),
                                 "episodes": 0.5 * (1.0 + 0.5)})
    # two failures of 40 steps (time limit), then two 10-step successes (ends 140, 180, 190, 200): 0.5 per
    # episode, 0.2 per step, and under the curve 0 until the first success ends, then 0.5 for 10 steps: 5/60
    t = with_lengths(make_table([1.0] * 10, [0.0, 0.0, 1.0, 1.0]), [10] * 10 + [40, 40, 10, 10])
    assert M.transfer_auc(t, last_n=4, window=2) == pytest.approx(0.5 * (1.0 + 5 / 60))
    assert M.transfer_auc(t, last_n=4, weighting="steps") == pytest.approx(0.5 * (1.0 + 0.2))
    assert M.transfer_auc(t, last_n=4, weighting="episodes") == pytest.approx(0.5 * (1.0 + 0.5))


def test_transfer_auc_curve_term_edge_cases():
    # one target episode: the curve is one point, its return
    one = make_table([1.0] * 10, [0.3])
    assert M.transfer_auc(one) == pytest.approx(0.5 * (1.0 + 0.3))
    # target episodes all ending at one step (vector envs): one point, the mean of the window there
    same = make_table([1.0] * 10, [0.2, 0.6])
    same.loc[same["phase"] == "post", "env_step"] = 110
    assert M.transfer_auc(same, window=2) == pytest.approx(0.5 * (1.0 + 0.4))
    assert M.transfer_auc(same, window=1) == pytest.approx(0.5 * (1.0 + 0.6))
    # episodes ending at one step mid-curve: only the last one's value is drawn there
    tied = with_lengths(make_table([1.0] * 10, [0.0, 1.0, 1.0]), [10] * 10 + [10, 10, 10])
    tied.loc[tied["episode"] == 11, "env_step"] = 110  # ends with episode 10, at 110; episode 12 at 130
    assert M.transfer_auc(tied, window=1) == pytest.approx(0.5 * (1.0 + 1.0))
    # no target episodes (a run stopped before the novelty): nan for every weighting
    for w in M.TRANSFER_AUC_WEIGHTINGS:
        assert math.isnan(M.transfer_auc(make_table(PRE, []), weighting=w)), w


def test_transfer_auc_step_weighted_eval_curve():
    # evaluation batches after training episodes 22, 29, 49 (env_step 230, 300, 500; injection at 200): each
    # batch weighs the training steps since the previous one (the first: since the injection): 30, 70, 200
    evals = [(22, "post", "deterministic", [0.0, 0.2]), (29, "post", "deterministic", [0.5, 0.5]),
             (49, "post", "deterministic", [1.0, 1.0]), (19, "pre", "deterministic", [1.0] * 10)]
    t = make_table(PRE, POST, evals=evals)
    expected_t = (30 * 0.1 + 70 * 0.5 + 200 * 1.0) / 300
    assert M.transfer_auc(t, episodes="eval", weighting="steps") == pytest.approx(0.5 * (1.0 + expected_t))
    # the evaluation curve is already a curve of batch means: the plotted curve's area is the same integral
    assert M.transfer_auc(t, episodes="eval") == pytest.approx(0.5 * (1.0 + expected_t))
    assert M.transfer_auc(t, episodes="eval", weighting="episodes") == pytest.approx(0.5 * (1.0 + 3.2 / 6))
    # an explicit injection point moves the first weight: 230 - 210 = 20
    assert M.transfer_auc(t, episodes="eval", injection_step=210) == pytest.approx(
        0.5 * (1.0 + (20 * 0.1 + 70 * 0.5 + 200 * 1.0) / 290))


def test_source_plateau_not_max_of_smoothed_curve():
    # source: 5 failures, 10 successes, 10 episodes at 0.5. The 10-episode trailing mean peaks at 1.0 but the
    # run's plateau (last 10 episodes) is 0.5. Updates only after the last source episode and after post
    # episode 24, so the first 10 post episodes (all 0.2) are the pre-novelty policy in the new env: Q = 0.2.
    pre = [0.0] * 5 + [1.0] * 10 + [0.5] * 10
    t = make_table(pre, [0.2] * 10 + [1.0] * 20, update_every=25)
    assert M.resilience(t) == pytest.approx(0.5 - 0.2)
    assert M.resilience(t, source_level="max_smoothed") == pytest.approx(1.0 - 0.2)
    assert M.resilience(t, last_n=20) == pytest.approx(0.75 - 0.2)
    target = (10 * 0.2 + 20 * 1.0) / 30
    steps = dict(weighting="steps")
    assert M.transfer_auc(t, **steps) == pytest.approx(0.5 * (0.5 + target))
    assert M.transfer_auc(t, source_level="max_smoothed", **steps) == pytest.approx(0.5 * (1.0 + target))
    # a source shorter than last_n has no plateau
    assert math.isnan(M.transfer_auc(t, last_n=26)) and math.isnan(M.resilience(t, last_n=26))
    assert not math.isnan(M.transfer_auc(t, last_n=26, source_level="max_smoothed"))


def test_transfer_auc_label_and_summary_column(run):
    assert M.transfer_auc_label("curve") == "Tr-AUC (area under the plotted curve)"
    assert M.transfer_auc_label("steps") == "Tr-AUC (step-weighted)"
    assert M.transfer_auc_label("episodes") == "Tr-AUC (episode-weighted)"
    rows = pd.DataFrame([M.run_summary(run), M.run_summary(run)])
    assert set(rows["transfer_auc_weighting"]) == {"curve"}
    assert M.transfer_auc_label(rows) == "Tr-AUC (area under the plotted curve)"
    steps = pd.DataFrame([M.run_summary(run, weighting="steps")])
    assert M.transfer_auc_label(steps) == "Tr-AUC (step-weighted)"
    mixed = pd.DataFrame([M.run_summary(run), M.run_summary(run, weighting="episodes")])
    with pytest.raises(ValueError, match="mixes Tr-AUC weightings"):
        M.transfer_auc_label(mixed)
    with pytest.raises(ValueError, match="transfer_auc_weighting"):
        M.transfer_auc_label(mixed.drop(columns="transfer_auc_weighting"))
    with pytest.raises(ValueError, match="weighting"):
        M.transfer_auc_label("step")


# ---------------------------------------------------------------------------------------------- shortcuts

# A shortcut novelty: the old path scores 0.97 before and after the novelty; a shorter path (0.9925) exists
# after it. Updates after the last source episode (index 19) and after post episode 19 (index 39), so the first
# 19 post episodes are played by the pre-novelty policy.
OLD, NEW = 0.97, 0.9925


def shortcut_run(post):
    return make_table([OLD] * 20, post, update_every=20)


def test_no_adaptation_performance():
    t = shortcut_run([0.5] * 5 + [OLD] * 25)
    assert M.no_adaptation_performance(t) == pytest.approx((5 * 0.5 + 5 * OLD) / 10)  # first 10 frozen episodes
    assert M.no_adaptation_performance(t, max_episodes=5) == pytest.approx(0.5)
    assert math.isnan(M.no_adaptation_performance(t, no_adapt="eval"))  # no evaluation at the injection
    # an evaluation batch at the injection, before any update, is preferred by "auto"
    ev = make_table([OLD] * 20, [0.5] * 30, update_every=20, evals=[(19, "post", "stochastic", [0.9, 0.7])])
    assert M.no_adaptation_performance(ev) == pytest.approx(0.8)
    assert M.no_adaptation_performance(ev, no_adapt="train") == pytest.approx(0.5)
    # an agent updating every few steps (A2C): its evaluation at the injection carries an update beyond the last
    # source episode's, made on source data before any post-novelty episode ended; it still reads the old policy
    quick = make_table([OLD] * 20, [0.5] * 30, update_every=1, evals=[(19, "post", "stochastic", [0.9, 0.7])])
    quick.loc[quick["eval"], "policy_updates"] += 1
    assert M.no_adaptation_performance(quick, no_adapt="eval") == pytest.approx(0.8)
    # ... but a first post-novelty evaluation after post-novelty episodes and updates is an adapted policy's
    late = make_table([OLD] * 20, [0.5] * 30, update_every=1, evals=[(24, "post", "stochastic", [0.9, 0.7])])
    assert math.isnan(M.no_adaptation_performance(late, no_adapt="eval"))
    # an agent updating after every episode has no episode of the old policy in the new env
    assert math.isnan(M.no_adaptation_performance(make_table(PRE, POST)))
    assert math.isnan(M.no_adaptation_performance(make_table(PRE, [])))


def test_efficiency_undefined_where_old_solution_meets_threshold():
    # the old path alone: asymptote 0.97, level 0.95 * 0.97; the frozen episodes already score 0.97
    t = shortcut_run([OLD] * 30)
    for f in (M.adaptive_efficiency, M.update_efficiency):
        assert math.isnan(f(t)), f.__name__
    # measured anyway, it is the time to fill the 10-episode window: 100 steps and 0 policy updates
    assert M.adaptive_efficiency(t, old_solution="measure") == 100
    assert M.update_efficiency(t, old_solution="measure") == 0
    # an absolute target above the old path's return is a real adaptation again: the 10-mean reaches 0.99 with
    # 9 shortcut episodes in it (9.7 + 0.0225 k >= 9.9), post episode 19
    assert M.adaptive_efficiency(shortcut_run([OLD] * 10 + [NEW] * 20), target=0.99) == 190
    # frozen episodes below the level (Q = 0.735 < 0.9215): measured as before; 5 + 0.47 k >= 9.215 at k = 9
    # old-path episodes in the window, post episode 14
    t = shortcut_run([0.5] * 5 + [OLD] * 25)
    assert M.adaptive_efficiency(t) == 140
    # only 4 episodes end before the first post-novelty update (updates every 5 episodes): too few to stand for
    # the old policy's smoothed return, so the rule does not apply and the efficiency is measured
    few = make_table([OLD] * 20, [OLD] * 30, update_every=5)
    assert M.no_adaptation_performance(few) == pytest.approx(OLD)  # the plain measure accepts 4
    assert math.isnan(M.no_adaptation_performance(few, min_episodes=10))
    assert M.adaptive_efficiency(few) == 100
    assert M.shortcut_discovery(few)["shortcut_discovered"] is None
    assert M.run_summary(few)["old_solution_meets_threshold"] is None
    assert math.isnan(M.adaptive_efficiency(few, max_episodes=4))  # unless 4 are declared enough
    # the lucky first episode of an agent updating every episode is not the old policy: no rule, measured
    lucky = make_table(PRE, [1.0] + [0.0] * 9 + [1.0] * 20)
    assert M.adaptive_efficiency(lucky, min_periods=1) == 10
    # the check reads an evaluation at the injection when the curve is the evaluation curve
    evals = [(19, "post", "deterministic", [OLD])] + [(i, "post", "deterministic", [OLD]) for i in range(20, 50)]
    t = make_table([OLD] * 20, [0.0] * 30, evals=evals)
    assert math.isnan(M.adaptive_efficiency(t, episodes="eval"))
    # measured, it is when the 10-evaluation window first fills: the 10th batch, after training step 290
    assert M.adaptive_efficiency(t, episodes="eval", old_solution="measure") == 90


def test_shortcut_discovery_hand_computed():
    # 10 episodes on the old path, then the shortcut. The bar is 0.97 * 1.01 = 0.9797; the trailing 10-mean
    # passes it once 5 of its episodes took the shortcut (5 * 0.0225 = 0.1125 > 0.097 > 4 * 0.0225): post
    # episode 15, which ends at 200 + 150.
    t = shortcut_run([OLD] * 10 + [NEW] * 20)
    got = M.shortcut_discovery(t)
    assert got["old_path_return"] == pytest.approx(OLD) and got["target_asymptote"] == pytest.approx(NEW)
    assert got["shortcut_discovered"] is True and got["steps_to_shortcut"] == 150
    assert math.isnan(M.adaptive_efficiency(t))  # the old path met 95% of the new asymptote at once
    # the old path throughout: not discovered, no steps
    stay = M.shortcut_discovery(shortcut_run([OLD] * 30))
    assert stay["shortcut_discovered"] is False and math.isnan(stay["steps_to_shortcut"])
    # sampling noise above the old return is not a shortcut, unless the margin is dropped
    noisy = shortcut_run([OLD] * 10 + [0.975] * 20)
    assert M.shortcut_discovery(noisy)["shortcut_discovered"] is False
    assert M.shortcut_discovery(noisy, margin=0.0)["shortcut_discovered"] is True
    assert M.shortcut_discovery(noisy, margin=0.0)["steps_to_shortcut"] == 110  # first window with one 0.975
    # a stochastic policy that only sharpens on the old path after the novelty (sampled 0.94 at the injection,
    # training return up to 0.96 < the old path's 0.97) finds no shortcut: the injection evaluation's greedy
    # episodes (0.97) are the old path's best, and the bar; the same run with sampled evaluations only would count.
    # old_path_return is that best reading itself (it used to be the sampled 0.94 beside a bar of the best)
    sampled = [(19, "post", "stochastic", [0.94, 0.94])]
    sharpen = make_table([0.94] * 20, [0.94] * 10 + [0.96] * 20, update_every=20,
                         evals=sampled + [(19, "post", "deterministic", [OLD, OLD])])
    got = M.shortcut_discovery(sharpen, eval_mode="stochastic")
    assert got["old_path_return"] == pytest.approx(OLD) and got["shortcut_discovered"] is False
    only_sampled = make_table([0.94] * 20, [0.94] * 10 + [0.96] * 20, update_every=20, evals=sampled)
    assert M.shortcut_discovery(only_sampled, eval_mode="stochastic")["shortcut_discovered"]
    # ... while a real shortcut (0.9925) clears the greedy old path too
    found = make_table([0.94] * 20, [0.94] * 10 + [NEW] * 20, update_every=20,
                       evals=sampled + [(19, "post", "deterministic", [OLD, OLD])])
    assert M.shortcut_discovery(found, eval_mode="stochastic")["shortcut_discovered"] is True
    # a run that never learned the source "discovers" anything: why stats reads it on source-converged runs
    naive = make_table([0.0] * 20, [0.0] * 10 + [NEW] * 20, update_every=20)
    assert M.shortcut_discovery(naive)["shortcut_discovered"] is True
    # undefined: no old-policy episode in the new env, or a target phase shorter than last_n
    assert M.shortcut_discovery(make_table(PRE, POST))["shortcut_discovered"] is None
    short = M.shortcut_discovery(shortcut_run([NEW] * 5))
    assert short["shortcut_discovered"] is None and math.isnan(short["target_asymptote"])
    assert M.shortcut_discovery(make_table(PRE, []))["shortcut_discovered"] is None


def lavaproof_ppo_seed1_like():
    """LavaProof PPO seed 1 of the shipped exploration study, in miniature: the old policy's greedy evaluation at
    the injection scores the old path's 0.97, its sampled training episodes before the first post-novelty update
    about 0.956, and it ends on the old path (every late episode exactly 0.97): it found no shortcut."""
    return make_table([0.97] * 20, [0.9565] * 10 + [0.97] * 20, update_every=20,
                      evals=[(19, "post", "deterministic", [0.97] * 5),
                             (19, "post", "stochastic", [0.955, 0.9625, 0.965, 0.965, 0.955])])


def test_old_path_return_is_the_best_reading_of_the_old_policy():
    t = lavaproof_ppo_seed1_like()
    # the evaluation at the injection, best over its modes (greedy 0.97 above sampled 0.9605)
    assert M.old_path_return(t) == pytest.approx(0.97)
    # no evaluation at the injection: the first 10 frozen training episodes
    assert M.old_path_return(shortcut_run([0.5] * 5 + [OLD] * 25)) == pytest.approx((5 * 0.5 + 5 * OLD) / 10)
    # an evaluation after post-novelty updates is an adapted policy's: the frozen training episodes instead
    late = make_table([OLD] * 20, [0.9] * 10 + [OLD] * 20, update_every=5, evals=[(25, "post", "deterministic", [1.0])])
    assert math.isnan(M.old_path_return(late))  # and only 4 frozen training episodes: too few to read
    assert M.old_path_return(late, max_episodes=4) == pytest.approx(0.9)
    assert math.isnan(M.old_path_return(make_table(PRE, [])))  # no target phase


def test_a_run_that_stays_on_the_old_path_finds_no_shortcut_whoever_asks():
    # LavaProof PPO seed 1 counted as a discovery when notebook 02 asked with no_adapt="train": its sampled
    # training episodes (0.9565) put the bar at 0.966, below the old path's own 0.97 that it then sharpened onto
    t = lavaproof_ppo_seed1_like()
    got = M.shortcut_discovery(t)
    assert got["old_path_return"] == pytest.approx(0.97)
    assert got["shortcut_discovered"] is False and math.isnan(got["steps_to_shortcut"])
    assert M.run_summary(t, eval_mode="stochastic")["shortcut_discovered"] is False
    assert M.run_summary(t, eval_mode="stochastic", no_adapt="train")["shortcut_discovered"] is False
    # ... and no caller can choose a lower reading of the old path
    with pytest.raises(TypeError, match="no_adapt"):
        M.shortcut_discovery(t, no_adapt="train")


def test_adaptive_frequency_leaves_out_old_solutions_that_already_converge(run):
    shortcut = shortcut_run([OLD] * 30)          # converged on the target without adapting
    failed = make_table(PRE, [0.0] * 30)         # source-converged, never converges on the target
    assert M.adaptive_frequency([run, failed, shortcut]) == pytest.approx(1 / 2)
    assert M.adaptive_frequency([run, failed, shortcut], old_solution="measure") == pytest.approx(2 / 3)
    assert math.isnan(M.adaptive_frequency([shortcut, shortcut]))
    assert M.adaptive_frequency([shortcut], old_solution="measure") == 1.0


def test_run_summary_reports_shortcut_and_old_solution():
    s = M.run_summary(shortcut_run([OLD] * 10 + [NEW] * 20), weighting="steps")
    assert s["transfer_auc_weighting"] == "steps"
    assert s["source_asymptote"] == pytest.approx(OLD)
    assert s["no_adaptation_performance"] == pytest.approx(OLD)
    assert s["old_solution_meets_threshold"] is True and s["old_solution_converged"] is True
    assert s["shortcut_discovered"] is True and s["steps_to_shortcut"] == 150
    assert math.isnan(s["adaptive_efficiency"]) and math.isnan(s["update_efficiency"])
    assert M.run_summary(shortcut_run([OLD] * 10 + [NEW] * 20), old_solution="measure")["adaptive_efficiency"] == 100
    assert s["transfer_auc"] == pytest.approx(0.5 * (OLD + (10 * OLD + 20 * NEW) / 30))
    s = M.run_summary(make_table(PRE, POST))  # updates every episode: nothing to read the old solution from
    assert s["old_solution_meets_threshold"] is None and s["shortcut_discovered"] is None
    assert s["adaptive_efficiency"] == 150


def test_run_summary_reads_the_old_solution_from_the_injection_evaluation_for_agents_that_update_at_once():
    # An agent that updates every episode (A2C, Dreamer) leaves no frozen post-novelty training episode: the old
    # path's return, the efficiencies' rule and shortcut discovery are then undefined, unless they are read
    # from the evaluation the runner plays at the injection, before any post-novelty update.
    t = make_table([OLD] * 20, [OLD] * 10 + [NEW] * 20, update_every=1,
                   evals=[(19, "post", "stochastic", [OLD, OLD])])
    default = M.run_summary(t, eval_mode="stochastic")
    assert math.isnan(default["no_adaptation_performance"])
    # and the efficiency is "defined": the time the trailing window takes to fill, not an adaptation
    assert default["old_solution_meets_threshold"] is None and default["adaptive_efficiency"] == 100
    # shortcut discovery has one reading of the old path whatever no_adapt says (metrics.old_path_return): the
    # evaluation at the injection, where there is one, so the default already finds the shortcut
    assert default["old_path_return"] == pytest.approx(OLD)
    assert default["shortcut_discovered"] is True and default["steps_to_shortcut"] == 150
    s = M.run_summary(t, eval_mode="stochastic", no_adapt="eval")
    assert s["no_adaptation_performance"] == pytest.approx(OLD)
    assert s["shortcut_discovered"] is True and s["steps_to_shortcut"] == 150
    assert s["old_solution_meets_threshold"] is True
    assert math.isnan(s["adaptive_efficiency"]) and math.isnan(s["update_efficiency"])
    with pytest.raises(ValueError, match="no_adapt"):
        M.run_summary(t, no_adapt="first")


@pytest.mark.parametrize(
    "f, kwargs, name",
    [(M.transfer_auc, dict(weighting="step"), "weighting"),
     (M.transfer_auc, dict(source_level="max"), "source_level"),
     (M.resilience, dict(source_level="peak"), "source_level"),
     (M.adaptive_efficiency, dict(old_solution="skip"), "old_solution"),
     (M.update_efficiency, dict(no_adapt="frozen"), "no_adapt"),
     (M.shortcut_discovery, dict(margin=-0.1), "margin"),
     (M.shortcut_discovery, dict(margin=float("nan")), "margin"),
     (M.no_adaptation_performance, dict(max_episodes=0), "max_episodes"),
     (M.no_adaptation_performance, dict(min_episodes=11), "min_episodes"),
     (M.run_summary, dict(weighting="both"), "weighting"),
     (M.adaptive_frequency, dict(old_solution=None), "old_solution")],
)
def test_new_keywords_reject_bad_values(run, f, kwargs, name):
    with pytest.raises(ValueError, match=name):
        f([run] if f is M.adaptive_frequency else run, **kwargs)
