"""Navigation and guidance: the navigator's waypoint and node graph, the tracker's reference."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from messages.codec import INT64_MAX, IntRange, MaxLen, json_message
from messages.common import Count, Stamp, Vec3

MAX_GRAPH_NODES = 65_536
"""Bound of a NavGraph's nodes (the navigator keeps ``max_nodes`` = 2000 by default)."""
MAX_GRAPH_EDGES = 262_144
"""Bound of a NavGraph's edges."""


@json_message("adit.Waypoint")
@dataclass(frozen=True)
class Waypoint:
    """The navigator's next goal: the paper's ``(Cx, Cy, Cz, Cr)`` in the world frame.

    ``c_w_m`` = (Cx, Cy, Cz) [m]; ``heading_rad`` = Cr, yaw toward the goal (Eq. 2);
    ``seq`` increases by one per published waypoint; ``hold`` asks the tracker to stop there.
    """

    t_ns: Stamp
    seq: Count
    c_w_m: Vec3
    heading_rad: float
    hold: bool


@dataclass(frozen=True)
class GraphNode:
    """A centroid node of the navigator's connectivity graph."""

    node_id: Count
    pos_w_m: Vec3
    n_points: Count
    last_seen_ns: Stamp


@dataclass(frozen=True)
class GraphEdge:
    from_id: Count
    to_id: Count
    length_m: float


@json_message("adit.NavGraph", max_bytes=16 << 20)
@dataclass(frozen=True)
class NavGraph:
    """The navigator's node graph; ``active_id`` is the node being flown to (-1 if none)."""

    t_ns: Stamp
    nodes: Annotated[tuple[GraphNode, ...], MaxLen(MAX_GRAPH_NODES)]
    edges: Annotated[tuple[GraphEdge, ...], MaxLen(MAX_GRAPH_EDGES)]
    active_id: Annotated[int, IntRange(-1, INT64_MAX)]


@json_message("adit.Reference")
@dataclass(frozen=True)
class Reference:
    """Full-state reference from the tracker, world frame, sampled at ``t_ns``."""

    t_ns: Stamp
    pos_w_m: Vec3
    vel_w_mps: Vec3
    acc_w_mps2: Vec3
    jerk_w_mps3: Vec3
    heading_rad: float
    heading_rate_radps: float


@json_message("adit.AxisOffset")
@dataclass(frozen=True)
class AxisOffset:
    """Where one LiDAR scan puts the vehicle in the tunnel's cross-section.

    ``offset_left_m`` / ``offset_up_m`` [m]: the body's offset from the centre of the measured
    cross-section at the body's station, along the level frame's y (left) and z (up) axes; the
    level frame is the body position rotated by ``heading_rad`` [rad, world yaw] about world z
    (x forward, z up). ``std_left_m`` / ``std_up_m`` [m]: 1-sigma of each component.
    ``pos_w_m`` [m, world]: the state estimate the scan was placed with (so a consumer can move
    the fix to a later estimate). ``t_ns``: the scan's time.

    A heading fix (issue 11): ``axis_yaw_rad`` [rad, world yaw] the direction of the measured
    tunnel axis as the scan placed it (``heading_rad`` + the axis' yaw in the level frame), at
    ``axis_yaw_ahead_m`` [m] ahead of the body along the level frame's x; ``std_axis_yaw_rad``
    [rad] its 1-sigma, 0 when the scan gave no direction (then ``axis_yaw_rad`` means nothing).
    """

    t_ns: Stamp
    offset_left_m: float
    offset_up_m: float
    std_left_m: float
    std_up_m: float
    heading_rad: float
    pos_w_m: Vec3
    axis_yaw_rad: float = 0.0
    std_axis_yaw_rad: float = 0.0
    axis_yaw_ahead_m: float = 0.0
