"""``mavlink_bridge``: the one owner of the NUC <-> flight-controller MAVLink link.

* FCU -> bus: HEARTBEAT (+ EXTENDED_SYS_STATE) -> ``status`` (VehicleStatus), ATTITUDE_QUATERNION
  -> ``attitude`` (AttitudeState, world/FLU), HIGHRES_IMU -> ``imu`` (ImuSample, body FLU).
* bus -> FCU: ``estimate`` (StateEstimate) -> ODOMETRY and/or VISION_POSITION_ESTIMATE,
  ``rates`` (AttitudeRateThrust) -> SET_ATTITUDE_TARGET (rates + thrust), and our own HEARTBEAT
  (MAV_TYPE_ONBOARD_CONTROLLER) at ``heartbeat_hz``.
* ``command`` (FCU_COMMAND) is a request/reply endpoint: a VehicleCommand query is sent as
  COMMAND_LONG (resent every ``command_resend_s``) and answered with a CommandResult when the
  COMMAND_ACK arrives, or rejected after ``command_timeout_s``. Clients should ask with a
  timeout above ``command_timeout_s`` (e.g. ``bus.request(..., timeout_s=2.0)``).
* Link loss: no FCU heartbeat for ``link_timeout_s`` -> VehicleStatus mode UNKNOWN, service state
  DEGRADED (logged once per loss), RUNNING again with the next heartbeat.

The link (UDP or serial) is polled non-blocking by a wall-clock timer on the executor
(``poll_hz``), so the core and every handler run on the executor thread; queries arrive on Zenoh
threads and are queued for the same timer.

Defaults match the SITL's NUC link (:func:`sim.fcu.mavlink_server.px4_sitl_links`): bind 14030,
send to 127.0.0.1:14280. On the vehicle: ``link = "serial"``, ``serial_device =
"/dev/ttyTHS1"`` (Jetson UART) or ``"/dev/ttyUSB0"`` (USB-serial to TELEM2), 921600 baud; or
one ``endpoint = "serial:/dev/ttyACM0:921600"`` (overrides ``link`` and its fields; see
:mod:`.endpoint`), and MAVLink 2 signing with ``[...params.signing]`` (``key_path``,
``link_id``, ``allow_unsigned``).
"""

from __future__ import annotations

import collections
import contextlib
import enum
import itertools
import os
import socket
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from messages import codec as _codec
from messages.common import ServiceState
from messages.control import AttitudeRateThrust, AttitudeState, VehicleCommand, VehicleStatus
from messages.sensors import ImuSample
from messages.state import StateEstimate
from messages.topics import (
    ATTITUDE_RATE_CMD,
    FCU_ATTITUDE,
    FCU_COMMAND,
    FCU_IMU,
    STATE_ESTIMATE,
    VEHICLE_STATUS,
)
from services.onboard.mavlink_bridge.core import (
    CommandEvent,
    EstimateEvent,
    FcuMessage,
    MavlinkBridgeCore,
    MavlinkBridgeOutput,
    MavlinkBridgeParams,
    RatesEvent,
    TickEvent,
)
from services.onboard.mavlink_bridge.endpoint import (
    SigningConfig,
    apply_signing,
    load_signing_key,
    parse_endpoint,
)
from services.runtime.bus import reply
from services.runtime.clock import ClockSource
from services.runtime.instance import Port
from services.runtime.service import Service

MAV = mavlink


class LinkKind(enum.StrEnum):
    UDP = "udp"
    SERIAL = "serial"


class LinkError(Exception):
    """The MAVLink link could not be opened."""


@dataclass(frozen=True)
class MavlinkBridgeNodeConfig:
    """Parameters of the MAVLink bridge (``[services.<name>.params]``): the link (UDP or serial)
    and its poll rate; the core's ids, estimate output, heartbeat and command timing are in
    ``core`` (:class:`~services.onboard.mavlink_bridge.core.MavlinkBridgeParams`, the
    ``[services.<name>.params.core]`` table)."""

    link: LinkKind = LinkKind.UDP
    udp_bind_host: str = "0.0.0.0"
    udp_bind_port: Port = 14030
    """Local UDP port the FCU sends to (PX4 SITL's onboard link: 14030; instance N of the
    profile adds N, as PX4's ``-i N``: :mod:`services.runtime.instance`)."""
    udp_remote_host: str = "127.0.0.1"
    udp_remote_port: Port = 14280
    """The FCU's UDP port (PX4 SITL's onboard link: 14280, + the instance); 0: answer the last
    sender."""
    serial_device: str = "/dev/ttyTHS1"
    serial_baud: int = 921600
    endpoint: str = ""
    """``serial:<device>[:<baud>]`` or ``udp:<host>:<port>[:<remote host>:<remote port>]``;
    "" = ``link`` and its fields."""
    signing: SigningConfig = field(default_factory=SigningConfig)
    poll_hz: float = 250.0
    core: MavlinkBridgeParams = field(default_factory=MavlinkBridgeParams)

    def __post_init__(self) -> None:
        if self.endpoint:
            parse_endpoint(self.endpoint)  # ValueError naming it
        for name in ("poll_hz", "serial_baud"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        for name in ("udp_bind_port", "udp_remote_port"):
            if not 0 <= getattr(self, name) <= 65535:
                raise ValueError(f"{name} must be 0..65535")


# ------------------------------------------------------------------ links


class _Link:
    """MAVLink 2 framing over a byte transport (subclasses read/write bytes, non-blocking)."""

    description = "link"

    def __init__(self, system_id: int, component_id: int) -> None:
        self.mav = MAV.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.rx = 0
        self.tx = 0
        self.tx_errors = 0

    def _read(self) -> bytes | None:
        raise NotImplementedError

    def _write(self, buf: bytes) -> None:
        raise NotImplementedError

    def recv(self, max_reads: int = 1000) -> list[Any]:
        """Every message pending now."""
        out: list[Any] = []
        for _ in range(max_reads):
            data = self._read()
            if not data:
                break
            try:
                msgs = self.mav.parse_buffer(data) or []
            except MAV.MAVError:
                continue
            out += msgs
        self.rx += len(out)
        return out

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self._write(buf)
            self.tx += 1
        except OSError:
            self.tx_errors += 1  # like UDP: nobody listening / transient -> drop

    def close(self) -> None:
        pass


class UdpLink(_Link):
    """One UDP socket: bound to ``bind``, sending to ``remote`` (or, with remote port 0, to
    whoever sent last)."""

    def __init__(self, bind: tuple[str, int], remote: tuple[str, int], system_id: int,
                 component_id: int) -> None:
        super().__init__(system_id, component_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc}") from exc
        self.sock.setblocking(False)
        self.follow = remote[1] == 0
        self.remote: tuple[str, int] | None = None if self.follow else remote
        port = self.sock.getsockname()[1]
        self.description = (f"udp {bind[0]}:{port} -> "
                            f"{'last sender' if self.follow else f'{remote[0]}:{remote[1]}'}")

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def _read(self) -> bytes | None:
        try:
            data, addr = self.sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # ICMP port unreachable of an earlier send, closed socket
            return None
        if self.follow:
            self.remote = (addr[0], addr[1])
        return data

    def _write(self, buf: bytes) -> None:
        if self.remote is not None:
            self.sock.sendto(buf, self.remote)

    def close(self) -> None:
        self.sock.close()


class SerialLink(_Link):
    """A serial port opened with pymavlink's ``mavutil.mavlink_connection`` (non-blocking reads);
    framing is ours (MAVLink 2, common dialect)."""

    def __init__(self, device: str, baud: int, system_id: int, component_id: int) -> None:
        super().__init__(system_id, component_id)
        self.description = f"serial {device} @ {baud}"
        if not os.path.exists(device):
            raise LinkError(f"serial device {device} does not exist (is the FCU connected, is "
                            f"the UART enabled, is serial_device right?)")
        try:
            from pymavlink import mavutil

            self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=system_id,
                                                   source_component=component_id)
        except ImportError as exc:
            raise LinkError(f"serial device {device}: pyserial is not installed ({exc})") \
                from exc
        except Exception as exc:  # serial.SerialException, permissions, ...
            raise LinkError(f"cannot open serial device {device} at {baud} baud: {exc}") \
                from exc

    def _read(self) -> bytes | None:
        data = self.conn.recv(4096)
        return bytes(data) if data else None

    def _write(self, buf: bytes) -> None:
        if self.conn.write(buf) == -1:
            raise OSError(f"write to {self.description} failed")

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()


def open_link(cfg: MavlinkBridgeNodeConfig) -> _Link:
    ids = cfg.core
    key = None
    if cfg.signing.enabled:
        try:
            key = load_signing_key(cfg.signing.key_path)
        except ValueError as exc:
            raise LinkError(str(exc)) from exc
    ep = parse_endpoint(cfg.endpoint) if cfg.endpoint else None
    link: _Link
    if ep is not None and ep.kind == "serial":
        link = SerialLink(ep.device, ep.baud or cfg.serial_baud, ids.system_id,
                          ids.component_id)
    elif ep is not None:
        link = UdpLink(ep.bind, ep.remote or ("", 0), ids.system_id, ids.component_id)
    elif cfg.link is LinkKind.SERIAL:
        link = SerialLink(cfg.serial_device, cfg.serial_baud, ids.system_id, ids.component_id)
    else:
        link = UdpLink((cfg.udp_bind_host, cfg.udp_bind_port),
                       (cfg.udp_remote_host, cfg.udp_remote_port), ids.system_id,
                       ids.component_id)
    if key is not None:
        apply_signing(link.mav, cfg.signing, key)
        link.description += (f", signed (link id {cfg.signing.link_id}, unsigned: "
                             f"{cfg.signing.allow_unsigned.value})")
    return link


# ------------------------------------------------------------------ the node


class MavlinkBridgeNode(Service[MavlinkBridgeNodeConfig]):
    """The MAVLink bridge (see module doc)."""

    Config = MavlinkBridgeNodeConfig
    inputs = {"estimate": STATE_ESTIMATE, "rates": ATTITUDE_RATE_CMD, "command": FCU_COMMAND}
    outputs = {"status": VEHICLE_STATUS, "attitude": FCU_ATTITUDE, "imu": FCU_IMU}

    def setup(self) -> None:
        cfg = self.config
        self.core = MavlinkBridgeCore(cfg.core)
        self.link = open_link(cfg)
        self._pubs = {
            VehicleStatus: self.publisher("status"),
            AttitudeState: self.publisher("attitude"),
            ImuSample: self.publisher("imu"),
        }
        self.subscribe("estimate", self._on_estimate, depth=10)
        self.subscribe("rates", self._on_rates, depth=10)
        self._queries: collections.deque[Any] = collections.deque()  # filled on Zenoh threads
        self._waiting: dict[int, Any] = {}
        self._tokens = itertools.count(1)
        self._command_codec = _codec.codec_for(VehicleCommand)
        self._command_encoding = _codec.zenoh_encoding(self._command_codec)
        key = self.bus.key(self.topic_name("command"))
        self._own(self.bus.declare_queryable(key, self._queries.append))
        self.timer(1.0 / cfg.poll_hz, self._poll, clock=ClockSource.WALL, name="poll")
        ids = cfg.core
        self.log.info(f"MAVLink bridge on {self.link.description}, sysid {ids.system_id} "
                      f"compid {ids.component_id} -> FCU {ids.fcu_system_id}/"
                      f"{ids.fcu_component_id}")
        self.set_state(ServiceState.DEGRADED, f"waiting for the FCU heartbeat on "
                                              f"{self.link.description}")

    def teardown(self) -> None:
        for query in self._waiting.values():
            with contextlib.suppress(Exception):
                query.drop()
        self._waiting.clear()
        self.link.close()

    # -- bus -> FCU ------------------------------------------------------------------------
    def _on_estimate(self, est: StateEstimate) -> None:
        self._apply(self.core.step(EstimateEvent(est)))

    def _on_rates(self, cmd: AttitudeRateThrust) -> None:
        self._apply(self.core.step(RatesEvent(cmd)))

    def _send(self, msgs: list[Any]) -> None:
        for m in msgs:
            self.link.send(m)
            self.counters[f"tx.{m.get_type()}"] += 1

    # -- the poll loop ---------------------------------------------------------------------
    def _poll(self, _t_ns: int) -> None:
        mono = time.monotonic_ns()
        stamp = self.now_ns()
        while self._queries:
            self._on_query(self._queries.popleft(), mono, stamp)
        for msg in self.link.recv():
            self.counters[f"rx.{msg.get_type()}"] += 1
            self._apply(self.core.step(FcuMessage(msg, mono, stamp)))
        self._apply(self.core.step(TickEvent(mono, stamp)))
        self.counters["link.tx_errors"] = self.link.tx_errors

    def _on_query(self, query: Any, mono: int, stamp: int) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            encoding = str(query.encoding) if query.encoding is not None else ""
            if encoding != self._command_encoding:
                raise _codec.DecodeError(f"encoding {encoding!r}, expected "
                                         f"{self._command_encoding!r}")
            cmd = self._command_codec.decode(payload)
        except _codec.DecodeError as exc:
            self.counters["decode_errors"] += 1
            self.counters["decode_errors.command"] += 1
            self.last_error = f"decode: {exc}"
            with contextlib.suppress(Exception):
                query.drop()
            return
        token = next(self._tokens)
        self._waiting[token] = query
        self.counters["commands"] += 1
        self.log.info(f"command {cmd.kind.value}"
                      + (f" {cmd.mode.value}" if cmd.kind.value == "set_mode" else ""))
        self._apply(self.core.step(CommandEvent(cmd, token, mono, stamp)))

    def _apply(self, step: MavlinkBridgeOutput) -> None:
        self._send(step.send)
        for msg in step.publish:
            self._pubs[type(msg)].publish(msg)
        for done in step.completed:
            query = self._waiting.pop(done.token, None)  # type: ignore[call-overload]
            res = done.result
            self.counters["commands.accepted" if res.accepted else "commands.rejected"] += 1
            self.log.info(f"command {res.kind.value}: "
                          f"{'accepted' if res.accepted else 'rejected'} ({res.detail})")
            if query is not None:
                try:
                    reply(query, res)
                except Exception as exc:  # noqa: BLE001 - the asker may have given up
                    self.counters["reply_errors"] += 1
                    self.last_error = f"reply: {exc}"
        for change in step.link:
            if change.up:
                self.set_state(ServiceState.RUNNING)
                self.log.info(f"FCU link up: {change.detail}")
            else:
                self.counters["link_losses"] += 1
                self.set_state(ServiceState.DEGRADED, f"FCU link lost: {change.detail}")
