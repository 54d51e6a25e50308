"""The LiDAR navigator's pure core: scan + pose in, waypoint + node graph out.

No bus, no clock, no logging: :meth:`NavigatorCore.step` is given everything it needs per scan
(a :class:`NavigatorInput`: points and pose, with speed; the mount at construction) and returns a
:class:`NavOutput` whose :class:`NavStatus` says what the scan gave. It implements the paper's
Algorithm 1 (section 2.2, Eqs. 1-2) plus the connectivity graph, bad-scan hold, junction choice,
end-of-tunnel / mission stop, a forward clearance check, and a second centring mode of our own.

Frames (metres, radians)
    * ``s`` sensor frame (the scan's frame), ``b`` body FLU, ``w`` world (``x`` along the
      tunnel, ``y`` left, ``z`` up). ``R_bs``/``t_bs`` (:class:`SensorMount`) map sensor points
      into the body; ``q_wb``/``pos_w`` (:class:`VehiclePose`) map body into world.
    * ``l`` *local* frame: origin at the vehicle (body origin), gravity-aligned (``z`` up) and
      heading-aligned (``x`` = body ``x`` projected on the horizontal). Roll and pitch of the
      vehicle are thus removed, yaw kept. ``p_l = Rz(yaw)^T (R_wb (R_bs p_s + t_bs))``: one
      3x3 matrix and an offset applied to the whole scan.

Cross-sections ("slabs")
    The visible tunnel is cut into slabs across local ``x``: slab ``k`` is centred at
    ``x_k = slab_near_m + k * slab_spacing_m`` and holds the points with
    ``|x - x_k| <= slab_half_width_m``; a point on the edge two slabs share (to within
    ``SLAB_EDGE_TOL_M``) goes to the even-numbered one, whatever the last bits of its rotated
    ``x``. Each slab gives one *centre* ``(y_k, z_k)`` (relative to the vehicle) by the selected
    :class:`CentringMode`:

    * ``MEAN_OF_MEANS`` -- the paper's Eq. 1, faithfully: with the vehicle at ``(P_y, P_z)``,
      ``L_y = {p : p_y < P_y}`` (bottom-left + top-left sectors of Fig. 6), ``H_y = {p_y > P_y}``,
      ``L_z = {p_z < P_z}``, ``H_z = {p_z > P_z}`` (the four quadrant sectors of Fig. 6, paired
      as the text says), ``C_y = (mu(L_y) + mu(H_y)) / 2`` and likewise ``C_z``. (Fig. 6 draws
      ``y`` growing to the right; here ``y`` is left, so ``L_y`` is the vehicle's right-hand
      side -- the sets are defined by the inequalities, which is what matters.) One step of
      Eq. 1 moves only part of the way to the centre; the paper iterates it scan after scan.
    * ``POLYGON_CENTROID`` -- ours: the slab's points are ordered by angle around the vehicle
      (``n_angle_bins`` bins, the mean point of each bin is a vertex), the resulting
      star-shaped cross-section polygon is closed (empty bins are bridged by a chord) and its
      **area** centroid is taken (shoelace). Why it is better: the mean of a set of LiDAR
      returns is a density-weighted mean, and LiDAR density on a tunnel lining is anything but
      uniform -- a flat road close below the sensor is hit by many beams per metre, a far
      arched roof by few, a wall point at the sensor's height by more than one up in the
      corner, and ``L_y`` (a half-plane) also contains the road and roof points left of the
      vehicle, which pull ``mu(L_y)`` toward the vehicle. The mean-of-means is therefore biased
      toward whatever is sampled densely and depends on where the vehicle is; the area centroid
      of the section polygon depends only on the shape (binning by angle removes the density),
      and it is exactly the tunnel's geometric axis (``domain.design.TunnelDesign.axis_point``).
      The tests quantify both on the highway profile.

    A slab is *valid* when at least ``min_slab_coverage`` of its angle bins hold a return (a
    near slab misses the floor and roof outside the sensor's +-45 deg vertical field of view)
    and, for ``MEAN_OF_MEANS``, every sector holds ``min_sector_points`` points.

Waypoint (Algorithm 1)
    The valid slab centres in ``[fit_near_m, fit_far_m]`` are fitted (weighted polynomial of
    degree ``fit_degree`` in ``x``) and evaluated at the lookahead ``x = lookahead_m`` (2 m, the
    paper's ``C_x = P_x + 2``; shortened to the mission distance left). Choice of the advance
    direction: along the vehicle heading in the local frame, and, since the centre is read off
    the fitted centre chain at that distance, the waypoint follows the chain in a curve ("the
    UAV advances toward the next centre"): the paper's world-``x`` advance generalises to a
    tunnel of any direction, and Eq. 2 turns the heading toward the chain every scan, so the
    heading converges to the tunnel direction. Using the chain (not a single slab at the
    drone) also copes with the blind cone above/below the sensor. ``C_r`` is Eq. 2 in the world
    frame: ``atan2(C_y - P_y, C_x - P_x)`` wrapped to ``(-pi, pi]``; line 13's relative turn
    ``C_r - P_yaw`` is :attr:`NavOutput.heading_change_rad`. :class:`HeadingMode`
    ``AXIS_TANGENT`` (ours) instead points ``C_r`` along the fitted chain at the lookahead,
    ``P_yaw + atan(dy/dx)``: Eq. 2 makes the heading follow the lateral offset
    (``-atan(dy / L)``), and that loop through the yaw rings slowly at speed (closed loop of
    the cores at 3.2 m/s over 200 m: lateral RMS 0.047 m, max 0.11 m and growing with Eq. 2;
    0.019 m, max 0.05 m with the tangent).

Junctions
    Per slab the horizontal free space at the vehicle's height (``|z| <= branch_band_m``) is
    mapped: a lateral cell (``voxel_m`` wide) at ``(x_k, y)`` is free when the horizontal
    first return in its azimuth lies beyond it. Runs of free cells at least
    ``min_branch_width_m`` wide and connected to the vehicle's free space (overlapping a kept
    run of the slab before, walking outward from the vehicle) are the branches; with more than
    one, the centre is computed from the points of the run closest to the centre chain (the
    previous slab's centre -- the paper's "path closest to the tunnel centre"), with the
    sectors / angle ordering centred on that run (the vehicle is not inside the branch's
    section), and the other runs become candidate nodes of the graph.

Graph
    Slab centres become world nodes; a new centre within ``merge_radius_m`` of a node is merged
    (count-weighted mean, counts add). Nodes in view (between this scan's nearest and farthest
    valid cross-section) not re-observed for ``prune_age_scans`` scans are pruned as stale;
    nodes in view farther than
    ``max_chain_offset_m`` from this scan's centre chain are pruned as inconsistent. Edges
    (built by :meth:`NavigatorCore.graph`) join nodes at most ``max_edge_length_m`` apart whose
    direction differs from the from-node's axis heading by at most ``max_heading_change_rad``
    and climbs at most ``max_climb_rad``: the transitions the airframe can fly.

Hold
    A bad scan (empty, all NaN, fewer than ``min_points`` usable returns in the window, no valid
    slab) keeps the last good graph and waypoint and flags it (:class:`NavStatus`). The
    waypoint is also held (``hold=True``) when the mission distance is covered, when no valid
    slab lies ``end_clearance_m`` ahead or farther (the tunnel ends: an open portal, no return
    ahead, or a dead-end wall, reported when the corridor return is that close), or for an
    obstacle (below).

Forward clearance
    Minimum local ``x`` of the returns in a corridor ahead (``corridor_half_width_m`` x
    ``corridor_half_height_m``, up to ``corridor_length_m``). Stop when it is within the
    stopping distance ``v^2 / (2 a_max) + v t_react`` plus ``stop_margin_m``; speed scale
    ``sqrt(2 a_max (clearance - margin)) / v_max`` clipped to ``[0, 1]`` (the speed from which
    the vehicle can still stop short of it). With the tunnel going on past it, such a return (or
    one short of the waypoint + margin) is an obstacle: :attr:`NavStatus.OBSTACLE`, hold.

The paper method (``method = "paper"``, :class:`NavMethod`; adit's own is the default)
    Algorithm 1 as published, one pass of its loop per scan, in the world frame (the paper's
    ``P_x`` is world ``x``, the tunnel's axis from its portal):

    * graph: the scan's returns (in the analysis window) are clustered in world cubes of
      ``paper_cluster_voxel_m`` and each centroid is merged into the *structural* nodes: within
      ``merge_radius_m`` of a node it moves that node to the count-weighted mean, else it is a
      new node. Pruned: *outdated* nodes behind the window, and *inconsistent* ones -- in view
      (window, the LiDAR's ``+-paper_vfov_half_rad`` and range) yet not re-observed for
      ``prune_age_scans`` scans. Nodes in the blind cones above and below the vehicle are not
      in view and stay: the section at ``C_x`` takes its floor and roof from earlier scans.
    * line 9: ``C_x = P_x + lookahead_m`` (2 m), along world ``x``;
    * lines 4-7, 10-11 (Eq. 1, :func:`mean_of_means`): the nodes within
      ``paper_section_half_width_m`` of ``C_x`` are split by the vehicle's ``P_y`` / ``P_z``
      into ``L_y, H_y, L_z, H_z`` (Fig. 6's sectors, :func:`paper_centre`); fewer than
      ``paper_min_sector_nodes`` in one of them: hold ("retains prior data");
    * junction: the lateral runs at least ``min_branch_width_m`` wide between the section's
      nodes at the vehicle's height are the paths; with several, that nearest the last ``C_y``
      is taken (its nodes only; sectors on its middle when the vehicle is outside it);
    * line 12 (Eq. 2): ``P'_yaw = atan2(C_y - P_y, C_x - P_x)``, the waypoint's heading;
      line 13: ``C_r = P'_yaw - P_yaw`` (:attr:`NavOutput.heading_change_rad`);
    * the centre ``(C_x, C_y, C_z)`` joins the graph as a centre node (merged within
      ``merge_radius_m``), the active node; :meth:`NavigatorCore.graph` publishes centre and
      structural nodes, edges between centre nodes;
    * line 8: ``while P_x < T_l``: with ``P_x >= T_l`` (``mission_length_m`` read as the tunnel
      length along world ``x``) the last waypoint is held (``MISSION_COMPLETE``).

    No forward-clearance or end-of-tunnel stop (Algorithm 1 has none; the clearance is still
    reported). The axis offset for the EKF is computed as in adit's method, so that both
    methods fly on the same estimate.

Speed: everything per point is vectorised (a dot product selects the window, then ``bincount``
over slab/sector/angle bins); Python loops run over slabs (~20) and graph nodes only.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from domain.frames import wrap_pi
from domain.poses import ProgressCounter
from domain.vehicle import SensorMount
from messages.navigation import GraphEdge, GraphNode, NavGraph, Waypoint
from messages.rotation import quat_to_matrix
from messages.sensors import LidarScan
from messages.state import StateEstimate

__all__ = [
    "CentringMode",
    "ClearanceResult",
    "HeadingMode",
    "LocalPoints",
    "NavMethod",
    "NavOutput",
    "NavStatus",
    "NavigatorCore",
    "NavigatorInput",
    "NavigatorParams",
    "SensorMount",
    "SlabCentres",
    "VehiclePose",
    "axis_offset",
    "forward_clearance",
    "local_transform",
    "mean_of_means",
    "paper_branch_runs",
    "paper_centre",
    "paper_clusters",
    "polygon_centroid_by_angle",
    "quat_to_matrix",
    "select_window",
    "slab_centres",
    "window_x_range",
    "yaw_of",
]


# ------------------------------------------------------------------------------ types


class CentringMode(enum.Enum):
    """How a cross-section's centre is computed (see the module docstring)."""

    MEAN_OF_MEANS = "mean_of_means"
    """The paper's Eq. 1: mean of the means of the lower and higher point sets per axis."""
    POLYGON_CENTROID = "polygon_centroid"
    """Ours: area (shoelace) centroid of the angle-ordered cross-section polygon."""


class HeadingMode(enum.Enum):
    """Where the waypoint's heading ``C_r`` points (see the module docstring)."""

    TOWARD_WAYPOINT = "toward_waypoint"
    """The paper's Eq. 2: ``atan2(C_y - P_y, C_x - P_x)``, toward the next centre."""
    AXIS_TANGENT = "axis_tangent"
    """Ours: along the fitted centre chain at the lookahead (the tunnel's direction there)."""


class NavMethod(enum.Enum):
    """Which navigation method :meth:`NavigatorCore.step` runs (see "The paper method" in the
    module docstring)."""

    ADIT = "adit"
    """adit's navigator: slab centres, fitted chain, clearance and end-of-tunnel stops."""
    PAPER = "paper"
    """Algorithm 1 as published: graph nodes -> sectors -> Eq. 1 at ``C_x = P_x + 2`` (world),
    Eq. 2 heading, ``C_r`` yaw change, stop when ``P_x >= T_l``."""


class NavStatus(enum.Enum):
    """Why the output is what it is (``OK`` = a fresh waypoint from this scan)."""

    OK = "ok"
    BAD_SCAN = "bad_scan"
    """This scan was unusable; the last good waypoint and graph are held."""
    END_OF_TUNNEL = "end_of_tunnel"
    """No valid cross-section ahead, or a wall ahead: hold."""
    MISSION_COMPLETE = "mission_complete"
    """The mission distance is covered: hold."""
    OBSTACLE = "obstacle"
    """A return in the corridor inside the stopping distance + margin, or short of the
    waypoint + margin, with the tunnel going on beyond it: a fresh waypoint, flagged hold."""


@dataclass(frozen=True)
class VehiclePose:
    """Vehicle estimate at the scan time: ``pos_w_m`` (3,) [m, world], ``q_wb`` (x, y, z, w)
    body-to-world, ``vel_w_mps`` (3,) [m/s, world] (for the clearance check)."""

    pos_w_m: tuple[float, float, float]
    q_wb: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    vel_w_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_state(cls, state: StateEstimate) -> VehiclePose:
        """From a :class:`messages.state.StateEstimate`."""
        return cls(tuple(state.pos_w_m), tuple(state.q_wb), tuple(state.vel_w_mps))


@dataclass(frozen=True)
class NavigatorInput:
    """One scan for :meth:`NavigatorCore.step`.

    ``t_ns`` the scan time (stamps the outputs); ``xyz_s_m`` ``(N, 3|4)`` float32 points in the
    sensor frame [m] (NaN rows: no return; a 4th column, the intensity, is ignored); ``pose``
    the vehicle estimate at the scan time.
    """

    t_ns: int
    xyz_s_m: NDArray[np.float32]
    pose: VehiclePose

    @classmethod
    def from_scan(cls, scan: LidarScan, pose: VehiclePose) -> NavigatorInput:
        """A :class:`messages.sensors.LidarScan` (its points are not copied)."""
        return cls(scan.t_ns, scan.xyzi, pose)


@dataclass(frozen=True)
class NavigatorParams:
    """Navigator parameters [m, rad, s, m/s, m/s^2]; defaults for the T650 in a road tunnel."""

    centring: CentringMode = CentringMode.POLYGON_CENTROID
    heading: HeadingMode = HeadingMode.TOWARD_WAYPOINT
    """``TOWARD_WAYPOINT`` (Eq. 2) couples the heading to the lateral offset (``-atan(dy / L)``)
    and the loop through the yaw rings slowly at speed; ``AXIS_TANGENT`` does not."""
    lookahead_m: float = 2.0
    """Advance of the waypoint ahead of the vehicle (the paper's 2 m)."""
    min_range_m: float = 0.5
    max_range_m: float = 75.0
    # slabs (cross-sections) along local x
    slab_near_m: float = -2.0
    slab_far_m: float = 12.0
    slab_spacing_m: float = 1.0
    slab_half_width_m: float = 0.5
    n_angle_bins: int = 72
    min_slab_coverage: float = 0.9
    min_sector_points: int = 5
    min_points: int = 200
    """Fewest usable returns in the slab window for a scan to count."""
    fit_near_m: float = 0.0
    fit_far_m: float = 10.0
    fit_degree: int = 2
    # axis offset (the vehicle's place in the section, for the EKF)
    axis_near_m: float = -2.0
    axis_far_m: float = 8.0
    """Slabs in ``[axis_near_m, axis_far_m]`` (local x) give the axis offset [m] (the slabs next
    to the vehicle lie outside the +-45 deg field of view in a road tunnel: the straight-line
    fit is read at x = 0)."""
    axis_min_slabs: int = 3
    axis_std_floor_m: float = 0.02
    """Smallest reported 1-sigma of the axis offset [m] (the section's own irregularity)."""
    # junctions / clustering
    voxel_m: float = 0.25
    """Lateral cell size of the free-space map used to split a slab into branches."""
    branch_band_m: float = 0.6
    branch_max_y_m: float = 25.0
    n_azimuth_bins: int = 720
    min_branch_width_m: float = 1.5
    # graph
    merge_radius_m: float = 0.6
    prune_age_scans: int = 10
    max_chain_offset_m: float = 3.0
    max_nodes: int = 2000
    max_edge_length_m: float = 2.5
    max_heading_change_rad: float = math.radians(35.0)
    max_climb_rad: float = math.radians(30.0)
    # stop conditions
    end_clearance_m: float = 3.0
    """The tunnel ends (hold) when no valid cross-section lies this far ahead or a return in the
    corridor is closer [m]."""
    corridor_half_width_m: float = 0.8
    corridor_half_height_m: float = 0.5
    corridor_length_m: float = 12.0
    max_decel_mps2: float = 2.0
    reaction_time_s: float = 0.3
    stop_margin_m: float = 1.0
    max_speed_mps: float = 3.0
    # the paper method (method = "paper"; ignored by adit's)
    method: NavMethod = NavMethod.ADIT
    paper_cluster_voxel_m: float = 0.5
    """Cluster size [m]: a scan's returns are grouped in world cubes this size and each cube's
    centroid is one structural node candidate (the paper: "clusters nearby points ... computes
    their centroid positions, which are then inserted as nodes"; the size is not given)."""
    paper_section_half_width_m: float = 1.0
    """Half-width along world x [m] of the cross-section at ``C_x`` whose nodes make
    ``L_{y|z}`` / ``H_{y|z}`` (not given by the paper)."""
    paper_min_sector_nodes: int = 3
    """Fewest nodes in each of ``L_y, H_y, L_z, H_z`` for Eq. 1 to count (else hold)."""
    paper_vfov_half_rad: float = math.radians(45.0)
    """The LiDAR's half vertical field of view (Ouster OS0: +-45 deg): a node is "in view"
    (and pruned when not re-observed) only inside it."""
    paper_max_nodes: int = 20000
    """Most structural nodes kept (the least recently seen go first)."""

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError("need 0 <= min_range_m < max_range_m")
        if self.slab_spacing_m <= 0 or self.slab_half_width_m <= 0:
            raise ValueError("slab spacing and half-width must be > 0")
        if self.slab_far_m <= self.slab_near_m:
            raise ValueError("need slab_near_m < slab_far_m")
        if self.lookahead_m <= 0 or self.voxel_m <= 0 or self.merge_radius_m <= 0:
            raise ValueError("lookahead, voxel and merge radius must be > 0")
        if self.n_angle_bins < 8 or not 0 < self.min_slab_coverage <= 1:
            raise ValueError("need n_angle_bins >= 8 and 0 < min_slab_coverage <= 1")
        if self.max_decel_mps2 <= 0:
            raise ValueError("max_decel_mps2 must be > 0")
        if self.paper_cluster_voxel_m <= 0 or self.paper_section_half_width_m <= 0:
            raise ValueError("paper_cluster_voxel_m and paper_section_half_width_m must be > 0")
        if min(self.paper_max_nodes, self.paper_min_sector_nodes) < 1:
            raise ValueError("paper_max_nodes and paper_min_sector_nodes must be >= 1")
        if not 0 < self.paper_vfov_half_rad < math.pi / 2:
            raise ValueError("need 0 < paper_vfov_half_rad < pi/2")

    @property
    def n_slabs(self) -> int:
        return math.floor((self.slab_far_m - self.slab_near_m) / self.slab_spacing_m + 1e-9) + 1

    @property
    def slab_x_m(self) -> NDArray[np.float64]:
        """Slab centres ``(S,)`` along local x [m]."""
        return self.slab_near_m + self.slab_spacing_m * np.arange(self.n_slabs)


@dataclass(frozen=True)
class SlabCentres:
    """Per-slab results of one scan, local frame, relative to the vehicle; all ``(S,)``.

    ``x_m`` slab centres, ``y_m``/``z_m`` centres (NaN where invalid), ``valid``, ``counts``
    points used, ``coverage`` fraction of angle bins hit, ``branches`` tuple per slab of the
    lateral centres ``y`` [m] of every free run (more than one at a junction).
    """

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    z_m: NDArray[np.float64]
    valid: NDArray[np.bool_]
    counts: NDArray[np.int64]
    coverage: NDArray[np.float64]
    branches: tuple[tuple[float, ...], ...]
    poly_y_m: NDArray[np.float64] | None = None
    """Polygon (area) centroids ``(S,)`` whatever the centring mode (NaN where invalid): the
    axis offset always uses these, since the mean-of-means is biased off the axis."""
    poly_z_m: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class ClearanceResult:
    """Forward clearance: ``clearance_m`` (inf: nothing in the corridor), ``stopping_distance_m``
    at the current speed, ``speed_scale`` in [0, 1], ``stop`` when inside stopping distance +
    margin."""

    clearance_m: float
    stopping_distance_m: float
    speed_scale: float
    stop: bool


@dataclass(frozen=True)
class NavOutput:
    """What one scan produced.

    ``waypoint`` the paper's ``(Cx, Cy, Cz, Cr)`` (world; ``hold`` set unless ``status`` is OK);
    ``status`` and ``reason`` (human-readable, empty when OK); ``fresh`` whether the waypoint
    comes from this scan; ``heading_change_rad`` = ``Cr - P_yaw`` (Algorithm 1, line 13);
    ``clearance``; ``centre_l_m`` the centre at the lookahead in the local frame (3,);
    ``n_branches`` most branches seen in one slab; ``slabs`` the per-slab results (None on a bad
    scan); ``axis_offset`` the vehicle's offset from the section centre at its station
    (:func:`axis_offset`: left, up, std_left, std_up [m], local frame) or None;
    ``axis_direction`` the tunnel axis' direction relative to the local frame's x
    (:func:`axis_direction`: yaw, std [rad], the local x it applies at [m]) or None.
    """

    waypoint: Waypoint
    status: NavStatus
    reason: str
    fresh: bool
    heading_change_rad: float
    clearance: ClearanceResult
    centre_l_m: tuple[float, float, float] | None
    n_branches: int
    slabs: SlabCentres | None = field(default=None, repr=False)
    axis_offset: tuple[float, float, float, float] | None = None
    axis_direction: tuple[float, float, float] | None = None


SLAB_EDGE_TOL_M = 1e-4
"""Slack [m] on the slab and window edges: a point this close to an edge counts as on it, so
which slab holds it never depends on the float32 rounding of a rotated point (a few 1e-6 m).
Well under LiDAR noise, well over that rounding."""


# ------------------------------------------------------------------------------ math helpers


def yaw_of(r_wb: NDArray[np.float64]) -> float:
    """Heading [rad] of the body ``x`` axis projected on the horizontal plane."""
    return math.atan2(float(r_wb[1, 0]), float(r_wb[0, 0]))


def _rz(yaw: float) -> NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------------------ centring


def mean_of_means(yz: ArrayLike, p_yz: ArrayLike = (0.0, 0.0)) -> NDArray[np.float64]:
    """Eq. 1 on one cross-section: ``(C_y, C_z)`` [m] from points ``yz (N, 2)`` and the vehicle
    ``p_yz (2,)`` (same frame). NaN on an axis with an empty sector."""
    q = np.asarray(yz, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(p_yz, dtype=np.float64)
    out = np.full(2, np.nan)
    for k in range(2):
        v = q[:, k]
        lo, hi = v[v < p[k]], v[v > p[k]]
        if len(lo) and len(hi):
            out[k] = 0.5 * (lo.mean() + hi.mean())
    return out


def polygon_centroid_by_angle(
    yz: ArrayLike, p_yz: ArrayLike = (0.0, 0.0), n_bins: int = 72
) -> NDArray[np.float64]:
    """Our mode on one cross-section: area centroid ``(2,)`` [m] of the polygon whose vertices
    are the mean points of ``n_bins`` angle bins around ``p_yz``. NaN when < 3 bins are hit."""
    q = np.asarray(yz, dtype=np.float64).reshape(-1, 2) - np.asarray(p_yz, dtype=np.float64)
    c, _, _ = _polygon_centroids(q[:, 0], q[:, 1], np.zeros(len(q), np.int64), 1, n_bins)
    return c[0] + np.asarray(p_yz, dtype=np.float64)


class _Scratch:
    """Reusable work arrays, so a steady stream of scans allocates (and page-faults) nothing
    large. ``get`` returns a view of the first ``n`` elements of a named buffer."""

    def __init__(self) -> None:
        self._bufs: dict[str, NDArray] = {}

    def get(self, name: str, n: int, dtype: type = np.float64) -> NDArray:
        a = self._bufs.get(name)
        if a is None or a.dtype != dtype or len(a) < n:
            a = np.empty(max(n, 16, 0 if a is None else len(a)), dtype)
            self._bufs[name] = a
        return a[:n]


def _angle_bins_exact(y: NDArray, z: NDArray, n_bins: int,
                      out: NDArray[np.int64] | None = None) -> NDArray[np.int64]:
    """The angle bin ``(K,)`` in ``[0, n_bins)`` of each ``(y, z)``: ``atan2(z, y) + pi`` in
    bins of ``2 pi / n_bins``, computed in the dtype of ``y`` (the reference)."""
    f = y.dtype.type
    theta = np.arctan2(z, y)
    theta += f(np.pi)
    theta *= f(n_bins / (2 * np.pi))
    idx = np.empty(len(y), np.int64) if out is None else out
    np.copyto(idx, theta, casting="unsafe")
    np.minimum(idx, n_bins - 1, out=idx)
    return idx


ATAN_MAX_ERR_RAD = 1.6e-3
"""Bound of the error of :func:`_angle_bins`' arctangent: ``pi/4 r - r (r - 1)(0.2447 +
0.0663 r)`` on ``[0, 1]`` (Rajan et al., IEEE SPM 2006: 0.0015 rad; 1.509e-3 measured on 2e6
random float32 directions)."""


def _angle_bins(y: NDArray, z: NDArray, n_bins: int, s: _Scratch) -> NDArray[np.int64]:
    """:func:`_angle_bins_exact`, the same bins, ~2x faster (np.arctan2 was a third of a
    131k-point step): a polynomial arctangent (:data:`ATAN_MAX_ERR_RAD`) places every point;
    those within twice its error of a bin edge (a few %, and any NaN) are placed again by
    :func:`_angle_bins_exact`, so no point can land in another bin than the reference's."""
    f = y.dtype.type
    nk = len(y)
    ay = np.abs(y, out=s.get("ab_ay", nk, f))
    az = np.abs(z, out=s.get("ab_az", nk, f))
    r = np.minimum(ay, az, out=s.get("ab_r", nk, f))
    mx = np.maximum(ay, az, out=s.get("ab_mx", nk, f))
    with np.errstate(invalid="ignore", divide="ignore"):
        r /= mx  # in [0, 1]; NaN for (0, 0)
    t = np.multiply(r, f(0.0663), out=mx)
    t += f(0.2447)
    a = np.subtract(r, f(1.0), out=s.get("ab_a", nk, f))
    t *= a
    t *= r
    np.multiply(r, f(np.pi / 4), out=a)
    a -= t  # atan(min / max) in [0, pi/4]
    m = s.get("ab_m", nk, np.bool_)
    np.subtract(f(np.pi / 2), a, out=a, where=np.greater(az, ay, out=m))
    np.subtract(f(np.pi), a, out=a, where=np.less(y, 0, out=m))
    np.negative(a, out=a, where=np.less(z, 0, out=m))  # atan2(z, y) in [-pi, pi]
    a += f(np.pi)
    a *= f(n_bins / (2 * np.pi))
    fl = np.floor(a, out=r)
    a -= fl  # fraction of the bin
    margin = f(2.0 * ATAN_MAX_ERR_RAD * n_bins / (2 * np.pi))
    near = np.less(a, margin, out=m)
    near |= np.greater(a, f(1.0) - margin, out=s.get("ab_m2", nk, np.bool_))
    near |= np.isnan(a, out=s.get("ab_m2", nk, np.bool_))
    idx = s.get("aidx", nk, np.int64)
    with np.errstate(invalid="ignore"):
        np.copyto(idx, fl, casting="unsafe")
    e = np.flatnonzero(near)
    if len(e):
        idx[e] = _angle_bins_exact(y[e], z[e], n_bins)
    return idx


def _polygon_centroids(
    y: NDArray,
    z: NDArray,
    slab: NDArray[np.int64],
    n_slabs: int,
    n_bins: int,
    centroids: bool = True,
    scratch: _Scratch | None = None,
    centroid_stride: int = 1,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Per slab: centroid ``(S, 2)`` of the angle-binned polygon (relative to the origin of
    ``y, z``; NaN when ``centroids`` is False), coverage ``(S,)`` (fraction of angle bins
    hit) and point counts ``(S,)``. ``y, z (K,)`` float32/64, ``slab (K,)`` int64 in
    ``[0, n_slabs)``. Vectorised over points and slabs: one ``arctan2`` and three ``bincount``
    passes, then ``(S, n_bins)`` arrays. ``centroid_stride`` > 1 computes the centroids from
    every ``centroid_stride``-th point only (coverage and counts still use all)."""
    s = scratch or _Scratch()
    nk = len(y)
    idx = _angle_bins(y, z, n_bins, s)
    tmp = np.multiply(slab, n_bins, out=s.get("aidx2", nk, np.int64))
    idx += tmp
    m = n_slabs * n_bins
    cnt = np.bincount(idx, minlength=m).reshape(n_slabs, n_bins)
    hit = cnt > 0
    if not centroids:
        return np.full((n_slabs, 2), np.nan), hit.mean(axis=1), cnt.sum(axis=1)
    counts = cnt.sum(axis=1)
    cover = hit.mean(axis=1)
    if centroid_stride > 1:
        idx = np.ascontiguousarray(idx[::centroid_stride])
        y, z = y[::centroid_stride], z[::centroid_stride]
        nk = len(idx)
        cnt = np.bincount(idx, minlength=m).reshape(n_slabs, n_bins)
        hit = cnt > 0
    y64 = s.get("y64", nk)
    z64 = s.get("z64", nk)
    np.copyto(y64, y)
    np.copyto(z64, z)
    sy = np.bincount(idx, weights=y64, minlength=m).reshape(n_slabs, n_bins)
    sz = np.bincount(idx, weights=z64, minlength=m).reshape(n_slabs, n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        vy, vz = sy / cnt, sz / cnt
    # Forward-fill empty bins (with wrap-around) by the previous hit vertex: the repeated vertex
    # gives zero-length edges, so the shoelace bridges the gap with a chord.
    last = np.where(hit, np.arange(n_bins), -1)
    last_hit = last.max(axis=1)
    ff = np.maximum.accumulate(last, axis=1)
    ff = np.where(ff < 0, last_hit[:, None], ff)
    ok = last_hit >= 0
    ff[~ok] = 0
    y0 = np.take_along_axis(vy, ff, axis=1)
    z0 = np.take_along_axis(vz, ff, axis=1)
    y0[~ok] = 0.0
    z0[~ok] = 0.0
    y1 = np.concatenate([y0[:, 1:], y0[:, :1]], axis=1)
    z1 = np.concatenate([z0[:, 1:], z0[:, :1]], axis=1)
    cross = y0 * z1 - y1 * z0
    a = 0.5 * cross.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cy = ((y0 + y1) * cross).sum(axis=1) / (6.0 * a)
        cz = ((z0 + z1) * cross).sum(axis=1) / (6.0 * a)
    bad = (hit.sum(axis=1) < 3) | ~(np.abs(a) > 1e-9)
    cy[bad] = np.nan
    cz[bad] = np.nan
    return np.column_stack([cy, cz]), cover, counts


def _sector_means(
    y: NDArray,
    z: NDArray,
    slab: NDArray[np.int64],
    n_slabs: int,
    min_pts: int,
    scratch: _Scratch | None = None,
) -> NDArray[np.float64]:
    """Per slab Eq. 1 ``(S, 2)`` relative to the vehicle at the origin (NaN: a sector holds fewer
    than ``min_pts`` points).

    One sector index per point and three ``bincount`` passes: per axis the point is lower,
    level (exactly at the vehicle's coordinate: in neither set, as in Algorithm 1's strict
    inequalities) or higher; ``L_y`` is the union of the cells with ``y < 0`` (Fig. 6's
    bottom-left and top-left sectors), ``H_z`` of those with ``z > 0``, etc.
    """
    s = scratch or _Scratch()
    nk = len(y)
    # cell 3 (sign y + 1) + (sign z + 1) in int8 from comparisons: ~5x faster than np.sign and
    # a float -> int cast (the step's budget)
    gy = np.greater(y, 0, out=s.get("gy", nk, np.bool_)).view(np.int8)
    cell = np.subtract(gy, np.less(y, 0, out=s.get("ly", nk, np.bool_)).view(np.int8),
                       out=s.get("cell", nk, np.int8))
    cell *= np.int8(3)
    cell += np.greater(z, 0, out=s.get("gz", nk, np.bool_)).view(np.int8)
    cell -= np.less(z, 0, out=s.get("lz", nk, np.bool_)).view(np.int8)
    cell += np.int8(4)
    q = np.multiply(slab, 9, out=s.get("q", nk, np.int64))
    q += cell
    y64 = s.get("y64", nk)
    z64 = s.get("z64", nk)
    np.copyto(y64, y)
    np.copyto(z64, z)
    m = 9 * n_slabs
    cnt = np.bincount(q, minlength=m).reshape(n_slabs, 3, 3).astype(np.float64)  # [s, y, z]
    sy = np.bincount(q, weights=y64, minlength=m).reshape(n_slabs, 3, 3)
    sz = np.bincount(q, weights=z64, minlength=m).reshape(n_slabs, 3, 3)
    n_y = cnt.sum(axis=2)[:, ::2]  # (S, 2): [L_y, H_y]
    n_z = cnt.sum(axis=1)[:, ::2]  # (S, 2): [L_z, H_z]
    with np.errstate(invalid="ignore", divide="ignore"):
        mu_y = sy.sum(axis=2)[:, ::2] / n_y
        mu_z = sz.sum(axis=1)[:, ::2] / n_z
    out = np.column_stack([mu_y.mean(axis=1), mu_z.mean(axis=1)])
    out[(n_y < max(min_pts, 1)).any(axis=1), 0] = np.nan
    out[(n_z < max(min_pts, 1)).any(axis=1), 1] = np.nan
    return out


# ------------------------------------------------------------------------------ per-scan core


def local_transform(
    mount: SensorMount, pose: VehiclePose
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """``M (3, 3)``, ``c (3,)`` with ``p_l = M p_s + c`` (sensor -> local), and the yaw [rad]."""
    r_bs = quat_to_matrix(mount.q_bs)
    r_wb = quat_to_matrix(pose.q_wb)
    yaw = yaw_of(r_wb)
    r_lw = _rz(yaw).T
    m = r_lw @ r_wb @ r_bs
    c = r_lw @ r_wb @ np.asarray(mount.t_bs_m, dtype=np.float64)
    return m, c, yaw


@dataclass(frozen=True)
class LocalPoints:
    """Usable returns in the local frame as three ``(K,)`` float32 arrays [m]."""

    x: NDArray[np.float32]
    y: NDArray[np.float32]
    z: NDArray[np.float32]

    def __len__(self) -> int:
        return len(self.x)

    @classmethod
    def from_xyz(cls, xyz_l: ArrayLike) -> LocalPoints:
        a = np.asarray(xyz_l, dtype=np.float32).reshape(-1, 3)
        return cls(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy())


def window_x_range(params: NavigatorParams) -> tuple[float, float]:
    """Local ``x`` range [m] of the points kept: the slabs and the clearance corridor."""
    x0 = min(params.slab_near_m - params.slab_half_width_m, 0.0)
    x1 = max(params.slab_far_m + params.slab_half_width_m, params.corridor_length_m)
    return x0, x1


def select_window(
    xyz_s: NDArray,
    m: NDArray[np.float64],
    c: NDArray[np.float64],
    params: NavigatorParams,
    scratch: _Scratch | None = None,
) -> LocalPoints:
    """Usable returns in the analysis window, in the local frame.

    ``xyz_s (N, 3|4)`` sensor-frame points [m] (NaN rows: no return; a 4th column is ignored),
    ``p_l = m @ p_s + c``. Keeps finite points with sensor range in ``[min_range_m,
    max_range_m]`` and local ``x`` in :func:`window_x_range`: one matrix-vector product per
    axis and a few element-wise passes, into reused float32 buffers.
    """
    s = scratch or _Scratch()
    pts = np.asarray(xyz_s)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError("scan points must be (N, 3) or (N, 4)")
    n = len(pts)
    if n == 0:
        e = np.empty(0, np.float32)
        return LocalPoints(e, e, e)
    xyz = pts[:, :3]
    if xyz.dtype != np.float32:
        xyz = xyz.astype(np.float32)
    mf = m.astype(np.float32)
    f32 = np.float32
    # Rotate first: |M p_s| = |p_s| (M is a rotation), so the range test needs no extra pass
    # in the sensor frame.
    rot = [np.matmul(xyz, mf[i], out=s.get(name, n, f32)) for i, name in enumerate("uvw")]
    r2 = np.multiply(rot[0], rot[0], out=s.get("r2", n, f32))
    t = s.get("t", n, f32)
    for a in rot[1:]:
        r2 += np.multiply(a, a, out=t)
    for i in range(3):
        if c[i] != 0.0:
            rot[i] += f32(c[i])
    x0, x1 = window_x_range(params)
    x0, x1 = x0 - SLAB_EDGE_TOL_M, x1 + SLAB_EDGE_TOL_M  # the outer slabs' edges, as any other
    sel = np.greater_equal(rot[0], f32(x0), out=s.get("sel", n, np.bool_))
    b = s.get("selb", n, np.bool_)
    sel &= np.less_equal(rot[0], f32(x1), out=b)  # NaN compares False: no-returns drop out
    sel &= np.greater_equal(r2, f32(params.min_range_m**2), out=b)
    sel &= np.less_equal(r2, f32(params.max_range_m**2), out=b)
    res = [a[sel] for a in rot]
    return LocalPoints(*res)


def forward_clearance(
    pts: LocalPoints, speed_mps: float, params: NavigatorParams
) -> ClearanceResult:
    """Forward clearance in the corridor ahead of the vehicle (local-frame points)."""
    x, y, z = pts.x, pts.y, pts.z
    inside = (
        (x > 0)
        & (x <= params.corridor_length_m)
        & (np.abs(y) <= params.corridor_half_width_m)
        & (np.abs(z) <= params.corridor_half_height_m)
    )
    clear = float(x[inside].min()) if inside.any() else math.inf
    v = max(float(speed_mps), 0.0)
    stop_d = v * v / (2.0 * params.max_decel_mps2) + v * params.reaction_time_s
    room = clear - params.stop_margin_m
    v_ok = math.sqrt(2.0 * params.max_decel_mps2 * room) if room > 0 else 0.0
    scale = 1.0 if math.isinf(clear) else min(1.0, v_ok / params.max_speed_mps)
    return ClearanceResult(clear, stop_d, scale, clear <= stop_d + params.stop_margin_m)


def _free_runs(
    pts: LocalPoints, xs: NDArray[np.float64], params: NavigatorParams
) -> list[list[tuple[float, float]]]:
    """Per slab, the lateral free runs ``[(y_lo, y_hi), ...]`` at the vehicle's height."""
    band = np.abs(pts.z) <= params.branch_band_m
    bx, by = pts.x[band], pts.y[band]
    nb = params.n_azimuth_bins
    rmin = np.full(nb, np.inf)
    if len(bx):
        az = np.arctan2(by, bx)
        r = np.hypot(bx, by).astype(np.float64)
        k = ((az + np.pi) * (nb / (2 * np.pi))).astype(np.int64) % nb
        np.minimum.at(rmin, k, r)
        # An empty bin within two bins of hit ones is a sampling gap, not an opening.
        neigh = np.minimum.reduce([np.roll(rmin, s) for s in (-2, -1, 1, 2)])
        rmin = np.where(np.isinf(rmin), neigh, rmin)
    ny = int(2 * params.branch_max_y_m / params.voxel_m)
    yc = -params.branch_max_y_m + params.voxel_m * (np.arange(ny) + 0.5)
    gx, gy = np.meshgrid(xs, yc, indexing="ij")
    gaz = np.arctan2(gy, gx)
    gk = ((gaz + np.pi) * (nb / (2 * np.pi))).astype(np.int64) % nb
    free = rmin[gk] >= np.hypot(gx, gy) - params.voxel_m
    runs: list[list[tuple[float, float]]] = [[] for _ in range(len(xs))]
    min_cells = max(1, round(params.min_branch_width_m / params.voxel_m))
    padded = np.zeros((len(xs), ny + 2), np.int8)
    padded[:, 1:-1] = free
    d = np.diff(padded, axis=1)
    rs, starts = np.nonzero(d == 1)  # row-major: runs come out in order, row by row
    _, ends = np.nonzero(d == -1)
    keep = (ends - starts) >= min_cells
    half = params.voxel_m / 2
    for r, a, b in zip(rs[keep].tolist(), starts[keep].tolist(), ends[keep].tolist(),
                       strict=True):
        runs[r].append((float(yc[a] - half), float(yc[b - 1] + half)))
    return runs


def slab_centres(
    pts: LocalPoints,
    params: NavigatorParams,
    prior_y_m: float = 0.0,
    scratch: _Scratch | None = None,
) -> SlabCentres:
    """Cross-section centres of every slab (see the module docstring).

    ``pts`` local-frame points; ``prior_y_m`` the lateral position of the tunnel centre
    near the vehicle (local frame) used to pick a branch at junctions.
    """
    s = scratch or _Scratch()
    xs = params.slab_x_m
    n = len(xs)
    x, y, z = pts.x, pts.y, pts.z
    nk = len(x)
    f32 = np.float32
    f = np.subtract(x, f32(params.slab_near_m), out=s.get("f", nk, f32))
    f *= f32(1.0 / params.slab_spacing_m)
    fk = np.rint(f, out=s.get("fk", nk, f32))
    k = s.get("k", nk, np.int64)
    np.copyto(k, fk, casting="unsafe")
    f -= fk  # offset from the nearest slab centre [spacings], in [-0.5, 0.5]
    half = params.slab_half_width_m / params.slab_spacing_m
    eps = SLAB_EDGE_TOL_M / params.slab_spacing_m
    if half >= 0.5 - eps:
        # A point on the edge two slabs share goes to the even one, as rint rounds an exact
        # half. Left to rint alone, one a few float32 ulps off the edge would go by the last
        # bits of the rotation: a synthetic ring on an edge split between the two slabs by its
        # points' rounding, and moved the density-weighted Eq. 1 centre (2 mm of the waypoint
        # for a rolled drone). None or a handful of points in a real scan.
        edge = np.greater_equal(np.abs(f, out=s.get("fabs", nk, f32)), f32(0.5 - eps),
                                out=s.get("edge", nk, np.bool_))
        if edge.any():
            e = np.flatnonzero(edge)
            to = np.where(k[e] % 2 == 0, 0, np.where(f[e] > 0, 1, -1))
            k[e] += to
            f[e] -= to
    inside = None
    x0, x1 = window_x_range(params)
    lo_slab = params.slab_near_m - 0.5 * params.slab_spacing_m
    hi_slab = xs[-1] + 0.5 * params.slab_spacing_m
    if x0 < lo_slab or x1 > hi_slab:  # the window holds points outside every slab
        inside = (k >= 0) & (k < n)
    if 2 * params.slab_half_width_m < params.slab_spacing_m:  # gaps between slabs
        gap_ok = np.abs(f) <= f32(half + eps)
        inside = gap_ok if inside is None else inside & gap_ok
    np.clip(k, 0, n - 1, out=k)
    # Junctions: pick, per slab, the free run closest to the centre chain.
    runs = _free_runs(pts, xs, params)
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    origin = np.zeros(n)  # lateral origin of the sectors / angle ordering, per slab
    branches: list[tuple[float, ...]] = [()] * n
    ref_fwd = ref_back = prior_y_m
    prev: dict[bool, list[tuple[float, float]] | None] = {True: None, False: None}
    for i in np.argsort(np.abs(xs), kind="stable"):  # walk outward from the vehicle
        fwd = bool(xs[i] >= 0)
        r = runs[i]
        # Keep the runs connected to the vehicle's free space: at the first slab the run around
        # the vehicle (y = 0), then those overlapping a kept run of the slab before.
        p_runs = prev[fwd] if prev[fwd] is not None else prev[not fwd]
        if p_runs is None:
            around = [ab for ab in r if ab[0] <= 0.0 <= ab[1]]
            r = around or r[:1] if r else []
        else:
            r = [ab for ab in r if any(ab[0] < b1 and a1 < ab[1] for a1, b1 in p_runs)]
        prev[fwd] = r
        mids = tuple(0.5 * (a + b) for a, b in r)
        branches[i] = mids
        if not mids:
            continue
        j = 0
        if len(r) > 1:
            ref = ref_fwd if xs[i] >= 0 else ref_back
            j = int(np.argmin([abs(mm - ref) for mm in mids]))
            lo[i], hi[i] = r[j][0] - 2 * params.voxel_m, r[j][1] + 2 * params.voxel_m
            origin[i] = mids[j]
        if xs[i] >= 0:
            ref_fwd = mids[j]
        else:
            ref_back = mids[j]
    if np.isfinite(lo).any():
        in_run = (y >= lo.astype(f32)[k]) & (y <= hi.astype(f32)[k])
        inside = in_run if inside is None else inside & in_run
    if inside is None:
        ks, ys, zs = k, y, z
    else:
        ks, ys, zs = k[inside], y[inside], z[inside]
    shifted = bool(np.any(origin != 0.0))
    if shifted:  # a branch's section does not hold the vehicle: centre it on the branch
        ys = ys - origin.astype(f32)[ks]
    poly = params.centring is CentringMode.POLYGON_CENTROID
    # the axis offset wants polygon centroids in either mode; with Eq. 1 every 4th point is
    # plenty for them (thousands per slab) and keeps the step within its budget
    pcen, coverage, counts = _polygon_centroids(ys, zs, ks, n, params.n_angle_bins, True, s,
                                                1 if poly else 4)
    cen = pcen if poly else _sector_means(ys, zs, ks, n, params.min_sector_points, s)
    enough = (coverage >= params.min_slab_coverage) & (counts >= params.min_sector_points)
    valid = np.isfinite(cen).all(axis=1) & enough
    pvalid = np.isfinite(pcen).all(axis=1) & enough
    cy = np.where(valid, cen[:, 0] + origin, np.nan)
    cz = np.where(valid, cen[:, 1], np.nan)
    py = np.where(pvalid, pcen[:, 0] + origin, np.nan)
    pz = np.where(pvalid, pcen[:, 1], np.nan)
    return SlabCentres(xs, cy, cz, valid, counts, coverage, tuple(branches), py, pz)


def axis_offset(
    sc: SlabCentres, params: NavigatorParams
) -> tuple[float, float, float, float] | None:
    """The vehicle's offset from the section centre at its station, local frame:
    ``(left, up, std_left, std_up)`` [m], or None with fewer than ``axis_min_slabs`` valid
    polygon centroids in ``[axis_near_m, axis_far_m]``. A weighted straight-line fit of the
    centroids in local x, read at ``x = 0``; the 1-sigma is the fit's standard error (at least
    ``axis_std_floor_m``)."""
    if sc.poly_y_m is None or sc.poly_z_m is None:
        return None
    m = np.isfinite(sc.poly_y_m) & (sc.x_m >= params.axis_near_m) & (sc.x_m <= params.axis_far_m)
    n = int(m.sum())
    if n < max(params.axis_min_slabs, 3):
        return None
    x, w = sc.x_m[m], np.sqrt(sc.counts[m].astype(np.float64))
    a = np.column_stack([np.ones(n), x]) * w[:, None]
    out = []
    for v in (sc.poly_y_m[m], sc.poly_z_m[m]):
        coef, *_ = np.linalg.lstsq(a, v * w, rcond=None)
        res = (v - (coef[0] + coef[1] * x)) * w
        s2 = float(res @ res) / (n - 2)  # per-slab noise ~ s2 / counts
        se = math.sqrt(s2 * float(np.linalg.inv(a.T @ a)[0, 0]))  # of the value at x = 0
        out.append((float(coef[0]), max(se, params.axis_std_floor_m)))
    (y0, sy), (z0, sz) = out
    return -y0, -z0, sy, sz


def axis_direction(
    sc: SlabCentres, params: NavigatorParams
) -> tuple[float, float, float] | None:
    """The direction of the tunnel axis relative to the local frame's x (the vehicle's heading
    as the estimate has it): ``(yaw, std, x_at)`` -- ``atan`` of the slope of the weighted
    straight-line fit of the polygon centroids' ``y`` over local ``x`` in ``[axis_near_m,
    axis_far_m]`` [rad], its 1-sigma from the fit's standard error [rad], and the centroids'
    weighted mean ``x`` [m], where a straight fit reads a curved axis' direction. None with
    fewer than ``axis_min_slabs`` centroids. A heading observation: the design says where the
    axis points in the world, so the estimate's yaw error is this yaw's error (issue 11: the
    FCU's yaw drifts without a magnetometer underground)."""
    if sc.poly_y_m is None:
        return None
    m = np.isfinite(sc.poly_y_m) & (sc.x_m >= params.axis_near_m) & (sc.x_m <= params.axis_far_m)
    n = int(m.sum())
    if n < max(params.axis_min_slabs, 3):
        return None
    x, w = sc.x_m[m], np.sqrt(sc.counts[m].astype(np.float64))
    a = np.column_stack([np.ones(n), x]) * w[:, None]
    v = sc.poly_y_m[m]
    coef, *_ = np.linalg.lstsq(a, v * w, rcond=None)
    res = (v - (coef[0] + coef[1] * x)) * w
    s2 = float(res @ res) / (n - 2)
    se = math.sqrt(max(s2, 0.0) * float(np.linalg.inv(a.T @ a)[1, 1]))
    slope = float(coef[1])
    x_at = float(np.sum(x * w * w) / np.sum(w * w))
    return math.atan(slope), se / (1.0 + slope * slope), x_at


def _fit_at(
    sc: SlabCentres, params: NavigatorParams, x_eval: float
) -> tuple[float, float, float] | None:
    """Weighted polynomial fit of the valid centres in the fit window; ``(y, z, dy/dx)`` at
    ``x_eval`` or None."""
    m = sc.valid & (sc.x_m >= params.fit_near_m) & (sc.x_m <= params.fit_far_m)
    if not m.any():
        return None
    xv, yv, zv = sc.x_m[m], sc.y_m[m], sc.z_m[m]
    w = np.sqrt(sc.counts[m].astype(np.float64))
    deg = min(params.fit_degree, len(xv) - 1)
    if deg <= 0:
        return float(yv.mean()), float(zv.mean()), 0.0
    py = np.polyfit(xv, yv, deg, w=w)
    pz = np.polyfit(xv, zv, deg, w=w)
    slope = float(np.polyval(np.polyder(py), x_eval))
    return float(np.polyval(py, x_eval)), float(np.polyval(pz, x_eval)), slope


# ------------------------------------------------------------------------------ the paper method


def paper_clusters(
    xyz_w: ArrayLike, voxel_m: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The paper's clustering of one scan: returns ``xyz_w (N, 3)`` [m, world] grouped in world
    cubes of edge ``voxel_m`` (``floor(p / voxel_m)``); per occupied cube the centroid
    ``(K, 3)`` [m] and the point count ``(K,)``, cubes in ascending key order."""
    q = np.asarray(xyz_w, dtype=np.float64).reshape(-1, 3)
    if not len(q):
        return np.empty((0, 3)), np.empty(0, np.int64)
    k = np.floor(q / voxel_m).astype(np.int64)
    k -= k.min(axis=0)
    span = k.max(axis=0) + 1
    key = (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]
    uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    cen = np.column_stack([np.bincount(inv, weights=q[:, i], minlength=len(uniq))
                           for i in range(3)]) / cnt[:, None]
    return cen, cnt.astype(np.int64)


def paper_branch_runs(y_m: ArrayLike, min_width_m: float) -> list[tuple[float, float]]:
    """The paths through a cross-section: the lateral gaps ``(y_lo, y_hi)`` [m] at least
    ``min_width_m`` wide between consecutive nodes ``y_m (n,)`` of the section's horizontal band
    (one run in a plain tunnel: wall to wall; two past a pillar or at a fork), by ascending y."""
    y = np.unique(np.asarray(y_m, dtype=np.float64).reshape(-1))
    if len(y) < 2:
        return []
    gap = np.diff(y)
    return [(float(y[i]), float(y[i + 1])) for i in np.flatnonzero(gap >= min_width_m)]


def paper_centre(
    yz: ArrayLike, p_yz: ArrayLike, min_nodes: int = 1
) -> tuple[NDArray[np.float64], tuple[int, int, int, int]]:
    """Eq. 1 on graph nodes: ``(C_y, C_z)`` [m] of the nodes ``yz (n, 2)`` around the vehicle
    ``p_yz (2,)`` (:func:`mean_of_means`: the mean of ``mu(L)`` and ``mu(H)`` per axis), and the
    sizes ``(|L_y|, |H_y|, |L_z|, |H_z|)``; an axis whose smaller set holds fewer than
    ``min_nodes`` nodes is NaN. Fig. 6's sectors: ``H_z`` top-left + top-right, ``H_y``
    top-right + bottom-right, ``L_z`` bottom-right + bottom-left, ``L_y`` bottom-left + top-left
    (Fig. 6 draws y growing to the right; here y is left: the sets go by the inequalities)."""
    q = np.asarray(yz, dtype=np.float64).reshape(-1, 2)
    pv = np.asarray(p_yz, dtype=np.float64)
    c = mean_of_means(q, pv)
    n = (int((q[:, 0] < pv[0]).sum()), int((q[:, 0] > pv[0]).sum()),
         int((q[:, 1] < pv[1]).sum()), int((q[:, 1] > pv[1]).sum()))
    if min(n[0], n[1]) < min_nodes:
        c[0] = np.nan
    if min(n[2], n[3]) < min_nodes:
        c[1] = np.nan
    return c, n


# ------------------------------------------------------------------------------ navigator


TRAVEL_STEP_M = 0.25
"""The distance travelled (``mission_length_m``) is counted in steps of at least this [m]
(:class:`domain.poses.ProgressCounter`)."""


class NavigatorCore:
    """Algorithm 1 with the connectivity graph; one :meth:`step` per scan (pure, no clock).

    ``mission_length_m``: distance to cover [m] (the paper's ``T_l``, counted as the forward
    progress since the first scan: :class:`domain.poses.ProgressCounter`); ``inf`` flies until
    the tunnel ends.
    """

    def __init__(
        self,
        params: NavigatorParams | None = None,
        mount: SensorMount | None = None,
        mission_length_m: float = math.inf,
    ) -> None:
        self.params = params or NavigatorParams()
        self.mount = mount or SensorMount()
        self.mission_length_m = float(mission_length_m)
        self._progress = ProgressCounter(TRAVEL_STEP_M)
        self.scan_index = 0
        self._seq = 0
        self._last_good: Waypoint | None = None
        # graph (node arrays)
        self._pos = np.empty((0, 3))
        self._count = np.empty(0, np.int64)
        self._seen = np.empty(0, np.int64)
        self._seen_ns = np.empty(0, np.int64)
        self._yaw = np.empty(0)
        self._ids = np.empty(0, np.int64)
        self._next_id = 0
        self._active_id = -1
        self._scratch = _Scratch()
        # the paper method's structural nodes (clustered returns), world frame
        self._s_pos = np.empty((0, 3))
        self._s_count = np.empty(0, np.int64)
        self._s_seen = np.empty(0, np.int64)
        self._s_seen_ns = np.empty(0, np.int64)
        self._s_ids = np.empty(0, np.int64)
        self._paper_prior_y: float | None = None

    # -- public

    @property
    def travelled_m(self) -> float:
        """Forward progress since the first scan [m] (:class:`domain.poses.ProgressCounter`)."""
        return self._progress.distance_m

    @property
    def remaining_m(self) -> float:
        return max(0.0, self.mission_length_m - self.travelled_m)

    def step(self, inp: NavigatorInput) -> NavOutput:
        """Process one scan (see :class:`NavigatorInput`). The graph is updated from every scan
        that yields a valid cross-section."""
        t_ns, pose = inp.t_ns, inp.pose
        p = self.params
        self.scan_index += 1
        pos = np.asarray(pose.pos_w_m, dtype=np.float64)
        # forward progress in steps of >= TRAVEL_STEP_M (as the mission manager counts it):
        # the estimate's jitter while hovering (preflight, take-off, a hold) and its outliers
        # (UWB NLOS) must not add up to metres and end the mission early
        self._progress.update(pos, pose.q_wb)
        m, c, yaw = local_transform(self.mount, pose)
        speed = float(np.linalg.norm(pose.vel_w_mps))
        arr = np.asarray(inp.xyz_s_m)
        pts = select_window(arr.reshape(len(arr), -1) if arr.size else np.empty((0, 3)), m, c, p,
                            self._scratch)
        clearance = forward_clearance(pts, speed, p)
        if arr.size == 0:
            return self._hold(t_ns, pose, yaw, clearance, "empty scan")
        if len(pts) < p.min_points:
            return self._hold(t_ns, pose, yaw, clearance,
                              f"too few returns ({len(pts)} < {p.min_points})")
        if p.method is NavMethod.PAPER:
            return self._step_paper(t_ns, pose, pos, yaw, pts, clearance)
        sc = slab_centres(pts, p, self._axis_y_prior(pose, yaw), self._scratch)
        if not sc.valid.any():
            return self._hold(t_ns, pose, yaw, clearance, "degenerate cross-sections", slabs=sc)
        look = min(p.lookahead_m, self.remaining_m) if math.isfinite(self.remaining_m) else (
            p.lookahead_m)
        fit = _fit_at(sc, p, max(look, 0.0))
        self._update_graph(t_ns, sc, pos, yaw, fit)
        n_br = max((len(b) for b in sc.branches), default=0)
        r_wl = _rz(yaw)
        if fit is None:
            return self._hold(t_ns, pose, yaw, clearance, "no valid cross-section in fit window",
                              slabs=sc, status=NavStatus.BAD_SCAN)
        cl = np.array([look, fit[0], fit[1]])
        c_w = pos + r_wl @ cl
        if p.heading is HeadingMode.AXIS_TANGENT:
            cr = wrap_pi(yaw + math.atan(fit[2]))
        else:
            cr = wrap_pi(math.atan2(c_w[1] - pos[1], c_w[0] - pos[0])) if look > 0 else yaw
        status, reason = NavStatus.OK, ""
        ahead = sc.valid & (sc.x_m >= p.end_clearance_m)
        clear = clearance.clearance_m
        if self.remaining_m <= 0.0:
            status, reason = NavStatus.MISSION_COMPLETE, "mission length covered"
        elif not ahead.any():
            status = NavStatus.END_OF_TUNNEL
            reason = (f"wall ahead at {clear:.2f} m" if clear <= p.end_clearance_m
                      else "no cross-section ahead")
        elif clearance.stop or clear <= look + p.stop_margin_m:
            status, reason = NavStatus.OBSTACLE, f"obstacle ahead at {clear:.2f} m"
        self._seq += 1
        fresh = status in (NavStatus.OK, NavStatus.OBSTACLE)
        if fresh or self._last_good is None:
            wp = Waypoint(t_ns, self._seq, (float(c_w[0]), float(c_w[1]), float(c_w[2])), cr,
                          status is not NavStatus.OK)
        else:  # stop: keep the last good goal, flagged hold
            g = self._last_good
            wp = Waypoint(t_ns, self._seq, g.c_w_m, g.heading_rad, True)
        if fresh:
            self._last_good = wp
        return NavOutput(wp, status, reason, fresh, wrap_pi(wp.heading_rad - yaw), clearance,
                         (float(cl[0]), float(cl[1]), float(cl[2])), n_br, sc,
                         axis_offset(sc, p) if n_br <= 1 else None,
                         axis_direction(sc, p) if n_br <= 1 else None)

    def graph(self, t_ns: int) -> NavGraph:
        """The connectivity graph as a :class:`messages.navigation.NavGraph`: nodes, and the
        edges feasible for the airframe (length, heading change, climb)."""
        p = self.params
        nodes = tuple(
            GraphNode(int(i), (float(a), float(b), float(cc)), int(n), int(s))
            for i, (a, b, cc), n, s in zip(self._ids, self._pos, self._count, self._seen_ns,
                                           strict=True)
        )
        edges: list[GraphEdge] = []
        if len(self._pos) > 1:
            d = self._pos[None, :, :] - self._pos[:, None, :]
            horiz = np.hypot(d[..., 0], d[..., 1])
            length = np.linalg.norm(d, axis=2)
            bearing = np.arctan2(d[..., 1], d[..., 0])
            dh = np.abs(np.angle(np.exp(1j * (bearing - self._yaw[:, None]))))
            climb = np.arctan2(np.abs(d[..., 2]), horiz)
            ok = (length > 1e-6) & (length <= p.max_edge_length_m)
            ok &= (dh <= p.max_heading_change_rad) & (climb <= p.max_climb_rad)
            for a, b in zip(*np.nonzero(ok), strict=True):
                edges.append(GraphEdge(int(self._ids[a]), int(self._ids[b]), float(length[a, b])))
        if p.method is NavMethod.PAPER:  # the structural nodes too (no edges: they are walls)
            nodes += tuple(
                GraphNode(int(i), (float(a), float(b), float(cc)), int(n), int(s))
                for i, (a, b, cc), n, s in zip(self._s_ids, self._s_pos, self._s_count,
                                               self._s_seen_ns, strict=True))
        return NavGraph(t_ns, nodes, tuple(edges), self._active_id)

    @property
    def n_nodes(self) -> int:
        return len(self._ids)

    def node_array(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
        """``(ids (n,), positions (n, 3) [m, world], counts (n,))`` copies."""
        return self._ids.copy(), self._pos.copy(), self._count.copy()

    def structure_nodes(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
        """The paper method's structural nodes: ``(ids (n,), positions (n, 3) [m, world],
        counts (n,))`` copies (empty in adit's method)."""
        return self._s_ids.copy(), self._s_pos.copy(), self._s_count.copy()

    # -- the paper method

    def _step_paper(
        self,
        t_ns: int,
        pose: VehiclePose,
        pos: NDArray[np.float64],
        yaw: float,
        pts: LocalPoints,
        clearance: ClearanceResult,
    ) -> NavOutput:
        """Algorithm 1, one pass of its loop per scan (see "The paper method")."""
        p = self.params
        r_wl = _rz(yaw)
        xyz_l = np.column_stack([pts.x, pts.y, pts.z]).astype(np.float64)
        self._paper_update_structure(t_ns, pos, r_wl, pos + xyz_l @ r_wl.T)
        # The adit EKF's axis offset (polygon centroids), as in adit's method: both methods fly
        # on the same estimate, so a comparison is one of navigation alone.
        sc = slab_centres(pts, p, self._axis_y_prior(pose, yaw), self._scratch)
        # line 8: while P_x < T_l -- world x, the tunnel's axis measured from its portal
        if pos[0] >= self.mission_length_m:
            return self._hold(t_ns, pose, yaw, clearance,
                              f"P_x = {pos[0]:.2f} m >= T_l = {self.mission_length_m:g} m",
                              slabs=sc, status=NavStatus.MISSION_COMPLETE)
        cx = float(pos[0]) + p.lookahead_m  # line 9: C_x = P_x + 2
        nodes = self._s_pos[np.abs(self._s_pos[:, 0] - cx) <= p.paper_section_half_width_m]
        # Junction: "the path closest to the tunnel center" -- the lateral run (at the
        # vehicle's height) whose middle is nearest the last centre; its nodes only.
        band = nodes[np.abs(nodes[:, 2] - pos[2]) <= p.branch_band_m]
        runs = paper_branch_runs(band[:, 1], p.min_branch_width_m)
        origin_y = float(pos[1])
        if len(runs) > 1:
            prior = self._paper_prior_y if self._paper_prior_y is not None else origin_y
            lo, hi = runs[int(np.argmin([abs(0.5 * (a + b) - prior) for a, b in runs]))]
            v = p.paper_cluster_voxel_m
            nodes = nodes[(nodes[:, 1] >= lo - v) & (nodes[:, 1] <= hi + v)]
            if not lo < origin_y < hi:  # the vehicle is not in that path's section
                origin_y = 0.5 * (lo + hi)
        # lines 4-7 and 10-11 (Eq. 1) on the section's nodes
        c_yz, n = paper_centre(nodes[:, 1:], (origin_y, float(pos[2])), p.paper_min_sector_nodes)
        if not np.isfinite(c_yz).all():
            return self._hold(t_ns, pose, yaw, clearance,
                              f"Eq. 1: too few nodes at C_x = {cx:.1f} m (L_y, H_y, L_z, H_z = "
                              f"{n}; need {p.paper_min_sector_nodes})", slabs=sc)
        cy, cz = float(c_yz[0]), float(c_yz[1])
        heading = math.atan2(cy - pos[1], cx - pos[0])  # line 12 (Eq. 2): P'_yaw
        c_r = wrap_pi(heading - yaw)  # line 13
        self._paper_prior_y = cy
        c_w = np.array([cx, cy, cz])
        self._paper_add_centre(t_ns, c_w, heading)
        self._seq += 1
        wp = Waypoint(t_ns, self._seq, (cx, cy, cz), heading, False)  # line 14: move_uav
        self._last_good = wp
        cl = r_wl.T @ (c_w - pos)
        return NavOutput(wp, NavStatus.OK, "", True, c_r, clearance,
                         (float(cl[0]), float(cl[1]), float(cl[2])), max(len(runs), 1), sc,
                         axis_offset(sc, p) if len(runs) <= 1 else None)

    def _paper_update_structure(
        self,
        t_ns: int,
        pos: NDArray[np.float64],
        r_wl: NDArray[np.float64],
        xyz_w: NDArray[np.float64],
    ) -> None:
        """Merge one scan's clusters into the structural nodes, then prune (the paper: "when
        new nodes fall near existing ones, the position is merged ..., while outdated or
        inconsistent nodes are gradually pruned").

        Merge: a cluster centroid within ``merge_radius_m`` of a node moves it to the
        count-weighted mean (counts add); others become nodes. Prune: *outdated* -- behind the
        analysis window (local x < its start); *inconsistent* -- in view (in the window, inside
        the LiDAR's vertical field of view and range) but not re-observed for
        ``prune_age_scans`` scans. Nodes in the sensor's blind cones (the floor and roof next
        to the vehicle) are not in view and persist: that is where the section at ``C_x``
        gets its floor and roof from."""
        from scipy.spatial import cKDTree

        p = self.params
        si = self.scan_index
        cen, cnt = paper_clusters(xyz_w, p.paper_cluster_voxel_m)
        hit = np.zeros(len(cen), bool)
        if len(self._s_pos) and len(cen):
            d, j = cKDTree(self._s_pos).query(cen, distance_upper_bound=p.merge_radius_m)
            hit = np.isfinite(d)
            if hit.any():
                jj, nn = j[hit], cnt[hit]
                sum_p = self._s_pos * self._s_count[:, None]
                np.add.at(sum_p, jj, cen[hit] * nn[:, None])
                np.add.at(self._s_count, jj, nn)
                self._s_pos = sum_p / self._s_count[:, None]
                self._s_seen[jj] = si
                self._s_seen_ns[jj] = t_ns
        k = int((~hit).sum())
        if k:
            self._s_pos = np.vstack([self._s_pos, cen[~hit]])
            self._s_count = np.concatenate([self._s_count, cnt[~hit]])
            self._s_seen = np.concatenate([self._s_seen, np.full(k, si, np.int64)])
            self._s_seen_ns = np.concatenate([self._s_seen_ns, np.full(k, t_ns, np.int64)])
            self._s_ids = np.concatenate(
                [self._s_ids, np.arange(self._next_id, self._next_id + k, dtype=np.int64)])
            self._next_id += k
        if not len(self._s_ids):
            return
        d_l = (self._s_pos - pos) @ r_wl  # world -> local
        x0, x1 = window_x_range(p)
        behind = d_l[:, 0] < x0
        rng = np.linalg.norm(d_l, axis=1)
        elev = np.arctan2(d_l[:, 2], np.hypot(d_l[:, 0], d_l[:, 1]))
        in_view = ~behind & (d_l[:, 0] <= x1) & (np.abs(elev) <= p.paper_vfov_half_rad)
        in_view &= (rng >= p.min_range_m) & (rng <= p.max_range_m)
        drop = behind | (in_view & (si - self._s_seen >= p.prune_age_scans))
        extra = len(self._s_ids) - int(drop.sum()) - p.paper_max_nodes
        if extra > 0:
            order = np.argsort(self._s_seen, kind="stable")
            drop[order[~drop[order]][:extra]] = True
        if drop.any():
            keep = ~drop
            self._s_pos, self._s_count = self._s_pos[keep], self._s_count[keep]
            self._s_seen, self._s_seen_ns = self._s_seen[keep], self._s_seen_ns[keep]
            self._s_ids = self._s_ids[keep]

    def _paper_add_centre(self, t_ns: int, c_w: NDArray[np.float64], heading: float) -> None:
        """Insert the centre node ``(C_x, C_y, C_z)`` (the trajectory's node sequence, Fig. 5):
        merged into a centre node within ``merge_radius_m`` (count-weighted), else new; the
        ``max_nodes`` most recently seen are kept. It becomes the active node."""
        p = self.params
        si = self.scan_index
        if len(self._pos):
            d = np.linalg.norm(self._pos - c_w, axis=1)
            j = int(np.argmin(d))
            if d[j] <= p.merge_radius_m:
                n = float(self._count[j])
                self._pos[j] = (self._pos[j] * n + c_w) / (n + 1.0)
                self._yaw[j] = float(np.angle(n * np.exp(1j * self._yaw[j])
                                              + np.exp(1j * heading)))
                self._count[j] += 1
                self._seen[j], self._seen_ns[j] = si, t_ns
                self._active_id = int(self._ids[j])
                return
        self._pos = np.vstack([self._pos, c_w[None, :]])
        self._count = np.concatenate([self._count, [1]])
        self._seen = np.concatenate([self._seen, [si]])
        self._seen_ns = np.concatenate([self._seen_ns, [t_ns]])
        self._yaw = np.concatenate([self._yaw, [heading]])
        self._ids = np.concatenate([self._ids, [self._next_id]])
        self._active_id = self._next_id
        self._next_id += 1
        if len(self._ids) > p.max_nodes:
            keep = np.argsort(self._seen, kind="stable")[-p.max_nodes:]
            keep.sort()
            self._pos, self._count = self._pos[keep], self._count[keep]
            self._seen, self._seen_ns = self._seen[keep], self._seen_ns[keep]
            self._yaw, self._ids = self._yaw[keep], self._ids[keep]

    # -- internals

    def _axis_y_prior(self, pose: VehiclePose, yaw: float) -> float:
        """Lateral offset (local) of the last good waypoint: the centre to stay closest to."""
        if self._last_good is None:
            return 0.0
        d = np.asarray(self._last_good.c_w_m) - np.asarray(pose.pos_w_m)
        return float(-math.sin(yaw) * d[0] + math.cos(yaw) * d[1])

    def _hold(
        self,
        t_ns: int,
        pose: VehiclePose,
        yaw: float,
        clearance: ClearanceResult,
        reason: str,
        slabs: SlabCentres | None = None,
        status: NavStatus = NavStatus.BAD_SCAN,
    ) -> NavOutput:
        self._seq += 1
        if self._last_good is not None:
            g = self._last_good
            wp = Waypoint(t_ns, self._seq, g.c_w_m, g.heading_rad, True)
        else:
            wp = Waypoint(t_ns, self._seq, tuple(float(v) for v in pose.pos_w_m), yaw, True)
        return NavOutput(wp, status, reason, False, wrap_pi(wp.heading_rad - yaw),
                         clearance, None, 0, slabs)

    def _update_graph(
        self,
        t_ns: int,
        sc: SlabCentres,
        pos: NDArray[np.float64],
        yaw: float,
        fit: tuple[float, float, float] | None,
    ) -> None:
        p = self.params
        r_wl = _rz(yaw)
        si = self.scan_index
        # New centres: the chosen centre of each valid slab, and the other branches' centres.
        new: list[tuple[NDArray[np.float64], int, float]] = []
        for i in np.flatnonzero(sc.valid):
            slope = 0.0
            if fit is not None:
                slope = fit[2]
            ax_yaw = yaw + math.atan(slope)
            cl = np.array([sc.x_m[i], sc.y_m[i], sc.z_m[i]])
            new.append((pos + r_wl @ cl, int(sc.counts[i]), ax_yaw))
            for b in sc.branches[i]:
                if abs(b - sc.y_m[i]) > p.min_branch_width_m:
                    cb = np.array([sc.x_m[i], b, sc.z_m[i]])
                    new.append((pos + r_wl @ cb, max(1, int(sc.counts[i]) // 4),
                                yaw + math.atan2(b, max(sc.x_m[i], 1.0))))
        seen_now = np.zeros(len(self._ids), bool)
        if new:
            q = np.array([a for a, _, _ in new])
            n = np.array([b for _, b, _ in new], dtype=np.int64)
            ay = np.array([c for _, _, c in new])
            fresh = np.ones(len(q), bool)
            if len(self._ids):
                d = np.linalg.norm(q[:, None, :] - self._pos[None, :, :], axis=2)
                j = d.argmin(axis=1)
                hit = d[np.arange(len(q)), j] <= p.merge_radius_m
                fresh = ~hit
                if hit.any():
                    jj, nn = j[hit], n[hit].astype(np.float64)
                    sum_p = self._pos * self._count[:, None]
                    np.add.at(sum_p, jj, q[hit] * nn[:, None])
                    zy = self._count * np.exp(1j * self._yaw)
                    np.add.at(zy, jj, nn * np.exp(1j * ay[hit]))
                    np.add.at(self._count, jj, n[hit])
                    self._pos = sum_p / self._count[:, None]
                    self._yaw = np.angle(zy)
                    self._seen[jj] = si
                    self._seen_ns[jj] = t_ns
                    seen_now[jj] = True
            k = int(fresh.sum())
            if k:
                self._pos = np.vstack([self._pos, q[fresh]])
                self._count = np.concatenate([self._count, n[fresh]])
                self._seen = np.concatenate([self._seen, np.full(k, si, np.int64)])
                self._seen_ns = np.concatenate([self._seen_ns, np.full(k, t_ns, np.int64)])
                self._yaw = np.concatenate([self._yaw, ay[fresh]])
                self._ids = np.concatenate(
                    [self._ids, np.arange(self._next_id, self._next_id + k, dtype=np.int64)]
                )
                self._next_id += k
                seen_now = np.concatenate([seen_now, np.ones(k, bool)])
        # Prune: in view (inside the slab window) and stale or inconsistent.
        if len(self._ids):
            d_l = (self._pos - pos) @ r_wl  # world -> local
            # In view: within the span of this scan's valid cross-sections (not in the blind
            # zone under/over the sensor nor beyond the last section measured).
            xv = sc.x_m[sc.valid]
            half = 0.5 * p.slab_spacing_m
            in_view = (d_l[:, 0] >= xv.min() - half) & (d_l[:, 0] <= xv.max() + half)
            in_view &= np.abs(d_l[:, 1]) <= p.branch_max_y_m
            stale = in_view & (si - self._seen >= p.prune_age_scans)
            bad = np.zeros(len(self._ids), bool)
            if fit is not None:
                chain_y = np.interp(d_l[:, 0], sc.x_m[sc.valid], sc.y_m[sc.valid])
                chain_z = np.interp(d_l[:, 0], sc.x_m[sc.valid], sc.z_m[sc.valid])
                off = np.hypot(d_l[:, 1] - chain_y, d_l[:, 2] - chain_z)
                bad = in_view & ~seen_now & (off > p.max_chain_offset_m)
            drop = stale | bad
            if len(self._ids) - drop.sum() > p.max_nodes:
                order = np.argsort(self._seen, kind="stable")
                extra = len(self._ids) - drop.sum() - p.max_nodes
                drop[order[~drop[order]][:extra]] = True
            if drop.any():
                keep = ~drop
                self._pos, self._count = self._pos[keep], self._count[keep]
                self._seen, self._seen_ns = self._seen[keep], self._seen_ns[keep]
                self._yaw, self._ids = self._yaw[keep], self._ids[keep]
        # Active node: nearest to the lookahead point on the chain.
        if len(self._ids) and fit is not None:
            target = pos + r_wl @ np.array([p.lookahead_m, fit[0], fit[1]])
            self._active_id = int(self._ids[np.argmin(np.linalg.norm(self._pos - target,
                                                                      axis=1))])
