"""Navigation and guidance: the navigator's waypoint and node graph, the tracker's reference."""

from __future__ import annotations

from dataclasses import dataclass

from messages.codec import json_message
from messages.common import Vec3


@json_message("adit.Waypoint")
@dataclass(frozen=True)
class Waypoint:
    """The navigator's next goal: the paper's ``(Cx, Cy, Cz, Cr)`` in the world frame.

    ``c_w_m`` = (Cx, Cy, Cz) [m]; ``heading_rad`` = Cr, yaw toward the goal (Eq. 2);
    ``seq`` increases by one per published waypoint; ``hold`` asks the tracker to stop there.
    """

    t_ns: int
    seq: int
    c_w_m: Vec3
    heading_rad: float
    hold: bool


@dataclass(frozen=True)
class GraphNode:
    """A centroid node of the navigator's connectivity graph."""

    node_id: int
    pos_w_m: Vec3
    n_points: int
    last_seen_ns: int


@dataclass(frozen=True)
class GraphEdge:
    from_id: int
    to_id: int
    length_m: float


@json_message("adit.NavGraph")
@dataclass(frozen=True)
class NavGraph:
    """The navigator's node graph; ``active_id`` is the node being flown to (-1 if none)."""

    t_ns: int
    nodes: tuple[GraphNode, ...]
    edges: tuple[GraphEdge, ...]
    active_id: int


@json_message("adit.Reference")
@dataclass(frozen=True)
class Reference:
    """Full-state reference from the tracker, world frame, sampled at ``t_ns``."""

    t_ns: int
    pos_w_m: Vec3
    vel_w_mps: Vec3
    acc_w_mps2: Vec3
    jerk_w_mps3: Vec3
    heading_rad: float
    heading_rate_radps: float
