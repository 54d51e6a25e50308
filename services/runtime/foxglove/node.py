"""``foxglove_bridge``: the bus, live, in Foxglove (foxglove-sdk's WebSocket server).

Every sample of ``adit/<vehicle>/<topics>`` goes out on a Foxglove channel named by its key,
with the schema and message encoding the recorder writes into MCAP (:mod:`.core`), so a live
run and its recording look the same in one layout (``deploy/foxglove/adit-layout.json``). The
3D view's extra messages (the tunnel's design and mesh, the navigator's graph and waypoint, the
estimate's pose, covariance ellipsoid, transform and trail) come from
:class:`~services.runtime.foxglove.derive.SceneDeriver` under ``adit/<vehicle>/viz/...``.

Threads (the bus never waits for a viewer)
    Zenoh's callback stamps the sample (wall time of arrival, the recorder's log time too) and
    appends it to its channel's bounded queue (:class:`~.core.Outbox`, drop-oldest per channel,
    counted). One sender thread takes the queues round robin, derives the scene messages and
    logs everything to the SDK; the SDK copies each message into every subscribed client's own
    bounded queue (``client_backlog``; the oldest data message is dropped for a slow client)
    and its own threads write the sockets. With no client connected a log call is a no-op, so
    nothing piles up anywhere. The executor only publishes the counters (heartbeat).

Replays
    A recording that holds the ``viz/`` scene puts it back on the bus when replayed: a derived key
    seen on the bus is then bridged from there and no longer derived here (no doubled messages).

Latched scene
    The static scene is logged once at start; a viewer that subscribes to one of its channels
    later is sent it at once (``sink_id`` = that client), so it is never missing.

The tunnel
    The design of the profile's ``[world]`` section, with its design surface; a tool that has the
    tunnel (``adit view``: the simulated world's mesh too) hands it over with
    :meth:`FoxgloveBridgeNode.set_tunnel` before starting the node. ``mesh_path``: an OBJ/PLY
    surface to draw instead (:mod:`domain.meshio`).

Counters: ``received``, ``sent``, ``dropped`` (and ``dropped.<topic>``), ``derived``,
``channels``, ``subscriptions``, ``send_errors``, ``unbridgeable`` (a schema-less channel the
SDK refused), ``derive_decode_errors``.

Profile example::

    [services.foxglove]
    kind = "foxglove_bridge"
    clock = "wall"
    [services.foxglove.params]
    port = 8765
    topics = ["**"]                  # relative to adit/<vehicle>/
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import foxglove
import zenoh

from domain.meshio import read_mesh
from services.runtime.bus import RawSample
from services.runtime.clock import ClockSource
from services.runtime.foxglove.core import ChannelTable, Item, Outbox
from services.runtime.foxglove.derive import VIZ, DeriveConfig, Derived, SceneDeriver
from services.runtime.foxglove.scene import TunnelGeometry, mesh_name, tunnel_of_profile
from services.runtime.instance import Port
from services.runtime.recorder.core import ChannelSpec
from services.runtime.service import Service

__all__ = ["FoxgloveBridgeConfig", "FoxgloveBridgeNode"]


@dataclass(frozen=True)
class FoxgloveBridgeConfig:
    topics: tuple[str, ...] = ("**",)
    """Key expressions to bridge, relative to ``adit/<vehicle>/``."""
    host: str = "127.0.0.1"
    """Interface to serve on (``0.0.0.0`` to reach it from a ground station)."""
    port: Port = 8765
    """WebSocket port (0: any free port; the node's ``port`` tells which; instance N of the
    profile adds N: :mod:`services.runtime.instance`)."""
    queue_depth: int = 32
    """Samples waiting per channel for the sender; beyond it the oldest is dropped (32: the
    IMU's 250 Hz rides out a 0.1 s stall; at most 16 MB of waiting full-size LiDAR scans)."""
    client_backlog: int = 256
    """Messages the SDK buffers per client; beyond it a slow client loses the oldest."""
    derive: DeriveConfig = field(default_factory=DeriveConfig)
    mesh_path: str = ""
    """An OBJ/PLY tunnel surface to draw (world frame); empty: none (or what
    :meth:`FoxgloveBridgeNode.set_tunnel` gives)."""
    server_name: str = ""
    """Shown in Foxglove's connection dialog (default ``adit <vehicle>``)."""

    def __post_init__(self) -> None:
        if not self.topics:
            raise ValueError("topics must name at least one key expression")
        for t in self.topics:
            try:
                zenoh.KeyExpr(f"adit/v/{t}")
            except zenoh.ZError as exc:
                raise ValueError(f"invalid key expression {t!r}: {exc}") from None
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port {self.port} outside 0..65535")
        if self.queue_depth < 1 or self.client_backlog < 1:
            raise ValueError("queue_depth and client_backlog must be >= 1")


class _Listener:
    """The SDK's server listener: a new subscription to a latched channel asks the sender to
    send that client the static scene (the callback itself only queues a job)."""

    def __init__(self, node: FoxgloveBridgeNode) -> None:
        self._node = node

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._node._on_subscribe(client.id, channel.id)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._node._on_unsubscribe(client.id, channel.id)


class FoxgloveBridgeNode(Service[FoxgloveBridgeConfig]):
    """Serves the bus to Foxglove over WebSocket; see the module docstring."""

    Config = FoxgloveBridgeConfig

    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._tunnel: TunnelGeometry | None = None
        self.port: int | None = None
        self.server: Any = None

    def set_tunnel(self, tunnel: TunnelGeometry | None) -> None:
        """The tunnel to draw (call before :meth:`start`)."""
        self._tunnel = tunnel

    # ------------------------------------------------------------------ lifecycle
    def setup(self) -> None:
        cfg = self.config
        tunnel = self._tunnel if self._tunnel is not None else tunnel_of_profile(self.ctx.profile)
        if cfg.mesh_path:
            mesh = read_mesh(cfg.mesh_path)
            base = tunnel or TunnelGeometry(name=mesh_name(cfg.mesh_path))
            tunnel = TunnelGeometry(base.centreline_w_m, base.sections_w_m, mesh.vertices,
                                    mesh.faces, base.name)
        self.outbox = Outbox(cfg.queue_depth)
        self.table = ChannelTable()
        self.deriver = SceneDeriver(self.bus.vehicle, cfg.derive, tunnel)
        self._channels: dict[tuple[str, str], Any] = {}
        self._unbridgeable: set[tuple[str, str]] = set()
        self._by_id: dict[int, Any] = {}
        self._latched: dict[int, Derived] = {}
        self._subscriptions: set[tuple[int, int]] = set()
        self._sub_lock = threading.Lock()
        self._derived = 0
        self.derived_counts: collections.Counter[str] = collections.Counter()
        """Derived messages sent, per key (written by the sender thread)."""
        self._viz_marker = f"/{VIZ}/"
        self._viz_on_bus: set[str] = set()
        self._send_errors = 0
        self._fox = foxglove.Context()
        self.server = foxglove.start_server(
            name=cfg.server_name or f"adit {self.bus.vehicle}", host=cfg.host, port=cfg.port,
            context=self._fox, server_listener=_Listener(self),
            message_backlog_size=cfg.client_backlog)
        self.port = self.server.port
        now = time.time_ns()
        for d in self.deriver.initial(now):
            ch = self._channel(d.key, d.encoding, d.spec)
            if ch is not None:
                self._latched[ch.id()] = d
                ch.log(d.payload, log_time=now)
        self._sender = threading.Thread(target=self._send_loop, name=f"{self.name}-send",
                                        daemon=True)
        self._sender.start()
        exprs = [self.bus.key_expr(t) for t in cfg.topics]
        self._exprs = [zenoh.KeyExpr(e) for e in exprs]
        self._owner: dict[str, int] = {}
        self._zsubs = [self.bus.subscribe_raw(e, lambda s, i=i: self._on_sample(s, i))
                       for i, e in enumerate(exprs)]
        self.timer(1.0, self._publish_counters, clock=ClockSource.WALL, name="counters")
        self.log.info(f"Foxglove bridge for {', '.join(exprs)} on ws://{cfg.host}:{self.port}")

    def teardown(self) -> None:
        for sub in getattr(self, "_zsubs", []):
            with contextlib.suppress(Exception):  # the bus may be closing
                sub.undeclare()
        outbox = getattr(self, "outbox", None)
        if outbox is not None:
            outbox.close()
            self._sender.join(5.0)
        if self.server is not None:
            self.server.stop()
        self._publish_counters(0)

    # ------------------------------------------------------------------ bus side
    def _on_sample(self, sample: RawSample, sub: int) -> None:
        """Zenoh thread: stamp and queue; never waits on anything but the queue's lock."""
        t = time.time_ns()
        if len(self._exprs) > 1:  # overlapping expressions: bridge each key once
            owner = self._owner.get(sample.key)
            if owner is None:
                k = zenoh.KeyExpr(sample.key)
                owner = next((j for j, e in enumerate(self._exprs) if e.intersects(k)), sub)
                self._owner[sample.key] = owner
            if owner != sub:
                return
        self.outbox.push(Item(sample.key, sample.encoding, sample.payload, t))

    # ------------------------------------------------------------------ sender thread
    def _send_loop(self) -> None:
        while True:
            items = self.outbox.take(timeout_s=0.5)
            if not items:
                if self.outbox.closed:
                    return
                continue
            for item in items:
                try:
                    self._send(item)
                except Exception as exc:  # noqa: BLE001 - one bad message must not stop the view
                    self._send_errors += 1
                    self.last_error = f"send {item.key}: {type(exc).__name__}: {exc}"

    def _send(self, item: Item) -> None:
        if item.control is not None:
            client_id, channel_id = item.control
            d = self._latched.get(channel_id)
            ch = self._by_id.get(channel_id)
            if d is not None and ch is not None:
                ch.log(d.payload, log_time=time.time_ns(), sink_id=client_id)
            return
        ch = self._channel(item.key, item.encoding, item.spec)
        if ch is not None:
            ch.log(item.payload, log_time=item.log_time_ns)
            self.outbox.mark_sent(item.key, item.encoding)
        if self._viz_marker in item.key:
            self._viz_on_bus.add(item.key)  # a replayed recording's scene: it wins over ours
        if self.deriver.wants(item.encoding):
            for d in self.deriver.derive(item.key, item.encoding, item.payload):
                if d.key in self._viz_on_bus:
                    continue
                dch = self._channel(d.key, d.encoding, d.spec)
                if dch is not None:
                    dch.log(d.payload, log_time=item.log_time_ns)
                    self._derived += 1
                    self.derived_counts[d.key] += 1

    def _channel(self, key: str, encoding: str, given: ChannelSpec | None) -> Any:
        """The SDK channel of (key, encoding), created on first use (sender thread only)."""
        ch = self._channels.get((key, encoding))
        if ch is not None or (key, encoding) in self._unbridgeable:
            return ch
        spec = self.table.spec(key, encoding, given)
        metadata = {"zenoh_encoding": encoding}
        try:
            if spec.schema_name is not None:
                schema = foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                         data=spec.schema_data)
                ch = foxglove.Channel(key, schema=schema, message_encoding=spec.message_encoding,
                                      context=self._fox, metadata=metadata)
            elif spec.message_encoding == "json":
                ch = foxglove.Channel(key, message_encoding="json", context=self._fox,
                                      metadata=metadata)
            else:  # schema-less bytes: advertised as they are (Foxglove shows them raw)
                ch = foxglove.Channel(key, schema=foxglove.Schema(
                    name="", encoding="", data=b""), message_encoding=spec.message_encoding,
                    context=self._fox, metadata=metadata)
        except Exception as exc:  # noqa: BLE001 - the SDK refuses some encodings
            self._unbridgeable.add((key, encoding))
            self.last_error = f"{key}: cannot bridge encoding {encoding!r}: {exc}"
            return None
        self._channels[(key, encoding)] = ch
        self._by_id[ch.id()] = ch
        return ch

    # ------------------------------------------------------------------ SDK callbacks
    def _on_subscribe(self, client_id: int, channel_id: int) -> None:
        with self._sub_lock:
            self._subscriptions.add((client_id, channel_id))
        if channel_id in self._latched:
            self.outbox.push_control(Item("", "", b"", 0, control=(client_id, channel_id)))

    def _on_unsubscribe(self, client_id: int, channel_id: int) -> None:
        with self._sub_lock:
            self._subscriptions.discard((client_id, channel_id))

    # ------------------------------------------------------------------ counters
    def _publish_counters(self, _t_ns: int) -> None:
        outbox = getattr(self, "outbox", None)
        if outbox is None:
            return
        totals = outbox.totals()
        c = self.counters
        c["received"], c["sent"], c["dropped"] = totals.received, totals.sent, totals.dropped
        prefix = f"{self.bus.prefix}/"
        for key, s in outbox.stats().items():
            if s.dropped:
                c[f"dropped.{key.removeprefix(prefix)}"] = s.dropped
        c["derived"] = self._derived
        c["send_errors"] = self._send_errors
        c["channels"] = len(self._channels)
        c["unbridgeable"] = len(self._unbridgeable)
        c["derive_decode_errors"] = self.deriver.decode_errors
        with self._sub_lock:
            c["subscriptions"] = len(self._subscriptions)
