"""Cheap per-step reads of the CPU simulation, bit-identical to ManiSkill's own accessors.

A control step of a plan's execution reads foot_b's pose, the carried module's pose and the bus
frame several times; ManiSkill's ``Link.pose`` / ``Actor.pose`` builds each through
``Pose.create`` (lists, ``torch.tensor`` copies, ``hstack``), and its joint drive setters convert
every scalar target through a tensor. On the CPU backend with one env the same float32 numbers
come straight from the SAPIEN body: :func:`pose_of` returns a ``Pose`` whose ``raw_pose`` equals
``obj.pose.raw_pose`` exactly (same dtype, same values), and :func:`fast_drive_writes` makes a
controller write the same float32 targets to the same PhysX joints. On the GPU backend, or with
several envs, ManiSkill's own accessors are used.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.structs import Actor, Link, Pose


def _single_cpu(obj: Actor | Link) -> bool:
    return len(obj._objs) == 1 and not obj.scene.gpu_sim_enabled


def raw_pose_of(obj: Actor | Link) -> np.ndarray:
    """``obj.pose.raw_pose[0]`` as a float32 numpy ``(7,)`` (p, wxyz) of env 0."""
    if not _single_cpu(obj):
        return obj.pose.raw_pose[0].cpu().numpy()
    # a link's component knows its entity's pose; an actor's object is the entity itself
    sp = obj._objs[0].entity_pose if isinstance(obj, Link) else obj._objs[0].pose
    return np.concatenate([sp.p, sp.q])


def pose_of(obj: Actor | Link) -> Pose:
    """``obj.pose`` (a ManiSkill ``Pose``, the same values and dtype), without ``Pose.create``'s
    conversions on the CPU backend with one env."""
    if not _single_cpu(obj):
        return obj.pose
    return Pose(raw_pose=torch.from_numpy(raw_pose_of(obj))[None])


class MatrixMemo:
    """The 4x4 transform of a raw pose, as ManiSkill's ``Pose.to_transformation_matrix`` computes
    it (float32 quaternion to matrix, then float64), recomputed only when the raw pose changes
    (a root that does not move, such as foot_a on a world-fixed structure, costs one comparison a
    step)."""

    def __init__(self) -> None:
        self._raw: np.ndarray | None = None
        self._matrix = np.eye(4)

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        if self._raw is None or not np.array_equal(raw, self._raw):
            mat = torch.zeros((1, 4, 4))
            q = torch.from_numpy(np.ascontiguousarray(raw[3:]))[None]
            mat[..., :3, :3] = quaternion_to_matrix(q)
            mat[..., :3, 3] = torch.from_numpy(np.ascontiguousarray(raw[:3]))[None]
            mat[..., 3, 3] = 1
            self._raw, self._matrix = raw.copy(), mat[0].numpy().astype(float)
        return self._matrix


def fast_drive_writes(controller: Any) -> None:
    """Make a ManiSkill joint controller (``PDJointPosController`` and its subclasses, the object
    itself: ManiSkill's action conversion checks the exact class) write its position and velocity
    targets to the PhysX joints directly on the CPU backend with one env: the same float32 values
    ManiSkill's per-joint setters write, without their tensor conversions."""
    art = controller.articulation
    if art.scene.gpu_sim_enabled or len(art._objs) != 1:
        return
    joints = [j._objs[0] for j in controller.joints]

    def write(targets: Any, attr: str) -> None:
        values = np.asarray(torch.as_tensor(targets)[0].detach().cpu().numpy(), dtype=np.float32)
        for joint, k in zip(joints, range(len(joints)), strict=True):
            setattr(joint, attr, values[k : k + 1])

    controller.set_drive_targets = lambda targets: write(targets, "drive_target")
    if hasattr(controller, "set_drive_velocity_targets"):
        controller.set_drive_velocity_targets = lambda targets: write(targets, "drive_velocity_target")


def drive_targets_of(articulation: Any) -> torch.Tensor:
    """``articulation.get_drive_targets()`` (``(1, dof)`` float32, the active joints' position
    targets), read from the PhysX joints directly on the CPU backend with one env."""
    if articulation.scene.gpu_sim_enabled or len(articulation._objs) != 1:
        return articulation.get_drive_targets()
    joints = articulation.__dict__.get("_recon_px_active")
    if joints is None:  # the articulation's active joints are fixed once it is built
        joints = [j._objs[0] for j in articulation.active_joints]
        articulation.__dict__["_recon_px_active"] = joints
    return torch.from_numpy(np.concatenate([j.drive_target for j in joints]))[None]


def _state_layout(scene: Any) -> tuple[list[tuple[str, Any, Any]], list[tuple[str, Any, Any, Any]]]:
    """The bodies :func:`sim_state_of` reads, resolved once per scene (its registry is fixed once
    the scene is loaded, and an actor's body type is fixed when it is built): ``(name, entity,
    dynamic body or None)`` per non-static actor, ``(name, root link, root body, articulation)``
    per articulation."""
    reg = scene.state_dict_registry
    key = (len(reg.actors), len(reg.articulations))
    cached = scene.__dict__.get("_recon_state_layout")
    if cached is not None and cached[0] == key:
        return cached[1]
    actors = [
        (name, a._objs[0], a._bodies[0] if a.px_body_type == "dynamic" else None)
        for name, a in reg.actors.items()
        if a.px_body_type != "static"
    ]
    arts = [
        (name, art.root._objs[0], art.root._bodies[0], art._objs[0])
        for name, art in reg.articulations.items()
    ]
    scene.__dict__["_recon_state_layout"] = (key, (actors, arts))
    return actors, arts


def _articulation_row(root: Any, body: Any, px: Any) -> np.ndarray:
    """ManiSkill's state row of an articulation: root pose, root velocities, qpos, qvel."""
    pose = root.entity_pose
    parts = (pose.p, pose.q, body.linear_velocity, body.angular_velocity, px.qpos, px.qvel)
    return np.concatenate(parts).astype(np.float32, copy=False)


def _fill_actor_rows(rows: np.ndarray, actors: list[tuple[str, Any, Any]]) -> None:
    """Each actor's state row (pose, then its velocities; zero for a kinematic one, as ManiSkill's)
    into the zeroed ``(len(actors), 13)`` float32 ``rows``."""
    for row, (_, entity, body) in zip(rows, actors, strict=True):
        pose = entity.pose
        row[:3], row[3:7] = pose.p, pose.q
        if body is not None:
            row[7:10], row[10:13] = body.linear_velocity, body.angular_velocity


def sim_state_of(scene: Any) -> dict:
    """``scene.get_sim_state()`` (ManiSkill's state of every non-static actor and every
    articulation, float32 ``(1, D)`` tensors), read from the SAPIEN bodies directly on the CPU
    backend with one env: ``RecordEpisode`` takes it after every step, and ManiSkill builds each
    actor's row through ``Pose.create`` and several tensor copies. The actors' rows are rows of
    one fresh array per call (the bodies to read are resolved once per scene)."""
    if scene.gpu_sim_enabled or scene.num_envs != 1:
        return scene.get_sim_state()
    actors, arts = _state_layout(scene)
    out: dict = {}
    if actors:
        rows = np.zeros((len(actors), 13), dtype=np.float32)
        _fill_actor_rows(rows, actors)
        out["actors"] = {name: torch.from_numpy(rows[i : i + 1]) for i, (name, _, _) in enumerate(actors)}
    if arts:
        state: dict[str, torch.Tensor] = {}
        for name, root, body, px in arts:
            state[name] = torch.from_numpy(_articulation_row(root, body, px)[None])
        out["articulations"] = state
    return out


class FlatState(NamedTuple):
    """A state dict of two levels (group, key) of ``(1, w)`` float32 arrays as one ``(1, D)``
    float32 row, the leaves side by side in the dict's order, and its layout: what the
    demonstration recorder keeps per step (its leaves are cut out once per episode)."""

    layout: tuple[tuple[str, str, int], ...]  # (group, key, width) of each leaf, in order
    row: np.ndarray

    def leaves(self, block: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """The state dict of ``block`` (rows of this layout: the leaves on its last axis, views)."""
        out: dict[str, dict[str, np.ndarray]] = {}
        start = 0
        for group, key, width in self.layout:
            out.setdefault(group, {})[key] = block[..., start : start + width]
            start += width
        return out


def sim_state_row(scene: Any) -> FlatState | None:
    """:func:`sim_state_of` as a :class:`FlatState` (the same float32 values, no tensors), on the
    CPU backend with one env; None otherwise."""
    if scene.gpu_sim_enabled or scene.num_envs != 1:
        return None
    actors, arts = _state_layout(scene)
    cached = scene.__dict__.get("_recon_flat_layout")
    if cached is None or cached[0] is not actors:
        widths = [13 + 2 * len(px.qpos) for _, _, _, px in arts]
        layout = tuple(("actors", name, 13) for name, _, _ in actors) + tuple(
            ("articulations", name, w) for (name, _, _, _), w in zip(arts, widths, strict=True)
        )
        cached = scene.__dict__["_recon_flat_layout"] = (actors, layout, 13 * len(actors) + sum(widths))
    _, layout, width = cached
    row = np.zeros((1, width), dtype=np.float32)
    n = 13 * len(actors)
    _fill_actor_rows(row[0, :n].reshape(len(actors), 13), actors)
    for _, root, body, px in arts:
        values = _articulation_row(root, body, px)
        row[0, n : n + len(values)] = values
        n += len(values)
    return FlatState(layout, row)
