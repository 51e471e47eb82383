"""Real-time camera path: MJPEG over HTTP on loopback, like an IP camera.

``MjpegServer`` serves ``GET /stream.mjpg`` as ``multipart/x-mixed-replace; boundary=frame``; each part
carries ``Content-Type: image/jpeg``, ``Content-Length``, ``X-Frame-Id`` and ``X-Timestamp:
<exposure_mid_s>`` (simulated seconds, 6 decimals). ``GET /snapshot.jpg`` returns the latest frame.
The sim loop calls ``publish(frame)``; every client gets the newest frame (slow clients skip frames).
A companion reads it with ``cv2.VideoCapture(url, cv2.CAP_FFMPEG)`` (FFmpeg's mpjpeg demuxer; works
with opencv-python-headless; the first ``read()`` after opening sometimes returns False: retry) or, to
get the headers and the lowest latency, with ``MjpegReader``.

Frame strip (cv2.VideoCapture can't see part headers): the top 8 image rows carry the frame id and the
exposure time (``companion.common.strip`` has the layout and ``decode_frame_strip``; the companion's
``sitl://`` capture source reads it). ``SitlCameraStream`` runs all of it in ``sitl run --camera-port``:
the camera rig renders into the server, and a MAVLink camera component (compid 100) advertises the
stream with VIDEO_STREAM_INFORMATION.
"""

from __future__ import annotations

import http.client
import threading
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np

from companion.common.strip import (
    STRIP_BLOCKS,
    STRIP_ROWS,
    StripError,
    StripInfo,
    decode_frame_strip,
    strip_bits,
)
from sitl.camera.model import CameraIntrinsics
from sitl.camera.render.scene import RenderedFrame
from sitl.camera.rig import CameraRig

__all__ = ["STRIP_ROWS", "StripInfo", "decode_frame_strip", "encode_frame_strip", "MjpegServer",
           "MjpegReader", "MjpegPart", "StreamError", "SitlCameraStream", "CameraComponent",
           "video_stream_information", "video_stream_information_message"]

BOUNDARY = "frame"


class StreamError(RuntimeError):
    """Server/reader failure or an undecodable stream."""


def encode_frame_strip(image_bgr: np.ndarray, frame_id: int, exposure_mid_s: float) -> np.ndarray:
    """A copy of ``image_bgr`` (H x W x 3 or H x W uint8, W >= 320) with the strip in rows 0-7."""
    h, w = image_bgr.shape[:2]
    bw = w // STRIP_BLOCKS
    if bw < 4 or h < 2 * STRIP_ROWS:
        raise StreamError(f"image {w}x{h} too small for the frame strip (need width >= 320)")
    try:
        bits = strip_bits(frame_id, exposure_mid_s)
    except StripError as e:
        raise StreamError(str(e)) from e
    out = image_bgr.copy()
    out[:STRIP_ROWS] = 0
    for i, bit in enumerate(bits):
        if bit:
            out[:STRIP_ROWS, i * bw : (i + 1) * bw] = 255
    return out


# -- VIDEO_STREAM_INFORMATION -----------------------------------------------------------------------

VIDEO_STREAM_TYPE_TCP_MPEG = 2  # closest MAVLink type for MJPEG over HTTP (TCP)


def video_stream_information(
    uri: str,
    intrinsics: CameraIntrinsics,
    stream_id: int = 1,
    name: str = "landing camera",
    running: bool = True,
) -> dict[str, Any]:
    """Fields of VIDEO_STREAM_INFORMATION (269) for this stream: uri (<= 160 chars), resolution,
    framerate (Hz), hfov (deg, integer), type TCP_MPEG (2; MAVLink has no MJPEG type),
    encoding UNKNOWN (0)."""
    if len(uri) > 160 or len(name) > 32:
        raise StreamError("uri <= 160 and name <= 32 characters")
    return {
        "stream_id": stream_id,
        "count": 1,
        "type": VIDEO_STREAM_TYPE_TCP_MPEG,
        "flags": 1 if running else 0,
        "framerate": float(intrinsics.fps),
        "resolution_h": intrinsics.width_px,
        "resolution_v": intrinsics.height_px,
        "bitrate": 0,
        "rotation": 0,
        "hfov": int(round(intrinsics.hfov_deg)),
        "name": name,
        "uri": uri,
        "encoding": 0,
    }


def video_stream_information_message(fields: dict[str, Any]):  # noqa: ANN201
    """pymavlink VIDEO_STREAM_INFORMATION message from ``video_stream_information`` fields."""
    from pymavlink.dialects.v20 import common

    f = dict(fields)
    return common.MAVLink_video_stream_information_message(
        f["stream_id"],
        f["count"],
        f["type"],
        f["flags"],
        f["framerate"],
        f["resolution_h"],
        f["resolution_v"],
        f["bitrate"],
        f["rotation"],
        f["hfov"],
        f["name"].encode(),
        f["uri"].encode(),
        f["encoding"],
    )


# -- server ----------------------------------------------------------------------------------------


class _Latest:
    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.seq = 0
        self.jpeg = b""
        self.frame_id = 0
        self.exposure_mid_s = 0.0
        self.closing = False


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - signature of the base
        return

    def do_GET(self) -> None:  # noqa: N802
        path = urllib.parse.urlparse(self.path).path
        latest = self.server.latest
        if path == "/snapshot.jpg":
            with latest.cond:
                data, fid, ts = latest.jpeg, latest.frame_id, latest.exposure_mid_s
            if not data:
                self.send_error(503, "no frame yet")
                return
            self.send_response(200)
            self.send_header("Content-Type", "image/jpeg")
            self.send_header("Content-Length", str(len(data)))
            self.send_header("X-Frame-Id", str(fid))
            self.send_header("X-Timestamp", f"{ts:.6f}")
            self.end_headers()
            self.wfile.write(data)
            return
        if path != "/stream.mjpg":
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, private")
        self.send_header("Pragma", "no-cache")
        self.end_headers()
        last = -1
        try:
            while True:
                with latest.cond:
                    while latest.seq == last and not latest.closing:
                        latest.cond.wait(0.25)
                    if latest.closing:
                        return
                    last, data, fid, ts = latest.seq, latest.jpeg, latest.frame_id, latest.exposure_mid_s
                head = (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(data)}\r\n"
                    f"X-Frame-Id: {fid}\r\nX-Timestamp: {ts:.6f}\r\n\r\n"
                ).encode()
                self.wfile.write(head + data + b"\r\n")
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, OSError):
            return


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    latest: _Latest


class MjpegServer:
    """MJPEG-over-HTTP server on ``host`` (loopback) and ``port`` (0 = ephemeral).

    ``publish(frame)`` JPEG-encodes (quality ``jpeg_quality``) the frame with its strip and wakes
    the clients; ``close()`` stops everything (also a context manager).
    """

    def __init__(
        self, host: str = "127.0.0.1", port: int = 0, jpeg_quality: int = 85, strip: bool = True
    ) -> None:
        if not 1 <= jpeg_quality <= 100:
            raise StreamError(f"jpeg_quality must be 1..100, got {jpeg_quality}")
        self.jpeg_quality = int(jpeg_quality)
        self.strip = bool(strip)
        self._latest = _Latest()
        self._httpd = _Server((host, port), _Handler)
        self._httpd.latest = self._latest
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1}, name="mjpeg-server", daemon=True
        )
        self._thread.start()
        self._closed = False

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        host = self._httpd.server_address[0]
        return f"http://{host if isinstance(host, str) else host.decode()}:{self.port}/stream.mjpg"

    def publish(self, frame: RenderedFrame) -> int:
        """Encode and offer ``frame`` to all clients; returns the JPEG size in bytes."""
        return self.publish_image(frame.image_bgr, frame.frame_id, frame.exposure_mid_s)

    def publish_image(self, image_bgr: np.ndarray, frame_id: int, exposure_mid_s: float) -> int:
        if self._closed:
            raise StreamError("server is closed")
        img = encode_frame_strip(image_bgr, frame_id, exposure_mid_s) if self.strip else image_bgr
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise StreamError("JPEG encoding failed")
        data = buf.tobytes()
        with self._latest.cond:
            self._latest.jpeg, self._latest.frame_id = data, int(frame_id)
            self._latest.exposure_mid_s = float(exposure_mid_s)
            self._latest.seq += 1
            self._latest.cond.notify_all()
        return len(data)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._latest.cond:
            self._latest.closing = True
            self._latest.cond.notify_all()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=2.0)

    def __enter__(self) -> MjpegServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- fallback reader -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MjpegPart:
    """One received frame: decoded BGR image, the part headers' frame id and exposure mid-time (s)."""

    image_bgr: np.ndarray
    frame_id: int
    exposure_mid_s: float
    headers: dict[str, str]


class MjpegReader:
    """Minimal blocking MJPEG client (http.client): iterate to get ``MjpegPart`` objects. Reads the
    ``X-Timestamp``/``X-Frame-Id`` headers, so it needs no strip; no probing delay, no buffering
    beyond the socket. ``close()`` ends the connection."""

    def __init__(self, url: str, timeout_s: float = 5.0) -> None:
        u = urllib.parse.urlparse(url)
        if u.scheme != "http" or not u.hostname:
            raise StreamError(f"expected an http:// URL, got {url!r}")
        self._conn = http.client.HTTPConnection(u.hostname, u.port or 80, timeout=timeout_s)
        self._conn.request("GET", u.path or "/")
        self._resp = self._conn.getresponse()
        ctype = self._resp.getheader("Content-Type", "")
        if self._resp.status != 200 or "multipart/x-mixed-replace" not in ctype:
            raise StreamError(f"not an MJPEG stream: HTTP {self._resp.status} {ctype!r}")
        b = [
            p.split("=", 1)[1].strip().strip('"')
            for p in ctype.split(";")
            if p.strip().startswith("boundary=")
        ]
        self._boundary = ("--" + (b[0] if b else BOUNDARY).removeprefix("--")).encode()

    def read(self) -> MjpegPart:
        """Block for the next frame; raises StreamError at end of stream."""
        fp = self._resp
        line = b""
        while line.strip() != self._boundary:
            line = fp.readline()
            if not line:
                raise StreamError("end of stream")
        headers: dict[str, str] = {}
        while True:
            line = fp.readline()
            if not line:
                raise StreamError("end of stream")
            if line in (b"\r\n", b"\n"):
                break
            k, _, v = line.decode("latin-1").partition(":")
            headers[k.strip().lower()] = v.strip()
        n = int(headers.get("content-length", "0"))
        if n <= 0:
            raise StreamError("part without Content-Length")
        data = fp.read(n)
        if len(data) != n:
            raise StreamError("truncated part")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise StreamError("undecodable JPEG")
        return MjpegPart(
            img, int(headers.get("x-frame-id", "-1")), float(headers.get("x-timestamp", "nan")), headers
        )

    def __iter__(self) -> Iterator[MjpegPart]:
        while True:
            try:
                yield self.read()
            except StreamError:
                return

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> MjpegReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- the SITL's camera as a streaming MAVLink camera (``sitl run --camera-port``) ----------------------

CAMERA_COMPID = 100            # MAV_COMP_ID_CAMERA
MAV_TYPE_CAMERA = 30


class CameraComponent:
    """The camera as a MAVLink component (vehicle sysid, compid 100) on the autopilot's API link, like a
    PX4 camera: HEARTBEAT (MAV_TYPE_CAMERA) and VIDEO_STREAM_INFORMATION (the stream's URI, resolution,
    frame rate, HFOV) once a second, so a ground station or the companion finds the stream. It shares
    the endpoint's transport (as the gimbal component does)."""

    def __init__(self, endpoint: Any, fields: dict[str, Any], period_s: float = 1.0) -> None:
        from sitl.mavlink.codec import MavCodec

        self.endpoint = endpoint
        self.fields = dict(fields)
        self.codec = MavCodec(endpoint.sysid, CAMERA_COMPID)
        self.period_s = float(period_s)
        self._next_s = 0.0
        self.sent = 0

    def _send(self, msg: Any) -> None:
        self.endpoint.transport.send(self.codec.encode(msg))

    def poll(self, now_s: float) -> None:
        if now_s < self._next_s:
            return
        from pymavlink.dialects.v20 import common

        self._next_s = now_s + self.period_s
        self._send(common.MAVLink_heartbeat_message(MAV_TYPE_CAMERA, common.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    common.MAV_STATE_ACTIVE, 3))
        self._send(video_stream_information_message(self.fields))
        self.sent += 1


class StreamingRig(CameraRig):
    """A ``CameraRig`` that also polls the camera's MAVLink component on the sim's clock."""

    component: CameraComponent | None = None

    def poll(self, sim: object) -> None:
        super().poll(sim)
        if self.component is not None:
            self.component.poll(sim.t_s)  # type: ignore[attr-defined]


class SitlCameraStream:
    """The SITL camera in real time: a ``CameraRig`` rendering the true poses into an ``MjpegServer``
    (frame strip on: the companion's ``sitl://`` source reads the exposure times from it), attached to
    ``node``, and a ``CameraComponent`` advertising ``url`` on the node's API link. The scenario's camera
    faults (``[faults] camera_stall_s``, ``marker_occluded_s``) are applied to the stream as lockstep applies
    them (``sitl.camera.faults``; ``faults`` counts them). ``close()`` stops it."""

    def __init__(self, node: Any, host: str = "127.0.0.1", port: int = 0, seed: int = 0,
                 jpeg_quality: int = 85, signing: Any = None) -> None:
        import dataclasses

        from sitl.camera.faults import FaultyFrameSink, has_camera_faults

        self.server = MjpegServer(host, port, jpeg_quality=jpeg_quality)
        # the scenario's camera faults (camera_stall_s, marker_occluded_s), as lockstep applies them
        faults = getattr(getattr(getattr(node, "sim", None), "scenario", None), "faults", None)
        self.faults: FaultyFrameSink | None = (FaultyFrameSink(self.server.publish, faults)
                                               if faults is not None and has_camera_faults(faults) else None)
        scenario = getattr(getattr(node, "sim", None), "scenario", None)
        spec = getattr(scenario, "camera", None)
        intr = CameraIntrinsics.from_spec(spec) if spec is not None else None
        marker = scenario.mission.marker() if scenario is not None else None
        self.rig = StreamingRig(self.faults or self.server.publish, intr, seed=seed, marker=marker)
        self.component: CameraComponent | None = None
        if node.endpoints:
            uri_host = "127.0.0.1" if host in ("", "0.0.0.0") else host
            self.url = f"http://{uri_host}:{self.server.port}/stream.mjpg"
            self.component = CameraComponent(node.endpoints[0],
                                             video_stream_information(self.url, self.rig.intrinsics))
            if signing is not None:
                self.component.codec.enable_signing(dataclasses.replace(signing, link_id=0))
        else:
            self.url = self.server.url
        self.rig.component = self.component
        node.attach_camera(self.rig)

    @property
    def sitl_url(self) -> str:
        """The URL for the companion's ``[camera] source`` (``sitl://``: exposure times from the strip)."""
        return "sitl://" + self.url.removeprefix("http://")

    def close(self) -> None:
        self.rig.close()
        self.server.close()
