"""Depth perception for docking: a known face's pose from a depth camera on the docking foot.

Pure numpy and open3d (the optional ``pointcloud`` extra, imported only where ICP or ray casting
runs; a missing open3d is a one-line :class:`~maniskill_recon.model.errors.ReconError`):

* :mod:`.camera`: pinhole intrinsics, depth image -> point cloud (OpenCV camera frame);
* :mod:`.face_model`: points and normals of a face sampled from a module's mesh (face frame);
* :mod:`.icp`: the face's pose from a cloud by staged point-to-plane ICP from the planned pose,
  with a flag where the view does not determine it;
* :mod:`.noise`: depth noise and dropout, rigid calibration errors of exact size;
* :mod:`.metrics`: pose errors as a dock is measured (nearest of the face's 4 rolls);
* :mod:`.synthetic`: ray-cast depth images of meshes (ground truth for tests).

The simulated experiment is :mod:`maniskill_recon.sim.depth_dock`.
"""

from maniskill_recon.perception.camera import CV_IN_SAPIEN, Intrinsics, depth_to_points
from maniskill_recon.perception.face_model import FaceModel, face_model_from_meshes, structure_face_model
from maniskill_recon.perception.icp import FaceEstimate, estimate_face_pose
from maniskill_recon.perception.metrics import pose_error, rotation_angle
from maniskill_recon.perception.noise import DepthNoise, offset_sizes, rigid_offset

__all__ = [
    "CV_IN_SAPIEN",
    "DepthNoise",
    "FaceEstimate",
    "FaceModel",
    "Intrinsics",
    "depth_to_points",
    "estimate_face_pose",
    "face_model_from_meshes",
    "offset_sizes",
    "pose_error",
    "rigid_offset",
    "rotation_angle",
    "structure_face_model",
]
