"""Camera frame capture: real sources through OpenCV, an in-memory queue for lockstep.

``open_source(spec)`` accepts

* a device index ``"0"``;
* a path: a V4L2 device (``/dev/video0``) or a video file (paced at its frame rate, like a camera);
* an ``rtsp://``, ``http(s)://``, ``udp://`` URL (OpenCV/FFmpeg with open and read timeouts);
* ``sitl://host:port/path``: the SITL camera's MJPEG-over-HTTP stream (same VideoCapture path as
  ``http://host:port/path``), whose frames carry their exposure time in the frame strip
  (``companion.common.strip``): ``Frame.source_time_s`` is that time on the SITL's clock (the autopilot's
  boot clock; the guidance maps it to its own clock like any autopilot timestamp) and the strip rows
  are blanked before the frame is handed on.

``FrameQueueSource`` is pushed frames with their exposure timestamps (lockstep simulation).

``Capture`` wraps a source. Real sources get a reader thread with latest-frame semantics: the caller
always gets the newest frame; frames it never took are counted as dropped. Corrupt frames (None, empty,
or a shape different from the first good frame) are counted and skipped; no frame for more than
``stall_periods`` frame periods -> status STALLED (transitions counted). Nothing raises into the caller
after a successful open; ``close()`` is clean and idempotent. A queue source is drained synchronously by
``latest()`` (no thread, deterministic).

Timestamps: queue frames carry their exposure time; real frames are stamped with the capture clock at
the read (minus ``latency_s``, the configured exposure-to-delivery latency); frames with a frame strip
(``sitl://`` sources) also carry the exposure time on the source's clock (``Frame.source_time_s``).
"""

from __future__ import annotations

import math
import os
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.common.clock import Clock, WallClock
from companion.common.strip import blank_strip, decode_frame_strip

Image = NDArray[np.uint8]


class CaptureError(RuntimeError):
    """Capture failure visible to the caller (only at open time)."""


class SourceOpenError(CaptureError):
    """The source does not exist or cannot be opened."""


class CaptureStatus(Enum):
    OPENING = "opening"     # started, no frame yet
    RUNNING = "running"
    STALLED = "stalled"     # no frame for > stall_periods frame periods
    ENDED = "ended"         # a video file reached its end
    FAILED = "failed"       # the reader hit an unexpected error (see ``Capture.error``)
    CLOSED = "closed"


@dataclass(frozen=True, slots=True)
class Frame:
    """One image (H x W x C or H x W, uint8), its exposure time on the capture clock (s), a sequence
    number (good frames of this capture, from 0); ``source_time_s``: the exposure time on the source's
    own clock when the frame says it (the SITL's frame strip), else NaN; ``source_id``: the source's
    frame id (strip), else -1."""

    image: Image
    timestamp_s: float
    seq: int
    source_time_s: float = math.nan
    source_id: int = -1


@dataclass(frozen=True, slots=True)
class CaptureStats:
    frames: int             # good frames received
    delivered: int          # frames handed to the caller
    dropped: int            # good frames overwritten before the caller took them
    corrupt: int            # None / empty / wrong-shape frames skipped
    read_failures: int      # reads that returned nothing (live sources)
    stalls: int             # transitions into STALLED
    last_frame_s: float     # capture-clock time of the newest good frame (NaN: none)


class FrameSource(Protocol):
    """A source of frames. ``read`` returns (image or None, exposure time or None = stamp at arrival,
    ok); ok False means "no frame this time" (timeout / end of a file)."""

    live: bool            # True: real camera/stream (threaded); False: queue (synchronous)
    nominal_fps: float
    ended: bool           # a finite source (file) reached its end

    def read(self, timeout_s: float) -> tuple[Image | None, float | None, bool]: ...

    def close(self) -> None: ...


class FrameQueueSource:
    """In-memory frames pushed with their exposure timestamps (lockstep). Thread-safe."""

    live = False

    def __init__(self, nominal_fps: float = 30.0, max_frames: int = 64) -> None:
        self.nominal_fps = float(nominal_fps)
        self.ended = False
        self._q: deque[tuple[Image | None, float]] = deque(maxlen=max_frames)
        self._cv = threading.Condition()
        self._closed = False
        self.overflowed = 0

    def push(self, image: Image | None, exposure_s: float) -> None:
        """Add a frame (or a deliberately corrupt None) exposed at ``exposure_s`` (s)."""
        with self._cv:
            if self._q.maxlen is not None and len(self._q) == self._q.maxlen:
                self.overflowed += 1
            self._q.append((image, float(exposure_s)))
            self._cv.notify_all()

    def read(self, timeout_s: float = 0.0) -> tuple[Image | None, float | None, bool]:
        with self._cv:
            if not self._q and timeout_s > 0 and not self._closed:
                self._cv.wait(timeout_s)
            if not self._q:
                return None, None, False
            img, t = self._q.popleft()
            return img, t, True

    def pending(self) -> int:
        with self._cv:
            return len(self._q)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._q.clear()
            self._cv.notify_all()


class VideoCaptureSource:
    """cv2.VideoCapture behind the ``FrameSource`` protocol. Files are paced at their frame rate."""

    live = True

    def __init__(self, cap: cv2.VideoCapture, description: str, *, is_file: bool, fps: float,
                 sleep: Callable[[float], None] | None = None, frame_strip: bool = False) -> None:
        self._cap = cap
        self.description = description
        self.frame_strip = frame_strip        # frames carry the SITL's frame strip (``sitl://``)
        self.is_file = is_file
        self.nominal_fps = fps if fps > 0 else 30.0
        self.ended = False
        self._sleep = sleep if sleep is not None else threading.Event().wait
        self._lock = threading.Lock()

    def read(self, timeout_s: float = 0.0) -> tuple[Image | None, float | None, bool]:
        with self._lock:
            if self.ended:
                return None, None, False
            ok, img = self._cap.read()
        if self.is_file:
            if not ok:
                self.ended = True
                return None, None, False
            self._sleep(1.0 / self.nominal_fps)
        if not ok:
            return None, None, False
        if img is None or not isinstance(img, np.ndarray):
            return None, None, True   # counted as corrupt by Capture
        return np.asarray(img, dtype=np.uint8), None, True

    def close(self) -> None:
        with self._lock:
            self._cap.release()


def _is_url(spec: str) -> bool:
    return "://" in spec


def sitl_to_http(spec: str) -> str:
    """``sitl://host:port/path`` -> ``http://host:port/path`` (the SITL camera's MJPEG stream)."""
    return "http://" + spec[len("sitl://"):]


def open_source(spec: str, *, timeout_s: float = 5.0) -> FrameSource:
    """Open a frame source from a spec string (see the module doc). Raises ``SourceOpenError``."""
    spec = spec.strip()
    if not spec:
        raise SourceOpenError("empty video source spec")
    if spec.isdigit():
        cap = cv2.VideoCapture(int(spec))
        desc, is_file = f"device {spec}", False
    elif _is_url(spec):
        url = sitl_to_http(spec) if spec.startswith("sitl://") else spec
        ms = int(max(0.1, timeout_s) * 1000)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
        try:
            cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
        except cv2.error as exc:   # pragma: no cover - depends on the OpenCV build
            raise SourceOpenError(f"cannot open video stream {url!r}: {exc}") from exc
        desc, is_file = url, False
    else:
        if not os.path.exists(spec):
            raise SourceOpenError(f"no such video source: {spec!r} "
                                  "(not a device index, URL or existing path)")
        cap = cv2.VideoCapture(spec)
        desc, is_file = spec, not spec.startswith("/dev/")
    if not cap.isOpened():
        cap.release()
        raise SourceOpenError(f"cannot open video source {desc!r}")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    return VideoCaptureSource(cap, desc, is_file=is_file, fps=fps if 0 < fps < 1000 else 30.0,
                              frame_strip=spec.startswith("sitl://"))


class Capture:
    """Latest-frame capture over a source; see the module doc. Use as a context manager or ``close()``."""

    def __init__(self, source: FrameSource, *, clock: Clock | None = None, stall_periods: float = 5.0,
                 expected_shape: tuple[int, ...] | None = None, latency_s: float = 0.0,
                 read_timeout_s: float = 0.1) -> None:
        if stall_periods <= 0:
            raise CaptureError(f"stall_periods must be > 0, got {stall_periods}")
        self.source = source
        self.clock: Clock = clock if clock is not None else WallClock()
        self.stall_after_s = stall_periods / max(source.nominal_fps, 1e-3)
        self.expected_shape = expected_shape
        self.latency_s = latency_s
        self.read_timeout_s = read_timeout_s
        self._strip = bool(getattr(source, "frame_strip", False))
        self.error: str | None = None
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._taken = True
        self._n = {"frames": 0, "delivered": 0, "dropped": 0, "corrupt": 0, "read_failures": 0, "stalls": 0}
        self._last_frame_s = float("nan")
        self._started_s = self.clock.now()
        self._stalled = False
        self._closed = False
        self._failed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if source.live:
            self._thread = threading.Thread(target=self._run, name="capture-reader", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ reading
    def _accept(self, img: Image | None, t_src: float | None) -> None:
        """Validate one read frame and publish it (under the lock)."""
        if img is None or not isinstance(img, np.ndarray) or img.size == 0 or img.ndim not in (2, 3):
            self._n["corrupt"] += 1
            return
        if self.expected_shape is None:
            self.expected_shape = tuple(img.shape)
        elif tuple(img.shape) != self.expected_shape:
            self._n["corrupt"] += 1
            return
        t = t_src if t_src is not None else self.clock.now() - self.latency_s
        t_own, fid = math.nan, -1
        if self._strip:
            info = decode_frame_strip(img)
            if info is not None:
                t_own, fid = info.exposure_mid_s, info.frame_id
                img = np.array(img, copy=True) if not img.flags.writeable else img
                blank_strip(img)
        frame = Frame(img, float(t), self._n["frames"], t_own, fid)
        self._n["frames"] += 1
        if not self._taken:
            self._n["dropped"] += 1
        self._latest, self._taken = frame, False
        self._last_frame_s = self.clock.now() if t_src is None else float(t)
        self._stalled = False

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                img, t, ok = self.source.read(self.read_timeout_s)
                with self._lock:
                    if ok:
                        self._accept(img, t)
                    else:
                        if self.source.ended:
                            return
                        self._n["read_failures"] += 1
                    self._check_stall()
                if not ok:
                    self._stop.wait(min(0.01, self.read_timeout_s))
        except Exception as exc:   # never raise into the caller: report through status/error
            with self._lock:
                self._failed = True
                self.error = f"{type(exc).__name__}: {exc}"

    def _check_stall(self) -> None:
        ref = self._last_frame_s if self._n["frames"] else self._started_s
        stalled = self.clock.now() - ref > self.stall_after_s
        if stalled and not self._stalled:
            self._n["stalls"] += 1
        self._stalled = stalled

    def _drain_queue(self) -> None:
        while True:
            img, t, ok = self.source.read(0.0)
            if not ok:
                return
            self._accept(img, t)

    def latest(self) -> Frame | None:
        """The newest frame not yet taken, or None. Never raises."""
        with self._lock:
            if self._closed:
                return None
            if not self.source.live:
                try:
                    self._drain_queue()
                except Exception as exc:   # pragma: no cover - defensive
                    self._failed, self.error = True, f"{type(exc).__name__}: {exc}"
            if self._latest is None or self._taken:
                return None
            self._taken = True
            self._n["delivered"] += 1
            return self._latest

    @property
    def status(self) -> CaptureStatus:
        with self._lock:
            if self._closed:
                return CaptureStatus.CLOSED
            if self._failed:
                return CaptureStatus.FAILED
            reader_done = self._thread is None or not self._thread.is_alive()
            if self.source.live and self.source.ended and reader_done:
                return CaptureStatus.ENDED
            self._check_stall()
            if self._stalled:
                return CaptureStatus.STALLED
            return CaptureStatus.RUNNING if self._n["frames"] else CaptureStatus.OPENING

    @property
    def stats(self) -> CaptureStats:
        with self._lock:
            n = self._n
            return CaptureStats(n["frames"], n["delivered"], n["dropped"], n["corrupt"], n["read_failures"],
                                n["stalls"], self._last_frame_s)

    def close(self) -> None:
        """Stop the reader and release the source; idempotent, never raises."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self.source.close()
        except Exception:   # pragma: no cover - release errors are irrelevant at close
            pass

    def __enter__(self) -> Capture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
