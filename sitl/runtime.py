"""Real-time runner: steps the simulation against the wall clock and serves MAVLink over UDP.

The same ``Simulation`` and ``SitlNode`` run in lockstep (``sitl.lockstep``); only the clock and the
transports differ.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass

from companion.common.clock import Clock, WallClock
from companion.common.trace import TraceRow
from sitl.mavlink.codec import SigningConfig
from sitl.mavlink.transport import UdpTransport
from sitl.node import SitlNode
from sitl.scenario import Scenario
from sitl.simulation import Simulation
from sitl.truth import trace_row


@dataclass(frozen=True, slots=True)
class UdpPorts:
    """PX4 SITL instance 0 defaults: API link binds 14580 and sends to 14540, GCS link binds 18570
    and sends to 14550. The platform radio sends its FOLLOW_TARGET to the API port (the companion)
    from its own socket (``platform_bind_port`` 0: ephemeral)."""

    host: str = "127.0.0.1"
    api_bind_port: int = 14580
    api_port: int = 14540
    gcs_bind_port: int = 18570
    gcs_port: int = 14550
    platform_bind_port: int = 0
    remote_host: str = "127.0.0.1"


def make_udp_node(sim: Simulation, ports: UdpPorts, signing: SigningConfig | None = None) -> SitlNode:
    api = UdpTransport(ports.host, ports.api_bind_port, ports.remote_host, ports.api_port)
    gcs = UdpTransport(ports.host, ports.gcs_bind_port, ports.remote_host, ports.gcs_port)
    radio = UdpTransport(ports.host, ports.platform_bind_port, ports.remote_host, ports.api_port)
    return SitlNode(sim, api=api, gcs=gcs, radio=radio, signing=signing)


def run_realtime(node: SitlNode, clock: Clock, stop: threading.Event, until_s: float | None = None,
                 on_tick: Callable[[SitlNode], None] | None = None, chunk_s: float = 0.002) -> None:
    """Step ``node`` so that sim time follows ``clock``; returns when ``stop`` is set or at ``until_s``."""
    sim = node.sim
    t_offset = clock.now() - sim.t_s
    while not stop.is_set():
        target = clock.now() - t_offset
        if until_s is not None:
            target = min(target, until_s)
        while sim.t_s < target:
            node.step()
        if on_tick is not None:
            on_tick(node)
        if until_s is not None and sim.t_s >= until_s - 1e-9:
            return
        clock.sleep_until(sim.t_s + t_offset + chunk_s)


def truth_record(sim: Simulation, trace: list[TraceRow]) -> dict[str, object]:
    """Ground truth of a real-time run, for ``sitl fly --realtime`` to build the report from."""
    return {
        "controller": sim.controller_kind,
        "end_t_s": sim.t_s,
        "contact_status": sim.contact_status.value,
        "contact_events": [dataclasses.asdict(e) for e in sim.contact.events],
        "trace": [dataclasses.asdict(r) for r in trace],
        "mode_changes": [{"t_s": m.t_s, "mode": m.mode.px4_name, "reason": m.reason}
                         for m in sim.commander.mode_changes],
    }


def serve(scenario: Scenario, seed: int, ports: UdpPorts, controller: str | None = None,
          duration_s: float | None = None, truth_out: str | None = None,
          signing_key: bytes | None = None, camera_port: int | None = None) -> int:
    """``sitl run``: serve until SIGINT/SIGTERM (or ``duration_s`` of sim time). signing_key: the
    32-byte MAVLink 2 signing secret (every link signs and refuses unsigned input); None: off.
    camera_port: stream the gimbal camera as MJPEG over HTTP on this TCP port (0: ephemeral; the URL is
    in the ready line and in VIDEO_STREAM_INFORMATION) when the scenario carries it; None: no stream."""
    sim = Simulation(scenario, seed=seed, controller=controller)
    signing = SigningConfig(signing_key) if signing_key is not None else None
    node = make_udp_node(sim, ports, signing)
    camera = None
    if camera_port is not None and sim.has_camera:
        from sitl.camera.stream import SitlCameraStream
        camera = SitlCameraStream(node, ports.host, camera_port, seed=seed, signing=signing)
    trace: list[TraceRow] = []

    def record(n: SitlNode) -> None:
        if truth_out is not None and (not trace or n.sim.t_s - trace[-1].t_s >= 0.02 - 1e-9):
            trace.append(trace_row(n.sim, ""))
    stop = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    api = node.api.local_address if isinstance(node.api, UdpTransport) else ("-", 0)
    gcs = node.gcs.local_address if isinstance(node.gcs, UdpTransport) else ("-", 0)
    forwarding = all(node.forwarding.forwarding_on(link) for link in ("onboard", "gcs"))
    print(f"SITL ready: scenario {scenario.name} seed {seed} controller {sim.controller_kind}; "
          f"API link udp {api[0]}:{api[1]} -> {ports.remote_host}:{ports.api_port} (MAVSDK: udpin://0.0.0.0:"
          f"{ports.api_port}); GCS link udp {gcs[0]}:{gcs[1]} -> {ports.remote_host}:{ports.gcs_port} "
          f"(QGroundControl / MAVProxy); forwarding API <-> GCS {'on' if forwarding else 'off'} "
          f"(MAV_0_FORWARD, MAV_1_FORWARD); platform radio sysid {node.radio_sysid} -> {ports.api_port}; "
          f"signing {'on' if signing_key is not None else 'off'}"
          + (f"; camera stream {camera.url}" if camera is not None else ""), flush=True)
    try:
        run_realtime(node, WallClock(), stop, until_s=duration_s, on_tick=record)
    finally:
        if camera is not None:
            camera.close()
        node.close()
        if truth_out is not None:
            with open(truth_out, "w") as fh:
                json.dump(truth_record(sim, trace), fh)
    print(f"SITL stopped at t={sim.t_s:.1f} s", file=sys.stderr, flush=True)
    return 0
