"""Conversions between integer-nanosecond stamps and protobuf/Foxglove timestamps."""

from __future__ import annotations

from google.protobuf.timestamp_pb2 import Timestamp

NS_PER_S = 1_000_000_000


def ns_to_timestamp(t_ns: int) -> Timestamp:
    if t_ns < 0:
        raise ValueError(f"negative stamp {t_ns}")
    return Timestamp(seconds=t_ns // NS_PER_S, nanos=t_ns % NS_PER_S)


def timestamp_to_ns(ts: Timestamp) -> int:
    if ts.seconds < 0 or not 0 <= ts.nanos < NS_PER_S:
        raise ValueError(f"invalid timestamp {ts.seconds}.{ts.nanos:09d}")
    return ts.seconds * NS_PER_S + ts.nanos


def s_to_ns(t_s: float) -> int:
    return round(t_s * NS_PER_S)


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S
