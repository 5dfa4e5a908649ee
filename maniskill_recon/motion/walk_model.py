"""The walking planner's collision model of the bare arm for one swing (:class:`ArmModel`).

The chain's links as capsules against the cubes (:func:`~maniskill_recon.motion.chain_clearance`),
the arm against itself (:func:`~maniskill_recon.motion.self_clearance`) and foot_b's end against
every cube but those it stands on at the swing's ends, with the margins and the clearances the
swing planner (:mod:`maniskill_recon.motion.walking`) scores and searches with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from maniskill_recon.kinematics import fk, fk_batch
from maniskill_recon.motion import chain_clearance
from maniskill_recon.motion.arm_geometry import (
    COLLISION_MARGIN_M,
    FOOT_CLEARANCE_M,
    PLANNING_CLEARANCE_M,
    foot_b_clearance,
)
from maniskill_recon.motion.handling import L
from maniskill_recon.motion.joint_planner import Blocked
from maniskill_recon.motion.self_collision import BOUND_SLACK_M, SELF_GAP_M, self_clearance, self_collides

#: Clearance preferred beyond the collision model's margins (the PD loop lags ~2 cm at the tip):
#: a tie-break among direct swings, and asked of RRT-Connect's paths away from their ends.
SWING_CLEARANCE_M = 0.03
#: Margin of foot_b's end (exact sphere-box and segment-box distances) against the cubes.
FOOT_B_MARGIN_M = PLANNING_CLEARANCE_M
#: foot_b may touch the module it stands on at a swing's end only this close to where it stands
#: (its plate's tile spheres reach 7 cm into the face there; the lift and landing lines run along
#: the normal).
FOOT_END_WINDOW_M = 0.1
#: The chain's clearance from the cube foot_a stands on, whatever the joints: link1 runs along
#: the face normal and its check starts ``FOOT_CLEARANCE_M`` out. Below :data:`SWING_CLEARANCE_M`,
#: so that the swing planner's tie-break counts every sample (known without scoring them).
ROOT_CUBE_CLEARANCE_M = FOOT_CLEARANCE_M - COLLISION_MARGIN_M
#: Joint distance from a swing's lifted ends within which RRT-Connect asks no extra clearance.
END_ZONE_RAD = 0.3


@dataclass(frozen=True)
class ArmModel:
    """The arm's collision model for one swing, rooted at ``root`` among the ``cubes``: the chain
    (:func:`~maniskill_recon.motion.chain_clearance`), itself (:func:`~maniskill_recon.motion
    .self_clearance`) and foot_b's end (:func:`~maniskill_recon.motion.surface_map
    .foot_b_clearance`) against every cube but those foot_b stands on at the swing's ends."""

    root: np.ndarray
    cubes: np.ndarray
    foot_cubes: np.ndarray
    #: ``(cube centre, foot_b position)`` of each end: foot_b stands on that cube there.
    ends: tuple[tuple[np.ndarray, np.ndarray], ...] = ()

    @classmethod
    def for_swing(cls, root: np.ndarray, cubes: np.ndarray, ends: Sequence[np.ndarray]) -> ArmModel:
        """The model of a swing between the postures ``ends`` (its first and last samples)."""
        keep = np.ones(len(cubes), dtype=bool)
        on = []
        for q in ends:
            F = root @ fk(q)
            # the cube whose face foot_b is docked on (a measured posture is a hair off the face)
            under = F[:3, 3] - F[:3, 2] * (L / 2)
            mine = np.linalg.norm(cubes - under, axis=1) <= L / 4
            keep &= ~mine
            on += [(cubes[k], F[:3, 3]) for k in np.nonzero(mine)[0]]
        return cls(root, cubes, cubes[keep], tuple(on))

    @property
    def always_near(self) -> bool:
        """Whether every posture comes within :data:`SWING_CLEARANCE_M` of a collision: when
        foot_a stands on one of the cubes, whatever the joints, the checked chain starts
        ``FOOT_CLEARANCE_M`` out along its normal, :data:`ROOT_CUBE_CLEARANCE_M` beyond the
        margin from that cube."""
        under = self.root[:3, 3] - self.root[:3, 2] * (L / 2)
        on_cube = bool((np.linalg.norm(self.cubes - under, axis=1) <= L / 4).any())
        return on_cube and ROOT_CUBE_CLEARANCE_M + 1e-3 < SWING_CLEARANCE_M

    def foot_clearance(self, qs: np.ndarray) -> np.ndarray:
        """``(N,)`` foot_b's end against the cubes: every cube but the ones it stands on at the
        ends, and those too wherever foot_b is more than :data:`FOOT_END_WINDOW_M` from every
        place it stood on them (a swing must not sweep the plate through its own face's module;
        a step between two faces of one module leaves it near either face)."""
        if not self.ends:
            return foot_b_clearance(self.root, qs, self.foot_cubes)
        qs = np.atleast_2d(qs)
        feet = (self.root @ fk_batch(qs))[:, :3, 3]
        stood: dict[bytes, tuple[np.ndarray, list[np.ndarray]]] = {}
        for cube, foot in self.ends:
            stood.setdefault(cube.tobytes(), (cube, []))[1].append(foot)
        cubes = np.array([cube for cube, _ in stood.values()])
        away = np.array(
            [
                np.all([np.linalg.norm(feet - foot, axis=1) > FOOT_END_WINDOW_M for foot in places], axis=0)
                for _, places in stood.values()
            ]
        )  # (cubes stood on, N): whether each of them is checked at each posture
        # one batch per set of checked cubes (the distance to a set is the least of its cubes')
        code = (1 << np.arange(len(cubes))) @ away  # the set's bits
        d = np.empty(len(qs))
        for k in np.unique(code):
            rows = np.nonzero(code == k)[0]
            checked = np.vstack([self.foot_cubes, cubes[away[:, rows[0]]]])
            d[rows] = foot_b_clearance(self.root, qs[rows], checked)
        return d

    def clearance(self, qs: np.ndarray) -> np.ndarray:
        """``(N,)`` smallest clearance beyond the model's margins (negative: a collision)."""
        return np.minimum.reduce(
            [
                chain_clearance(self.root, qs, self.cubes) - COLLISION_MARGIN_M,
                self_clearance(qs) - SELF_GAP_M,
                self.foot_clearance(qs) - FOOT_B_MARGIN_M,
            ]
        )

    def counted_clearance(self, qs: np.ndarray) -> np.ndarray:
        """``(N,)`` :meth:`clearance` where it decides the swing planner's counts: below every
        threshold ``t`` in ``[0, SWING_CLEARANCE_M]`` exactly where :meth:`clearance` is (its value
        may differ elsewhere). Cheaper: the cubes' distances are exact only up to the thresholds,
        and the foot and self tests run only on postures still clear (>= 0) of the structure."""
        d = chain_clearance(self.root, qs, self.cubes, exact_m=COLLISION_MARGIN_M + SWING_CLEARANCE_M)
        d = d - COLLISION_MARGIN_M
        # exact a hair beyond the largest threshold: elsewhere at least that, so that the
        # subtraction's rounding cannot bring a bound below the threshold
        self_exact = SELF_GAP_M + SWING_CLEARANCE_M + BOUND_SLACK_M
        tests = (
            lambda x: self.foot_clearance(x) - FOOT_B_MARGIN_M,
            lambda x: self_clearance(x, exact_m=self_exact) - SELF_GAP_M,
        )
        for test in tests:
            clear = np.nonzero(d >= 0.0)[0]
            if len(clear):
                d[clear] = np.minimum(d[clear], test(qs[clear]))
        return d

    def collides(self, qs: np.ndarray, clearance: float = 0.0) -> np.ndarray:
        """``(N,)`` whether each posture comes within ``clearance`` of a collision."""
        return self.clearance(qs) < clearance

    def blocked(self, clearance: float = 0.0) -> Blocked:
        """RRT-Connect's test: does any posture come within ``clearance`` of a collision (the
        structure tests first, the self test only when they pass: most rejected edges hit it)."""

        reach = COLLISION_MARGIN_M + clearance
        # chain_clearance exact a hair beyond the threshold: the pairs it leaves out are provably
        # farther (with room for rounding), the rest give the exact distance
        exact = reach + BOUND_SLACK_M

        def blocked(qs: np.ndarray) -> bool:
            if bool((chain_clearance(self.root, qs, self.cubes, exact_m=exact) < reach).any()):
                return True
            if bool((self.foot_clearance(qs) < FOOT_B_MARGIN_M + clearance).any()):
                return True
            return bool(self_collides(qs, SELF_GAP_M + clearance).any())

        return blocked

    def blocked_away_from(self, a: np.ndarray, b: np.ndarray) -> Blocked:
        """:meth:`blocked` asking :data:`SWING_CLEARANCE_M` more, except within
        :data:`END_ZONE_RAD` of the ends ``a`` and ``b`` (which sit by the faces)."""
        strict, plain = self.blocked(SWING_CLEARANCE_M), self.blocked()

        def blocked(qs: np.ndarray) -> bool:
            near = (np.abs(qs - a).max(axis=1) < END_ZONE_RAD) | (np.abs(qs - b).max(axis=1) < END_ZONE_RAD)
            return bool((near.any() and plain(qs[near])) or (not near.all() and strict(qs[~near])))

        return blocked
