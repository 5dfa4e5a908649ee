"""One SAPIEN scene that draws recorded states: the modules in their type colours, walker5, the
ghost of a target cell, one camera.

It has no physics of its own: every pose is set from a :class:`~maniskill_recon.render.recorder.Sample`
(or a configuration, for a still), so one scene and one camera serve a whole run. Rendering is
off-screen on whatever Vulkan device SAPIEN finds (on a CPU-only machine Mesa's lavapipe, see the
setup notes).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from typing import Any

import numpy as np

from maniskill_recon.model import Configuration, Task
from maniskill_recon.motion.handling import L, pose_matrix
from maniskill_recon.render.palette import GHOST_RGBA, RGB, palette, unit
from maniskill_recon.render.recorder import Sample

#: SAPIEN's render device for the pictures: the one the project's envs render on.
RENDER_DEVICE = "cpu"
#: Vertical field of view of the video camera (rad).
FOV_Y = 0.9
#: Where hidden things wait (a SAPIEN visual cannot be removed cheaply; far behind the camera).
AWAY = np.diag([1.0, 1.0, 1.0, 1.0])
AWAY[:3, 3] = (0.0, 0.0, -1.0e4)


def _sapien_pose(T: np.ndarray) -> Any:  # a sapien.Pose (sapien is imported lazily)
    import sapien

    return sapien.Pose(np.asarray(T, dtype=np.float32))


class SceneRenderer:
    """Draws the modules of ``task`` (every id of its initial configuration) and the arm."""

    def __init__(self, task: Task, width: int = 512, height: int = 512, fov_y: float = FOV_Y) -> None:
        os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))  # SAPIEN wants one
        import sapien

        from maniskill_recon.sim.agent import WALKER5_URDF_PATH
        from maniskill_recon.sim.structure_env import _mesh

        self.width, self.height, self.fov_y = width, height, fov_y
        cfg = task.initial
        self.colors: dict[str, RGB] = palette(cfg.types)
        self.types = dict(zip(cfg.ids, cfg.types, strict=True))
        # ManiSkill sets these process-wide for its own cameras (uint8 colour for some shaders).
        # "minimal" (forward shading) draws these lit, untextured boxes as "default" does at less
        # than half its cost on a CPU rasteriser, which is most of a video's rendering time.
        sapien.render.set_camera_shader_dir("minimal")
        sapien.render.set_picture_format("Color", "r32g32b32a32sfloat")
        # on the render device this project's ManiSkill envs use (``render_backend="cpu"``): a
        # process can hold one, and a scene on SAPIEN's default device first would make every
        # env after it fail ("only supports single-GPU rendering"), and the other way round
        systems = [sapien.physx.PhysxCpuSystem(), sapien.render.RenderSystem(sapien.Device(RENDER_DEVICE))]
        scene = self.scene = sapien.Scene(systems)
        scene.set_ambient_light([0.35, 0.35, 0.38])
        scene.add_directional_light([-0.4, 0.6, -1.0], [0.9, 0.9, 0.85])
        scene.add_directional_light([0.6, -0.3, 0.4], [0.35, 0.35, 0.4])
        self.modules = {}
        for mid, mtype in self.types.items():
            builder = scene.create_actor_builder()
            builder.add_visual_from_file(_mesh(mtype))
            actor = builder.build_kinematic(name=f"module_{mid}")
            self._tint(actor, self.colors[mtype])
            self.modules[mid] = actor
        builder = scene.create_actor_builder()
        builder.add_box_visual(
            half_size=[L / 2 * 1.02] * 3, material=sapien.render.RenderMaterial(base_color=list(GHOST_RGBA))
        )
        self.ghost = builder.build_kinematic(name="ghost")
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        self.arm = loader.load(str(WALKER5_URDF_PATH))
        self.camera = scene.add_camera("video", width, height, fov_y, 0.05, 200.0)

    @staticmethod
    def _tint(actor: Any, rgb: RGB) -> None:
        """The module body in its type's colour: the meshes' first material is the body
        (``assets/modules/make_modules.py`` writes it first); rings and features keep theirs."""
        import sapien

        for body in actor.components:
            if isinstance(body, sapien.render.RenderBodyComponent):
                for shape in body.render_shapes:
                    parts = getattr(shape, "parts", [])
                    if parts:
                        parts[0].material.base_color = list(unit(rgb))

    def set_camera(self, pose: np.ndarray) -> None:
        """The camera's pose (4x4, x forward, y left, z up)."""
        self.camera.entity.set_pose(_sapien_pose(pose))

    def show(
        self,
        modules: Mapping[int, np.ndarray],
        root: np.ndarray | None = None,
        q: np.ndarray | None = None,
        ghost: np.ndarray | None = None,
    ) -> None:
        """Place the modules (id -> world pose; the others hidden), the arm (foot_a at ``root``,
        joints ``q``; hidden when None) and the ghost (hidden when None)."""
        for mid, actor in self.modules.items():
            actor.set_pose(_sapien_pose(modules.get(mid, AWAY)))
        self.ghost.set_pose(_sapien_pose(AWAY if ghost is None else ghost))
        self.arm.set_root_pose(_sapien_pose(AWAY if root is None else root))
        self.arm.set_qpos(np.zeros(5) if q is None else np.asarray(q, dtype=np.float32))

    def show_sample(self, s: Sample) -> None:
        """Place everything as the recorded state ``s`` has it."""
        self.show(s.module_poses(), s.root, s.q, s.ghost())

    def show_configuration(self, config: Configuration) -> None:
        """The modules of ``config`` on their lattice poses, no arm."""
        self.show(
            {
                mid: pose_matrix(c, o)
                for mid, c, o in zip(config.ids, config.cells, config.orientations, strict=True)
            }
        )

    def picture(self) -> np.ndarray:
        """``(height, width, 3)`` uint8 of what the camera sees now, on a dark background."""
        self.scene.update_render()
        self.camera.take_picture()
        rgba = np.asarray(self.camera.get_picture("Color"))
        if rgba.dtype == np.uint8:
            rgba = rgba.astype(np.float32) / 255.0
        rgb, alpha = rgba[..., :3], rgba[..., 3:4]
        background = np.array([0.06, 0.07, 0.10], dtype=np.float32)
        img = rgb * alpha + background * (1.0 - alpha)
        return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
