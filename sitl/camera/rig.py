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
(numpy/OpenCV plus Python that holds the GIL) no longer competes with the simulation and the companion
for the interpreter. The child (``_RenderProcess``) is one forked process on a plain pipe: the poses go
down pickled (a few kB), the image comes back through a shared-memory slot (pickling the 0.9 MB BGR
frame through a ``ProcessPoolExecutor``'s queues, whose helper threads take the GIL from the loop,
would cost the lockstep loop about as much as the render saves); the loop copies the slot out when the
frame is due.
"""

from __future__ import annotations

import dataclasses
import math
import mmap
import multiprocessing
import weakref
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from multiprocessing.connection import Connection
from typing import Any

import cv2
import numpy as np

from companion.common.marker import PadSpec, load_marker
from sitl.camera.model import CameraIntrinsics
from sitl.camera.render.scene import RenderedFrame, scene_for_platform
from sitl.camera.renderer import render, warm_caches
from sitl.gimbal import camera_pose_for

FrameSink = Callable[[RenderedFrame], object]  # what a sink returns is ignored

_NO_IMAGE = np.zeros((0, 0, 3), np.uint8)


def _render_loop(conn: Connection, parent_end: Connection, buf: mmap.mmap, shape: tuple[int, int, int],
                 nslots: int) -> None:
    """The child: render each request; the image into its shared slot (or pickled, slot None)."""
    parent_end.close()                       # the fork's copy: the loop closing its end must mean EOF here
    # (no cv2.setNumThreads here: after a fork the parent's OpenCV pool threads are gone, and
    # reconfiguring the pool waits for them forever)
    n = shape[0] * shape[1] * shape[2]
    views = [np.frombuffer(buf, np.uint8, n, i * n).reshape(shape) for i in range(nslots)]
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        if msg is None:
            break
        slot, args = msg
        if slot == "warm":
            warm_caches(*args)
            continue
        try:
            fr = render(*args)
            if slot is not None and fr.image_bgr.shape == shape:
                np.copyto(views[slot], fr.image_bgr)
                fr = dataclasses.replace(fr, image_bgr=_NO_IMAGE)
            else:
                slot = None
            reply: tuple[Any, ...] = (slot, fr, None)
        except Exception as e:  # noqa: BLE001 - handed to the loop, raised there
            reply = (None, None, e)
        try:
            conn.send(reply)
        except (OSError, ValueError):        # the loop closed its end (``close``)
            break
    conn.close()


class _RenderProcess:
    """One forked child rendering frames in request order, images through ``nslots`` shared slots."""

    def __init__(self, shape: tuple[int, int, int], nslots: int = 6,
                 warm: tuple[Any, ...] | None = None) -> None:
        """warm: ``warm_caches``'s arguments, run by the child first (while the loop starts up)."""
        ctx = multiprocessing.get_context("fork")
        self.shape = shape
        self._n = shape[0] * shape[1] * shape[2]
        self._buf = mmap.mmap(-1, nslots * self._n)          # anonymous MAP_SHARED: inherited by the child
        self._views = [np.frombuffer(self._buf, np.uint8, self._n, i * self._n).reshape(shape)
                       for i in range(nslots)]
        self._free: deque[int] = deque(range(nslots))
        self._conn, child = ctx.Pipe()
        # fork: the child starts with the renderer's caches (textures) already built
        self._proc = ctx.Process(target=_render_loop, args=(child, self._conn, self._buf, shape, nslots),
                                 name="camera-render", daemon=True)
        self._proc.start()
        child.close()
        self._inflight = 0
        if warm is not None:
            self._conn.send(("warm", warm))
        self._finalizer = weakref.finalize(self, _RenderProcess._stop, self._conn, self._proc)

    def submit(self, args: tuple[Any, ...]) -> None:
        slot = self._free.popleft() if self._free else None
        self._conn.send((slot, args))
        self._inflight += 1

    def result(self) -> RenderedFrame:
        """The next frame in request order (waits for it)."""
        slot, fr, err = self._conn.recv()
        self._inflight -= 1
        if err is not None:
            raise err
        if slot is not None:
            fr = dataclasses.replace(fr, image_bgr=self._views[slot].copy())
            self._free.append(slot)
        return fr

    @staticmethod
    def _stop(conn: Connection, proc: Any) -> None:
        conn.close()                         # the child sees EOF (or a broken pipe if mid-reply) and exits
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=1.0)

    def close(self) -> None:
        self._finalizer()


class _Remote:
    """A frame being rendered by the ``_RenderProcess`` (results come back in request order)."""


class CameraRig:
    def __init__(self, sink: FrameSink, intrinsics: CameraIntrinsics | None = None, seed: int = 0,
                 ground_scale: int = 2, delivery_latency_s: float | None = None,
                 threaded: bool = True, worker: str = "thread", marker: PadSpec | None = None) -> None:
        """ground_scale: the ground texture's resolution divisor (``SceneState.ground_scale``): 2 renders
        a smoother ground at a quarter of the cost; the image stays at the camera's resolution.
        delivery_latency_s: exposure -> sink (s of sim time); None: one frame period.
        worker: "thread" or "process" (with ``threaded``): where frames are rendered.
        marker: the pad on the roof (default: the shipped rings marker)."""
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
        # read once, not per frame: it parses a config file
        self._marker = marker if marker is not None else load_marker()
        self._threaded = bool(threaded)
        self._pool: Executor | None = None
        self._proc: _RenderProcess | None = None
        self._pending: deque[tuple[float, Future[RenderedFrame] | RenderedFrame | _Remote]] = deque()
        self._cv_threads: int | None = None
        if self._threaded and worker == "process" and not multiprocessing.current_process().daemon:
            # the render process takes the second core: OpenCV's helper threads in this (the loop's)
            # process, and in the child, would only compete with it (the same results: OpenCV's
            # parallel loops split rows, not arithmetic); set before the fork, so the child needs no
            # pool reconfiguration (which waits forever for the parent's threads a fork does not copy)
            self._cv_threads = cv2.getNumThreads()
            cv2.setNumThreads(1)
            # start the child now: it builds the renderer's caches (the ground texture, ~0.4 s) while
            # the simulation and the companion start up, instead of stalling the first frame
            self._proc = _RenderProcess((self.intrinsics.height_px, self.intrinsics.width_px, 3),
                                        warm=(self.intrinsics, scene_for_platform(None, self._marker,
                                                                                  ground_scale=self.ground_scale)))

    def poll(self, sim: object) -> None:
        """Deliver the frames due by the sim time, and start a frame when one is due (mid-exposure at the
        sim time), given the ``Simulation``."""
        t = sim.t_s  # type: ignore[attr-defined]
        self._deliver(t)
        gs = sim.gimbal_state  # type: ignore[attr-defined]
        if gs is None or (self._next_s is not None and t + 1e-9 < self._next_s):
            return
        # a fixed 1/fps grid (catching up after a gap), not "now + period": on the 5 ms poll grid that
        # drifts below the frame rate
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
            if self._worker == "process" and multiprocessing.current_process().daemon:
                self._worker = "thread"         # a daemonic process may not fork a child of its own
            if self._worker == "process":
                if self._proc is None:
                    self._proc = _RenderProcess((self.intrinsics.height_px, self.intrinsics.width_px, 3))
                self._proc.submit(args)
                self._pending.append((t + self.delivery_latency_s, _REMOTE))
            else:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="camera-render")
                self._pending.append((t + self.delivery_latency_s, self._pool.submit(render, *args)))
        else:
            self._pending.append((t + self.delivery_latency_s, render(*args)))
        self._deliver(t)

    def _deliver(self, t_s: float) -> None:
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            _, job = self._pending.popleft()
            if isinstance(job, _Remote):
                assert self._proc is not None
                self.sink(self._proc.result())
            else:
                self.sink(job.result() if isinstance(job, Future) else job)

    def close(self) -> None:
        """Drop undelivered frames and stop the worker thread or process (idempotent)."""
        self._pending.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._proc is not None:
            self._proc.close()
            self._proc = None
        if self._cv_threads is not None:
            if cv2.getNumThreads() == 1:
                cv2.setNumThreads(self._cv_threads)
            self._cv_threads = None


_REMOTE = _Remote()
