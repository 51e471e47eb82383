"""STATUSTEXT's text rule, one home for both MAVLink ends: ASCII, 50 bytes a message, a longer text chunked.

STATUSTEXT.text is char[50] (no terminator when full). A text that fits goes out as one message with id 0
("the only chunk", MAVLink's rule); a longer one (cut at ``STATUSTEXT_MAX``) as chunks 0, 1, ... of 50
bytes under one id (1..65535, wrapping), as PX4's STATUSTEXT stream splits it, and QGroundControl and
MAVSDK join the chunks again. Pure: the SITL's endpoint and the companion's link build the messages.
"""

from __future__ import annotations

STATUSTEXT_CHUNK = 50          # STATUSTEXT.text is char[50]
STATUSTEXT_MAX = 250           # longer texts are cut


def statustext_chunks(text: str, last_id: int) -> tuple[list[tuple[bytes, int, int]], int]:
    """(text bytes, id, chunk_seq) of each STATUSTEXT that carries ``text``, and the last chunked-text id
    used (``last_id`` unchanged for a text that fits one message)."""
    data = text.encode("ascii", errors="replace")[:STATUSTEXT_MAX]
    if len(data) <= STATUSTEXT_CHUNK:
        return [(data, 0, 0)], last_id
    text_id = last_id % 65535 + 1
    return [(data[k:k + STATUSTEXT_CHUNK], text_id, k // STATUSTEXT_CHUNK)
            for k in range(0, len(data), STATUSTEXT_CHUNK)], text_id
