"""The MAVLink parameter protocol on the autopilot's ``ParamStore``: PARAM_REQUEST_LIST/READ/SET.

As PX4: a list request gets every parameter as PARAM_VALUE; a read of an unknown name or index gets no
answer; a set is always answered with the (new, or on refusal the unchanged) value, and a refused value
also with a STATUSTEXT warning. Values travel in PX4's wire encoding (``ParamStore.to_wire/from_wire``).
"""

from __future__ import annotations

from collections.abc import Callable

from companion.common.statustext import STATUSTEXT_CHUNK
from sitl.autopilot.params import ParamError, ParamStore, UnknownParamError
from sitl.mavlink.codec import MAVLinkMessage, mavlink
from sitl.mavlink.context import LinkContext
from sitl.mavlink.fields import param_name

M = mavlink


class ParamProtocol:
    def __init__(self, link: LinkContext, params: ParamStore) -> None:
        self.link = link
        self.params = params

    def handlers(self) -> dict[str, Callable[[MAVLinkMessage], None]]:
        return {
            "PARAM_REQUEST_LIST": self.on_request_list,
            "PARAM_REQUEST_READ": self.on_request_read,
            "PARAM_SET": self.on_set,
        }

    def param_value_message(self, name: str) -> MAVLinkMessage:
        value, ptype = self.params.to_wire(name)
        self.link.stats.params_sent += 1
        return M.MAVLink_param_value_message(
            name.encode("ascii"), value, ptype, self.params.count, self.params.index_of(name)
        )

    def on_request_list(self, m: MAVLinkMessage) -> None:
        if not self.link.for_us(int(m.target_system), int(m.target_component)):
            return
        for name in self.params.names():
            self.link.send(self.param_value_message(name))

    def on_request_read(self, m: MAVLinkMessage) -> None:
        if not self.link.for_us(int(m.target_system), int(m.target_component)):
            return
        try:
            idx = int(m.param_index)
            name = self.params.name_at(idx) if idx >= 0 else param_name(m.param_id)
            msg = self.param_value_message(name)
        except UnknownParamError:
            self.link.stats.params_rejected += 1  # PX4 stays silent on unknown names
            return
        self.link.send(msg)

    def on_set(self, m: MAVLinkMessage) -> None:
        if not self.link.for_us(int(m.target_system), int(m.target_component)):
            return
        name = param_name(m.param_id)
        if name not in self.params:
            self.link.stats.params_rejected += 1
            return
        try:
            self.params.set(name, self.params.from_wire(name, float(m.param_value), int(m.param_type)))
        except ParamError as e:
            self.link.stats.params_rejected += 1
            self.link.send_statustext(f"param {e}"[:STATUSTEXT_CHUNK], M.MAV_SEVERITY_WARNING)
        self.link.send(self.param_value_message(name))  # echo (the current value if rejected)
