"""The SITL as a MAVLink node: a ``Simulation`` plus its PX4-style endpoints and the platform radio.

``step()`` advances the simulation one physics tick and services MAVLink every ``POLL_EVERY`` ticks.
Transports are injected: UDP in real time (``sitl.runtime``), in-memory in lockstep
(``sitl.harness.lockstep``). Nothing here knows which.
"""

from __future__ import annotations

import dataclasses

from companion.common.frames import DEFAULT_HOME_ALT_M, DEFAULT_HOME_LAT_DEG, DEFAULT_HOME_LON_DEG
from sitl.camera.rig import CameraRig
from sitl.dynamics.frozen import fast_constructor
from sitl.mavlink.codec import SigningConfig
from sitl.mavlink.endpoint import Px4Endpoint
from sitl.mavlink.forwarding import LinkForwarding
from sitl.mavlink.gimbal_component import GimbalComponent
from sitl.mavlink.platform_radio import PlatformRadio
from sitl.mavlink.telemetry import VehicleTelemetry
from sitl.mavlink.transport import Transport
from sitl.scenario import in_window
from sitl.simulation import PHYSICS_RATE_HZ, Simulation

POLL_EVERY = PHYSICS_RATE_HZ // 250   # MAVLink serviced at 250 Hz (setpoints reach the commander within 4 ms)
HOME = (DEFAULT_HOME_LAT_DEG, DEFAULT_HOME_LON_DEG, DEFAULT_HOME_ALT_M)
PLATFORM_SYSID = 200
_make_telemetry = fast_constructor(VehicleTelemetry)     # every poll (250 Hz)


def _link(signing: SigningConfig, link_id: int) -> SigningConfig:
    return dataclasses.replace(signing, link_id=link_id)


class SitlNode:
    def __init__(self, sim: Simulation, *, api: Transport | None = None, gcs: Transport | None = None,
                 radio: Transport | None = None, signing: SigningConfig | None = None) -> None:
        """signing: MAVLink 2 signing on every link (PX4 signs all links once it has a key); the
        platform radio and the gimbal sign with the same key (the companion refuses unsigned input)."""
        self.sim = sim
        self.api = api
        self.gcs = gcs
        sysid = int(sim.param_store.get("MAV_SYS_ID"))
        self.endpoints: list[Px4Endpoint] = []
        if api is not None:
            self.endpoints.append(Px4Endpoint(api, sim.commander, sim.param_store, sysid=sysid,
                                              link="onboard"))
        if gcs is not None:
            self.endpoints.append(Px4Endpoint(gcs, sim.commander, sim.param_store, sysid=sysid, link="gcs"))
        # PX4 SITL starts both links with forwarding (-f): the GCS sees the companion and can command it
        self.forwarding = LinkForwarding(sim.param_store, self.endpoints)
        for ep in self.endpoints:
            ep.forward = self.forwarding.hook()
        self.gimbal: GimbalComponent | None = None
        if sim.has_camera and self.endpoints:
            self.gimbal = GimbalComponent(self.endpoints[0], sim.gimbal)
        self.camera: CameraRig | None = None
        self.radio_sysid = PLATFORM_SYSID
        self.radio = PlatformRadio(radio, sysid=PLATFORM_SYSID) if radio is not None else None
        self._radio_transport = radio
        self.signing: SigningConfig | None = None
        # fault injection (scenario [faults] autopilot_link_restart_s): restarts seen, datagrams lost
        self._link_down = False
        self.link_restarts = 0
        self.link_down_discarded = 0
        if signing is not None:
            self.enable_signing(signing)

    def enable_signing(self, signing: SigningConfig) -> None:
        """Sign on every link from now on (link ids: API 0, GCS 1, platform radio 2; the gimbal shares
        the API link) and refuse unsigned or wrongly signed input on each."""
        self.signing = signing
        for ep in self.endpoints:
            ep.codec.enable_signing(_link(signing, 0 if ep.link == "onboard" else 1))
        if self.gimbal is not None:
            self.gimbal.codec.enable_signing(_link(signing, 0))
        if self.radio is not None:
            self.radio.codec.enable_signing(_link(signing, 2))

    def telemetry(self) -> VehicleTelemetry:
        s = self.sim
        # every field, in declaration order (mag: not streamed, None as by default)
        return _make_telemetry(s.estimator.estimate(), s.imu, s.gps, s.baro, None, s.range, HOME[0], HOME[1],
                               HOME[2], s.battery_voltage_v, s.battery_remaining, s.fc.last_attitude_setpoint,
                               s.setpoint, s.sensors_healthy)

    def poll(self) -> None:
        now = self.sim.t_s
        if in_window(self.sim.faults.autopilot_link_restart_s, now):
            # fault: the autopilot's MAVLink side is down (flight control flies on): every link is
            # silent and what arrives is lost
            self._link_down = True
            for ep in self.endpoints:
                self.link_down_discarded += ep.discard_input()
        else:
            if self._link_down:
                # back as after a reboot: sequence numbers, boot clock and stream rates from scratch
                self._link_down = False
                self.link_restarts += 1
                for ep in self.endpoints:
                    ep.restart_link(now)
            tel = self.telemetry()
            for ep in self.endpoints:
                ep.poll(now, tel)
            if self.gimbal is not None:
                st = self.sim.state
                self.gimbal.poll(now, self.sim.gimbal_state, st.attitude_q, st.angular_velocity_frd_rad_s)
        # the platform's radio is another system: the autopilot's restart does not touch it
        if self.radio is not None:
            for d in self.sim.take_dgps():
                self.radio.send_dgps(now, d.measured_at_s, d.position_ned_m, d.velocity_ned_m_s, HOME)
            self.radio.poll(now)
        else:
            self.sim.take_dgps()

    def attach_camera(self, rig: CameraRig) -> None:
        """Render camera frames into ``rig``'s sink (only when the scenario carries the camera)."""
        if self.sim.has_camera:
            self.camera = rig

    def step(self) -> None:
        self.sim.step()
        if self.sim.tick % POLL_EVERY == 0:
            self.poll()
            if self.camera is not None:
                self.camera.poll(self.sim)

    def close(self) -> None:
        for t in (self.api, self.gcs, self._radio_transport):
            if t is not None:
                t.close()
