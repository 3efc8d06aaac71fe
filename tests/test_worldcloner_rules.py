"""The WorldCloner rule model: the four update cases, effect distributions, input checks, persistence, and
property tests (hypothesis) of its contract on small random feature spaces."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from otta_lib.agents.worldcloner.rules import (
    NOVGRID_ACTIONS,
    RuleModel,
    UpdateCase,
    categorical_features,
    novgrid_value_name,
)

# features: x (continuous), y (continuous), dir (categorical), front (categorical)
NAMES = ("agent_x", "agent_y", "agent_dir", "front_type")
FORWARD = 2


def model(**kwargs) -> RuleModel:
    return RuleModel.for_names(NAMES, **kwargs)


def s(*values):
    return np.array(values, dtype=np.int32)


def test_categorical_features_marks_positions_continuous():
    assert categorical_features(NAMES).tolist() == [False, False, True, True]


def test_the_four_cases_of_algorithm_6_1():
    m = model()
    # forward facing right into empty space moves x by +1
    assert m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1)) is UpdateCase.CREATED
    assert m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1)) is UpdateCase.NO_CHANGE
    assert m.update(s(3, 1, 0, 1), FORWARD, s(4, 1, 0, 1)) is UpdateCase.RELAXED
    assert np.array_equal(m.predict(s(2, 1, 0, 1), FORWARD), s(3, 1, 0, 1))   # generalised to x = 2
    # facing a wall at x = 2 (same features here, so the rule is wrong there): collision, then a new rule
    assert m.update(s(2, 1, 0, 1), FORWARD, s(2, 1, 0, 1)) is UpdateCase.COLLISION_RESOLVED
    assert np.array_equal(m.predict(s(2, 1, 0, 1), FORWARD), s(2, 1, 0, 1))
    assert np.array_equal(m.predict(s(1, 1, 0, 1), FORWARD), s(2, 1, 0, 1))   # both sides of the cut kept
    assert np.array_equal(m.predict(s(3, 1, 0, 1), FORWARD), s(4, 1, 0, 1))
    assert m.overlapping_pairs() == []


def test_unknown_transitions_have_no_prediction():
    m = model()
    assert m.predict(s(1, 1, 0, 1), FORWARD) is None
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    assert m.predict(s(1, 1, 0, 1), 0) is None                  # another action
    assert m.predict(s(5, 5, 0, 1), FORWARD) is None            # outside every box
    assert m.predict_with_rule(s(5, 5, 0, 1), FORWARD) == (None, None)
    assert len(m.distribution(s(5, 5, 0, 1), FORWARD).effects) == 0


def test_relaxation_is_refused_when_it_would_cover_another_effect():
    m = model()
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    m.update(s(3, 1, 0, 1), FORWARD, s(3, 1, 0, 1))             # a wall at x = 3: other effect
    # widening the +1 box from x = 1 to x = 5 would swallow x = 3: a new point rule instead
    assert m.update(s(5, 1, 0, 1), FORWARD, s(6, 1, 0, 1)) is UpdateCase.CREATED
    assert m.num_boxes == 3 and m.num_rules == 2
    assert m.overlapping_pairs() == []


def test_categorical_relaxation_widens_the_set():
    m = model()
    m.update(s(1, 1, 0, 2), FORWARD, s(1, 1, 0, 2))             # forward into a wall (type 2)
    assert m.update(s(1, 1, 0, 4), FORWARD, s(1, 1, 0, 4)) is UpdateCase.RELAXED   # ... or a door (4)
    assert m.predict(s(1, 1, 0, 3), FORWARD) is None            # a set, not an interval
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))             # empty in front (1): so the set is a constraint
    text = m.describe_rule(m.rule_ids()[0], action_names=NOVGRID_ACTIONS, value_name=novgrid_value_name)
    assert "front_type ∈ {wall, door}" in text and "action = forward" in text and "no change" in text


def test_collision_with_a_point_rule_discards_it():
    m = model()
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    assert m.update(s(1, 1, 0, 1), FORWARD, s(1, 1, 0, 1)) is UpdateCase.COLLISION_RESOLVED
    assert m.num_boxes == 1 and np.array_equal(m.predict(s(1, 1, 0, 1), FORWARD), s(1, 1, 0, 1))


def test_thesis_single_cut_drops_the_slab_through_the_state():
    for carve, covered in ((False, False), (True, True)):
        m = model(carve=carve)
        for x in (1, 3):
            for y in (1, 4):
                m.update(s(x, y, 0, 1), FORWARD, s(x + 1, y, 0, 1))
        assert m.num_boxes == 1                                 # x in [1, 3], y in [1, 4]
        m.update(s(2, 2, 0, 1), FORWARD, s(2, 2, 0, 1))         # cut across y (4 values) at y = 2
        assert (m.predict(s(2, 1, 0, 1), FORWARD) is not None)  # below the cut
        assert (m.predict(s(1, 2, 0, 1), FORWARD) is not None) == covered   # in the slab y = 2
        assert m.overlapping_pairs() == []


def test_stochastic_transitions_form_an_effect_distribution():
    m = model(stochastic=True)
    here = s(1, 1, 0, 1)
    for _ in range(3):
        m.update(here, FORWARD, s(2, 1, 0, 1))
    assert m.update(here, FORWARD, s(1, 1, 0, 1)) is UpdateCase.CREATED      # a sibling, not a split
    assert m.update(here, FORWARD, s(1, 1, 0, 1)) is UpdateCase.NO_CHANGE
    dist = m.distribution(here, FORWARD)
    assert dist.effects.tolist() == [[1, 0, 0, 0], [0, 0, 0, 0]]
    assert dist.counts.tolist() == [3, 2] and np.allclose(dist.probabilities, [0.6, 0.4])
    assert np.array_equal(m.predict(here, FORWARD), s(2, 1, 0, 1))            # the most frequent
    assert m.overlapping_pairs() == []                                       # identical boxes are allowed
    # the deterministic model lets the latest transition win instead
    d = model()
    for _ in range(3):
        d.update(here, FORWARD, s(2, 1, 0, 1))
    d.update(here, FORWARD, s(1, 1, 0, 1))
    assert len(d.distribution(here, FORWARD).effects) == 1
    assert np.array_equal(d.predict(here, FORWARD), here)


def test_stochastic_sibling_splits_a_wider_box_of_the_old_effect():
    m = model(stochastic=True)
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    m.update(s(3, 1, 0, 1), FORWARD, s(4, 1, 0, 1))             # one box x in [1, 3]
    m.update(s(3, 1, 0, 1), FORWARD, s(3, 1, 0, 1))             # x = 3 not seen as a point any more: split
    assert m.predict(s(3, 1, 0, 1), FORWARD).tolist() == [3, 1, 0, 1]
    assert m.overlapping_pairs() == []


def test_describe_rule_omits_unconstrained_features():
    m = model()
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    m.update(s(1, 3, 0, 1), FORWARD, s(2, 3, 0, 1))
    m.update(s(4, 2, 0, 2), FORWARD, s(4, 2, 0, 2))             # a wall ahead elsewhere: x now varies
    text = m.describe_rule(m.rule_ids()[0])
    assert text.startswith("IF agent_x = 1 AND front_type ∈ {1} AND action = 2 THEN Δ agent_x = +1")
    assert "agent_y" not in text and "agent_dir" not in text  # span all values seen so far


@pytest.mark.parametrize("bad, message", [
    (np.zeros(3, np.int32), "expected 4 features, given 3"),
    (np.zeros((2, 4), np.int32), "expected 4 features"),
    (np.array([1, 1, 0.5, 1]), "agent_dir, categorical"),
    (np.array([1.5, 1, 0, 1]), "agent_x, continuous"),
    (np.array([1, 1, 63, 1]), "must lie in -1..62"),
    (np.array([1, 1, -2, 1]), "must lie in -1..62"),
    (np.array(["a", "b", "c", "d"]), "integer features"),
])
def test_bad_states_raise_clear_errors(bad, message):
    m = model()
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    for call in (lambda: m.predict(bad, FORWARD), lambda: m.update(bad, FORWARD, s(1, 1, 0, 1)),
                 lambda: m.update(s(1, 1, 0, 1), FORWARD, bad)):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
            call()


@pytest.mark.parametrize("action", [-1, 7, 2.0, "forward", None, True])
def test_unknown_actions_raise(action):
    with pytest.raises(ValueError, match="action"):
        model().predict(s(1, 1, 0, 1), action)


def test_integral_floats_are_accepted():
    m = model()
    m.update(np.array([1.0, 1, 0, 1]), FORWARD, np.array([2.0, 1, 0, 1]))
    assert m.predict(s(1, 1, 0, 1), FORWARD).tolist() == [2, 1, 0, 1]


def test_constructor_checks():
    with pytest.raises(ValueError, match="categorical has 2 entries"):
        RuleModel(3, 2, [True, False])
    with pytest.raises(ValueError, match="feature_names has 1"):
        RuleModel(2, 2, [True, False], feature_names=["a"])
    with pytest.raises(ValueError, match="states has the wrong feature length"):
        model().predict_batch(np.zeros((3, 2), np.int32), np.zeros(3, np.int64))


def test_cache_is_dropped_when_rules_change():
    m = model()
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    assert m.predict(s(2, 1, 0, 1), FORWARD) is None            # memoised as unknown
    m.update(s(3, 1, 0, 1), FORWARD, s(4, 1, 0, 1))             # relaxation covers x = 2
    assert m.predict(s(2, 1, 0, 1), FORWARD).tolist() == [3, 1, 0, 1]
    # same bytes, other dtype or shape: not confused with the memoised int32 state
    assert m.predict(np.array([2, 1, 0, 1], np.int64), FORWARD).tolist() == [3, 1, 0, 1]
    with pytest.raises(ValueError):
        m.predict(s(2, 1, 0, 1).reshape(2, 2), FORWARD)


def test_save_load_round_trip(tmp_path):
    m = model(stochastic=True)
    m.update(s(1, 1, 0, 1), FORWARD, s(2, 1, 0, 1))
    m.update(s(1, 1, 0, 1), FORWARD, s(1, 1, 0, 1))
    m.update(s(2, 3, 1, 4), 0, s(2, 3, 0, 4))
    path = tmp_path / "rules.npz"
    m.save(path)
    loaded = RuleModel.load(path)
    assert loaded == m and loaded.stochastic and loaded.feature_names == NAMES
    assert loaded.distribution(s(1, 1, 0, 1), FORWARD).counts.tolist() == [1, 1]
    loaded.update(s(5, 5, 0, 1), FORWARD, s(5, 5, 0, 1))
    assert loaded != m
    assert RuleModel.load(path) == m                             # the file is unchanged
    assert model() == model() and model() != model(stochastic=True)


# ---------------------------------------------------------------------- properties

@st.composite
def spaces(draw):
    """A small feature space: (categorical flags, value bound, number of actions)."""
    f = draw(st.integers(1, 5))
    categorical = draw(st.lists(st.booleans(), min_size=f, max_size=f))
    return categorical, draw(st.integers(1, 4)), draw(st.integers(1, 3))


@st.composite
def transitions(draw, deterministic: bool):
    categorical, bound, num_actions = draw(spaces())
    f = len(categorical)
    value = st.integers(-1, bound)
    state = st.lists(value, min_size=f, max_size=f)
    n = draw(st.integers(1, 40))
    pairs = draw(st.lists(st.tuples(state, st.integers(0, num_actions - 1)), min_size=n, max_size=n))
    effects = draw(st.lists(st.lists(st.integers(-1, 1), min_size=f, max_size=f), min_size=1, max_size=4))
    table, out = {}, []
    for x, a in pairs:
        key = (tuple(x), a)
        if key not in table or not deterministic:
            table[key] = draw(st.sampled_from(effects))
        nxt = np.clip(np.array(x) + table[key], -1, bound + 1)   # keep categoricals in range
        out.append((np.array(x, np.int32), a, nxt.astype(np.int32)))
    return categorical, num_actions, out


PROPERTY = settings(max_examples=120, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _model(categorical, num_actions, **kwargs):
    return RuleModel(len(categorical), num_actions, categorical, **kwargs)


@PROPERTY
@given(transitions(deterministic=False), st.booleans())
def test_update_then_predict_gives_the_observed_next_state(data, carve):
    categorical, num_actions, seq = data
    m = _model(categorical, num_actions, carve=carve)
    for x, a, y in seq:
        m.update(x, a, y)
        assert np.array_equal(m.predict(x, a), y)
        assert m.overlapping_pairs() == []                       # no two effects overlap, ever


@PROPERTY
@given(transitions(deterministic=False))
def test_stochastic_model_keeps_every_observed_effect_and_no_overlap(data):
    categorical, num_actions, seq = data
    m = _model(categorical, num_actions, stochastic=True)
    for x, a, y in seq:
        m.update(x, a, y)
        effects = m.distribution(x, a).effects
        assert any(np.array_equal(e, y - x) for e in effects)
        assert m.overlapping_pairs() == []                       # identical (distribution) boxes excepted


@PROPERTY
@given(transitions(deterministic=True))
def test_deterministic_training_converges_and_predicts_every_transition(data):
    categorical, num_actions, seq = data
    m = _model(categorical, num_actions)
    for _ in range(10):
        if all([m.update(x, a, y) is UpdateCase.NO_CHANGE for x, a, y in seq]):   # a full pass
            break
    else:
        pytest.fail("training did not converge in 10 passes")
    for x, a, y in seq:
        assert np.array_equal(m.predict(x, a), y)
    states, actions = np.stack([x for x, _, _ in seq]), np.array([a for _, a, _ in seq])
    batch, known = m.predict_batch(states, actions)
    assert known.all() and np.array_equal(batch, np.stack([y for _, _, y in seq]))


@PROPERTY
@given(transitions(deterministic=False), st.booleans())
def test_save_and_load_change_nothing(tmp_path_factory, data, stochastic):
    categorical, num_actions, seq = data
    m = _model(categorical, num_actions, stochastic=stochastic)
    for x, a, y in seq:
        m.update(x, a, y)
    path = tmp_path_factory.mktemp("rules") / "m.npz"
    m.save(path)
    loaded = RuleModel.load(path)
    assert loaded == m
    for x, a, _ in seq:
        p, q = m.predict(x, a), loaded.predict(x, a)
        assert (p is None and q is None) or np.array_equal(p, q)


@PROPERTY
@given(transitions(deterministic=False), st.booleans())
def test_predict_batch_agrees_with_predict(data, stochastic):
    categorical, num_actions, seq = data
    m = _model(categorical, num_actions, stochastic=stochastic)
    for x, a, y in seq[: len(seq) // 2]:
        m.update(x, a, y)
    states, actions = np.stack([x for x, _, _ in seq]), np.array([a for _, a, _ in seq])
    batch, known = m.predict_batch(states, actions)
    for i, (x, a, _) in enumerate(seq):
        p = m.predict(x, a)
        assert known[i] == (p is not None)
        assert np.array_equal(batch[i], p if p is not None else x)
