"""The walker5 walking arm as a ManiSkill agent (uid ``"walker5"``).

The URDF is the repository's ``assets/robots/walker5/walker5.urdf`` (generated from
:mod:`maniskill_recon.kinematics.constants`, so the simulated arm and the closed-form kinematics
share one geometry). foot_a is the root and is fixed: the arm stands docked on one face of the
structure and the environment places foot_a's frame on that face (see
:mod:`maniskill_recon.sim.handling_env`).
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import PDJointPosControllerConfig, PDJointPosVelControllerConfig
from mani_skill.agents.registration import register_agent
from mani_skill.utils.structs import Link

from maniskill_recon.assets import ASSETS_DIR
from maniskill_recon.kinematics.constants import JOINT_EFFORT_NM, JOINT_NAMES, JOINT_VELOCITY_RAD_S
from maniskill_recon.sim.fast_reads import fast_drive_writes

#: Resolved like :mod:`maniskill_recon.assets` (``RECON_ASSETS`` overrides the source-tree folder).
WALKER5_URDF_PATH = ASSETS_DIR / "robots" / "walker5" / "walker5.urdf"


@register_agent()
class Walker5(BaseAgent):
    """Symmetric 5-DOF R-P-P-P-R walking arm with a docking foot at each end.

    Controllers (the first is the default):

    * ``pd_joint_delta_pos``: joint target increments, normalised to ``[-1, 1]`` ->
      ``+-MAX_DELTA_RAD`` per control step. A zero action holds the current pose, which makes it the
      safe default for a free-flying structure.
    * ``pd_joint_pos``: absolute joint targets in radians.
    * ``pd_joint_pos_vel``: absolute joint targets plus joint velocity targets (rad, rad/s): what a
      scripted trajectory sends; the velocity feed-forward removes the PD loop's damping lag
      (``damping / stiffness * speed``, 0.1 s worth of motion), which would pull the arm centimetres
      off its collision-checked path.

    Gains: the arm works in zero gravity with no payload force (a carried module is attached
    kinematically), so the PD loop only fights inertia and holds a pose with zero steady-state
    error. The pitch gains are about critically damped for the straight arm's inertia about j2
    (~20 kg m^2); the force limits are the actuators' torques.
    """

    uid = "walker5"
    urdf_path = str(WALKER5_URDF_PATH)
    fix_root_link = True
    # Adjacent links never collide (PhysX skips parent/child pairs); the others may, when folded.
    disable_self_collisions = False

    #: ``rest``: the straight arm standing on its base face (foot_b 5 L out along the face normal).
    keyframes = dict(rest=Keyframe(qpos=np.zeros(5), pose=sapien.Pose()))

    arm_joint_names: tuple[str, ...] = JOINT_NAMES
    #: The arm's own links (an articulation may hold more: a free bus, a held module).
    arm_link_names: tuple[str, ...] = ("foot_a", "link1", "link2", "link3", "link4", "foot_b")
    #: Roll joints j1/j5 move little inertia; pitch joints j2..j4 carry the long lever arms. Stiff
    #: enough that foot_b stays within a few millimetres of its path with a carried module (the
    #: effort limits still bound the torques).
    arm_stiffness: tuple[float, ...] = (2.0e4, 1.0e5, 1.0e5, 1.0e5, 2.0e4)
    arm_damping: tuple[float, ...] = (6.3e2, 3.2e3, 3.2e3, 3.2e3, 6.3e2)
    arm_force_limit: tuple[float, ...] = JOINT_EFFORT_NM
    #: Largest target step of ``pd_joint_delta_pos`` (rad per control step): at 20 Hz this is the
    #: actuators' 0.5 rad/s.
    MAX_DELTA_RAD: float = 0.025

    foot_a: Link
    foot_b: Link

    @property
    def _controller_configs(self) -> dict[str, dict[str, PDJointPosControllerConfig]]:
        # One named controller ("arm") per mode: ManiSkill then combines them, and its tools
        # (replay_trajectory's conversion to pd_joint_delta_pos) look the arm up by that name.
        common = dict(
            stiffness=self.arm_stiffness,
            damping=self.arm_damping,
            force_limit=self.arm_force_limit,
        )
        modes = dict(
            pd_joint_delta_pos=PDJointPosControllerConfig(
                list(self.arm_joint_names),
                lower=-self.MAX_DELTA_RAD,
                upper=self.MAX_DELTA_RAD,
                use_delta=True,
                normalize_action=True,
                **common,
            ),
            pd_joint_pos=PDJointPosControllerConfig(
                list(self.arm_joint_names), lower=None, upper=None, normalize_action=False, **common
            ),
            pd_joint_pos_vel=PDJointPosVelControllerConfig(
                list(self.arm_joint_names),
                lower=None,
                upper=None,
                vel_lower=[-v for v in JOINT_VELOCITY_RAD_S],
                vel_upper=list(JOINT_VELOCITY_RAD_S),
                normalize_action=False,
                **common,
            ),
        )
        return {mode: dict(arm=config) for mode, config in modes.items()}

    def set_control_mode(self, control_mode: str | None = None) -> None:
        """ManiSkill's, with the new controller's drive targets written to PhysX directly (the
        same float32 values: :func:`~maniskill_recon.sim.fast_reads.fast_drive_writes`)."""
        created = (control_mode or self._default_control_mode) not in self.controllers
        super().set_control_mode(control_mode)
        if created:
            for controller in getattr(self.controller, "controllers", {}).values():
                fast_drive_writes(controller)

    def set_action(self, action: torch.Tensor) -> None:
        """ManiSkill's, with its NaN check done by torch on the action tensor: ManiSkill's
        ``np.isnan`` of the tensor goes through numpy's array protocol at every control step (a
        third of ``set_action``'s own time in a profile of the demonstration generator)."""
        if not self.scene.gpu_sim_enabled and bool(torch.isnan(torch.as_tensor(action)).any()):
            raise ValueError("Action cannot be NaN. Environment received:", action)
        self.controller.set_action(action)

    def _after_init(self) -> None:
        # Handles on the two docking feet (their link frames are the kinematics' foot frames).
        self.foot_a = self.robot.links_map["foot_a"]
        self.foot_b = self.robot.links_map["foot_b"]
