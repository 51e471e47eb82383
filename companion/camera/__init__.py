"""Camera input: frame sources (devices, files, streams, the SITL's MJPEG stream, an in-memory queue)."""

from companion.camera.capture import (
    Capture,
    CaptureError,
    CaptureStats,
    CaptureStatus,
    Frame,
    FrameQueueSource,
    FrameSource,
    SourceOpenError,
    open_source,
)

__all__ = ["Capture", "CaptureError", "CaptureStats", "CaptureStatus", "Frame", "FrameQueueSource",
           "FrameSource", "SourceOpenError", "open_source"]
