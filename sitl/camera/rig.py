"""The camera on the gimbal, as the SITL loop runs it: renders a frame every 1/fps of sim time from
the TRUE vehicle, gimbal and platform poses and hands it to a sink (in lockstep the companion's frame
queue, in real time the MJPEG stream)."""

from __future__ import annotations

from collections.abc import Callable

from sitl.camera.model import CameraIntrinsics
from sitl.camera.renderer import RenderedFrame, render, scene_for_platform
from sitl.gimbal import camera_pose_for

FrameSink = Callable[[RenderedFrame], None]


class CameraRig:
    def __init__(self, sink: FrameSink, intrinsics: CameraIntrinsics | None = None, seed: int = 0) -> None:
        self.sink = sink
        self.intrinsics = intrinsics or CameraIntrinsics()
        self.period_s = 1.0 / self.intrinsics.fps
        self.seed = seed
        self.frame_id = 0
        self._next_s = 0.0

    def poll(self, sim: object) -> None:
        """Render when a frame is due (mid-exposure at the sim time), given the ``Simulation``."""
        t = sim.t_s  # type: ignore[attr-defined]
        gs = sim.gimbal_state  # type: ignore[attr-defined]
        if gs is None or t + 1e-9 < self._next_s:
            return
        self._next_s = t + self.period_s
        st = sim.state  # type: ignore[attr-defined]
        pose = camera_pose_for(gs, st.position_ned_m, st.attitude_q, st.velocity_ned_m_s)
        scene = scene_for_platform(sim.platform_state)  # type: ignore[attr-defined]
        frame = render(t, pose, self.intrinsics, scene, rng_seed=self.seed * 100003 + self.frame_id,
                       frame_id=self.frame_id)
        self.frame_id += 1
        self.sink(frame)
