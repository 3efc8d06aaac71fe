"""The notebook's scripted demonstrations show each novelty's claimed effect, and only after injection."""

import pytest

from otta_lib.novgrid import NOVELTIES
from otta_lib.novgrid.concepts import SCENE_NOVELTIES  # chapter 7's scenes: demonstrated in tests/test_concepts.py
from otta_lib.novgrid.demos import demonstrate, demonstrate_all

EXPECTED = {  # (check) -> (pre, post)
    ("GoalLocationChange", "goal cell"): ("(4, 4)", "(4, 1)"),
    ("DoorLock", "door opens without a key"): (True, False),
    ("DoorUnlock", "door opens without a key"): (False, True),
    ("DoorKeyChange", "yellow key opens the door"): (True, False),
    ("DoorKeyChange", "blue key opens the door"): (False, True),
    ("DoorNumKeys", "door still locked after one key"): (False, True),
    ("ImperviousToLava", "stepping into lava ends the episode"): (True, False),
    ("ActionRepetition", "one pickup picks the key"): (True, False),
    ("ActionRepetition", "two pickups pick the key"): (True, True),
    ("ColorRestriction", "a yellow key can be picked"): (True, False),
    ("ColorRestriction", "a blue key can be picked"): (False, True),
    ("ActionRadius", "a key two cells ahead is picked"): (False, True),
    ("Burdening", "cells moved by one forward, hands empty"): (1, 2),
    ("Burdening", "cells moved by two forwards, carrying"): (2, 1),
    ("ForwardMovementSpeed", "cells moved by one forward"): (1, 2),
    ("LavaProof", "stepping into lava ends the episode"): (True, False),
    ("LavaHurts", "stepping into lava ends the episode"): (False, True),
    ("LavaNotSafe", "stepping into lava ends the episode"): (False, True),
    ("CrossingBarrier", "walking into the crossing ends the episode"): (False, True),
}


def test_every_novelty_has_a_demonstration_with_the_expected_outcome():
    table = demonstrate_all()
    assert set(table["novelty"]) == set(NOVELTIES) - set(SCENE_NOVELTIES)
    for row in table.itertuples():
        if row.novelty == "TransitionDeterminism":
            assert row.pre == 0.0 and 0.17 <= row.post <= 0.23
            continue
        assert (row.pre, row.post) == EXPECTED[(row.novelty, row.check)], row


def test_unknown_demonstration_is_refused():
    with pytest.raises(ValueError, match="no demonstration for 'Nope'; allowed"):
        demonstrate("Nope")
