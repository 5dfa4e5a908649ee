"""What an execution did, kept at a fixed simulated rate for the video and the figures.

:class:`Recorder` is handed to every simulated episode of a plan's execution
(:func:`~maniskill_recon.sim.episodes.track`). It keeps, every :attr:`Recorder.every` control
steps, the arm's root (foot_a) and joints, the structure's frame and the carried module's pose,
all in one world frame for the whole run (on a free bus the frame of the first episode, chained
through :class:`~maniskill_recon.sim.bus.BusTracker`), and the move in progress
(:class:`Context`). Nothing is rendered while the physics runs: a frame is drawn later only where
the playback needs one (:mod:`~maniskill_recon.render.video`). Reading poses does not change the
simulation.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from maniskill_recon.kinematics import fk
from maniskill_recon.model import Configuration, Move, Task
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.motion import joint_positions
from maniskill_recon.motion.handling import L, pose_matrix


@dataclass(frozen=True)
class Context:
    """The move in progress as the overlay tells it."""

    move: int = -1  # index in the plan; -1 before the first move
    moves_total: int = 0
    module: int | None = None
    module_type: str = ""
    target_cell: tuple[int, int, int] | None = None
    carries_done: int = 0
    walking_steps: int = 0
    phase: str = ""  # "walk" or "carry"


@dataclass(frozen=True)
class Sample:
    """The scene at simulated time ``t`` (s since the run's start), world frame."""

    t: float
    root: np.ndarray  # 4x4, foot_a
    q: np.ndarray  # (5,) joints
    bus: np.ndarray  # 4x4, the structure's frame
    structure: dict[int, np.ndarray]  # id -> 4x4 in the structure's frame (shared per episode)
    carried: tuple[int, np.ndarray] | None  # (id, 4x4 world) of a module on the move
    context: Context

    def module_poses(self) -> dict[int, np.ndarray]:
        """Every module's world pose."""
        out = {mid: self.bus @ T for mid, T in self.structure.items()}
        if self.carried is not None:
            out[self.carried[0]] = self.carried[1]
        return out

    def ghost(self) -> np.ndarray | None:
        """World pose of the current move's target cell (None between moves)."""
        c = self.context.target_cell
        return None if c is None else self.bus @ pose_matrix(c, 0)

    def points(self) -> np.ndarray:
        """Points that must stay in view: the arm's joints and feet, every module's corners."""
        joints = joint_positions(self.q) @ self.root[:3, :3].T + self.root[:3, 3]
        foot_b = (self.root @ fk(self.q))[:3, 3]
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * (L / 2)
        cubes = [T[:3, 3] + corners @ T[:3, :3].T for T in self.module_poses().values()]
        ghost = self.ghost()
        if ghost is not None:
            cubes.append(ghost[:3, 3] + corners)
        return np.vstack([joints, foot_b[None], *cubes])


@dataclass
class Recorder:
    """Collects :class:`Sample` s at every ``every``-th control step of every episode."""

    task: Task
    every: int = 2
    samples: list[Sample] = field(default_factory=list)
    context: Context = field(default_factory=Context)
    t: float = 0.0
    _frame: np.ndarray = field(default_factory=lambda: np.eye(4))
    _structure: dict[int, np.ndarray] = field(default_factory=dict)
    _step: int = 0

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"every must be >= 1, got {self.every}")
        cfg = self.task.initial
        self._structure = {
            mid: pose_matrix(c, o) for mid, c, o in zip(cfg.ids, cfg.cells, cfg.orientations, strict=True)
        }

    @property
    def types(self) -> dict[int, str]:
        cfg = self.task.initial
        return dict(zip(cfg.ids, cfg.types, strict=True))

    def start_move(self, n: int, total: int, config: Configuration, move: Move, carries_done: int) -> None:
        """Move ``n`` of the plan's ``total`` begins (its walk, then its carry) from ``config``."""
        i = config.ids.index(move.module)
        self.context = replace(
            self.context,
            move=n,
            moves_total=total,
            module=move.module,
            module_type=config.types[i],
            target_cell=config.destination(move),
            carries_done=carries_done,
            phase="walk",
        )

    def begin(self, u: Any, phase: str, frame: np.ndarray | None = None) -> None:
        """An episode starts: ``u`` is the unwrapped env, ``frame`` (4x4) its world in the run's
        world (a free bus's episodes each start in the structure's frame)."""
        self._frame = np.eye(4) if frame is None else np.asarray(frame, dtype=float)
        cfg = u.task.initial
        self._structure = dict(zip(cfg.ids, u.structure_poses(), strict=True))
        self.context = replace(self.context, phase=phase)
        self._step = 0
        self.sample(u)

    def step(self, u: Any) -> None:
        """One control step was simulated."""
        self._step += 1
        self.t += 1.0 / u.CONTROL_FREQ
        if self._step % self.every == 0:
            self.sample(u)

    def end(self, landed: bool = False, carried: bool = False) -> None:
        """An episode ended: a walking step that landed, or a carry that docked, is counted."""
        c = self.context
        self.context = replace(
            c, walking_steps=c.walking_steps + int(landed), carries_done=c.carries_done + int(carried)
        )

    def sample(self, u: Any) -> None:
        """Keep the scene now."""

        def world(pose: Any) -> np.ndarray:
            return self._frame @ pose.to_transformation_matrix()[0].numpy().astype(float)

        carried = None
        index = getattr(u, "carried_index", None)
        if index is not None:
            mid = u.task.initial.ids[index]
            link = u.agent.robot.links_map[f"module_{mid}"] if u.free_bus else u.modules[index]
            carried = (mid, world(link.pose))
        self.samples.append(
            Sample(
                t=self.t,
                root=world(u.agent.foot_a.pose),
                q=u.agent.robot.get_qpos()[0].numpy().astype(float),
                bus=world(u.bus_pose()),
                structure=self._structure,
                carried=carried,
                context=self.context,
            )
        )

    def finish(self) -> None:
        """After the run: the last state, with the last move's counts (no move in progress)."""
        if self.samples:
            last = self.samples[-1]
            self.samples.append(replace(last, t=self.t, context=replace(self.context, phase="done")))


#: The phases a :class:`Context` names, in the order their codes are saved.
PHASES = ("", "walk", "carry", "done")


def save_samples(path: str | os.PathLike[str], task: Task, samples: list[Sample]) -> None:
    """``samples`` as one ``.npz`` of plain arrays (no pickle), written atomically."""
    structures: dict[int, int] = {}  # id() of a shared per-episode dict -> its index
    for s in samples:
        structures.setdefault(id(s.structure), len(structures))
    ids = list(task.initial.ids)
    by_index = {i: s.structure for s in samples for i in [structures[id(s.structure)]]}
    types = sorted({s.context.module_type for s in samples})
    c = [s.context for s in samples]
    data = dict(
        task=np.array(task.name),
        ids=np.array(ids),
        t=np.array([s.t for s in samples]),
        root=np.array([s.root for s in samples]),
        q=np.array([s.q for s in samples]),
        bus=np.array([s.bus for s in samples]),
        episode=np.array([structures[id(s.structure)] for s in samples]),
        structures=np.array([[by_index[k][m] for m in ids] for k in range(len(by_index))]).reshape(
            -1, len(ids), 4, 4
        ),
        carried_id=np.array([-1 if s.carried is None else s.carried[0] for s in samples]),
        carried=np.array([np.eye(4) if s.carried is None else s.carried[1] for s in samples]),
        types=np.array(types),
        move=np.array([x.move for x in c]),
        moves_total=np.array([x.moves_total for x in c]),
        module=np.array([-1 if x.module is None else x.module for x in c]),
        module_type=np.array([types.index(x.module_type) for x in c]),
        target=np.array([(0, 0, 0) if x.target_cell is None else x.target_cell for x in c]),
        has_target=np.array([x.target_cell is not None for x in c]),
        carries_done=np.array([x.carries_done for x in c]),
        walking_steps=np.array([x.walking_steps for x in c]),
        phase=np.array([PHASES.index(x.phase) for x in c]),
    )
    buf = io.BytesIO()
    np.savez_compressed(buf, **data)
    write_bytes_atomic(path, buf.getvalue())


def load_samples(path: str | os.PathLike[str], task: Task) -> list[Sample]:
    """The samples :func:`save_samples` wrote for ``task`` (a file of another task is an error)."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if str(d["task"]) != task.name or d["ids"].tolist() != list(task.initial.ids):
        raise ReconError(f"{path}: states of task {str(d['task'])!r}, not {task.name!r}")
    ids, types = d["ids"].tolist(), d["types"].tolist()
    structures = [dict(zip(ids, S, strict=True)) for S in d["structures"]]
    out = []
    for k in range(len(d["t"])):
        ctx = Context(
            int(d["move"][k]),
            int(d["moves_total"][k]),
            None if d["module"][k] < 0 else int(d["module"][k]),
            types[int(d["module_type"][k])],
            tuple(int(v) for v in d["target"][k]) if d["has_target"][k] else None,
            int(d["carries_done"][k]),
            int(d["walking_steps"][k]),
            PHASES[int(d["phase"][k])],
        )
        carried = None if d["carried_id"][k] < 0 else (int(d["carried_id"][k]), d["carried"][k])
        out.append(
            Sample(
                float(d["t"][k]),
                d["root"][k],
                d["q"][k],
                d["bus"][k],
                structures[int(d["episode"][k])],
                carried,
                ctx,
            )
        )
    return out
