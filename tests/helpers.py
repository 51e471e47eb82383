"""What several test modules share (``from helpers import ...``: tests/conftest.py puts tests/ on the path).

``Bench``: the SITL node and the companion service on one simulated clock (lockstep, in-memory links).
``TOL``: how close the touchdown figures rebuilt from the companion's own logs must come to the SITL's truth.
``nominal_sim_a``: the fault-free Sim A's mode times, which fault windows are placed relative to (a faster
approach moves them; a window at an absolute time would then hit another phase).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

from companion.appconfig import load_app_config
from companion.common.clock import SimClock
from companion.common.configio import load_toml
from companion.link.mavlink_link import MavlinkLink
from companion.link.tlog import TlogTransport
from companion.service.core import CompanionService
from companion.service.protocol import Request
from sitl.harness.lockstep import LockstepLanding, MergedTransport
from sitl.harness.report import build_report
from sitl.mavlink.transport import MemoryTransport
from sitl.node import SitlNode
from sitl.scenario import load_scenario, scenario_from_dict
from sitl.simulation import PHYSICS_RATE_HZ, Simulation

ROOT = Path(__file__).resolve().parents[1]
UNIX0 = 1.7e9
SERVICE_EVERY = PHYSICS_RATE_HZ // 100  # SITL ticks: the service at 100 Hz


@dataclasses.dataclass(frozen=True)
class NominalTimes:
    """A fault-free lockstep Sim A's times, s (the mission clock): LANDING entered, touchdown."""

    landing_s: float
    touchdown_s: float


@functools.lru_cache(maxsize=4)
def nominal_sim_a(vision: bool, seed: int = 1) -> NominalTimes:
    """The shipped Sim A (``config/scenarios/sim_a_straight.toml``, the default guidance) flown fault-free in
    lockstep, DGPS only or on the camera: when it enters LANDING (the first time) and touches down."""
    d = load_toml(ROOT / "config" / "scenarios" / "sim_a_straight.toml")
    d["mission"]["vision"] = vision
    rep = build_report(LockstepLanding(scenario_from_dict(d, "nominal"), seed=seed, vision=vision).run())
    assert rep["outcome"] == "landed" and rep["success"], rep["touchdown"]
    landing = next(m["t_s"] for m in rep["modes"] if m["mode"] == "landing")
    return NominalTimes(float(landing), float(rep["time_to_touchdown_s"]))


class Bench:
    """SITL node + service on one simulated clock; ``reconnect`` rebuilds the in-memory link pair."""

    def __init__(
        self, tmp: Path, scenario: str = "sim_a_straight", seed: int = 1, sim: Simulation | None = None
    ) -> None:
        cfg = load_app_config(ROOT / "config/companion.toml")
        svc = dataclasses.replace(
            cfg.service, log_dir=tmp / "logs", control_socket=tmp / "ctl.sock", idle_after_s=1.0
        )
        self.cfg = dataclasses.replace(cfg, service=svc)
        self.sim = sim or Simulation(load_scenario(scenario), seed=seed)
        self.clock = SimClock(self.sim.t_s)
        self.node: SitlNode | None = None
        self.links = 0
        self.lines: list[str] = []
        self.factory_fails = 0
        self.svc = self.start_service()

    def _factory(self) -> tuple[MavlinkLink, TlogTransport]:
        if self.factory_fails:
            self.factory_fails -= 1
            raise OSError("address in use")
        self.links += 1
        api_s, api_c = MemoryTransport.pair()
        radio_s, radio_c = MemoryTransport.pair()
        if self.node is not None:
            self.node.api = api_s
            self.node.endpoints[0].transport = api_s
            self.node.radio.transport = radio_s
        else:
            self.node = SitlNode(self.sim, api=api_s, radio=radio_s)
        tlog = TlogTransport(MergedTransport(api_c, radio_c), clock=lambda: UNIX0 + self.clock.now())
        return MavlinkLink(tlog, platform_sysid=self.node.radio_sysid), tlog

    def start_service(self) -> CompanionService:
        return CompanionService(
            self.cfg, self._factory, log=self.lines.append, unix0_s=UNIX0, now_s=self.clock.now()
        )

    def run(self, seconds: float, until=None) -> bool:
        end = self.sim.t_s + seconds
        assert self.node is not None
        while self.sim.t_s < end:
            self.node.step()
            self.clock.set(self.sim.t_s)
            if self.sim.tick % SERVICE_EVERY == 0:
                self.svc.step(self.clock.now())
                if until is not None and until(self):
                    return True
        return until is None

    def cmd(self, name: str) -> dict:
        return self.svc.handle(Request(name), self.clock.now())

    @property
    def ap_mode(self) -> str:
        return self.sim.commander.mode.px4_name


# The figures come from telemetry (the autopilot's EKF, the platform's DGPS); roll/pitch are loose because
# the contact instant is only known to a few tens of ms (50 Hz position + 10 Hz radar telemetry) and the
# vehicle may still rotate fast at contact.
TOL = {
    "horizontal_error_m": 0.05,
    "relative_position_m": 0.06,
    "horizontal_relative_speed_m_s": 0.1,
    "vertical_speed_m_s": 0.15,
    "roll_deg": 5.0,
    "pitch_deg": 5.0,
    "time_s": 0.1,
}
