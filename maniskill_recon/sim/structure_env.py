"""What every spacecraft task shares: the structure in zero gravity and walker5 docked on one face.

:class:`SpacecraftStructureEnv` is the base of ``SpacecraftHandling-v1`` (carry one module) and
``SpacecraftWalkStep-v1`` (one walking step). It builds the modules of a configuration as kinematic
actors with per-type meshes, roots the arm's foot_a at a face frame, sets the collision groups and
the cameras. Subclasses set ``base_pose`` (and ``carried_index`` if a module is carried) before
``super().__init__`` and say which points the cameras must see (:meth:`_view_points`).

Lattice -> world: cell ``c`` is centred at ``c * L`` (``L = MODULE_EDGE_M``) and a module with
orientation ``o`` has rotation ``ROTATION_MATRICES[o]`` (local -> world). Feet dock on a face with
outward normal ``n`` at face centre ``c`` with their frame at ``c`` and ``z = n``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs import Actor, Pose
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from maniskill_recon.assets import module_mass
from maniskill_recon.kinematics import JOINT_LIMITS_RAD
from maniskill_recon.model import Configuration, Task
from maniskill_recon.motion.handling import L, pose_matrix
from maniskill_recon.sim import scene_gc
from maniskill_recon.sim.agent import Walker5
from maniskill_recon.sim.bus import BusBody, Walker5Bus
from maniskill_recon.sim.episode_mixin import EpisodeMixin
from maniskill_recon.sim.fast_reads import drive_targets_of, pose_of, sim_state_of
from maniskill_recon.sim.task_setup import MESH_DIR

#: A joint within this of a limit counts as at the limit (a ``fail``): the URDF stops it there.
JOINT_LIMIT_MARGIN_RAD = 1e-3


def sapien_pose(T: np.ndarray) -> sapien.Pose:
    return sapien.Pose(np.asarray(T, dtype=np.float32))


def raw_pose(T: np.ndarray) -> np.ndarray:
    """``[x, y, z, qw, qx, qy, qz]`` of a 4x4 transform (ManiSkill's raw pose layout)."""
    pose = sapien_pose(T)
    return np.concatenate([pose.p, pose.q])


def _mesh(module_type: str) -> str:
    """The visual mesh file of a module type (the generic one for a type without its own)."""
    mesh = MESH_DIR / f"module_{module_type}.glb"
    return str(mesh if mesh.exists() else MESH_DIR / "module_generic.glb")


def module_under_face(config: Configuration, face: np.ndarray) -> str | None:
    """Name of the module whose face the foot frame ``face`` (4x4, world) sits on, if any."""
    cell = tuple(int(v) for v in np.round((face[:3, 3] - face[:3, 2] * (L / 2)) / L))
    n = config.occupant().get(cell)
    return None if n is None else f"module_{config.ids[n]}"


def quat_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Rotation angle between unit quaternions (wxyz, ``(B, 4)``); atan2 is exact near zero."""
    w = torch.abs(torch.sum(q1 * q2, dim=-1))
    # |vector part of conj(q1) * q2|: w1 v2 - w2 v1 - v1 x v2.
    v = q1[:, :1] * q2[:, 1:] - q2[:, :1] * q1[:, 1:] - torch.linalg.cross(q1[:, 1:], q2[:, 1:])
    return 2.0 * torch.atan2(torch.linalg.norm(v, dim=-1), w)


class SpacecraftStructureEnv(EpisodeMixin, BaseEnv):
    """Base class: the structure of ``task.initial`` and walker5 rooted at ``base_pose``."""

    SUPPORTED_ROBOTS = ["walker5", "walker5_bus"]
    agent: Walker5

    SIM_FREQ = 100
    CONTROL_FREQ = 20
    #: A pose counts as reached (a docked module, a foot on its foothold) within 2 mm and 0.5 deg.
    SUCCESS_POS_TOL = 2e-3
    SUCCESS_ANGLE_TOL = math.radians(0.5)
    #: PhysX collision groups 0/1: shapes A, B collide iff ``A.g0 & B.g1 or B.g0 & A.g1``; bits
    #: link 1, module 2, carried module 4, foot 8, link4 16. Links meet links, feet, modules and
    #: the carried module; feet meet modules and links (a plate flush on the face it stands on is
    #: an expected contact, any other is not); the carried module (a dynamic body) meets the
    #: modules and the links, not foot_b, whose latch holds it plate to face, nor link4, whose
    #: tube's rounded end reaches through foot_b's plate into the module it holds. Structure
    #: modules are kinematic, so they never meet each other.
    #: The carried module's collision box is this much smaller than the lattice cube on every side
    #: (a 1 cm gap to each flush neighbour): the arm's PD loop lags its path by up to about 6 mm
    #: at foot_b, and a box with less play wedges between two flush neighbours at the slightest
    #: offset (the contact forces then jam the arm: 29 cm off its path with a 1 mm inset). Real
    #: docking interfaces have such play (chamfers, guides); the docking error is measured on the
    #: module's pose, not its shape.
    CARRIED_SHAPE_INSET_M = 5e-3
    #: PhysX makes contacts between boxes closer than the sum of their contact offsets, and a
    #: box-box pair within it gets face contacts even where the faces do not overlap: with the
    #: default 2 cm the carried module's top edge, 5 mm beside a neighbour, hit that neighbour's
    #: bottom face and jammed the dock. 1 mm per module keeps pairs under the 5 mm play apart.
    MODULE_CONTACT_OFFSET_M = 1e-3
    LINK_GROUPS, LINK4_GROUPS = (1, 0b1111), (0b10000, 0b1011)
    FOOT_GROUPS, MODULE_GROUPS, CARRIED_GROUPS = (0b1000, 0b10011), (0b10, 0), (0b100, 0b11)

    task: Task
    base_pose: np.ndarray
    carried_index: int | None = None
    #: Whether the carried module is a dynamic body held by a drive (CPU physics) or a kinematic
    #: body set to foot_b's pose every substep (the GPU path, where no drive can be created after
    #: initialisation).
    dynamic_payload: bool = False

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "walker5",
        robot_init_qpos_noise: float = 0.02,
        init_qvel: np.ndarray | None = None,
        module_poses: dict[int, np.ndarray] | None = None,
        bus: str = "fixed",
        bus_twist: np.ndarray | None = None,
        **kwargs: Any,
    ) -> None:
        """``init_qvel``: the arm's joint velocities at the episode start (default at rest);
        ``module_poses``: world poses (4x4) by module id where modules do not sit at their lattice
        pose (where an earlier episode left them): a plan executed as one continuous state.
        ``bus``: ``"fixed"`` (the structure is kinematic, world-fixed) or ``"free"`` (one free
        rigid body, the root of the arm's articulation: :mod:`maniskill_recon.sim.bus`), then
        ``bus_twist`` (6,): its start velocity (of the lattice origin) and angular velocity."""
        if bus not in ("fixed", "free"):
            raise ValueError(f"bus must be 'fixed' or 'free', not {bus!r}")
        self.bus_mode = bus
        self.bus_twist = np.zeros(6) if bus_twist is None else np.asarray(bus_twist, dtype=float).reshape(6)
        if bus == "free":
            robot_uids = "walker5_bus"
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.init_qvel = None if init_qvel is None else np.asarray(init_qvel, dtype=float).reshape(5)
        self.module_poses = {int(k): np.asarray(v, dtype=float) for k, v in (module_poses or {}).items()}
        kwargs.setdefault("sim_backend", "physx_cpu")
        self._episodes: dict[int, Any] = {}
        self._scene_episode: Any = None
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    def get_state_dict(self) -> dict:
        """ManiSkill's state dict (bodies, then the controllers' state), its body part read by
        :func:`~maniskill_recon.sim.fast_reads.sim_state_of` (the same tensors)."""
        state = sim_state_of(self.scene)
        controller = self.agent.get_controller_state()
        if len(controller) > 0:
            state["controller"] = controller
        return state

    # -- fail -------------------------------------------------------------------------------------
    #: Whether one env on the CPU takes the per-step shortcuts (Python floats for the masks,
    #: pure reads skipped where they decide nothing): the same values as the tensor code, which
    #: ``tests/test_handling_fast.py`` runs with this off to compare.
    SINGLE_ENV_SHORTCUTS = True

    @property
    def _single_cpu(self) -> bool:
        """Whether the per-step shortcuts of one env on the CPU apply."""
        return self.SINGLE_ENV_SHORTCUTS and not self.gpu_sim_enabled and self.num_envs == 1

    def _joints_at_limit(self) -> torch.Tensor:
        """(B,) whether a joint is driven into its limit: at it (within
        ``JOINT_LIMIT_MARGIN_RAD``) with its drive target beyond it (a planned path may reach a
        limit, the roll joints' +-pi; pushing through it is what fails)."""
        if self._single_cpu:
            return torch.tensor([self._joint_at_limit_single()], device=self.device)
        at_lo, below_lo, at_hi, above_hi = self._limit_bounds()
        q = self.agent.robot.get_qpos()[:, :5]
        target = drive_targets_of(self.agent.robot)[:, :5]
        return (((q <= at_lo) & (target < below_lo)) | ((q >= at_hi) & (target > above_hi))).any(dim=-1)

    def _limit_bounds(self) -> tuple[torch.Tensor, ...]:
        """The float32 bounds :meth:`_joints_at_limit` compares with: ``lo + m``, ``lo - m``,
        ``hi - m``, ``hi + m`` (``(5,)`` each, computed once as the tensor expression would)."""
        if getattr(self, "_limits", None) is None:
            lo, hi = (self._tensor(np.array(v)) for v in zip(*JOINT_LIMITS_RAD, strict=True))
            m = JOINT_LIMIT_MARGIN_RAD
            self._limits = (lo + m, lo - m, hi - m, hi + m)
        return self._limits

    def _joint_at_limit_single(self) -> bool:
        """:meth:`_joints_at_limit` of one env on the CPU: the same float32 comparisons, as Python
        floats (a float32 compares exactly as a float), on the PhysX joints' own values."""
        bounds = self.__dict__.get("_limit_rows")
        if bounds is None:
            bounds = self._limit_rows = list(zip(*(b.tolist() for b in self._limit_bounds()), strict=True))
        q = self.agent.robot._objs[0].qpos[:5].tolist()
        targets = drive_targets_of(self.agent.robot)[0, :5].tolist()
        return any(
            (qi <= at_lo and ti < below_lo) or (qi >= at_hi and ti > above_hi)
            for qi, ti, (at_lo, below_lo, at_hi, above_hi) in zip(q, targets, bounds, strict=True)
        )

    def _view_points(self) -> np.ndarray:
        """World points (``(n, 3)``) the cameras must see besides the structure."""
        return self.base_pose[None, :3, 3]

    # -- configuration ------------------------------------------------------------------------
    @property
    def _default_sim_config(self) -> SimConfig:
        # spacing: sub-scenes on the GPU backend must not overlap (structure plus a 2.5 m arm).
        # A free bus uses PhysX's PGS solver: on default16's first carry it drifted half as much
        # as TGS (the default, kept for the fixed structure); over the first 3 moves the two are
        # alike (1.3e-3 / 1.2e-3 of the arm's peak link momentum): the drift is float32 rounding
        # per substep, not the solver.
        return SimConfig(
            sim_freq=self.SIM_FREQ,
            control_freq=self.CONTROL_FREQ,
            spacing=20.0,
            scene_config=SceneConfig(gravity=np.zeros(3), enable_tgs=not self.free_bus),
        )

    #: What of ours holds the scene's objects (they keep it alive past ManiSkill's collection).
    _SCENE_REFS = ("modules", "carried", "goal_marker", "foothold_marker", "_drive", "segmentation_id_map")

    def _clear(self) -> None:
        if scene_gc.freezing():
            # what survives the collection is frozen: nothing may still reach the old scene
            for name in self._SCENE_REFS:
                self.__dict__.pop(name, None)
        super()._clear()
        scene_gc.after_scene_cleared()

    def _view(self, side: tuple[float, float, float], fov: float) -> Pose:
        """Camera from ``side`` tilted towards the base normal (where the arm stands), far enough
        that the structure and the view points fit in ``fov``."""
        pts = np.vstack([np.array(self.task.initial.cells, dtype=float) * L, self._view_points()])
        centre = (pts.min(0) + pts.max(0)) / 2
        radius = float(np.linalg.norm(pts - centre, axis=1).max()) + L / 2
        d = np.asarray(side, dtype=float) + 0.8 * self.base_pose[:3, 2]
        eye = centre + d / np.linalg.norm(d) * radius / math.sin(fov / 2)
        return sapien_utils.look_at(eye=eye, target=centre)

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        if getattr(self, "_obs_mode", None) == "none" and getattr(self, "render_mode", None) != "sensors":
            return []  # no observation reads a camera and none is rendered (the plan executor)
        pose = self._view((1.0, -1.0, 0.3), 1.0)
        return [CameraConfig("base_camera", pose=pose, width=128, height=128, fov=1.0, near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        pose = self._view((1.2, -0.9, 0.4), 1.0)
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.0, near=0.01, far=100)

    # -- loading ------------------------------------------------------------------------------
    @property
    def free_bus(self) -> bool:
        return self.bus_mode == "free"

    #: Free bus only: the carried module's pose in foot_b's frame, where it is welded to foot_b
    #: as a link of the arm (the carry); None when no module is carried.
    held: np.ndarray | None = None

    def _welded(self, n: int) -> bool:
        """Whether module ``n`` is part of the free bus (every module but a held one)."""
        return self.free_bus and n != self.carried_index

    def _check_backend(self) -> None:
        """One-line errors for what the GPU backend does not support, on the backend ManiSkill
        resolved (``sim_backend="auto"`` is the GPU one with several envs)."""
        if self.backend.sim_backend == "physx_cpu":
            return
        if self.free_bus:
            raise ValueError("bus='free' runs on the CPU backend only (its latches are drives)")
        if getattr(self, "check_fail", False):
            raise ValueError(
                "check_fail=True needs sim_backend='physx_cpu' (unexpected contacts are read from "
                "the CPU contacts); pass check_fail=False on the GPU backend"
            )

    def _load_agent(self, options: dict) -> None:
        self._check_backend()
        special = {"foot_a": self.FOOT_GROUPS, "foot_b": self.FOOT_GROUPS, "link4": self.LINK4_GROUPS}
        if self.free_bus:
            cfg = self.task.initial
            parts = [
                (f"module_{mid}", mtype, self._module_pose(mid, cell, o))
                for n, (mid, mtype, cell, o) in enumerate(
                    zip(cfg.ids, cfg.types, cfg.cells, cfg.orientations, strict=True)
                )
                if self._welded(n)
            ]
            self.bus_body = BusBody.of(parts)
            material = sapien.physx.PhysxMaterial(0.0, 0.0, 0.0)
            payload = None
            if self.carried_index is not None:
                assert self.held is not None, "a carry on a free bus starts with the module held"
                n = self.carried_index
                payload = (
                    f"module_{cfg.ids[n]}",
                    cfg.types[n],
                    self.held,
                    L / 2 - self.CARRIED_SHAPE_INSET_M,
                )
                special[payload[0]] = self.CARRIED_GROUPS
            Walker5Bus.pending = (
                self.bus_body, self.base_pose, material, self.MODULE_CONTACT_OFFSET_M, _mesh, payload
            )  # fmt: skip
            try:  # the bus frame is the lattice frame at the episode start
                super()._load_agent(options, sapien.Pose())
            finally:
                Walker5Bus.pending = None
            special["bus"] = self.MODULE_GROUPS
        else:
            # foot_a's frame is the base face frame: the URDF root frame is foot_a's frame.
            super()._load_agent(options, sapien_pose(self.base_pose))
        for link in self.agent.robot.links:
            for group, value in enumerate(special.get(link.name, self.LINK_GROUPS)):
                link.set_collision_group(group, value)

    def _build_modules(self) -> None:
        """``self.modules`` (kinematic actors, in configuration order; None for a module welded
        into a free bus) and their start poses."""
        cfg = self.task.initial
        self.modules: list[Actor | None] = []
        for n, (mid, mtype, cell, orient) in enumerate(
            zip(cfg.ids, cfg.types, cfg.cells, cfg.orientations, strict=True)
        ):
            if self.free_bus:  # welded into the bus, or held by foot_b: links of the arm
                self.modules.append(None)
                continue
            builder = self.scene.create_actor_builder()
            carried = n == self.carried_index and self.dynamic_payload
            # a carried module's faces slide along its neighbours' by design: frictionless (PhysX
            # averages the two materials' friction, so every module's is zero)
            material = sapien.physx.PhysxMaterial(0.0, 0.0, 0.0)
            half = L / 2 - self.CARRIED_SHAPE_INSET_M if carried else L / 2
            builder.add_box_collision(half_size=[half] * 3, material=material)
            builder.add_visual_from_file(_mesh(mtype))
            builder.initial_pose = sapien_pose(self._module_pose(mid, cell, orient))
            if carried:
                # a rigid body of its type's mass, part of the structure (kinematic on a fixed
                # bus, latched to a free one) until the latch to foot_b; the arm then moves it
                mass, inertia = module_mass(mtype)
                builder.set_mass_and_inertia(mass, sapien.Pose(), np.full(3, inertia))
                actor = builder.build(name=f"module_{mid}")
            else:
                actor = builder.build_kinematic(name=f"module_{mid}")
            for body in actor._bodies:
                for shape in body.collision_shapes:
                    shape.contact_offset = self.MODULE_CONTACT_OFFSET_M
            groups = self.CARRIED_GROUPS if n == self.carried_index else self.MODULE_GROUPS
            for group, value in enumerate(groups):
                actor.set_collision_group(group, value)
            self.modules.append(actor)
        self._module_poses = [
            self._tensor(raw_pose(self._module_pose(m, c, o)))
            for m, c, o in zip(cfg.ids, cfg.cells, cfg.orientations, strict=True)
        ]

    def _module_pose(self, mid: int, cell: tuple[int, int, int], orient: int) -> np.ndarray:
        pose = self.module_poses.get(mid)
        return pose_matrix(cell, orient) if pose is None else pose

    def _ghost(
        self, name: str, half_size: list[float], pose: np.ndarray, color: tuple[float, float, float, float]
    ) -> Actor:
        """A translucent marker for videos, hidden from the sensor camera."""
        builder = self.scene.create_actor_builder()
        builder.add_box_visual(half_size=half_size, material=sapien.render.RenderMaterial(base_color=color))
        builder.initial_pose = sapien_pose(pose)
        ghost = builder.build_kinematic(name=name)
        self._hidden_objects.append(ghost)
        return ghost

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=self.device)

    # -- episode start ------------------------------------------------------------------------
    def _reset_structure_and_arm(
        self, b: int, q_init: np.ndarray | torch.Tensor, base_raw: torch.Tensor | None = None
    ) -> None:
        """Modules at their poses (lattice, or ``module_poses``), the arm rooted at the base
        (``base_raw``, ``(b, 7)`` per env, default ``base_pose``) at ``q_init`` (``(5,)`` or
        ``(b, 5)``, plus noise) with ``init_qvel``."""
        for actor, raw in zip(self.modules, self._module_poses, strict=True):
            if actor is not None:
                actor.set_pose(Pose.create(raw.repeat(b, 1)))
        if self.free_bus:
            # the bus at the lattice frame, moving rigidly with its twist (PhysX takes a root
            # link's linear velocity at its centre of mass)
            self.agent.robot.set_pose(sapien.Pose())
            v, w = self.bus_twist[:3], self.bus_twist[3:]
            v_com = v + np.cross(w, self.bus_body.com)
            self.agent.robot.set_root_linear_velocity(self._tensor(v_com)[None].repeat(b, 1))
            self.agent.robot.set_root_angular_velocity(self._tensor(w)[None].repeat(b, 1))
        elif base_raw is not None:
            self.agent.robot.set_pose(Pose.create(base_raw))
        else:
            self.agent.robot.set_pose(sapien_pose(self.base_pose))
        q0 = torch.as_tensor(np.asarray(q_init), dtype=torch.float32).reshape(-1, 5).expand(b, 5)
        q0 = q0 + self.robot_init_qpos_noise * torch.randn((b, 5))
        lo, hi = (torch.tensor(v, dtype=torch.float32) for v in zip(*JOINT_LIMITS_RAD, strict=True))
        self.agent.reset(torch.clamp(q0, lo, hi))
        if self.init_qvel is not None:
            self.agent.robot.set_qvel(torch.as_tensor(self.init_qvel, dtype=torch.float32).repeat(b, 1))

    # -- the bus frame ------------------------------------------------------------------------
    def bus_pose(self) -> Pose:
        """The structure's frame in the world (``(B,)``): the free bus's root link, or the
        identity for the world-fixed structure. Every error is measured in this frame."""
        if self.free_bus:
            return pose_of(self.agent.robot.links_map["bus"])
        return Pose.create(self._tensor(np.array([0, 0, 0, 1, 0, 0, 0]))[None].repeat(self.num_envs, 1))

    def in_bus(self, pose: Pose) -> Pose:
        """``pose`` (world) in the bus frame."""
        return self.bus_pose().inv() * pose if self.free_bus else pose

    def bus_twist_now(self) -> np.ndarray:
        """(6,) the bus's velocity at its frame's origin and its angular velocity (world, env 0);
        zero for the fixed structure."""
        if not self.free_bus:
            return np.zeros(6)
        link = self.agent.robot.links_map["bus"]._bodies[0]
        w = np.asarray(link.angular_velocity, dtype=float)
        T = self.bus_pose().to_transformation_matrix()[0].numpy().astype(float)
        com = T[:3, :3] @ self.bus_body.com + T[:3, 3]
        v_origin = np.asarray(link.linear_velocity, dtype=float) + np.cross(w, T[:3, 3] - com)
        return np.concatenate([v_origin, w])

    def module_at(self, point: np.ndarray) -> str:
        """The name of the bus module nearest the world ``point`` (a contact point on the bus)."""
        T = self.bus_pose().to_transformation_matrix()[0].numpy().astype(float)
        local = T[:3, :3].T @ (np.asarray(point, dtype=float) - T[:3, 3])
        names = [name for name, _, _ in self.bus_body.modules]
        centres = np.array([P[:3, 3] for _, _, P in self.bus_body.modules])
        return names[int(np.argmin(np.abs(centres - local).max(axis=1)))]

    def momentum(self) -> tuple[np.ndarray, float]:
        """Total linear momentum (kg m/s, world, env 0) of every dynamic body (the articulation's
        links, a bus and a held module among them, and a carried module) and the largest momentum
        of one link of the arm itself."""
        total, peak, _ = self.momentum_check()
        return total, peak

    def momentum_check(self) -> tuple[np.ndarray, float, float]:
        """:meth:`momentum`, and the largest momentum of one body other than the bus (a link of
        the arm, or a held or carried module: in a carry the module carries far more momentum
        than any link, and it is the momentum the bus must take up)."""
        total, peak, body_peak = np.zeros(3), 0.0, 0.0
        for link in self.agent.robot.links:
            body = link._bodies[0]
            p = float(body.mass) * np.asarray(body.linear_velocity, dtype=float)
            total += p
            size = float(np.linalg.norm(p))
            if link.name in self.agent.arm_link_names:
                peak = max(peak, size)
            if link.name != "bus":
                body_peak = max(body_peak, size)
        for actor in self.modules:
            if actor is not None and not actor._bodies[0].kinematic:
                body = actor._bodies[0]
                p = float(body.mass) * np.asarray(body.linear_velocity, dtype=float)
                total += p
                body_peak = max(body_peak, float(np.linalg.norm(p)))
        return total, peak, body_peak

    def structure_poses(self) -> list[np.ndarray]:
        """Every module's pose (4x4, configuration order) in the bus frame now: a module of a free
        bus where it was welded, a held or carried one where the arm has it."""
        cfg = self.task.initial
        out = []
        for n, (mid, cell, o) in enumerate(zip(cfg.ids, cfg.cells, cfg.orientations, strict=True)):
            if self.free_bus and n == self.carried_index:
                pose = self.in_bus(self.agent.robot.links_map[f"module_{mid}"].pose)
            elif self.modules[n] is not None:
                pose = self.in_bus(self.modules[n].pose)
            else:
                out.append(self._module_pose(mid, cell, o))
                continue
            out.append(pose.to_transformation_matrix()[0].numpy().astype(float))
        return out
