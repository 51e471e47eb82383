"""MAVLink 2 signing on the companion <-> autopilot link, both ways: key files, rejection and counting of
unsigned, wrongly signed and replayed packets, a signed lockstep landing under attack, and `sitl run
--signing-key` over UDP."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.appconfig import load_app_config  # noqa: E402
from companion.common.configio import ConfigError  # noqa: E402
from companion.common.signing_key import SigningKeyError, load_key  # noqa: E402
from companion.link import px4  # noqa: E402
from companion.link.mavlink_link import MavlinkLink  # noqa: E402
from companion.link.signing import SigningConfig  # noqa: E402
from companion.runloop import FlightEnd
from sitl.autopilot.commander import Commander, FlightMode  # noqa: E402
from sitl.autopilot.params import ParamStore  # noqa: E402
from sitl.harness.lockstep import LockstepLanding  # noqa: E402
from sitl.harness.report import build_report  # noqa: E402
from sitl.mavlink import codec  # noqa: E402
from sitl.mavlink.endpoint import Px4Endpoint  # noqa: E402
from sitl.mavlink.telemetry import VehicleTelemetry  # noqa: E402
from sitl.mavlink.transport import MemoryTransport  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402
from sitl.simulation import PHYSICS_RATE_HZ  # noqa: E402
from sitl.types import EstimatedState  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(1, 33))
WRONG = bytes(range(101, 133))
NAN = math.nan


class Sender:
    """A pymavlink sender (no key, or a key) that packs messages to bytes."""

    def __init__(self, key: bytes | None, sysid: int = 255, compid: int = 190, link_id: int = 7) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)

    def pack(self, msg) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data


def _signed(data: bytes) -> bool:
    return data[0] == 0xFD and bool(data[2] & 0x01)


def _est() -> EstimatedState:
    return EstimatedState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


class Autopilot:
    """A bare signed Px4Endpoint with a commander; the far end of its transport is ``peer``."""

    def __init__(self) -> None:
        self.ours, self.peer = MemoryTransport.pair()
        self.params = ParamStore()
        self.cmdr = Commander(self.params)
        self.ep = Px4Endpoint(self.ours, self.cmdr, self.params, signing=codec.SigningConfig(KEY))
        self.t = 0.0
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.out: list = []

    def step(self, *datagrams: bytes) -> None:
        for d in datagrams:
            self.peer.send(d)
        self.cmdr.update(self.t, _est())
        self.ep.poll(self.t, VehicleTelemetry(est=_est()))
        for d in self.peer.recv():
            assert _signed(d)                      # everything the autopilot sends is signed
            self.out += [m for m in self.rx.parse_buffer(d) or [] if m.get_type() != "BAD_DATA"]
        self.t = round(self.t + 0.01, 6)


def _arm(s: Sender):
    return mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)


def _offboard(s: Sender):
    main, sub = px4.encode("OFFBOARD")
    return mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, main, sub, 0, 0, 0, 0)


def _setpoint(z: float = -3.0):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0b110111111000, 0.0, 0.0, z, 0, 0, 0, 0, 0, 0, 0, 0)


# -- key files ----------------------------------------------------------------------------------------

def _key_file(tmp_path: Path, data: bytes, mode: int = 0o600, name: str = "key") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    p.chmod(mode)
    return p


def test_key_file_raw_or_hex_owner_only(tmp_path: Path) -> None:
    assert load_key(_key_file(tmp_path, KEY)) == KEY
    assert load_key(_key_file(tmp_path, KEY.hex().encode() + b"\n", name="hex")) == KEY
    p = _key_file(tmp_path, KEY, 0o644, name="open")
    with pytest.raises(SigningKeyError) as e:
        load_key(p)
    assert str(p) in str(e.value) and "readable only by its owner" in str(e.value) and "0644" in str(e.value)
    with pytest.raises(SigningKeyError, match="32 raw bytes or 64 hexadecimal"):
        load_key(_key_file(tmp_path, b"short", name="short"))
    with pytest.raises(SigningKeyError, match="32 raw bytes or 64 hexadecimal"):
        load_key(_key_file(tmp_path, b"zz" * 32, name="badhex"))
    with pytest.raises(SigningKeyError, match="no such file"):
        load_key(tmp_path / "missing")


def test_companion_config_signing_key_file(tmp_path: Path) -> None:
    _key_file(tmp_path, KEY)
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text('[link]\nsigning_key_file = "key"\n')         # relative to the config file
    cfg = load_app_config(cfg_path)
    assert cfg.link.signing_key == KEY and cfg.link.signing_key_file == tmp_path / "key"
    assert "01020304" not in repr(cfg)                                  # the secret never shows in repr
    (tmp_path / "key").chmod(0o640)
    with pytest.raises(ConfigError) as e:
        load_app_config(cfg_path)
    assert e.value.key == "link.signing_key_file" and str(tmp_path / "key") in str(e.value)
    assert load_app_config(ROOT / "config/companion.toml").link.signing_key is None    # shipped: off


def test_cli_refuses_open_key_file(tmp_path: Path) -> None:
    p = _key_file(tmp_path, KEY, 0o644)
    r = subprocess.run([sys.executable, "-m", "sitl", "run", "hover", "--signing-key", str(p),
                        "--duration", "0.1"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(p) in lines[0] and "chmod 600" in lines[0], r.stderr
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[link]\nsigning_key_file = "{p}"\n')
    r = subprocess.run([sys.executable, "-m", "companion", "config", "check", str(cfg)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "signing_key_file" in r.stderr


# -- the autopilot side ------------------------------------------------------------------------------------

def test_autopilot_rejects_unsigned_and_wrong_key_commands_and_setpoints() -> None:
    ap = Autopilot()
    ap.step()
    for s in (Sender(None), Sender(WRONG)):
        ap.step(s.pack(_arm(s)), s.pack(_offboard(s)), s.pack(_setpoint()),
                s.pack(mavlink.MAVLink_set_mode_message(1, 1, px4.custom_mode("AUTO.LOITER"))))
    st = ap.ep.stats
    assert st.rx_unsigned_rejected == 4 and st.rx_bad_signature == 4
    assert st.commands == 0 and st.setpoints_accepted == 0 and not ap.cmdr.armed
    assert ap.cmdr.mode is not FlightMode.AUTO_LOITER
    assert not [m for m in ap.out if m.get_type() == "COMMAND_ACK"]
    warnings = [m.text for m in ap.out if m.get_type() == "STATUSTEXT" and m.text.startswith("Signing")]
    assert len(warnings) == 1 and "rejected" in warnings[0]            # said once, not per packet
    # an unsigned HEARTBEAT is on PX4's allow-list: taken (and only counted)
    ap.step(Sender(None).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    assert ap.ep.stats.rx_heartbeats == 1
    # the key holder is obeyed
    good = Sender(KEY)
    ap.step(good.pack(_arm(good)))
    assert ap.cmdr.armed and ap.ep.stats.commands == 1
    ap.step()
    assert len([m for m in ap.out if m.get_type() == "STATUSTEXT" and m.text.startswith("Signing")]) == 1


def test_autopilot_rejects_replay_and_survives_forged_future_timestamp() -> None:
    ap = Autopilot()
    good = Sender(KEY)
    arm = good.pack(_arm(good))
    ap.step(arm)
    assert ap.cmdr.armed
    ap.step(good.pack(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)))
    assert not ap.cmdr.armed
    ap.step(arm)                                                       # replay of the captured arm
    assert not ap.cmdr.armed and ap.ep.stats.rx_replay_rejected == 1
    # a forged packet of the real sender's stream with a far-future timestamp and a bad signature must not
    # move the stream's timestamp (pymavlink's own check would, and lock the real sender out)
    forged = bytearray(good.pack(_arm(good)))
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")
    ap.step(bytes(forged))
    assert not ap.cmdr.armed and ap.ep.stats.rx_bad_signature == 1
    ap.step(good.pack(_arm(good)))
    assert ap.cmdr.armed


# -- the companion side ------------------------------------------------------------------------------------

def test_companion_rejects_unsigned_wrong_key_and_replayed_input() -> None:
    ours, peer = MemoryTransport.pair()
    link = MavlinkLink(ours, signing=SigningConfig(KEY))
    ap = Sender(KEY, sysid=1, compid=1)
    home = mavlink.MAVLink_home_position_message(473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    hb = ap.pack(mavlink.MAVLink_heartbeat_message(2, 12, 1 | 128, px4.custom_mode("OFFBOARD"), 4, 3))
    peer.send(hb)
    peer.send(ap.pack(home))
    link.poll(0.0)
    assert link.snapshot.flight_mode == "OFFBOARD" and link.snapshot.armed and link.snapshot.home is not None
    sent = peer.recv()
    assert sent and all(_signed(d) for d in sent)                       # our heartbeat is signed
    loiter = mavlink.MAVLink_heartbeat_message(2, 12, 1, px4.custom_mode("AUTO.LOITER"), 4, 3)
    fake_fix = mavlink.MAVLink_follow_target_message(10, 3, 473977420, 85455940, 500.0, [30.0, 0.0, 0.0],
                                                     [NAN] * 3, [NAN] * 4, [NAN] * 3, [NAN] * 3, 0)
    for s in (Sender(None, sysid=1, compid=1), Sender(WRONG, sysid=1, compid=1)):
        peer.send(s.pack(loiter))
    for s in (Sender(None, sysid=200, compid=158), Sender(WRONG, sysid=200, compid=158)):
        peer.send(s.pack(fake_fix))
    peer.send(hb)                                                       # replay of a signed heartbeat
    link.poll(0.1)
    st = link.stats
    assert st.rx_unsigned_rejected == 2 and st.rx_bad_signature == 2 and st.rx_replay_rejected == 1
    assert link.snapshot.flight_mode == "OFFBOARD" and link.snapshot.armed and not link.platform_fixes
    assert st.rx_bad == 0                                              # counted as signing, not garbage
    peer.send(ap.pack(mavlink.MAVLink_local_position_ned_message(150, 0.0, 0.0, -5.0, 0.0, 0.0, 0.0)))
    radio = Sender(KEY, sysid=200, compid=158)
    peer.send(radio.pack(mavlink.MAVLink_follow_target_message(
        50, 3, 473977420, 85455940, 488.0, [1.0, 0.0, 0.0], [NAN] * 3, [NAN] * 4, [NAN] * 3, [NAN] * 3, 0)))
    link.poll(0.2)
    assert len(link.platform_fixes) == 1


# -- a signed landing, attacked both ways ------------------------------------------------------------------

class Tap:
    """Wraps a transport: records what is received and adds attack datagrams to every ``recv``."""

    def __init__(self, inner, attack) -> None:
        self.inner, self.attack = inner, attack
        self.received: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.inner.send(data)

    def recv(self) -> list[bytes]:
        real = self.inner.recv()
        self.received += real
        return real + self.attack()

    def close(self) -> None:
        self.inner.close()


def test_signed_lockstep_landing_under_attack_both_ways() -> None:
    sc = load_scenario(ROOT / "config/scenarios/sim_a_straight.toml")
    L = LockstepLanding(sc, seed=1, vision=False)
    L.link.enable_signing(SigningConfig(KEY))
    L.node.enable_signing(codec.SigningConfig(KEY))
    sim, ep = L.sim, L.node.endpoints[0]
    unsigned, wrong = Sender(None, sysid=255), Sender(WRONG, sysid=255)
    fake_ap = [Sender(None, sysid=1, compid=1), Sender(WRONG, sysid=1, compid=1)]
    fake_radio = [Sender(None, sysid=200, compid=158), Sender(WRONG, sysid=200, compid=158)]
    state = {"n_ap": 0, "n_comp": 0}

    def at(period_s: float) -> bool:
        return sim.tick % int(period_s * PHYSICS_RATE_HZ) == 0

    def attack_autopilot() -> list[bytes]:
        if not at(0.1):
            return []
        out = []
        for s in (unsigned, wrong):
            out += [s.pack(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)),
                    s.pack(mavlink.MAVLink_set_mode_message(1, 1, px4.custom_mode("AUTO.LOITER"))),
                    s.pack(_setpoint(z=+5.0))]                     # into the ground
        state["n_ap"] += len(out)
        return out

    def attack_companion() -> list[bytes]:
        if not at(0.1):
            return []
        out = []
        for s in fake_ap:
            loiter = px4.custom_mode("AUTO.LOITER")
            out.append(s.pack(mavlink.MAVLink_heartbeat_message(2, 12, 1, loiter, 4, 3)))
        for s in fake_radio:
            out.append(s.pack(mavlink.MAVLink_follow_target_message(
                int(sim.t_s * 1000), 3, 473980000, 85460000, 488.0, [10.0, 0.0, 0.0], [NAN] * 3, [NAN] * 4,
                [NAN] * 3, [NAN] * 3, 0)))
        state["n_comp"] += len(out)
        return out

    comp_tap_ap = Tap(ep.transport, attack_autopilot)
    ep.transport = comp_tap_ap
    L.link.transport = Tap(L.link.transport, attack_companion)
    # replay: everything the companion sent in the first 2 s goes to the autopilot again at 4 s
    captured: list[bytes] = []
    orig_send = L.link.transport.inner.send

    def capture_send(data: bytes) -> None:
        if sim.t_s < 2.0:
            captured.append(data)
        orig_send(data)
    L.link.transport.send = capture_send                   # type: ignore[method-assign]
    replay_inner = comp_tap_ap.attack

    def attack_with_replay() -> list[bytes]:
        out = replay_inner()
        if abs(sim.t_s - 4.0) < 1e-9:
            out += captured
        return out
    comp_tap_ap.attack = attack_with_replay

    run = L.run()
    rep = build_report(run)
    assert run.end is FlightEnd.TOUCHDOWN and rep["success"], (run.end, rep.get("failures"))
    st, cs = ep.stats, L.link.stats
    n = state["n_ap"] // 6
    assert st.rx_unsigned_rejected == 3 * n and st.rx_bad_signature == 3 * n
    assert st.rx_replay_rejected == len(captured) > 10
    assert st.setpoints_rejected == 0
    assert FlightMode.AUTO_LOITER not in [c.mode for c in sim.commander.mode_changes]
    assert cs.rx_unsigned_rejected == state["n_comp"] // 2 and cs.rx_bad_signature == state["n_comp"] // 2
    assert cs.rx_bad == 0 and cs.rx_replay_rejected == 0
    print(f"signed landing under attack: autopilot rejected {st.rx_unsigned_rejected} unsigned, "
          f"{st.rx_bad_signature} wrong-key, {st.rx_replay_rejected} replayed; companion rejected "
          f"{cs.rx_unsigned_rejected} unsigned, {cs.rx_bad_signature} wrong-key")


# -- real time over UDP ------------------------------------------------------------------------------------

def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.realtime
def test_sitl_run_with_signing_key_over_udp(tmp_path: Path) -> None:
    key_file = _key_file(tmp_path, KEY)
    api_port, bind_port = _free_udp_port(), _free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "run", "hover", "--signing-key", str(key_file), "--duration", "8",
         "--api-port", str(api_port), "--api-bind-port", str(bind_port), "--gcs-bind-port",
         str(_free_udp_port()), "--gcs-port", str(_free_udp_port())],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", api_port))
    sock.settimeout(0.2)
    try:
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        rx.signing.secret_key = KEY                            # a client with the key verifies the SITL
        rx.signing.timestamp = 0
        rx.signing.allow_unsigned_callback = lambda mav, msg_id: False
        unsigned, signed = Sender(None, sysid=255), Sender(KEY, sysid=255)

        def wait_for(pred, timeout_s: float = 5.0):
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                try:
                    data, _ = sock.recvfrom(65535)
                except TimeoutError:
                    continue
                for m in rx.parse_buffer(data) or []:
                    if m.get_type() != "BAD_DATA" and pred(m):
                        return m
            return None

        assert wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1) is not None
        req = mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # AUTOPILOT_VERSION
        sock.sendto(unsigned.pack(req), ("127.0.0.1", bind_port))
        warn = wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("Signing"))
        assert warn is not None and "1 unsigned" in warn.text
        sock.sendto(signed.pack(req), ("127.0.0.1", bind_port))
        ack = wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 512)
        assert ack is not None and ack.result == 0
        assert rx.signing.goodsig_count > 10 and rx.signing.badsig_count == 0
    finally:
        sock.close()
        proc.terminate()
        proc.wait(timeout=10)
