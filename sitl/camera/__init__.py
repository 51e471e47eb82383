"""Simulated gimbaled camera: pinhole model + gimbal kinematics (``model``), the OpenCV scene renderer
and synthetic-data generator (``renderer``), and the MJPEG-over-HTTP stream (``stream``).

Only the pure-numpy model is imported here; import ``sitl.camera.renderer`` / ``sitl.camera.stream``
explicitly (they need OpenCV).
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
