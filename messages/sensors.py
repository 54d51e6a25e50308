"""Sensor messages: LiDAR scan, camera image and calibration, IMU sample, UWB range set.

LiDAR and camera data travel in Foxglove well-known protobuf schemas (``foxglove.PointCloud``,
``foxglove.CompressedImage``, ``foxglove.CameraCalibration``) so recordings open in Foxglove's 3D
and image panels; IMU and UWB use our own JSON schemas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as _PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as _PbImage
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField as _PbField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as _PbPointCloud

from messages.codec import json_message, protobuf_message
from messages.common import ImageFormat, Vec3
from messages.stamps import ns_to_timestamp, timestamp_to_ns

# ------------------------------------------------------------------------------ LiDAR


_XYZI_FIELDS = (("x", 0), ("y", 4), ("z", 8), ("intensity", 12))
_POINT_STRIDE = 16


def _scan_to_proto(msg: LidarScan) -> _PbPointCloud:
    pb = _PbPointCloud(frame_id=msg.frame_id, point_stride=_POINT_STRIDE)
    pb.timestamp.CopyFrom(ns_to_timestamp(msg.t_ns))
    pb.pose.orientation.w = 1.0
    for name, offset in _XYZI_FIELDS:
        pb.fields.add(name=name, offset=offset, type=_PbField.FLOAT32)
    pb.data = msg.xyzi.tobytes()
    return pb


def _scan_from_proto(pb: _PbPointCloud) -> LidarScan:
    layout = tuple((f.name, f.offset, f.type) for f in pb.fields)
    want = tuple((n, o, _PbField.FLOAT32) for n, o in _XYZI_FIELDS)
    if layout != want or pb.point_stride != _POINT_STRIDE:
        raise ValueError(f"point layout {layout} stride {pb.point_stride} is not x,y,z,intensity "
                         "float32")
    if len(pb.data) % _POINT_STRIDE:
        raise ValueError(f"{len(pb.data)} data bytes are not a whole number of points")
    if not pb.HasField("timestamp"):
        raise ValueError("no timestamp")
    xyzi = np.frombuffer(pb.data, dtype="<f4").reshape(-1, 4)
    return LidarScan(t_ns=timestamp_to_ns(pb.timestamp), frame_id=pb.frame_id, xyzi=xyzi)


@protobuf_message(_PbPointCloud, _scan_to_proto, _scan_from_proto)
@dataclass(frozen=True, eq=False)
class LidarScan:
    """One LiDAR sweep in the sensor frame.

    ``xyzi``: (N, 4) little-endian float32 array: x, y, z in the sensor frame [m] and intensity
    [0..1]. A beam with no return is a row of NaN x/y/z (kept so the beam layout survives);
    ``t_ns`` is the time of the sweep's start. Read-only (decoded arrays view the payload).
    """

    t_ns: int
    frame_id: str
    xyzi: np.ndarray

    def __post_init__(self) -> None:
        a = self.xyzi
        if not (isinstance(a, np.ndarray) and a.ndim == 2 and a.shape[1] == 4
                and a.dtype == np.dtype("<f4")):
            raise ValueError("xyzi must be an (N, 4) float32 array")
        if len(a) == 0:
            raise ValueError("a scan has at least one beam (no-returns are NaN rows)")
        if not self.frame_id:
            raise ValueError("frame_id must name the sensor frame")

    @classmethod
    def from_xyz(cls, t_ns: int, frame_id: str, xyz_s_m: np.ndarray,
                 intensity: np.ndarray | None = None) -> LidarScan:
        """Build a scan from (N, 3) points [m] and optional (N,) intensities."""
        xyz = np.asarray(xyz_s_m, dtype=np.float32).reshape(-1, 3)
        xyzi = np.empty((len(xyz), 4), dtype="<f4")
        xyzi[:, :3] = xyz
        xyzi[:, 3] = 0.0 if intensity is None else np.asarray(intensity, dtype=np.float32)
        return cls(t_ns=t_ns, frame_id=frame_id, xyzi=xyzi)

    @property
    def xyz_s_m(self) -> np.ndarray:
        """(N, 3) view of the point coordinates in the sensor frame [m]."""
        return self.xyzi[:, :3]

    @property
    def intensity(self) -> np.ndarray:
        return self.xyzi[:, 3]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LidarScan):
            return NotImplemented
        return (self.t_ns == other.t_ns and self.frame_id == other.frame_id
                and np.array_equal(self.xyzi, other.xyzi, equal_nan=True))

    __hash__ = None  # type: ignore[assignment]


# ------------------------------------------------------------------------------ camera


def _image_to_proto(msg: CameraImage) -> _PbImage:
    pb = _PbImage(frame_id=msg.frame_id, data=msg.data, format=msg.format.value)
    pb.timestamp.CopyFrom(ns_to_timestamp(msg.t_ns))
    return pb


def _image_from_proto(pb: _PbImage) -> CameraImage:
    if not pb.HasField("timestamp"):
        raise ValueError("no timestamp")
    if not pb.data:
        raise ValueError("empty image data")
    return CameraImage(t_ns=timestamp_to_ns(pb.timestamp), frame_id=pb.frame_id,
                       format=ImageFormat(pb.format), data=pb.data)


@protobuf_message(_PbImage, _image_to_proto, _image_from_proto)
@dataclass(frozen=True)
class CameraImage:
    """A compressed camera frame; ``t_ns`` is the exposure time, ``frame_id`` the optical frame
    (x right, y down, z forward)."""

    t_ns: int
    frame_id: str
    format: ImageFormat
    data: bytes

    def __post_init__(self) -> None:
        if not self.data:
            raise ValueError("empty image data")
        if not self.frame_id:
            raise ValueError("frame_id must name the camera's optical frame")


def _calib_to_proto(msg: CameraCalibration) -> _PbCalibration:
    pb = _PbCalibration(frame_id=msg.frame_id, width=msg.width_px, height=msg.height_px,
                        distortion_model=msg.distortion_model)
    pb.timestamp.CopyFrom(ns_to_timestamp(msg.t_ns))
    pb.D.extend(msg.distortion)
    pb.K.extend([msg.fx_px, 0.0, msg.cx_px, 0.0, msg.fy_px, msg.cy_px, 0.0, 0.0, 1.0])
    pb.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    pb.P.extend([msg.fx_px, 0.0, msg.cx_px, 0.0, 0.0, msg.fy_px, msg.cy_px, 0.0,
                 0.0, 0.0, 1.0, 0.0])
    return pb


def _calib_from_proto(pb: _PbCalibration) -> CameraCalibration:
    if not pb.HasField("timestamp"):
        raise ValueError("no timestamp")
    k = list(pb.K)
    if len(k) != 9 or k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise ValueError(f"K {k} is not a pinhole matrix")
    return CameraCalibration(t_ns=timestamp_to_ns(pb.timestamp), frame_id=pb.frame_id,
                             width_px=pb.width, height_px=pb.height, fx_px=k[0], fy_px=k[4],
                             cx_px=k[2], cy_px=k[5], distortion_model=pb.distortion_model,
                             distortion=tuple(pb.D))


@protobuf_message(_PbCalibration, _calib_to_proto, _calib_from_proto)
@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole intrinsics of a camera [px]; ``distortion_model`` as in ROS ("plumb_bob", "")."""

    t_ns: int
    frame_id: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion_model: str = ""
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0 or self.fx_px <= 0 or self.fy_px <= 0:
            raise ValueError("image size and focal lengths must be positive")
        if not self.frame_id:
            raise ValueError("frame_id must name the camera's optical frame")


# ------------------------------------------------------------------------------ IMU and UWB


@json_message("adit.ImuSample")
@dataclass(frozen=True)
class ImuSample:
    """One IMU sample in the body frame: specific force [m/s^2] and angular rate [rad/s]."""

    t_ns: int
    frame_id: str
    accel_b_mps2: Vec3
    gyro_b_radps: Vec3


@dataclass(frozen=True)
class UwbRange:
    """One two-way-ranging result between the tag and an anchor at a surveyed position."""

    anchor_id: str
    anchor_pos_w_m: Vec3
    range_m: float
    rssi_dbm: float


@json_message("adit.UwbRangeSet")
@dataclass(frozen=True)
class UwbRangeSet:
    """The ranges the tag measured in one ranging cycle (anchors that did not answer are absent)."""

    t_ns: int
    tag_id: str
    ranges: tuple[UwbRange, ...]
