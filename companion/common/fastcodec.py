"""A fast path through pymavlink's MAVLink 2 packing and parsing for the common case.

pymavlink's ``MAVLink.parse_buffer`` walks a datagram through a byte-level state machine and its
``MAVLink_message._pack`` builds several intermediate objects per packet; at the lockstep rates
(thousands of packets per simulated minute) that is a large share of the run time. This module does
the same work in fewer steps, *only* for the plain case, and hands everything else back to pymavlink:

* ``decode_datagram(mav, data)``: a datagram made only of whole, unsigned MAVLink 2 frames
  (incompat_flags 0) of message ids in the dialect, every CRC valid, on a parser without signing or
  callbacks -> the list of messages ``mav.parse_buffer(data)`` returns (same classes, fields, header,
  ``_msgbuf``/``_payload``/``_crc``) and the same receive counters. Anything else -> ``None``, and the
  caller parses the datagram with pymavlink as before (errors, signing, MAVLink 1 stay pymavlink's).
* ``pack(mav, msg)``: the bytes of ``msg.pack(mav)`` (and the same ``msg`` attributes set) when the
  link does not sign and the message has no string fields; otherwise ``msg.pack(mav)`` itself. The
  first packet of every message type is also packed by pymavlink and compared: a mismatch sends
  that type back to pymavlink for good.
* ``install_fast_send(mav)``: ``mav.send`` (used by every ``*_send`` helper) through ``pack``.

Both MAVLink ends use this one module (``sitl/mavlink/codec.py`` too): it holds no link logic, only
pymavlink's own wire format taken in fewer steps and checked against pymavlink (the import-boundary
test lists it as a shared helper). Its caches are per message type of the one dialect.
"""

from __future__ import annotations

import os
import struct
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

_HEADER = struct.Struct("<BBBBBBBHB")
_WIRE_V2 = float(mavlink.WIRE_PROTOCOL_VERSION) == 2.0
_x25crc = mavlink.x25crc
_Header = mavlink.MAVLink_header
_MAP = mavlink.mavlink_map
_V2 = mavlink.PROTOCOL_MARKER_V2

# per message class: (unpacker, csize, crc_extra, field order or None when the class has arrays)
_rx_plan: dict[type, tuple[Any, int, int, list[int] | None]] = {}
# per message class: the instance ``__dict__`` pymavlink's constructor builds (field values and the
# per-packet attributes are replaced for each message), None: the class is constructed normally
_templates: dict[type, dict[str, Any] | None] = {}
_mcrf4xx = mavlink.mcrf4xx          # fastcrc's CRC-16/MCRF4XX (what x25crc uses), None without fastcrc
# per message class: (field name, array length or 0) in wire order when the fast pack is verified,
# None: pymavlink packs it
_tx_plan: dict[type, list[tuple[str, int]] | None] = {}


def _rx_plan_of(cls: Any) -> tuple[Any, int, int, list[int] | None]:
    plan = _rx_plan.get(cls)
    if plan is None:
        no_arrays = sum(cls.lengths) == len(cls.lengths)
        plan = (cls.unpacker, cls.unpacker.size, cls.crc_extra, list(cls.orders) if no_arrays else None)
        _rx_plan[cls] = plan
    return plan


def _fields(t: tuple[Any, ...], cls: Any, order: list[int] | None) -> list[Any]:
    """pymavlink's field reordering and string termination of ``MAVLink.decode``."""
    if order is not None:
        out = [t[o] for o in order]
    else:
        len_map = cls.lengths
        out = []
        for o in cls.orders:
            n = len_map[o]
            tip = sum(len_map[:o])
            f = t[tip]
            out.append(f if n == 1 or isinstance(f, bytes) else list(t[tip:tip + n]))
    for i, e in enumerate(out):
        if isinstance(e, bytes):
            out[i] = e.rstrip(b"\x00")
    return out


_PER_PACKET = frozenset({"_header", "_payload", "_msgbuf", "_crc", "_signed"})


def _template_of(m: Any) -> dict[str, Any] | None:
    """``m.__dict__`` as a template if everything in it but the fields and the per-packet attributes is
    immutable or shared with the class (so copying the dict builds an equal, independent message)."""
    d = dict(m.__dict__)
    fields = set(type(m).fieldnames)
    for k, v in d.items():
        if k in fields or k in _PER_PACKET:
            continue
        if not (v is None or isinstance(v, (str, int, float, bool)) or v is type(m).fieldnames):
            return None
    return d


def decode_datagram(mav: Any, data: bytes) -> list[Any] | None:
    """The messages of ``data`` as ``mav.parse_buffer`` gives them, or None: let pymavlink parse it."""
    if mav.signing.secret_key is not None or mav.callback is not None or mavlink.MAVLINK_IGNORE_CRC:
        return None
    n = len(data)
    i = 0
    frames = []
    while i < n:
        if n - i < 12 or data[i] != _V2 or data[i + 2] != 0:
            return None
        mlen = data[i + 1]
        end = i + mlen + 12
        if end > n:
            return None
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        cls = _MAP.get(msg_id)
        if cls is None:
            return None
        unpacker, csize, crc_extra, order = _rx_plan_of(cls)
        crc = data[end - 2] | (data[end - 1] << 8)
        if _mcrf4xx is not None:
            crc2 = _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(data[i + 1:end - 2], 0xFFFF))
        else:
            crcbuf = bytearray(data[i + 1:end - 2])
            crcbuf.append(crc_extra)
            crc2 = _x25crc(crcbuf).crc
        if crc2 != crc:
            return None
        frames.append((i, end, mlen, msg_id, cls, unpacker, csize, order, crc))
        i = end
    out = []
    for i, end, mlen, msg_id, cls, unpacker, csize, order, crc in frames:
        payload = data[i + 10:end - 2]
        if mlen < csize:
            payload += bytes(csize - mlen)        # MAVLink 2 truncates trailing zeros
        try:
            values = _fields(unpacker.unpack(payload[:csize]), cls, order)
        except Exception:  # noqa: BLE001 - pymavlink turns this into BAD_DATA: let it
            return None
        msgbuf = bytearray(data[i:end])
        header = _Header(msg_id, 0, data[i + 3], mlen, data[i + 4], data[i + 5], data[i + 6])
        tmpl = _templates.get(cls)
        if tmpl is None:
            try:
                m = cls(*values)
            except Exception:  # noqa: BLE001 - as above
                return None
            m._signed = False
            m._msgbuf = msgbuf
            m._payload = msgbuf[6:-2]             # sic: pymavlink's decode slices the payload so
            m._crc = crc
            m._header = header
            if cls not in _templates:
                _templates[cls] = _template_of(m)
        else:
            # what cls(*values) and the attribute writes above build, without running __init__
            d = tmpl.copy()
            d.update(zip(cls.fieldnames, values))
            d["_signed"] = False
            d["_msgbuf"] = msgbuf
            d["_payload"] = msgbuf[6:-2]
            d["_crc"] = crc
            d["_header"] = header
            m = object.__new__(cls)
            m.__dict__ = d
        out.append(m)
    mav.total_bytes_received += n
    mav.total_packets_received += len(out)
    return out


def _numeric(v: Any) -> bool:
    return isinstance(v, (int, float))


def _tx_plan_of(mav: Any, msg: Any) -> list[tuple[str, int]] | None:
    cls = type(msg)
    if cls in _tx_plan:
        return _tx_plan[cls]
    arrays = dict(zip(cls.fieldnames, cls.array_lengths))
    plan: list[tuple[str, int]] | None = [(f, arrays[f]) for f in cls.ordered_fieldnames]
    assert plan is not None
    try:
        if "char" in cls.fieldtypes or not all(
                _numeric(getattr(msg, f)) if n == 0 else all(_numeric(getattr(msg, f)[k]) for k in range(n))
                for f, n in plan):
            plan = None                               # strings and odd values: pymavlink packs them
        elif _fast_pack(mav, msg, plan) != bytes(msg.pack(mav)):
            plan = None                               # verified once against pymavlink's own packing
    except Exception:  # noqa: BLE001 - decide on a well-formed message of this type
        return None
    _tx_plan[cls] = plan
    return plan


def _fast_pack(mav: Any, msg: Any, plan: list[tuple[str, int]]) -> bytes:
    args: list[Any] = []
    for f, n in plan:               # the arguments pymavlink's generated pack() passes, in its order
        v = getattr(msg, f)
        if n:
            args.extend([v[k] for k in range(n)])
        else:
            args.append(v)
    payload = msg.unpacker.pack(*args)
    p = payload.rstrip(b"\x00") or payload[:1]    # MAVLink 2 strips trailing zeros (keeps one byte)
    msg_id = msg._header.msgId
    seq, sysid, compid = mav.seq, mav.srcSystem, mav.srcComponent
    buf = bytearray(_HEADER.pack(_V2, len(p), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16))
    buf += p
    crcbuf = buf[1:]
    crcbuf.append(msg.crc_extra)
    crc = _x25crc(crcbuf).crc
    buf.append(crc & 0xFF)
    buf.append(crc >> 8)
    msg._payload = p
    msg._header = _Header(msg_id, 0, 0, len(p), seq, sysid, compid)
    msg._msgbuf = buf
    msg._crc = crc
    return bytes(buf)


def pack(mav: Any, msg: Any) -> bytes:
    """``bytes(msg.pack(mav))``, faster for unsigned links and messages without string fields."""
    if _WIRE_V2 and not mav.signing.sign_outgoing:
        plan = _tx_plan_of(mav, msg)
        if plan is not None:
            try:
                return _fast_pack(mav, msg, plan)
            except Exception:  # noqa: BLE001 - bad field values: pymavlink raises its own error
                pass
    return bytes(msg.pack(mav))


def install_fast_send(mav: Any) -> None:
    """Route ``mav.send`` (and so every ``*_send`` helper) through ``pack``; MAVLink.send otherwise."""
    def send(mavmsg: Any, force_mavlink1: bool = False) -> None:
        if force_mavlink1:
            mavlink.MAVLink.send(mav, mavmsg, force_mavlink1=True)
            return
        buf = pack(mav, mavmsg)
        mav.file.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        if mav.send_callback is not None and mav.send_callback_args is not None \
                and mav.send_callback_kwargs is not None:
            mav.send_callback(mavmsg, *mav.send_callback_args, **mav.send_callback_kwargs)
    mav.send = send
