"""The camera on the gimbal, as the SITL loop runs it: renders a frame every 1/fps of sim time from
the TRUE vehicle, gimbal and platform poses and hands it to a sink (in lockstep the companion's frame
queue, in real time the MJPEG stream).

Delivery latency: a real camera hands a frame over a readout and a transfer after its exposure; the rig
delivers each frame ``delivery_latency_s`` of SIM time after its exposure (default one frame period).
That latency is what lets the lockstep loop render on a worker thread while the simulation and the
companion carry on: the frame is rendered from poses captured at the exposure (deterministic), and the
loop waits for it only when its delivery time comes. ``threaded=False`` renders inline (same frames).
``worker="process"`` renders in a child process instead of a thread: ``render`` is a pure function of
its arguments (poses, scene, per-frame seed), so the frames are the same, and on two cores the render
(~5 ms a frame, numpy/OpenCV plus Python that holds the GIL) no longer competes with the simulation
and the companion for the interpreter.
"""

from __future__ import annotations

import math
import multiprocessing
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor

from companion.vision.marker import load_marker
from sitl.camera.model import CameraIntrinsics
from sitl.camera.renderer import RenderedFrame, render, scene_for_platform
from sitl.gimbal import camera_pose_for

FrameSink = Callable[[RenderedFrame], None]


class CameraRig:
    def __init__(self, sink: FrameSink, intrinsics: CameraIntrinsics | None = None, seed: int = 0,
                 ground_scale: int = 2, delivery_latency_s: float | None = None,
                 threaded: bool = True, worker: str = "thread") -> None:
        """ground_scale: the ground texture's resolution divisor (``SceneState.ground_scale``): 2 renders
        a smoother ground at a quarter of the cost; the image stays at the camera's resolution.
        delivery_latency_s: exposure -> sink (s of sim time); None: one frame period.
        worker: "thread" or "process" (with ``threaded``): where frames are rendered."""
        if worker not in ("thread", "process"):
            raise ValueError(f"worker must be 'thread' or 'process', got {worker!r}")
        self._worker = worker
        self.sink = sink
        self.ground_scale = int(ground_scale)
        self.intrinsics = intrinsics or CameraIntrinsics()
        self.period_s = 1.0 / self.intrinsics.fps
        self.delivery_latency_s = self.period_s if delivery_latency_s is None else float(delivery_latency_s)
        if not (math.isfinite(self.delivery_latency_s) and self.delivery_latency_s >= 0.0):
            raise ValueError(f"delivery_latency_s must be >= 0, got {delivery_latency_s!r}")
        self.seed = seed
        self.frame_id = 0
        self._next_s: float | None = None
        self._marker = load_marker()        # read once: the config file per frame cost 0.7 ms
        self._threaded = bool(threaded)
        self._pool: Executor | None = None
        self._pending: deque[tuple[float, Future[RenderedFrame] | RenderedFrame]] = deque()

    def poll(self, sim: object) -> None:
        """Deliver the frames due by the sim time, and start a frame when one is due (mid-exposure at the
        sim time), given the ``Simulation``."""
        t = sim.t_s  # type: ignore[attr-defined]
        self._deliver(t)
        gs = sim.gimbal_state  # type: ignore[attr-defined]
        if gs is None or (self._next_s is not None and t + 1e-9 < self._next_s):
            return
        # a fixed 1/fps grid (catching up after a gap), not "now + period": on the 5 ms poll grid that
        # drifted to 28.6 fps
        nxt = (self._next_s if self._next_s is not None else t) + self.period_s
        self._next_s = nxt if nxt > t else t + self.period_s
        st = sim.state  # type: ignore[attr-defined]
        pose = camera_pose_for(gs, st.position_ned_m, st.attitude_q, st.velocity_ned_m_s)
        # the platform at THIS instant: ``sim.platform_state`` is refreshed at 50 Hz only while the vehicle
        # is high, i.e. up to 20 ms stale (6 cm at 3 m/s), which the camera would see as a bias
        path = getattr(sim, "platform_path", None)
        plat = path.state(t) if path is not None else sim.platform_state  # type: ignore[attr-defined]
        scene = scene_for_platform(plat, self._marker, ground_scale=self.ground_scale)
        args = (t, pose, self.intrinsics, scene, self.seed * 100003 + self.frame_id, self.frame_id)
        self.frame_id += 1
        if self._threaded and self.delivery_latency_s > 0.0:
            if self._pool is None:
                if self._worker == "process":
                    # fork: the child starts with the renderer's caches (textures) already built
                    self._pool = ProcessPoolExecutor(max_workers=1,
                                                     mp_context=multiprocessing.get_context("fork"))
                else:
                    self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="camera-render")
            self._pending.append((t + self.delivery_latency_s, self._pool.submit(render, *args)))
        else:
            self._pending.append((t + self.delivery_latency_s, render(*args)))
        self._deliver(t)

    def _deliver(self, t_s: float) -> None:
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            _, job = self._pending.popleft()
            self.sink(job.result() if isinstance(job, Future) else job)

    def close(self) -> None:
        """Drop undelivered frames and stop the worker thread (idempotent)."""
        self._pending.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
