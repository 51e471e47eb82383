"""Real-time factor of the SITL physics at 1 kHz (CPython, one core).

``run(seconds)`` simulates ``seconds`` of flight twice: the bare dynamics ``step`` and the full
physics loop the harness runs every millisecond (wind, eq. 19 moment, dynamics, contact, platform
state, IMU; GPS/baro/mag/radar at their rates), and reports the cost per step and the real-time factor.
"""

from __future__ import annotations

import time

from sitl.dynamics.contact import ContactModel
from sitl.dynamics.disturbance import WindModel, paper_eq19_moment_frd_nm
from sitl.dynamics.quadrotor import Environment, initial_state, step
from sitl.platform import PlatformPath
from sitl.scenario import PlatformSpec
from sitl.sensors import SensorSuite
from sitl.types import QuadrotorParams, RotorCommand

DT_S = 0.001


def run(seconds: float) -> dict:
    """Measure; returns µs per step and real-time factors (simulated / wall seconds)."""
    params = QuadrotorParams()
    n = max(1, int(round(seconds / DT_S)))
    w_h = params.hover_rotor_speed_rad_s
    cmd = RotorCommand((w_h * 1.001, w_h * 0.999, w_h * 1.001, w_h * 0.999))
    env = Environment((0.01, -0.02, 0.005), (2.0, 1.0, 0.0), (0.0, 0.0, 0.0))
    s = initial_state((0.0, 0.0, -20.0), (2.0, 0.0, 0.0), 0.0, params, airborne=True)

    # wall time is what a benchmark measures (perf_counter: not a simulation clock)
    t0 = time.perf_counter()
    for _ in range(n):
        s, _sf = step(s, cmd, DT_S, params, env)
    bare_s = time.perf_counter() - t0

    spec = PlatformSpec("figure_eight", (50.0, 7.0, 2.0), 3.0, 0.0, 20.0, (2.0, 1.5), 10.0, 0.05, 0.02, 0.02)
    path = PlatformPath(spec)
    wind = WindModel((2.0, 1.0, 0.0), gust_m_s=1.0, seed=1)
    contact = ContactModel(params, spec.roof_size_m)
    sensors = SensorSuite(params, seed=1, noise=True)
    s = initial_state((0.0, 0.0, -20.0), (2.0, 0.0, 0.0), 0.0, params, airborne=True)
    inertia = params.inertia_kg_m2
    reaction = (0.0, 0.0, 0.0)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * DT_S
        e = Environment(paper_eq19_moment_frd_nm(t, inertia), wind.wind_ned_m_s(t), reaction)
        s, sf = step(s, cmd, DT_S, params, e)
        plat = path.state(t + DT_S)
        res = contact.update(t + DT_S, s, plat)
        if res.forced_state is not None:
            s = res.forced_state
        reaction = res.reaction_force_ned_n
        sensors.imu(t + DT_S, s, sf)
        if k % 20 == 0:
            sensors.baro(t, s)
            sensors.mag(t, s)
            sensors.radar(t, s, 0.0)
        if k % 100 == 0:
            sensors.gps(t, s)
    full_s = time.perf_counter() - t0

    sim_s = n * DT_S
    return {
        "simulated_s": sim_s,
        "steps": n,
        "step_us": 1e6 * bare_s / n,
        "step_real_time_factor": sim_s / bare_s,
        "physics_loop_us": 1e6 * full_s / n,
        "physics_loop_real_time_factor": sim_s / full_s,
    }
