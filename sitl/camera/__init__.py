"""Simulated gimbaled camera: pinhole model + gimbal kinematics (``model``), the OpenCV scene renderer
(``renderer``, its parts in ``render``), the camera on the gimbal as the SITL loop runs it (``rig``),
its faults (``faults``) and the MJPEG-over-HTTP stream (``stream``).

Only the pure-numpy model is imported here; import ``sitl.camera.renderer`` / ``sitl.camera.stream``
explicitly (they need OpenCV). The synthetic training views are a developer tool
(``tools.training_views``).
"""

from sitl.camera.model import (
    CameraIntrinsics,
    CameraModelError,
    CameraPose,
    GimbalMount,
    camera_pose,
    camera_pose_from_joints,
    pixel_ray,
    project,
)

__all__ = [
    "CameraIntrinsics",
    "CameraModelError",
    "CameraPose",
    "GimbalMount",
    "camera_pose",
    "camera_pose_from_joints",
    "pixel_ray",
    "project",
]
