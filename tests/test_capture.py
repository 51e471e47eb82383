"""Frame capture: generated video file, in-memory queue (lockstep), stall/corrupt handling, bad sources."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.camera import Capture, CaptureStatus, FrameQueueSource, SourceOpenError, open_source
from companion.camera.capture import sitl_to_http
from companion.common.clock import SimClock


def _video(tmp_path: Path, n: int = 12, fps: float = 50.0) -> Path:
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    assert w.isOpened()
    for i in range(n):
        img = np.full((48, 64, 3), 10 * i, np.uint8)
        w.write(img)
    w.release()
    return path


def test_video_file_reader_thread(tmp_path: Path) -> None:
    path = _video(tmp_path)
    src = open_source(str(path))
    assert src.live and abs(src.nominal_fps - 50.0) < 1e-6
    frames = []
    with Capture(src) as cap:
        done = threading.Event()
        for _ in range(400):
            f = cap.latest()
            if f is not None:
                frames.append(f)
            if cap.status is CaptureStatus.ENDED:
                break
            done.wait(0.005)
        st = cap.stats
        assert cap.status is CaptureStatus.ENDED
    assert cap.status is CaptureStatus.CLOSED
    assert st.frames == 12 and st.corrupt == 0
    assert st.delivered + st.dropped >= 11     # the last one may still be untaken
    assert frames and frames[0].image.shape == (48, 64, 3)
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    ts = [f.timestamp_s for f in frames]
    assert ts == sorted(ts)
    cap.close()   # idempotent


def test_missing_source_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(SourceOpenError, match="no such video source"):
        open_source(str(tmp_path / "nope.avi"))
    with pytest.raises(SourceOpenError):
        open_source("")
    bad = tmp_path / "garbage.avi"
    bad.write_bytes(b"not a video at all")
    with pytest.raises(SourceOpenError):
        open_source(str(bad))


def test_sitl_spec_maps_to_http() -> None:
    assert sitl_to_http("sitl://127.0.0.1:8081/stream.mjpg") == "http://127.0.0.1:8081/stream.mjpg"


def test_queue_source_latest_frame_semantics_and_corrupt_frames() -> None:
    clock = SimClock()
    q = FrameQueueSource(nominal_fps=30.0)
    cap = Capture(q, clock=clock, stall_periods=5)
    assert cap.status is CaptureStatus.OPENING and cap.latest() is None
    img = np.zeros((48, 64, 3), np.uint8)
    q.push(img, 0.000)
    q.push(img + 1, 0.033)
    q.push(None, 0.050)                                    # corrupt: None
    q.push(np.zeros((0, 0, 3), np.uint8), 0.055)           # corrupt: empty
    q.push(np.zeros((10, 10, 3), np.uint8), 0.060)         # corrupt: wrong shape
    q.push(img + 2, 0.066)
    clock.set(0.07)
    f = cap.latest()
    assert f is not None and f.timestamp_s == pytest.approx(0.066) and int(f.image[0, 0, 0]) == 2
    assert cap.latest() is None                            # already taken
    st = cap.stats
    assert (st.frames, st.delivered, st.dropped, st.corrupt) == (3, 1, 2, 3)
    assert cap.status is CaptureStatus.RUNNING


def test_queue_source_stall_detection() -> None:
    clock = SimClock()
    q = FrameQueueSource(nominal_fps=30.0)
    cap = Capture(q, clock=clock, stall_periods=5)          # stalled after 5/30 s without a frame
    img = np.zeros((4, 4), np.uint8)
    q.push(img, 0.0)
    assert cap.latest() is not None
    clock.set(0.1)
    assert cap.status is CaptureStatus.RUNNING
    clock.set(0.2)
    assert cap.status is CaptureStatus.STALLED
    assert cap.status is CaptureStatus.STALLED and cap.stats.stalls == 1   # one transition
    q.push(img, 0.2)
    assert cap.latest() is not None and cap.status is CaptureStatus.RUNNING
    clock.set(0.5)
    assert cap.status is CaptureStatus.STALLED and cap.stats.stalls == 2
    cap.close()
    assert cap.status is CaptureStatus.CLOSED and cap.latest() is None


class _ExplodingSource:
    live = True
    nominal_fps = 30.0
    ended = False

    def read(self, timeout_s: float) -> tuple[np.ndarray | None, float | None, bool]:
        raise OSError("device unplugged")

    def close(self) -> None:
        pass


def test_reader_errors_never_raise_into_caller() -> None:
    cap = Capture(_ExplodingSource())
    for _ in range(200):
        if cap.status is CaptureStatus.FAILED:
            break
        threading.Event().wait(0.005)
    assert cap.status is CaptureStatus.FAILED and cap.error is not None and "unplugged" in cap.error
    assert cap.latest() is None
    cap.close()


def test_sitl_source_reads_exposure_times_from_the_frame_strip() -> None:
    """``sitl://`` = the SITL's MJPEG stream through cv2.VideoCapture: every frame carries its exposure
    time on the SITL's clock and its frame id (from the strip), and the strip rows are blanked."""
    import time

    from sitl.camera.stream import MjpegServer
    from tools.training_views import random_view

    img, _ = random_view(5)
    stop = threading.Event()
    with MjpegServer() as srv:
        def publisher() -> None:
            i = 0
            while not stop.is_set():
                srv.publish_image(img, i, 3.0 + i / 30.0)
                i += 1
                stop.wait(1.0 / 30.0)

        th = threading.Thread(target=publisher, daemon=True)
        th.start()
        try:
            spec = "sitl://" + srv.url.removeprefix("http://")
            frames = []
            with Capture(open_source(spec, timeout_s=5.0)) as cap:
                t_end = time.monotonic() + 5.0
                while len(frames) < 5 and time.monotonic() < t_end:
                    f = cap.latest()
                    if f is not None:
                        frames.append(f)
                    time.sleep(0.005)
            # the same stream read as a plain http:// camera: no strip decoding, arrival stamps only
            with Capture(open_source(srv.url, timeout_s=5.0)) as cap2:
                plain = None
                t_end = time.monotonic() + 5.0
                while plain is None and time.monotonic() < t_end:
                    plain = cap2.latest()
                    time.sleep(0.005)
        finally:
            stop.set()
            th.join(timeout=2.0)
    assert len(frames) == 5
    for f in frames:
        assert f.source_id >= 0
        assert f.source_time_s == pytest.approx(3.0 + f.source_id / 30.0, abs=2e-6)
        # rows 0-7 (the strip) now repeat row 8: no black/white blocks left for the detector
        assert np.array_equal(f.image[0], f.image[8]) and np.array_equal(f.image[7], f.image[8])
    ids = [f.source_id for f in frames]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert plain is not None and plain.source_id == -1 and np.isnan(plain.source_time_s)
