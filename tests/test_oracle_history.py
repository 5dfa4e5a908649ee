"""The oracle's answers do not depend on what it has seen before: a check answered cold, and after
checks that share its memo (relative situations, line parts), is plan_handling's answer."""

from __future__ import annotations

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.oracle import _answer, same_answer
from maniskill_recon.model import Configuration, Move
from maniskill_recon.motion.handling import plan_handling
from maniskill_recon.motion.oracle import CarryOracle

#: unseen16-d8-s0-4 (``recon bench arm``, seed 0) after 13 carries of il_a3c_goal_arm's plan
_C13 = Configuration(
    tuple(range(16)),
    (
        "core", "power", "communication", "power", "camera", "propulsion", "camera", "communication",
        "propulsion", "propulsion", "structure", "structure", "communication", "communication",
        "propulsion", "structure",
    ),
    (
        (0, 0, 0), (1, -1, -1), (1, -1, 0), (-1, 0, 0), (-2, -1, 1), (-2, -2, 1), (-2, -2, 0),
        (-2, -1, 0), (-2, 0, 1), (-4, 0, 0), (-2, 1, 0), (-3, 0, 0), (-2, -3, 0), (-2, 0, 0),
        (1, 0, 0), (-1, -1, 0),
    ),
    (0, 18, 12, 4, 16, 0, 10, 13, 9, 16, 5, 13, 17, 18, 3, 22),
)  # fmt: skip
#: the plan's carries 13..15, then carry 16: a check that one machine answered yes and another no
#: before a tie of the stretched arm's elbow branches went to the first in IK's order
_NEXT = (
    Move(9, 11, 1, ("+z", "+y", "-z", "-y", "-x", "+x")),
    Move(15, 3, 2, ("+z", "+x", "-z", "-x", "+y", "-y")),
    Move(15, 3, 2, ("+z", "-x", "-z", "+x", "-y", "+y")),
)
_MOVE16 = Move(1, 9, 2, ("-y", "-z", "+y", "+z", "+x", "-x"))
#: the same module to another cell: the same pick (half of the check's line parts, its retreats,
#: are this carry's too), other places (other situations)
_SAME_PICK = Move(1, 0, 3, ("-x", "-z", "+x", "+z", "-y", "+y"))


def _config16() -> Configuration:
    config = _C13
    for move in _NEXT:
        config = config.apply(move)
    return config


def test_a_check_is_answered_the_same_cold_and_after_checks_that_share_its_memo() -> None:
    c16 = _config16()
    reference = _answer(plan_handling, c16, _MOVE16)
    cold = CarryOracle()
    assert same_answer(_answer(cold.plan, c16, _MOVE16), reference)
    # the same carry three carries earlier: every relative situation of the check (the structure
    # differs only away from the carry), first computed by other base faces of another structure
    earlier = CarryOracle()
    assert same_answer(_answer(earlier.plan, _C13, _MOVE16), _answer(plan_handling, _C13, _MOVE16))
    seen = earlier.situation_keys()
    assert same_answer(_answer(earlier.plan, c16, _MOVE16), reference)
    assert earlier.situation_keys() == seen  # answered from the memo alone: nothing new computed
    # a carry with the same pick: the line parts of the retreats it shares come from it
    sibling = CarryOracle()
    assert same_answer(_answer(sibling.plan, c16, _SAME_PICK), _answer(plan_handling, c16, _SAME_PICK))
    before = len(sibling._shared)
    assert same_answer(_answer(sibling.plan, c16, _MOVE16), reference)
    assert 0 < len(sibling._shared) - before < len(cold._shared)  # some of its tests were reused
    # and the other way round: the sibling after the check
    assert same_answer(_answer(cold.plan, c16, _SAME_PICK), _answer(sibling.plan, c16, _SAME_PICK))
    assert same_answer(_answer(cold.plan, c16, _MOVE16), reference)


def test_no_free_grasp_face_is_plan_handlings_refusal() -> None:
    """A move whose module has no face free both before and after (no candidate at all) is refused
    with plan_handling's message, not a numpy error, and has no base."""
    config = bundled_task("default16").initial
    move = Move(1, 0, 0, ("+x", "-y", "-x", "+y", "-z", "+z"))
    refusal = _answer(plan_handling, config, move)
    assert isinstance(refusal, str) and refusal.startswith("no base face from which walker5")
    oracle = CarryOracle()
    assert _answer(oracle.plan, config, move) == refusal
    assert oracle.bases(config, move) == {}


def test_a_bounded_memo_is_dropped_between_checks_and_gives_the_same_answers() -> None:
    """``max_situations``: the memo is cleared once it holds that many situations; the answers
    are those of an unbounded oracle (they never depend on the memo)."""
    import numpy as np

    task = bundled_task("line6")
    rng = np.random.default_rng(3)
    config, triples = task.initial, []
    for _ in range(6):
        moves = config.legal_moves()
        move = moves[int(rng.integers(len(moves)))]
        triples.append((config, move))
        config = config.apply(move)
    bounded, unbounded = CarryOracle(max_situations=5), CarryOracle(max_situations=None)
    for config, move in triples:
        assert same_answer(_answer(bounded.plan, config, move), _answer(unbounded.plan, config, move))
    assert bounded.evictions > 0 and len(bounded) < len(unbounded)
    assert unbounded.evictions == 0  # positive control: without the bound nothing is dropped
