"""The message contract: every registered message round-trips, garbage never decodes, schemas
are what MCAP/Foxglove expect, and topic keys stay inside the vehicle namespace.

``SAMPLES`` must cover every type in ``messages.REGISTRY``: a new message without a sample here
fails ``test_samples_cover_registry``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import typing
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool

import messages
from messages import (
    AttitudeRateThrust,
    AttitudeState,
    AxisOffset,
    CameraCalibration,
    CameraImage,
    ClockTick,
    CommandResult,
    Contact,
    DecodeError,
    EncodeError,
    EstimateHealth,
    FlightMode,
    FrameTransform,
    GraphEdge,
    GraphNode,
    Heartbeat,
    ImageFormat,
    ImuSample,
    LandedState,
    LidarScan,
    LogLevel,
    LogLine,
    MissionPhase,
    MissionStatus,
    MotorCommand,
    MpcPrediction,
    NavGraph,
    PoseStamped,
    Reference,
    ServiceState,
    SimMode,
    SimStatus,
    SimTruth,
    StateEstimate,
    TrackerCommand,
    TrackerMode,
    UwbRange,
    UwbRangeSet,
    VehicleCommand,
    VehicleCommandKind,
    VehicleStatus,
    Waypoint,
    codec_for,
    parse_zenoh_encoding,
    topics,
    zenoh_encoding,
)
from messages.codec import DecodeReason, MessageEncoding, SchemaEncoding

T0 = 1_712_345_678_901_234_567  # a wall-clock stamp [ns], April 2024


# ------------------------------------------------------------------------------ samples


def _lidar_scan() -> LidarScan:
    """A 16-beam x 128-column sweep of a 2 m radius tunnel, with no-return beams as NaN rows and
    per-point times (each column 100 ms / 128 after the last, as a 10 Hz spinning sensor)."""
    rng = np.random.default_rng(7)
    beams, cols = 16, 128
    elev = np.deg2rad(np.linspace(-15.0, 15.0, beams))[:, None]
    azim = np.linspace(-np.pi, np.pi, cols, endpoint=False)[None, :]
    r = 2.0 + 0.02 * rng.standard_normal((beams, cols))
    xyz = np.stack([r * np.cos(elev) * np.cos(azim), r * np.cos(elev) * np.sin(azim),
                    r * np.sin(elev)], axis=-1).reshape(-1, 3)
    intensity = rng.uniform(0.0, 1.0, len(xyz))
    scan = LidarScan.from_xyz(T0, "lidar", xyz, intensity,
                              t_offset_ns=np.tile(np.arange(cols) * 781_250, beams))
    no_return = rng.random(len(xyz)) < 0.1
    scan.xyzi[no_return, :3] = np.nan
    scan.xyzi[no_return, 3] = 0.0
    assert np.isnan(scan.xyzi).any()
    return scan


def _camera_image() -> CameraImage:
    body = random.Random(3).randbytes(2000)
    return CameraImage(t_ns=T0 + 5_000_000, frame_id="camera_front_optical",
                       format=ImageFormat.JPEG, data=b"\xff\xd8\xff\xe0" + body + b"\xff\xd9")


def _camera_calibration() -> CameraCalibration:
    return CameraCalibration(t_ns=T0, frame_id="camera_front_optical", width_px=640,
                             height_px=480, fx_px=461.25, fy_px=460.5, cx_px=319.75,
                             cy_px=241.125, distortion_model="plumb_bob",
                             distortion=(-0.281, 0.0735, 0.00019, 1.76e-05, -0.0091))


def _nav_graph() -> NavGraph:
    s = 1_000_000_000
    nodes = (
        GraphNode(node_id=0, pos_w_m=(0.0, 0.0, 1.2), n_points=812, last_seen_ns=T0 - 4 * s),
        GraphNode(node_id=1, pos_w_m=(3.5, 0.1, 1.25), n_points=640, last_seen_ns=T0 - 2 * s),
        GraphNode(node_id=2, pos_w_m=(7.25, -0.3, 1.3), n_points=377, last_seen_ns=T0),
        GraphNode(node_id=5, pos_w_m=(6.9, 2.8, 1.1), n_points=95, last_seen_ns=T0 - 500_000),
    )
    edges = (
        GraphEdge(from_id=0, to_id=1, length_m=3.5014),
        GraphEdge(from_id=1, to_id=2, length_m=3.762),
        GraphEdge(from_id=1, to_id=5, length_m=4.478),
        GraphEdge(from_id=2, to_id=5, length_m=3.118),
    )
    return NavGraph(t_ns=T0, nodes=nodes, edges=edges, active_id=2)


def _uwb_range_set() -> UwbRangeSet:
    return UwbRangeSet(t_ns=T0 + 1_000, tag_id="tag-7f3a", ranges=(
        UwbRange(anchor_id="A0", anchor_pos_w_m=(0.0, -1.8, 0.5), range_m=4.213, rssi_dbm=-78.5),
        UwbRange(anchor_id="A1", anchor_pos_w_m=(0.0, 1.8, 2.5), range_m=4.987, rssi_dbm=-81.0),
        UwbRange(anchor_id="A2", anchor_pos_w_m=(12.0, -1.8, 2.5), range_m=8.402, rssi_dbm=-88.25),
        UwbRange(anchor_id="A3", anchor_pos_w_m=(12.0, 1.8, 0.5), range_m=8.77, rssi_dbm=-90.0),
    ))


def _state_estimate() -> StateEstimate:
    return StateEstimate(
        t_ns=T0, frame_id="world", pos_w_m=(4.125, -0.25, 1.375), vel_w_mps=(0.8, 0.05, -0.02),
        q_wb=(0.0087, -0.0123, 0.2588, 0.9658), omega_b_radps=(0.01, -0.02, 0.15),
        pos_cov_w_m2=(0.01, 0.001, 0.0, 0.001, 0.012, 0.0, 0.0, 0.0, 0.02),
        vel_cov_w_m2ps2=(0.004, 0.0, 0.0, 0.0, 0.004, 0.0, 0.0, 0.0, 0.006),
        health=EstimateHealth.DEGRADED)


def _reference() -> Reference:
    return Reference(t_ns=T0, pos_w_m=(4.3, -0.2, 1.4), vel_w_mps=(0.9, 0.0, 0.01),
                     acc_w_mps2=(0.1, -0.05, 0.0), jerk_w_mps3=(0.0, 0.02, -0.01),
                     heading_rad=-0.523, heading_rate_radps=0.05)


def _mpc_prediction() -> MpcPrediction:
    """A 5-step horizon at 100 Hz, accelerating along the tunnel axis from 1 m/s."""
    n, dt = 5, 0.01
    pos = tuple((4.3 + 1.0 * k * dt + 0.25 * (k * dt) ** 2, -0.2, 1.4) for k in range(n + 1))
    vel = tuple((1.0 + 0.5 * k * dt, 0.0, 0.0) for k in range(n + 1))
    return MpcPrediction(t_ns=T0, frame_id="world", dt_s=dt, pos_w_m=pos, vel_w_mps=vel,
                         acc_w_mps2=((0.5, 0.0, 0.0),) * n)


SAMPLES: dict[type, Callable[[], Any]] = {
    TrackerCommand: lambda: TrackerCommand(t_ns=T0, mode=TrackerMode.TAKEOFF, target_alt_m=3.5,
                                           max_speed_mps=3.0),
    MissionStatus: lambda: MissionStatus(t_ns=T0, phase=MissionPhase.NAVIGATE, distance_m=87.5,
                                         target_length_m=200.0, reason="following the centre"),
    AttitudeState: lambda: AttitudeState(t_ns=T0, q_wb=(0.01, -0.02, 0.0998, 0.9948),
                                         omega_b_radps=(0.1, -0.05, 0.02)),
    VehicleCommand: lambda: VehicleCommand(t_ns=T0, kind=VehicleCommandKind.SET_MODE,
                                           mode=FlightMode.OFFBOARD),
    CommandResult: lambda: CommandResult(t_ns=T0, kind=VehicleCommandKind.ARM, accepted=False,
                                         detail="COMMAND_ACK result 1: temporarily rejected"),
    SimTruth: lambda: SimTruth(t_ns=T0, step=1234, pos_w_m=(12.5, -0.25, 3.5),
                               vel_w_mps=(3.0, 0.01, -0.02), acc_w_mps2=(0.1, 0.0, -0.05),
                               q_wb=(0.0, 0.0, 0.0998, 0.995), omega_b_radps=(0.01, -0.02, 0.2),
                               specific_force_b_mps2=(0.1, 0.02, 9.76), in_contact=False),
    MotorCommand: lambda: MotorCommand(t_ns=T0, step=1234, armed=True,
                                       motors_norm=(0.34, 0.36, 0.35, 0.3375)),
    SimStatus: lambda: SimStatus(t_ns=T0, mode=SimMode.LOCKSTEP, world="highway", step=99,
                                 real_time_factor=0.93, collisions=1,
                                 last_collision=Contact(pos_w_m=(40.0, 5.9, 2.0),
                                                        normal_w=(0.0, -1.0, 0.0), depth_m=0.01,
                                                        body="tunnel_seg_2")),
    AttitudeRateThrust: lambda: AttitudeRateThrust(t_ns=T0, rates_b_radps=(0.12, -0.05, 0.3),
                                                   thrust_norm=0.4375),
    VehicleStatus: lambda: VehicleStatus(t_ns=T0, armed=True, mode=FlightMode.OFFBOARD,
                                         landed=LandedState.IN_AIR),
    Waypoint: lambda: Waypoint(t_ns=T0, seq=17, c_w_m=(7.25, -0.3, 1.3), heading_rad=0.0412,
                               hold=False),
    NavGraph: _nav_graph,
    AxisOffset: lambda: AxisOffset(t_ns=T0, offset_left_m=-0.043, offset_up_m=0.112,
                                   std_left_m=0.02, std_up_m=0.025, heading_rad=0.013,
                                   pos_w_m=(41.2, -0.04, 3.17), axis_yaw_rad=0.0215,
                                   std_axis_yaw_rad=0.0011, axis_yaw_ahead_m=3.1),
    Reference: _reference,
    MpcPrediction: _mpc_prediction,
    LidarScan: _lidar_scan,
    CameraImage: _camera_image,
    CameraCalibration: _camera_calibration,
    ImuSample: lambda: ImuSample(t_ns=T0 + 2_500_000, frame_id="imu",
                                 accel_b_mps2=(0.183, -0.092, 9.7931),
                                 gyro_b_radps=(0.0021, -0.0134, 0.1502)),
    UwbRangeSet: _uwb_range_set,
    StateEstimate: _state_estimate,
    PoseStamped: lambda: PoseStamped(t_ns=T0, frame_id="world", pos_f_m=(4.125, -0.25, 1.375),
                                     q_fb=(0.0087, -0.0123, 0.2588, 0.9658)),
    FrameTransform: lambda: FrameTransform(t_ns=T0, parent_frame_id="base_link",
                                           child_frame_id="lidar",
                                           translation_p_m=(0.08, 0.0, 0.11),
                                           q_pc=(0.0, 0.0871557, 0.0, 0.9961947)),
    ClockTick: lambda: ClockTick(t_ns=42_000_000_000),
    Heartbeat: lambda: Heartbeat(t_ns=T0, service="localizer", pid=48213,
                                 state=ServiceState.DEGRADED,
                                 counters={"rx.scan": 1200, "rx.imu": 24011, "tx.state": 4512,
                                           "decode_errors": 0},
                                 last_error="uwb: anchor A2 silent for 2.0 s"),
    LogLine: lambda: LogLine(t_ns=T0, level=LogLevel.WARNING,
                             message="scan match residual 0.31 m > 0.25 m (λ=0.5)",
                             name="localizer", file="services/localizer/icp.py", line=211),
}

ALL_TYPES = messages.REGISTRY.types()
JSON_TYPES = [t for t in ALL_TYPES if codec_for(t).message_encoding is MessageEncoding.JSON]
PROTO_TYPES = [t for t in ALL_TYPES if codec_for(t).message_encoding is MessageEncoding.PROTOBUF]


def _ids(t: type) -> str:
    return t.__name__


def _sample_bytes(t: type) -> bytes:
    return codec_for(t).encode(SAMPLES[t]())


def _assert_decode_error(t: type, data: bytes) -> None:
    """Decoding must raise DecodeError: no other exception, never a message."""
    try:
        msg = codec_for(t).decode(data)
    except DecodeError:
        return
    pytest.fail(f"{t.__name__} decoded {data[:40]!r}... ({len(data)} bytes) as {msg!r:.200}")


def _decode_or_decode_error(t: type, data: bytes) -> Any:
    """Decoding may succeed (returning a ``t``) or raise DecodeError, nothing else."""
    try:
        msg = codec_for(t).decode(data)
    except DecodeError:
        return None
    assert type(msg) is t
    return msg


def test_samples_cover_registry() -> None:
    missing = [t.__name__ for t in ALL_TYPES if t not in SAMPLES]
    assert not missing, f"add a sample to SAMPLES for {missing}"
    assert set(SAMPLES) == set(ALL_TYPES)
    assert JSON_TYPES and PROTO_TYPES


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_sample_is_not_defaults(t: type) -> None:
    """Samples set every field to a non-default value so a dropped field shows in the round trip."""
    msg = SAMPLES[t]()
    for f in dataclasses.fields(t):
        value = getattr(msg, f.name)
        if isinstance(value, np.ndarray):
            assert value.size
            continue
        if isinstance(value, bool):  # False is a legit non-default for a flag
            continue
        assert value not in (0, 0.0, "", (), {}, None), f.name
        if f.default is not dataclasses.MISSING:
            assert value != f.default, f.name


# ------------------------------------------------------------------------------ round trip


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_round_trip(t: type) -> None:
    codec = codec_for(t)
    msg = SAMPLES[t]()
    data = codec.encode(msg)
    assert isinstance(data, bytes) and data
    assert messages.encode(msg) == data
    back = codec.decode(data)
    assert type(back) is t
    assert back == msg
    assert codec.encode(back) == data
    assert messages.decode(t, data) == msg
    # Also from a bytearray / memoryview, as a Zenoh payload may hand them over.
    assert codec.decode(bytes(bytearray(data))) == msg


def test_lidar_round_trip_keeps_nan_rows_and_layout() -> None:
    scan = _lidar_scan()
    back = codec_for(LidarScan).decode(codec_for(LidarScan).encode(scan))
    assert back.xyzi.shape == scan.xyzi.shape
    assert back.xyzi.dtype == np.dtype("<f4")
    assert np.array_equal(np.isnan(back.xyzi), np.isnan(scan.xyzi))
    assert np.array_equal(back.xyzi, scan.xyzi, equal_nan=True)
    assert not back.xyzi.flags.writeable  # decoded arrays view the payload
    assert np.array_equal(back.xyz_s_m, scan.xyz_s_m, equal_nan=True)
    assert np.array_equal(back.intensity, scan.intensity)


def test_lidar_round_trip_empty_and_non_contiguous() -> None:
    codec = codec_for(LidarScan)
    with pytest.raises(ValueError, match="at least one beam"):
        LidarScan(t_ns=0, frame_id="lidar", xyzi=np.empty((0, 4), dtype="<f4"))
    # a payload cut between fields (no data) is therefore not a valid scan
    pb = codec.proto_class()
    pb.ParseFromString(codec.encode(_lidar_scan()))
    pb.ClearField("data")
    _assert_decode_error(LidarScan, pb.SerializeToString())
    big = _lidar_scan()
    strided = LidarScan(t_ns=big.t_ns, frame_id="lidar", xyzi=big.xyzi[::3])
    assert not strided.xyzi.flags.c_contiguous
    assert codec.decode(codec.encode(strided)) == strided


def test_lidar_equality_is_by_value() -> None:
    a, b = _lidar_scan(), _lidar_scan()
    assert a == b
    b.xyzi[0, 3] = 0.999
    assert a != b
    assert a != LidarScan(t_ns=a.t_ns + 1, frame_id=a.frame_id, xyzi=a.xyzi)


def test_json_payload_is_compact_utf8_object() -> None:
    for t in JSON_TYPES:
        data = _sample_bytes(t)
        obj = json.loads(data.decode("utf-8"))
        assert isinstance(obj, dict)
        assert set(obj) == {f.name for f in dataclasses.fields(t)}
        assert b" " not in data.replace(b"\\u", b"").split(b'"')[0]


# ------------------------------------------------------------------------------ garbage


_RANDOM_LENGTHS = (1, 2, 5, 16, 64, 257, 4096)


def _random_payloads() -> Iterator[bytes]:
    rng = random.Random(0xAD17)
    for n in _RANDOM_LENGTHS:
        for _ in range(8):
            yield rng.randbytes(n)


_STRUCTURED_GARBAGE = (
    b"\x00", b"\xff" * 32, b"null", b"true", b"0", b"[]", b"{}", b'"adit"', b"{", b"}",
    b"[" * 100_000,  # nesting deep enough to hit the JSON parser's recursion limit
    b'{"t_ns": 1}' + b"\x00", b"\xef\xbb\xbf{}",
    b"\x0a\x80", b"\x0a\x05abc", b"\x08" + b"\xff" * 11,  # a protobuf varint that never ends
    b"\x0b\x0c",  # a protobuf group
)


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_decode_empty(t: type) -> None:
    _assert_decode_error(t, b"")


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_decode_random_bytes(t: type) -> None:
    for data in _random_payloads():
        _assert_decode_error(t, data)


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_decode_structured_garbage(t: type) -> None:
    for data in _STRUCTURED_GARBAGE:
        _assert_decode_error(t, data)


def _top_level_field_ends(data: bytes) -> set[int]:
    """Offsets at which a top-level protobuf field ends (where a cut leaves whole fields)."""

    def varint(i: int) -> tuple[int, int]:
        shift = value = 0
        while True:
            b = data[i]
            value |= (b & 0x7F) << shift
            i += 1
            if not b & 0x80:
                return value, i
            shift += 7

    ends, i = set(), 0
    while i < len(data):
        key, i = varint(i)
        wire = key & 7
        if wire == 0:
            _, i = varint(i)
        elif wire == 1:
            i += 8
        elif wire == 2:
            n, i = varint(i)
            i += n
        elif wire == 5:
            i += 4
        else:
            raise AssertionError(f"unexpected wire type {wire} in our own encoding")
        ends.add(i)
    assert i == len(data)
    return ends


def _cut_points(n: int) -> list[int]:
    cuts = set(range(min(n, 160)))
    cuts |= {n // 4, n // 3, n // 2, 2 * n // 3, 3 * n // 4}
    cuts |= set(range(max(0, n - 48), n))
    return sorted(c for c in cuts if 0 <= c < n)


@pytest.mark.parametrize("t", JSON_TYPES, ids=_ids)
def test_decode_truncated_json(t: type) -> None:
    data = _sample_bytes(t)
    for cut in _cut_points(len(data)):
        _assert_decode_error(t, data[:cut])


@pytest.mark.parametrize("t", PROTO_TYPES, ids=_ids)
def test_decode_truncated_protobuf(t: type) -> None:
    """A cut inside a field must fail. A cut exactly between two top-level fields leaves a
    well-formed protobuf (proto3 has no end marker): it must then fail validation or decode to
    a well-formed message of ``t`` (checked against the sample in ``test_truncated_protobuf_at_
    field_boundaries``)."""
    data = _sample_bytes(t)
    boundaries = _top_level_field_ends(data)
    for cut in _cut_points(len(data)):
        if cut in boundaries:
            _decode_or_decode_error(t, data[:cut])
        else:
            _assert_decode_error(t, data[:cut])


# What a cut between whole top-level fields may still decode to, per type: proto3 cannot tell
# "field absent" from "field cut off", so these are the trailing fields whose absence is a valid
# message. Everything else must be rejected by the type's from_proto.
_TRUNCATION_TOLERATED: dict[type, set[str]] = {
    LidarScan: {"data"},  # an empty scan (zero points) is a valid message
    CameraImage: {"frame_id"},
    CameraCalibration: {"R", "P", "frame_id"},
    PoseStamped: set(),
    FrameTransform: set(),  # a transform without its rotation is rejected
    LogLine: {"message", "name", "file", "line"},
}


@pytest.mark.parametrize("t", PROTO_TYPES, ids=_ids)
def test_truncated_protobuf_at_field_boundaries(t: type) -> None:
    codec = codec_for(t)
    assert t in _TRUNCATION_TOLERATED, f"list {t.__name__}'s droppable fields"
    msg = SAMPLES[t]()
    pb = codec.proto_class()
    pb.ParseFromString(codec.encode(msg))
    present = [f.name for f, _ in sorted(pb.ListFields(), key=lambda fv: fv[0].number)]
    for keep in range(len(present)):
        head = codec.proto_class()
        for name in present[:keep]:
            field = head.DESCRIPTOR.fields_by_name[name]
            value = getattr(pb, name)
            if field.is_repeated:
                getattr(head, name).extend(value)
            elif field.type == field.TYPE_MESSAGE:
                getattr(head, name).CopyFrom(value)
            else:
                setattr(head, name, value)
        dropped = set(present[keep:])
        back = _decode_or_decode_error(t, head.SerializeToString())
        if back is not None:
            assert dropped <= _TRUNCATION_TOLERATED[t], (
                f"{t.__name__} without {sorted(dropped)} decoded as {back!r:.200}")


def _edge_value(v: Any) -> Any:
    """A legal but wire-unusual value: empty strings, short ASCII bytes, zero vectors."""
    if type(v) is str:
        return ""
    if type(v) is bytes:
        return b"hello"
    if type(v) is tuple and v and all(type(x) is float for x in v):
        return (0.0,) * len(v)
    if type(v) is float:
        return 0.0
    return v


def _edge_variants(t: type) -> Iterator[Any]:
    """The sample, the sample with each field set to its edge value, and with all of them.

    Edge values drop fields from a protobuf encoding (proto3 omits defaults), which is where two
    Foxglove schemas start to look alike on the wire.
    """
    base = SAMPLES[t]()
    yield base
    edges = {f.name: _edge_value(getattr(base, f.name)) for f in dataclasses.fields(t)}
    changes = [{name: value} for name, value in edges.items() if value is not getattr(base, name)]
    for change in [*changes, edges]:
        try:
            yield dataclasses.replace(base, **change)
        except ValueError:  # the dataclass's own validation (e.g. a zero focal length)
            continue


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_decode_other_types_bytes(t: type) -> None:
    codec = codec_for(t)
    for other in ALL_TYPES:
        if other is t or codec_for(other).schema_name == codec.schema_name:
            continue
        for msg in _edge_variants(other):
            _assert_decode_error(t, codec_for(other).encode(msg))


def test_foreign_foxglove_bytes_do_not_decode_as_frame_transform() -> None:
    """Regression: field numbers 1-3 line up between CompressedImage / PoseInFrame and
    FrameTransform (timestamp, a string, a string-or-message), so these once decoded as a
    FrameTransform with a zero quaternion. A FrameTransform must carry its rotation."""
    image_pb = codec_for(CameraImage).proto_class(data=b"hello", format="jpeg")
    image_pb.timestamp.nanos = 5
    pose = PoseStamped(t_ns=5, frame_id="world", pos_f_m=(0.0, 0.0, 0.0), q_fb=(0.0, 0.0, 0.0, 0.0))
    _assert_decode_error(FrameTransform, image_pb.SerializeToString())
    _assert_decode_error(FrameTransform, codec_for(PoseStamped).encode(pose))
    codec = codec_for(FrameTransform)
    pb = codec.proto_class()
    pb.ParseFromString(_sample_bytes(FrameTransform))
    pb.ClearField("rotation")
    _assert_decode_error(FrameTransform, pb.SerializeToString())
    identity = FrameTransform(t_ns=0, parent_frame_id="", child_frame_id="imu",
                              translation_p_m=(0.0, 0.0, 0.0), q_pc=(0.0, 0.0, 0.0, 1.0))
    assert codec.decode(codec.encode(identity)) == identity


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_decode_bit_flips_raise_only_decode_error(t: type) -> None:
    """Single-byte corruptions either still decode to a ``t`` or raise DecodeError."""
    data = _sample_bytes(t)
    rng = random.Random(len(data))
    positions = sorted({rng.randrange(len(data)) for _ in range(300)} | set(range(min(64,
                                                                                     len(data)))))
    for pos in positions:
        for value in (0x00, 0xFF, data[pos] ^ 0x01, data[pos] ^ 0x80):
            corrupt = bytearray(data)
            corrupt[pos] = value
            _decode_or_decode_error(t, bytes(corrupt))


_WRONG_VALUES: tuple[Any, ...] = (
    None, True, False, 0, -1, 1.5, 10**400, 1e400, "", "x", [], [1.0], [None, 1, 2], {}, {"a": 1},
)


@pytest.mark.parametrize("t", JSON_TYPES, ids=_ids)
def test_json_field_mutations_raise_only_decode_error(t: type) -> None:
    """Each top-level value replaced by values of other JSON types: DecodeError or a ``t``."""
    codec = codec_for(t)
    obj = json.loads(_sample_bytes(t))
    for key in obj:
        for wrong in _WRONG_VALUES:
            mutated = dict(obj, **{key: wrong})
            _decode_or_decode_error(t, json.dumps(mutated).encode())
        _assert_decode_error(t, json.dumps({k: v for k, v in obj.items() if k != key}).encode())
    _assert_decode_error(t, json.dumps(dict(obj, unexpected=1)).encode())
    _assert_decode_error(t, json.dumps([obj]).encode())
    assert codec.decode(json.dumps(obj, indent=2).encode()) == SAMPLES[t]()


def test_json_int_field_rejects_float_and_bool() -> None:
    codec = codec_for(ClockTick)
    for bad in (b'{"t_ns":1.0}', b'{"t_ns":true}', b'{"t_ns":"1"}', b'{"t_ns":null}'):
        _assert_decode_error(ClockTick, bad)
    assert codec.decode(b'{"t_ns":12}') == ClockTick(12)


def test_json_float_field_rejects_bool_string_and_overflow() -> None:
    base = json.loads(_sample_bytes(AttitudeRateThrust))
    for bad in (True, "0.5", None, 10**400):
        _assert_decode_error(AttitudeRateThrust,
                             json.dumps(dict(base, thrust_norm=bad)).encode())
    for bad in ([0.1, 0.2], [0.1, 0.2, 0.3, 0.4], [0.1, True, 0.3], [0.1, "0.2", 0.3],
                [0.1, 0.2, 10**400], "abc", {"x": 1}):
        _assert_decode_error(AttitudeRateThrust,
                             json.dumps(dict(base, rates_b_radps=bad)).encode())
    # Integers are fine where numbers are expected.
    ok = codec_for(AttitudeRateThrust).decode(
        json.dumps(dict(base, rates_b_radps=[0, 1, 2], thrust_norm=1)).encode())
    assert ok.rates_b_radps == (0.0, 1.0, 2.0) and ok.thrust_norm == 1.0
    assert all(type(x) is float for x in ok.rates_b_radps)


def test_json_enum_field_rejects_unknown_value() -> None:
    base = json.loads(_sample_bytes(VehicleStatus))
    for bad in ("OFFBOARD", "flying", 1, None, ["offboard"]):
        _assert_decode_error(VehicleStatus, json.dumps(dict(base, mode=bad)).encode())


def test_json_nested_message_validated() -> None:
    base = json.loads(_sample_bytes(NavGraph))
    node = dict(base["nodes"][0])
    del node["n_points"]
    _assert_decode_error(NavGraph, json.dumps(dict(base, nodes=[node])).encode())
    edge = dict(base["edges"][0], length_m="far")
    _assert_decode_error(NavGraph, json.dumps(dict(base, edges=[edge])).encode())
    _assert_decode_error(NavGraph, json.dumps(dict(base, edges=base["nodes"])).encode())
    counters = json.loads(_sample_bytes(Heartbeat))
    _assert_decode_error(Heartbeat, json.dumps(dict(counters, counters={"rx": 1.5})).encode())


def test_decode_runs_dataclass_validation() -> None:
    base = json.loads(_sample_bytes(AttitudeRateThrust))
    for bad in (-0.01, 1.01, 2):
        _assert_decode_error(AttitudeRateThrust, json.dumps(dict(base, thrust_norm=bad)).encode())
    calib = codec_for(CameraCalibration)
    pb = calib.proto_class()
    pb.ParseFromString(calib.encode(_camera_calibration()))
    pb.width = 0
    _assert_decode_error(CameraCalibration, pb.SerializeToString())


def test_protobuf_unknown_fields_rejected() -> None:
    for t in PROTO_TYPES:
        data = _sample_bytes(t)
        _assert_decode_error(t, data + b"\xf8\x07\x01")  # field 127 varint
        _assert_decode_error(t, data + b"\xfa\x07\x02hi")  # field 127 bytes


def test_protobuf_unknown_field_in_nested_message_rejected() -> None:
    codec = codec_for(PoseStamped)
    pb = codec.proto_class()
    pb.ParseFromString(_sample_bytes(PoseStamped))
    ts = pb.timestamp.SerializeToString() + b"\xf8\x07\x01"
    pb.ClearField("timestamp")
    data = b"\x0a" + bytes([len(ts)]) + ts + pb.SerializeToString()
    _assert_decode_error(PoseStamped, data)


def test_protobuf_invalid_contents_rejected() -> None:
    def mutated(t: type, change: Callable[[Any], None]) -> bytes:
        codec = codec_for(t)
        pb = codec.proto_class()
        pb.ParseFromString(_sample_bytes(t))
        change(pb)
        return pb.SerializeToString()

    _assert_decode_error(LidarScan, mutated(LidarScan, lambda pb: setattr(pb, "data",
                                                                           pb.data[:-1])))
    _assert_decode_error(LidarScan, mutated(LidarScan, lambda pb: setattr(pb, "point_stride",
                                                                           12)))
    _assert_decode_error(LidarScan, mutated(LidarScan, lambda pb: pb.fields[3].__setattr__(
        "type", 8)))  # FLOAT64
    _assert_decode_error(LidarScan, mutated(LidarScan, lambda pb: pb.ClearField("timestamp")))
    _assert_decode_error(CameraImage, mutated(CameraImage, lambda pb: setattr(pb, "format",
                                                                               "bmp")))
    _assert_decode_error(CameraImage, mutated(CameraImage, lambda pb: setattr(pb, "data", b"")))
    _assert_decode_error(CameraCalibration, mutated(CameraCalibration,
                                                    lambda pb: pb.K.__setitem__(1, 0.5)))
    _assert_decode_error(LogLine, mutated(LogLine, lambda pb: setattr(pb, "level", 0)))
    _assert_decode_error(LogLine, mutated(LogLine, lambda pb: pb.timestamp.__setattr__(
        "nanos", 1_000_000_000)))
    _assert_decode_error(FrameTransform, mutated(FrameTransform,
                                                 lambda pb: setattr(pb, "child_frame_id", "")))
    _assert_decode_error(PoseStamped, mutated(PoseStamped, lambda pb: pb.ClearField("pose")))


# ------------------------------------------------------------------------------ encode errors


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_json_encode_rejects_non_finite(bad: float) -> None:
    cases = [
        ImuSample(t_ns=1, frame_id="imu", accel_b_mps2=(0.0, bad, 9.81),
                  gyro_b_radps=(0.0, 0.0, 0.0)),
        dataclasses.replace(_state_estimate(), pos_cov_w_m2=(bad,) + (0.0,) * 8),
        dataclasses.replace(_reference(), heading_rad=bad),
        AttitudeRateThrust(t_ns=1, rates_b_radps=(bad, 0.0, 0.0), thrust_norm=0.5),
        dataclasses.replace(_nav_graph(), edges=(GraphEdge(from_id=0, to_id=1, length_m=bad),)),
        dataclasses.replace(_uwb_range_set(), ranges=(
            UwbRange(anchor_id="A0", anchor_pos_w_m=(0.0, 0.0, 0.0), range_m=1.0,
                     rssi_dbm=bad),)),
    ]
    for msg in cases:
        with pytest.raises(EncodeError):
            codec_for(type(msg)).encode(msg)
        with pytest.raises(EncodeError):
            messages.encode(msg)


def test_encode_rejects_wrong_type() -> None:
    with pytest.raises(EncodeError):
        codec_for(ImuSample).encode(ClockTick(1))
    with pytest.raises(EncodeError):
        codec_for(PoseStamped).encode(SAMPLES[FrameTransform]())
    with pytest.raises(KeyError):
        messages.encode(object())


def test_encode_rejects_wrong_tuple_length() -> None:
    bad = ImuSample(t_ns=1, frame_id="imu", accel_b_mps2=(0.0, 9.81),  # type: ignore[arg-type]
                    gyro_b_radps=(0.0, 0.0, 0.0))
    # A short vector must not go on the wire as a valid-looking message.
    try:
        data = codec_for(ImuSample).encode(bad)
    except EncodeError:
        return
    _assert_decode_error(ImuSample, data)


def test_protobuf_encode_rejects_negative_stamp() -> None:
    for t in PROTO_TYPES:
        msg = dataclasses.replace(SAMPLES[t](), t_ns=-1)
        with pytest.raises(EncodeError):
            codec_for(t).encode(msg)


@pytest.mark.parametrize("xyzi", [
    np.zeros((10, 3), dtype=np.float32),
    np.zeros((10, 5), dtype=np.float32),
    np.zeros((40,), dtype=np.float32),
    np.zeros((2, 10, 4), dtype=np.float32),
    np.zeros((10, 4), dtype=np.float64),
    np.zeros((10, 4), dtype=">f4"),
    np.zeros((10, 4), dtype=np.int32),
    [[0.0, 0.0, 0.0, 0.0]],
], ids=["n3", "n5", "flat", "3d", "f64", "big-endian", "int32", "list"])
def test_lidar_scan_rejects_wrong_shape(xyzi: Any) -> None:
    with pytest.raises(ValueError):
        LidarScan(t_ns=1, frame_id="lidar", xyzi=xyzi)


def test_lidar_from_xyz() -> None:
    xyz = np.arange(12, dtype=np.float64).reshape(4, 3)
    scan = LidarScan.from_xyz(5, "lidar", xyz, np.array([0.1, 0.2, 0.3, 0.4]))
    assert scan.xyzi.shape == (4, 4) and scan.xyzi.dtype == np.dtype("<f4")
    assert np.array_equal(scan.xyz_s_m, xyz.astype(np.float32))
    assert np.allclose(scan.intensity, [0.1, 0.2, 0.3, 0.4])
    assert np.all(LidarScan.from_xyz(5, "lidar", xyz).intensity == 0.0)


@pytest.mark.parametrize("thrust", [-0.001, 1.001, -1.0, 2.0, math.nan, math.inf])
def test_attitude_rate_thrust_outside_unit_range_rejected(thrust: float) -> None:
    with pytest.raises(ValueError):
        AttitudeRateThrust(t_ns=1, rates_b_radps=(0.0, 0.0, 0.0), thrust_norm=thrust)


@pytest.mark.parametrize("thrust", [0.0, 0.5, 1.0])
def test_attitude_rate_thrust_bounds_inclusive(thrust: float) -> None:
    msg = AttitudeRateThrust(t_ns=1, rates_b_radps=(0.0, 0.0, 0.0), thrust_norm=thrust)
    assert codec_for(AttitudeRateThrust).decode(codec_for(AttitudeRateThrust).encode(msg)) == msg


def test_camera_calibration_rejects_non_positive() -> None:
    for change in ({"width_px": 0}, {"height_px": -1}, {"fx_px": 0.0}, {"fy_px": -460.0}):
        with pytest.raises(ValueError):
            dataclasses.replace(_camera_calibration(), **change)


def test_mpc_prediction_shapes_and_bounds() -> None:
    """N + 1 positions and velocities, N accelerations, N >= 1, a positive step, a frame; the
    horizon's length is bounded on decode (TOO_LARGE) and on encode."""
    good = _mpc_prediction()
    assert good.steps == 5
    for change in ({"dt_s": 0.0}, {"dt_s": -0.01}, {"dt_s": math.inf}, {"frame_id": ""},
                   {"pos_w_m": good.pos_w_m[:1], "vel_w_mps": good.vel_w_mps[:1],
                    "acc_w_mps2": ()},
                   {"vel_w_mps": good.vel_w_mps[:-1]}, {"acc_w_mps2": good.acc_w_mps2[:-1]}):
        with pytest.raises(ValueError):
            dataclasses.replace(good, **change)
    codec = codec_for(MpcPrediction)
    obj = json.loads(codec.encode(good))
    obj["acc_w_mps2"] = obj["acc_w_mps2"][:-1]  # well-formed, but one acceleration short
    with pytest.raises(DecodeError) as exc:
        codec.decode(json.dumps(obj).encode())
    assert exc.value.reason is DecodeReason.INVALID
    n = messages.control.MAX_PREDICTION_STEPS
    obj["pos_w_m"] = obj["vel_w_mps"] = [[0.0, 0.0, 0.0]] * (n + 1)
    obj["acc_w_mps2"] = [[0.0, 0.0, 0.0]] * n
    with pytest.raises(DecodeError) as exc:
        codec.decode(json.dumps(obj).encode())
    assert exc.value.reason is DecodeReason.TOO_LARGE
    long = MpcPrediction(t_ns=T0, frame_id="world", dt_s=0.01, pos_w_m=((0.0, 0.0, 0.0),) * n,
                         vel_w_mps=((0.0, 0.0, 0.0),) * n, acc_w_mps2=((0.0, 0.0, 0.0),) * (n - 1))
    assert codec.decode(codec.encode(long)) == long  # at the bound: fine
    z = (0.0, 0.0, 0.0)
    with pytest.raises(EncodeError):
        codec.encode(dataclasses.replace(long, pos_w_m=(*long.pos_w_m, z),
                                         vel_w_mps=(*long.vel_w_mps, z),
                                         acc_w_mps2=(*long.acc_w_mps2, z)))


def test_messages_are_frozen() -> None:
    for t in ALL_TYPES:
        msg = SAMPLES[t]()
        name = dataclasses.fields(t)[0].name
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(msg, name, getattr(msg, name))


# ------------------------------------------------------------------------------ schemas


@pytest.mark.parametrize("t", PROTO_TYPES, ids=_ids)
def test_protobuf_schema_is_file_descriptor_set(t: type) -> None:
    codec = codec_for(t)
    assert codec.schema_encoding is SchemaEncoding.PROTOBUF
    assert codec.message_encoding is MessageEncoding.PROTOBUF
    assert codec.schema_name.startswith("foxglove.")
    fds = descriptor_pb2.FileDescriptorSet()
    fds.ParseFromString(codec.schema_data)
    assert fds.SerializeToString() == codec.schema_data
    full_names = {f"{f.package}.{m.name}" for f in fds.file for m in f.message_type}
    assert codec.schema_name in full_names
    # Files come dependencies first and the set is self-contained: a fresh pool (what Foxglove
    # or an MCAP reader builds) resolves the message and every type it refers to.
    names = [f.name for f in fds.file]
    assert len(names) == len(set(names))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        assert set(f.dependency) <= set(names[:names.index(f.name)])
        pool.Add(f)
    desc = pool.FindMessageTypeByName(codec.schema_name)
    assert [f.name for f in desc.fields] == [f.name for f in
                                             codec.proto_class.DESCRIPTOR.fields]


_JSON_SCHEMA_KEYWORDS = {"type", "properties", "required", "additionalProperties", "items",
                         "minItems", "maxItems", "enum", "anyOf", "description", "title",
                         "minimum", "maximum", "maxLength", "maxProperties", "propertyNames"}
_JSON_TYPES = {"object", "array", "number", "integer", "string", "boolean", "null"}


def _check_schema_node(node: Any, path: str) -> None:
    assert isinstance(node, dict), path
    assert set(node) <= _JSON_SCHEMA_KEYWORDS, (path, set(node) - _JSON_SCHEMA_KEYWORDS)
    if "type" in node:
        assert node["type"] in _JSON_TYPES, path
    if "properties" in node:
        assert node["type"] == "object"
        for name, sub in node["properties"].items():
            _check_schema_node(sub, f"{path}.{name}")
    if "required" in node:
        assert set(node["required"]) <= set(node["properties"]), path
    if isinstance(node.get("additionalProperties"), dict):
        _check_schema_node(node["additionalProperties"], f"{path}.*")
    if "items" in node:
        items = node["items"]
        for i, sub in enumerate(items if isinstance(items, list) else [items]):
            _check_schema_node(sub, f"{path}[{i}]")
    for key in ("minItems", "maxItems", "maxLength", "maxProperties"):
        if key in node:
            assert type(node[key]) is int and node[key] >= 0, path
    if "minimum" in node or "maximum" in node:
        assert node["type"] == "integer", path
        assert -(2**63) <= node["minimum"] <= node["maximum"] <= 2**63 - 1, path
    if "maxLength" in node:
        assert node["type"] == "string", path
    if "propertyNames" in node:
        assert node["type"] == "object" and set(node["propertyNames"]) == {"maxLength"}, path
    if "enum" in node:
        assert node["enum"] and len(set(node["enum"])) == len(node["enum"]), path
    for i, sub in enumerate(node.get("anyOf", [])):
        _check_schema_node(sub, f"{path}|{i}")


def _validate(value: Any, node: dict[str, Any], path: str = "$") -> None:
    """A small JSON-schema validator for the keywords our generated schemas use."""
    if "anyOf" in node:
        errors = []
        for sub in node["anyOf"]:
            try:
                _validate(value, sub, path)
                return
            except AssertionError as exc:
                errors.append(str(exc))
        raise AssertionError(f"{path}: matches no anyOf branch: {errors}")
    kind = node.get("type")
    checks = {
        "object": lambda v: isinstance(v, dict),
        "array": lambda v: isinstance(v, list),
        "number": lambda v: type(v) in (int, float),
        "integer": lambda v: type(v) is int,
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "null": lambda v: v is None,
    }
    if kind is not None:
        assert checks[kind](value), f"{path}: {value!r:.40} is not {kind}"
    if "enum" in node:
        assert value in node["enum"], f"{path}: {value!r} not in {node['enum']}"
    if "minimum" in node:
        assert node["minimum"] <= value <= node["maximum"], f"{path}: {value} out of range"
    if "maxLength" in node:
        assert len(value) <= node["maxLength"], f"{path}: too long"
    if kind == "object":
        assert len(value) <= node.get("maxProperties", len(value)), f"{path}: too many keys"
        key_len = node.get("propertyNames", {}).get("maxLength")
        assert key_len is None or all(len(k) <= key_len for k in value), f"{path}: long key"
        props = node.get("properties", {})
        assert set(node.get("required", ())) <= set(value), f"{path}: missing keys"
        extra = node.get("additionalProperties", True)
        for key, sub_value in value.items():
            if key in props:
                _validate(sub_value, props[key], f"{path}.{key}")
            else:
                assert extra is not False, f"{path}: unexpected key {key}"
                if isinstance(extra, dict):
                    _validate(sub_value, extra, f"{path}.{key}")
    if kind == "array":
        assert node.get("minItems", 0) <= len(value) <= node.get("maxItems", len(value)), path
        items = node.get("items")
        if isinstance(items, dict):
            for i, item in enumerate(value):
                _validate(item, items, f"{path}[{i}]")
        elif isinstance(items, list):
            for i, (item, sub) in enumerate(zip(value, items, strict=True)):
                _validate(item, sub, f"{path}[{i}]")


def _nested_dataclass_schemas(t: type, schema: dict[str, Any]) -> Iterator[tuple[type, dict]]:
    """(dataclass, its object schema) for ``t`` and every message dataclass nested in it."""
    yield t, schema
    hints = typing.get_type_hints(t)
    for f in dataclasses.fields(t):
        hint, sub = hints[f.name], schema["properties"][f.name]
        if typing.get_origin(hint) is tuple and typing.get_args(hint)[1:] == (Ellipsis,):
            hint, sub = typing.get_args(hint)[0], sub["items"]
        if dataclasses.is_dataclass(hint):
            yield from _nested_dataclass_schemas(hint, sub)


@pytest.mark.parametrize("t", JSON_TYPES, ids=_ids)
def test_json_schema_describes_dataclass(t: type) -> None:
    codec = codec_for(t)
    assert codec.schema_encoding is SchemaEncoding.JSONSCHEMA
    assert codec.message_encoding is MessageEncoding.JSON
    assert codec.schema_name == f"adit.{t.__name__}"
    schema = json.loads(codec.schema_data)
    assert schema["title"] == codec.schema_name
    assert schema["type"] == "object"
    _check_schema_node(schema, codec.schema_name)
    for cls, node in _nested_dataclass_schemas(t, schema):
        names = [f.name for f in dataclasses.fields(cls)]
        assert node["type"] == "object"
        assert set(node["properties"]) == set(names), cls.__name__  # sorted keys on the wire
        assert sorted(node["required"]) == sorted(names), cls.__name__
        assert node["additionalProperties"] is False, cls.__name__
    # The encoder's output conforms to the schema it publishes.
    _validate(json.loads(codec.encode(SAMPLES[t]())), schema)


def test_json_schema_field_types() -> None:
    props = json.loads(codec_for(StateEstimate).schema_data)["properties"]
    assert props["t_ns"] == {"type": "integer", "minimum": 0, "maximum": 2**63 - 1}
    assert props["frame_id"] == {"type": "string", "maxLength": 256}
    assert props["pos_w_m"] == {"type": "array", "items": {"type": "number"}, "minItems": 3,
                                "maxItems": 3}
    assert props["q_wb"]["minItems"] == props["q_wb"]["maxItems"] == 4
    assert props["pos_cov_w_m2"]["minItems"] == 9
    assert props["health"] == {"type": "string", "enum": [e.value for e in EstimateHealth]}
    hb = json.loads(codec_for(Heartbeat).schema_data)["properties"]
    assert hb["counters"] == {"type": "object", "maxProperties": 4096,
                              "propertyNames": {"maxLength": 65536},
                              "additionalProperties": {"type": "integer", "minimum": -(2**63),
                                                       "maximum": 2**63 - 1}}
    vs = json.loads(codec_for(VehicleStatus).schema_data)["properties"]
    assert vs["armed"] == {"type": "boolean"}


@pytest.mark.parametrize("t", ALL_TYPES, ids=_ids)
def test_zenoh_encoding_round_trip(t: type) -> None:
    codec = codec_for(t)
    enc = zenoh_encoding(codec)
    mime = {MessageEncoding.PROTOBUF: "application/protobuf",
            MessageEncoding.JSON: "application/json"}[codec.message_encoding]
    assert enc == f"{mime};{codec.schema_name}"
    assert parse_zenoh_encoding(enc) == (codec.message_encoding, codec.schema_name)
    found = messages.REGISTRY.for_schema(codec.schema_name)
    assert found is not None and found.schema_data == codec.schema_data


@pytest.mark.parametrize("encoding", [
    "", "application/json", "application/json;", "application/protobuf", "text/plain;adit.X",
    "application/octet-stream;foxglove.Log", "zenoh/bytes", ";adit.ClockTick",
    "APPLICATION/JSON;adit.ClockTick",
])
def test_parse_zenoh_encoding_rejects_foreign(encoding: str) -> None:
    assert parse_zenoh_encoding(encoding) is None


def test_registry_lookups() -> None:
    reg = messages.REGISTRY
    assert len(set(ALL_TYPES)) == len(ALL_TYPES) == len(reg.codecs())
    assert [c.message_type for c in reg.codecs()] == ALL_TYPES
    names = [c.schema_name for c in reg.codecs()]
    assert len(set(names)) == len(names)
    assert reg.for_schema("adit.NoSuchMessage") is None
    with pytest.raises(KeyError):
        reg.for_type(GraphNode)  # nested only, not a message of its own
    with pytest.raises(ValueError):
        reg.register(codec_for(ClockTick))


# ------------------------------------------------------------------------------ topics


def test_topic_key() -> None:
    assert topics.topic_key("drone1", "sensors/imu") == "adit/drone1/sensors/imu"
    assert topics.topic_key("d-2_B", "clock") == "adit/d-2_B/clock"
    assert topics.IMU.key("drone1") == "adit/drone1/sensors/imu"
    assert topics.alive_key("drone1", "localizer") == "adit/drone1/system/alive/localizer"
    assert topics.health_topic("nav").key("x") == "adit/x/system/health/nav"
    assert topics.health_topic("nav").message_type is Heartbeat
    assert topics.log_topic("nav").key("x") == "adit/x/system/log/nav"
    assert topics.log_topic("nav").message_type is LogLine


@pytest.mark.parametrize("vehicle", [
    "", "a/b", "/a", "a/", "a b", "drone*", "**", "$x", "drone.1", "drone?", "dröne", "a#b",
    "drone\n",
])
def test_topic_key_rejects_bad_vehicle(vehicle: str) -> None:
    with pytest.raises(ValueError):
        topics.topic_key(vehicle, "clock")
    with pytest.raises(ValueError):
        topics.vehicle_prefix(vehicle)


@pytest.mark.parametrize("name", [
    "", "/imu", "imu/", "a//b", "a b", "*", "**", "sensors/*", "sensors/**", "x?y", "a#b", "ä",
    "a/$b", "clock\n", "..", "a/../b",
])
def test_topic_key_rejects_bad_name(name: str) -> None:
    with pytest.raises(ValueError):
        topics.topic_key("drone1", name)
    with pytest.raises(ValueError):
        topics.Topic(name, ClockTick).key("drone1")


def test_default_topics() -> None:
    default = topics.DEFAULT_TOPICS
    assert len(default) >= 15
    assert default["IMU"] is topics.IMU
    names = [t.name for t in default.values()]
    assert len(set(names)) == len(names), "two default topics share a name"
    registered = set(ALL_TYPES)
    for vehicle in ("drone1", "d2"):
        keys = [t.key(vehicle) for t in default.values()]
        assert len(set(keys)) == len(keys)
        for key in keys:
            assert key.startswith(f"adit/{vehicle}/")
            assert key.count("/") >= 2
    for topic in default.values():
        assert topic.message_type in registered, topic
    # Service topics never collide with the fixed defaults.
    prefixes = (topics.HEALTH_PREFIX, topics.LOG_PREFIX, topics.ALIVE_PREFIX)
    assert not any(n.startswith(p) for n in names for p in prefixes)
