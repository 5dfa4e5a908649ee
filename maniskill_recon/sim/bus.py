"""A free-floating spacecraft: the structure as the free root link of the arm's articulation.

With ``bus="free"`` the structure's modules (all but a carried one) are welded into one rigid body,
the *bus*, with their summed mass and inertia (``assets/modules/module_masses.json``), and the bus
is the root link of one articulation: bus -> fixed joint -> foot_a -> the arm. Nothing is attached
to the world, so the arm's motion pushes and turns the spacecraft and the total momentum is
conserved to solver precision. A carried module is welded too, never held by a drive: a drive
between an articulation link and a free body is not solved with the articulation, and a free bus
held to foot_a that way lost momentum conservation within seconds. So a carry is two episodes:
the approach with the module welded into the bus, then, from the measured state, the carry with
the module a link welded to foot_b at the pose measured at the latch; after the dock the next
episode welds it into the bus where it was measured. PhysX damps every body's velocity by default
(an external force): the free bus's articulation has no damping.

Episodes of a plan run in the **bus frame**: each starts with the bus at the lattice frame, moving
with the twist the last one ended with (re-expressed in its final bus frame), so the planners'
lattice poses stay valid while the spacecraft drifts; :class:`BusTracker` composes the drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sapien
from mani_skill.agents.registration import register_agent

from maniskill_recon.assets import module_mass
from maniskill_recon.kinematics import MODULE_EDGE_M
from maniskill_recon.sim.agent import Walker5


@dataclass(frozen=True)
class BusBody:
    """The welded structure: module boxes ``(name, type, pose)`` in the bus frame and its mass
    properties (``com`` in the bus frame, ``inertia`` 3x3 about the COM, bus axes)."""

    modules: tuple[tuple[str, str, np.ndarray], ...]
    mass: float
    com: np.ndarray
    inertia: np.ndarray

    @classmethod
    def of(cls, modules: list[tuple[str, str, np.ndarray]]) -> BusBody:
        masses = [module_mass(t) for _, t, _ in modules]
        m = np.array([mm for mm, _ in masses])
        c = np.array([T[:3, 3] for _, _, T in modules])
        com = (m[:, None] * c).sum(0) / m.sum()
        r = c - com
        # solid cubes: isotropic about their centres, then the parallel-axis theorem
        inertia = sum(
            (i + mi * float(ri @ ri)) * np.eye(3) - mi * np.outer(ri, ri)
            for (mi, i), ri in zip(masses, r, strict=True)
        )
        return cls(tuple(modules), float(m.sum()), com, np.asarray(inertia, dtype=float))

    def principal(self) -> tuple[sapien.Pose, np.ndarray]:
        """The COM frame on the principal axes (a right-handed rotation) and the principal moments."""
        moments, axes = np.linalg.eigh(self.inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = axes, self.com
        return sapien.Pose(T.astype(np.float32)), moments


@register_agent()
class Walker5Bus(Walker5):
    """walker5 standing on a free-floating structure: the articulation's root is the bus link
    (:class:`BusBody`), welded to foot_a at ``base_pose`` (bus frame). Set by the environment
    before loading: :attr:`pending` (the bus, foot_a's pose on it, the module material, the
    contact offset and a visual-mesh function)."""

    uid = "walker5_bus"
    fix_root_link = False
    #: ``(BusBody, base_pose, material, contact_offset, mesh_of, payload)`` for the next
    #: articulation built (the agent registry constructs agents with a fixed signature, so the env
    #: hands it over here); ``payload``: None, or a carried module as a link welded to foot_b,
    #: ``(name, type, pose in foot_b's frame, half size)``.
    pending: tuple[Any, ...] | None = None

    def _load_articulation(self, initial_pose: Any = None) -> None:
        assert Walker5Bus.pending is not None, "the environment sets Walker5Bus.pending"
        body, base_pose, material, offset, mesh_of, payload = Walker5Bus.pending
        loader = self.scene.create_urdf_loader()
        loader.name = self.uid
        loader.fix_root_link = False
        loader.disable_self_collisions = self.disable_self_collisions
        builder = loader.parse(str(self.urdf_path))["articulation_builders"][0]
        foot_a = builder.link_builders[0]
        # a link builder made the builder's way (its collision flags), then moved to the root
        bus = builder.create_link_builder(foot_a)
        builder.link_builders.pop()
        bus.parent = None
        bus.name = "bus"
        bus.set_joint_name("")
        for _, mtype, T in body.modules:
            pose = sapien.Pose(np.asarray(T, dtype=np.float32))
            bus.add_box_collision(pose, half_size=[MODULE_EDGE_M / 2] * 3, material=material)
            bus.add_visual_from_file(mesh_of(mtype), pose)
        cmass, moments = body.principal()
        bus.set_mass_and_inertia(body.mass, cmass, moments)
        foot_a.parent = bus
        foot_a.set_joint_properties(
            "fixed", [], sapien.Pose(np.asarray(base_pose, dtype=np.float32)), sapien.Pose()
        )
        if payload is not None:
            name, mtype, in_foot, half = payload
            foot_b = next(b for b in builder.link_builders if b.name == "foot_b")
            held = builder.create_link_builder(foot_b)
            held.name = name
            held.set_joint_name(f"{name}_latch")
            held.add_box_collision(sapien.Pose(), half_size=[half] * 3, material=material)
            held.add_visual_from_file(mesh_of(mtype), sapien.Pose())
            mass, inertia = module_mass(mtype)
            held.set_mass_and_inertia(mass, sapien.Pose(), np.full(3, inertia))
            held.set_joint_properties(
                "fixed", [], sapien.Pose(np.asarray(in_foot, dtype=np.float32)), sapien.Pose()
            )
        builder.link_builders.insert(0, bus)
        for k, b in enumerate(builder.link_builders):
            b.index = k
        builder.initial_pose = sapien.Pose()
        self.robot = builder.build()
        for link in self.robot.links:
            for body in link._bodies:
                # PhysX damps every body's velocity towards rest in the world frame by default:
                # an external force, which a free spacecraft must not feel
                body.linear_damping = body.angular_damping = 0.0
        for name in ("bus", payload[0]) if payload is not None else ("bus",):
            for shape in self.robot.links_map[name]._bodies[0].collision_shapes:
                shape.contact_offset = offset
        self.robot_link_names = [link.name for link in self.robot.get_links()]


@dataclass
class BusTracker:
    """The spacecraft's motion over a plan: ``pose`` (4x4) of the current bus frame in the frame of
    the first episode, the twist the next episode starts with (``v``: the velocity of the bus
    frame's origin, ``w``: angular; both in the current bus frame), and per episode
    (:attr:`history`) the bus pose after it and its momentum check. ``centroid``: the point whose
    displacement is reported as the drift (the structure's centroid, bus frame)."""

    mode: str = "fixed"
    centroid: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    history: list[tuple[np.ndarray, dict[str, float]]] = field(default_factory=list)

    @property
    def free(self) -> bool:
        return self.mode == "free"

    def env_kwargs(self) -> dict[str, Any]:
        return dict(bus=self.mode, bus_twist=np.concatenate([self.v, self.w])) if self.free else {}

    def advance(self, end: dict[str, Any]) -> None:
        """After an episode: its final bus pose (``bus_pose``, the episode frame) and twist
        (``bus_twist``, episode frame, at the bus frame's origin) become the next start."""
        if not self.free:
            return
        T = np.asarray(end["bus_pose"], dtype=float)
        R = T[:3, :3]
        v, w = np.asarray(end["bus_twist"][:3]), np.asarray(end["bus_twist"][3:])
        self.v, self.w = R.T @ v, R.T @ w
        self.pose = self.pose @ T
        keys = ("momentum_drift", "peak_link_momentum", "momentum_ratio", "body_momentum_ratio")
        check = {k: float(end[k]) for k in keys if k in end}
        self.history.append((self.pose.copy(), check))

    def pose_after(self, episodes: int) -> np.ndarray:
        """The bus pose after the first ``episodes`` episodes."""
        return np.eye(4) if episodes == 0 else self.history[episodes - 1][0]

    def drift(self, a: int = 0, b: int | None = None) -> tuple[float, float]:
        """How far the structure's centroid moved (mm) and the bus turned (deg) over episodes
        ``a`` to ``b`` (default: all of them)."""
        T0, T1 = self.pose_after(a), self.pose_after(len(self.history) if b is None else b)
        moved = T1[:3, :3] @ self.centroid + T1[:3, 3] - (T0[:3, :3] @ self.centroid + T0[:3, 3])
        c = (np.trace(T0[:3, :3].T @ T1[:3, :3]) - 1.0) / 2.0
        return float(np.linalg.norm(moved)) * 1e3, math.degrees(math.acos(max(-1.0, min(1.0, c))))

    def summary(self, a: int = 0, b: int | None = None) -> dict[str, float]:
        """``bus_drift_mm``, ``bus_rotation_deg``, the worst ``momentum_ratio`` (with its drift,
        kg m/s) and the worst ``body_momentum_ratio`` of episodes ``a`` to ``b``."""
        b = len(self.history) if b is None else b
        drift, turn = self.drift(a, b)
        checks = [c for _, c in self.history[a:b]]
        worst = max(checks, key=lambda c: c["momentum_ratio"], default=None)
        return dict(
            bus_drift_mm=drift,
            bus_rotation_deg=turn,
            momentum_ratio=0.0 if worst is None else worst["momentum_ratio"],
            momentum_drift=0.0 if worst is None else worst["momentum_drift"],
            body_momentum_ratio=max((c.get("body_momentum_ratio", 0.0) for c in checks), default=0.0),
        )


__all__ = ["BusBody", "BusTracker", "Walker5Bus"]
