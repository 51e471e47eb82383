"""The SITL's ground truth as trace rows (what reports and plots read; the same row type as the companion's
view rebuilt from its logs)."""

from __future__ import annotations

import math

from companion.common.frames import ned_to_enu, quat_to_euler
from companion.common.trace import TraceRow
from sitl.simulation import Simulation


def trace_row(sim: Simulation, mode: str) -> TraceRow:
    # the platform now, not its last 50 Hz refresh (the step refreshes it every step only near a surface)
    st, pl = sim.state, sim.platform_path.state(sim.t_s)
    r, p, y = quat_to_euler(st.attitude_q)
    return TraceRow(sim.t_s, ned_to_enu(st.position_ned_m), ned_to_enu(st.velocity_ned_m_s), math.degrees(r),
                    math.degrees(p), math.degrees(y), ned_to_enu(pl.position_ned_m),
                    ned_to_enu(pl.velocity_ned_m_s), mode)
