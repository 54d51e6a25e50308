"""The inspection's typed results: what ``report.json`` holds, and what the figures draw.

:class:`ReconstructionReport` is ``report.json`` (written by
:func:`services.runtime.results.write_json`: fields in order, enums as values, NaN as null);
each class's docstring lists its keys. :class:`FigureData` is the array data the figures need
(never written to ``report.json``). Both are built by :mod:`services.inspection.pipeline` and
read by :mod:`services.inspection.report`.

Units are in the key names (``_m``, ``_m2``, ``_pct``, ``_px``, ``_deg``, ``_s``); stations
[m] along the design centreline; "n/a" (a string) where a figure does not apply to the run
(no LiDAR scans), null where it could not be computed.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "REPORT_SCHEMA_VERSION",
    "CentringSeries",
    "CentringSummary",
    "ConfidenceArrays",
    "ConfidenceClass",
    "ConfidenceSummary",
    "DistanceStats",
    "Exports",
    "FigureData",
    "GapResult",
    "GroundTruthResult",
    "LidarRegistration",
    "PerImageResult",
    "PoseSource",
    "ReconstructionReport",
    "RunSummary",
    "ScaleUncertainty",
    "SelectionSummary",
    "StationResult",
    "Surfaces",
    "ThresholdScores",
    "TieBin",
    "TiePoints",
]

REPORT_SCHEMA_VERSION = 2
"""Version of the ``report.json`` layout (key ``schema_version``). It goes up when a key is
removed or renamed or changes its meaning or unit; new keys do not bump it. 2: ``area_error_pct``
(per station and its median) is the error against the **true as-built** section (simulation
only; it was against the design), the area against the design is ``area_vs_design_pct``;
``used_in_median`` became ``counted``, ``gaps_deg`` became ``gaps``, ``deviation_m`` became
``deviation_vs_design_m``; ``station_spacing_m`` / ``section_width_m`` moved into
``measurement_settings``."""

NA = "n/a"
"""A figure that does not apply to the run (e.g. the LiDAR's, in a run without scans)."""


class PoseSource(enum.StrEnum):
    """Where the camera poses (or the body poses for the LiDAR) come from."""

    CAMERA_POSE = "camera_pose"
    """The camera recorder's optical-frame pose at exposure."""
    STATE_ESTIMATE = "state_estimate"
    """The state estimate interpolated at the frame's stamp, through the camera mount."""
    SIM_TRUTH = "sim_truth"
    """The simulator's true pose: evaluation only, used when the run has neither of the above
    (flagged in the report)."""
    NONE = "none"


# ------------------------------------------------------------------------------ report.json


@dataclass(frozen=True)
class RunSummary:
    """``report.json`` ``run`` (and ``adit images --json``): ``run`` (the path read),
    ``images_total``, ``images_with_pose``, ``duration_s`` [s] (first to last frame),
    ``rate_hz`` (null for one frame), ``path_length_m`` [m] (along the posed camera centres),
    ``images_per_100m`` (null without a path), ``pose_source`` (:class:`PoseSource`),
    ``pose_source_is_ground_truth``, ``body_pose_source`` (the body poses that place the LiDAR
    scans: ``state_estimate``, else ``sim_truth``, else ``none``), ``intrinsics`` (``width``,
    ``height``, ``fx``, ``fy``, ``cx``, ``cy`` [px] and the distortion of the calibration, or
    null), ``world`` (the run config's world block as recorded, or null), ``design`` (where
    the design measured against comes from, in words; null: the run has none),
    ``lidar_scans``, ``skipped`` (unreadable parts of the recording)."""

    run: str
    images_total: int
    images_with_pose: int
    duration_s: float
    rate_hz: float | None
    path_length_m: float
    images_per_100m: float | None
    pose_source: PoseSource
    pose_source_is_ground_truth: bool
    body_pose_source: PoseSource
    intrinsics: Any
    world: Mapping[str, Any] | None
    design: str | None
    lidar_scans: int
    skipped: tuple[str, ...]


@dataclass(frozen=True)
class SelectionSummary:
    """``report.json`` ``selection``: ``count`` (images the selection kept), ``n_candidates``,
    ``threshold`` (minimum successive pair overlap), ``length_m`` [m] (candidate path),
    ``images_per_100m``, ``min_overlap``, ``median_overlap``, ``violations`` (successive
    pairs below the threshold), ``method`` (how overlaps were computed), ``count_used``
    (after ``--max-images``), ``indices`` (into the posed frames), ``successive_overlaps``
    (of the used images)."""

    count: int
    n_candidates: int
    threshold: float
    length_m: float
    images_per_100m: float | None
    min_overlap: float | None
    median_overlap: float | None
    violations: tuple[tuple[int, int], ...]
    method: str
    count_used: int
    indices: tuple[int, ...]
    successive_overlaps: tuple[float, ...]


@dataclass(frozen=True)
class LidarRegistration:
    """``report.json`` ``lidar_registration`` (null when the run has no LiDAR scans or the
    fit is off): ``status`` (``registered`` or ``not registered: why``), and for a fit:
    ``scale``, ``scale_change_pct``, ``rotation_deg``, ``translation_m`` (x, y, z),
    ``rms_m`` (point-to-plane residual), ``pairs``, ``iterations``, ``converged`` (null when
    not registered), ``last_step_scale_pct`` (the scale change of the last iteration: how far
    from settled a non-converged fit is), ``scale_sigma_pct`` (the scale's standard error
    from the spread of the scale fitted on along-track blocks of the cloud, see
    :mod:`services.inspection.register`)."""

    status: str
    scale: float | None = None
    scale_change_pct: float | None = None
    rotation_deg: float | None = None
    translation_m: tuple[float, ...] | None = None
    rms_m: float | None = None
    pairs: int | None = None
    iterations: int | None = None
    converged: bool | None = None
    last_step_scale_pct: float | None = None
    scale_sigma_pct: float | None = None


@dataclass(frozen=True)
class ScaleUncertainty:
    """``report.json`` ``scale``: where the metric scale of the measured surface comes from and
    how well it is known. ``source`` (``lidar``: the similarity fit to the LiDAR cloud;
    ``priors``: the SfM model's fit to the camera position priors only); ``sigma_pct``
    (standard uncertainty of that scale [%]: the LiDAR fit's ``scale_sigma_pct``, or the
    priors' ``prior_scale_sigma_pct``); ``area_sigma_pct`` (what it makes of an area: twice
    ``sigma_pct``); ``prior_scale_sigma_pct`` (along-track scale uncertainty from the priors:
    the SfM centres' along-track residual to their priors over the spread of their stations,
    ``rms / sqrt(sum (s - mean s)^2)``; independent errors assumed, a drift of the estimate is
    not in it); ``lidar_vs_prior_scale_pct`` (the LiDAR fit's scale change: how far the
    priors' scale was off; null without a fit); ``converged`` (the LiDAR fit's; null without
    one); ``ok`` (false when the scale cannot be trusted: the fit did not converge, or it
    failed; the ``warnings`` say why); ``area_pct_per_cm_lidar_range_offset`` (what a range
    offset of the LiDAR, which a similarity fit cannot tell from a scale, makes of an area per
    cm: ``2 x 1 cm / median range``; null without the LiDAR fit)."""

    source: str
    sigma_pct: float | None
    area_sigma_pct: float | None
    prior_scale_sigma_pct: float | None
    lidar_vs_prior_scale_pct: float | None
    converged: bool | None
    ok: bool
    area_pct_per_cm_lidar_range_offset: float | None = None


@dataclass(frozen=True)
class GapResult:
    """An unmeasured sector of a station: ``start_deg`` to ``end_deg`` (counter-clockwise
    about the design centroid, 0 = left, 90 = crown; may wrap through 0), ``length_m`` of
    design perimeter."""

    start_deg: float
    end_deg: float
    length_m: float


@dataclass(frozen=True)
class StationResult:
    """One cross-section station (``stations`` / ``stations_lidar`` rows).

    The measurement: ``station_m``, ``n_points`` (in the slab), ``measured`` (the station
    passed the gate of ``measurement_settings``: coverage and longest gap; otherwise it is
    *not measured* and has no area), ``not_measured_reason`` (null when measured),
    ``area_m2`` (null when not measured), ``design_area_m2``, ``area_vs_design_pct``
    (100 (A - A_design) / A_design: how the built section differs from its design, the
    finding; null when not measured), ``coverage`` (fraction of the design perimeter
    measured), ``coverage_by_sector`` (``left_wall``, ``crown``, ``right_wall``, ``floor``),
    ``complete`` (no gap), ``gaps`` (:class:`GapResult` rows: every unmeasured sector of at
    least ``gap_min_deg``; never filled with the design), ``longest_gap_m``,
    ``deviation_vs_design_m`` (signed normal deviation of the measured lining from the design,
    + overbreak, over the measured bins only: ``mean``, ``std``, ``rms``, ``min``, ``max``,
    ``p95_abs`` [m], ``max_overbreak_angle_deg``, ``max_underbreak_angle_deg``; empty when
    nothing was measured); ``in_flown_stretch`` (between the first and last registered
    camera), ``in_full_view`` (the whole design section was inside a registered camera's
    frame at least once; a forward camera never frames the first metres after take-off),
    ``counted`` (measured, in the flown stretch and in full view: counts in the statistics).

    The evaluation (simulation only, null without ground truth): ``true_area_m2`` (the
    as-built mesh's section, :func:`services.inspection.groundtruth.true_section_areas`),
    ``area_error_pct`` (100 (A - A_true) / A_true: adit's accuracy; null when not measured),
    ``true_area_vs_design_pct`` (the true deviation of the built section from its design)."""

    station_m: float
    n_points: int
    measured: bool
    not_measured_reason: str | None
    area_m2: float | None
    design_area_m2: float
    area_vs_design_pct: float | None
    coverage: float
    coverage_by_sector: Mapping[str, float]
    complete: bool
    gaps: tuple[GapResult, ...]
    longest_gap_m: float
    deviation_vs_design_m: Mapping[str, float]
    in_flown_stretch: bool
    in_full_view: bool
    counted: bool
    true_area_m2: float | None = None
    area_error_pct: float | None = None
    true_area_vs_design_pct: float | None = None


@dataclass(frozen=True)
class DistanceStats:
    """Distance statistics [m]: ``mean``, ``median``, ``p95``, ``rms``, ``max`` (null without
    points)."""

    mean: float | None = None
    median: float | None = None
    p95: float | None = None
    rms: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class ThresholdScores:
    """At one distance threshold: ``accuracy`` (fraction of the cloud within it of the true
    surface), ``completeness`` (fraction of the true surface samples within it of the
    cloud), ``fscore`` (their harmonic mean)."""

    accuracy: float
    completeness: float
    fscore: float


@dataclass(frozen=True)
class GroundTruthResult:
    """``groundtruth_dense`` / ``groundtruth_sparse``: a cloud against the true (as-built)
    mesh: ``n_points``, ``n_gt_samples`` (true-surface samples in the surveyed stretch),
    ``cloud_to_mesh_m`` and ``mesh_to_cloud_m`` (:class:`DistanceStats`), ``thresholds``
    (``"2cm"``, ``"5cm"``, ``"10cm"`` -> :class:`ThresholdScores`)."""

    n_points: int
    n_gt_samples: int
    cloud_to_mesh_m: DistanceStats
    mesh_to_cloud_m: DistanceStats
    thresholds: Mapping[str, ThresholdScores]


@dataclass(frozen=True)
class PerImageResult:
    """``per_image`` rows (registered images in flight order): ``name``,
    ``rms_reprojection_px`` (Eq. 5), ``n_tie_points``, ``prior_error_m`` (SfM centre to its
    position prior)."""

    name: str
    rms_reprojection_px: float | None
    n_tie_points: int
    prior_error_m: float | None


@dataclass(frozen=True)
class TieBin:
    """``tie_points_vs_distance`` rows: image pairs whose camera distance [m] is in
    ``[distance_lo_m, distance_hi_m]``: ``n_pairs``, ``validated`` (verified inlier matches),
    ``invalidated`` (raw matches rejected), ``validated_fraction``."""

    distance_lo_m: float
    distance_hi_m: float
    n_pairs: int
    validated: int
    invalidated: int
    validated_fraction: float


@dataclass(frozen=True)
class TiePoints:
    """Validated vs invalidated tie points per image pair: ``pairs`` (distance [m],
    validated, invalidated) and the distance ``bins``. Only the bins go into the report."""

    pairs: tuple[tuple[float, int, int], ...]
    bins: tuple[TieBin, ...]


@dataclass(frozen=True)
class ConfidenceClass:
    """One confidence class: ``count`` (sparse points), ``fraction``, ``gsd_median_mm``
    [mm/px] (null when empty)."""

    count: int
    fraction: float
    gsd_median_mm: float | None


@dataclass(frozen=True)
class ConfidenceSummary:
    """``report.json`` ``confidence``: ``rule`` (the class rule, in words), ``surface``
    (``sparse``), ``n_points``, ``classes`` (``low``, ``moderate``, ``high``,
    ``very high`` -> :class:`ConfidenceClass`)."""

    rule: str
    surface: str
    n_points: int
    classes: Mapping[str, ConfidenceClass]


@dataclass(frozen=True)
class CentringSummary:
    """``report.json`` ``centring``: the recorded camera centres' lateral offset from the
    ``reference`` (``centreline``: the design centreline; ``fitted line``: without a design):
    ``lateral_abs_median_m``, ``lateral_abs_max_m`` [m]."""

    reference: str
    lateral_abs_median_m: float | None
    lateral_abs_max_m: float | None


@dataclass(frozen=True)
class Surfaces:
    """``report.json`` ``surfaces``: which surface each group of figures comes from, in words
    (``sparse``, ``dense``, ``lidar``, ``poses``)."""

    sparse: str
    dense: str
    lidar: str
    poses: str


@dataclass(frozen=True)
class Exports:
    """``report.json`` ``exports``: paths of ``colmap_model``, ``sparse_ply``, ``dense_ply``,
    ``database`` (COLMAP), ``dense_lidar_scaled_ply`` (the dense cloud on the LiDAR's scale;
    null when not registered)."""

    colmap_model: str
    sparse_ply: str
    dense_ply: str | None
    database: str
    dense_lidar_scaled_ply: str | None = None


@dataclass(frozen=True)
class ReconstructionReport:
    """``report.json``. Keys, in this order:

    ``schema_version`` (:data:`REPORT_SCHEMA_VERSION`); ``run`` (:class:`RunSummary`);
    ``surfaces`` (:class:`Surfaces`); ``selection`` (:class:`SelectionSummary`);
    ``lidar_registration`` (:class:`LidarRegistration` or null); ``groundtruth_source`` (the
    ground-truth folder compared against, or null: then there is no ground-truth section and
    every ground-truth figure is null); ``groundtruth_stretch_m`` (station range [m] of the
    true surface samples, null without ground truth);

    images: ``images_total``, ``images_with_pose``, ``pose_source``,
    ``pose_source_is_ground_truth``, ``images_selected``, ``selection_threshold``,
    ``images_per_100m``, ``overlap_min``, ``overlap_median``;

    sparse model: ``registered_images``, ``points_sparse``, ``points_dense``,
    ``reproj_rms_px_median`` (median of the per-image RMS, Eq. 5), ``reproj_rms_px_all``,
    ``tie_points_per_image_median``, ``centre_rms_to_prior_m``, ``roll_fix_deg``,
    ``attitude_rms_deg``;

    ``warnings`` (what the reader must know before trusting a figure: a registration that
    did not converge or failed, a scale from the priors only, stations not measured);
    ``scale`` (:class:`ScaleUncertainty`);

    cross-sections (dense surface): ``design_area_m2`` (null without a design),
    ``measurement_settings`` (:class:`~services.inspection.sections.SectionSettings`: station
    spacing, slab width, the coverage gate, ...), ``measurement_settings_source``
    (``defaults`` or the settings file), ``stations`` (:class:`StationResult` rows),
    ``stations_counted`` (measured, in the flown stretch, in full view),
    ``stations_not_measured`` (in the flown stretch and in full view, failing the gate),
    ``stations_never_in_full_view`` (in the flown stretch, never whole in a camera's frame),
    ``coverage_min`` / ``coverage_median`` (over the stations of the flown stretch in full
    view, measured or not), ``coverage_by_sector_min`` (per sector,
    the same stations), the finding: ``area_vs_design_pct_median`` (median |area vs design|
    over the counted stations), ``deviation_vs_design_m_max_abs`` (the largest |deviation|
    of the measured lining from the design); the accuracy against the **true as-built**
    sections (simulation only, null without ground truth), over the counted stations:
    ``area_error_pct_median``, ``area_error_pct_p95``, ``area_error_pct_max`` (of |error|),
    ``area_error_pct_median_prior_scale`` (the same median before the LiDAR fit; "n/a"
    without one), ``flown_stretch_m`` (first / last registered camera station, null without
    a design), ``area_error_pct_median_lidar`` and ``stations_lidar`` (from the LiDAR scans;
    "n/a" without scans);

    ground truth (null without it): ``c2m_median_m``, ``c2m_p95_m`` (dense cloud to the true
    mesh [m]), ``fscore_2cm``, ``fscore_5cm``, ``fscore_10cm``, ``groundtruth_dense``,
    ``groundtruth_sparse`` (:class:`GroundTruthResult`);

    quality: ``per_image`` (:class:`PerImageResult` rows), ``tie_points_vs_distance``
    (:class:`TieBin` rows), ``confidence`` (:class:`ConfidenceSummary`), ``centring``
    (:class:`CentringSummary`);

    ``exports`` (:class:`Exports`), ``timings_s`` (stage -> seconds, ``sfm_steps`` -> the SfM
    steps' seconds), ``files`` (the written report files, relative to the output folder).
    """

    run: RunSummary
    surfaces: Surfaces
    selection: SelectionSummary
    lidar_registration: LidarRegistration | None
    groundtruth_source: str | None
    groundtruth_stretch_m: tuple[float, float] | None
    images_total: int
    images_with_pose: int
    pose_source: PoseSource
    pose_source_is_ground_truth: bool
    images_selected: int
    selection_threshold: float
    images_per_100m: float | None
    overlap_min: float | None
    overlap_median: float | None
    registered_images: int
    points_sparse: int
    points_dense: int
    reproj_rms_px_median: float | None
    reproj_rms_px_all: float | None
    tie_points_per_image_median: float | None
    centre_rms_to_prior_m: float | None
    roll_fix_deg: float | None
    attitude_rms_deg: float | None
    warnings: tuple[str, ...]
    scale: ScaleUncertainty | None
    design_area_m2: float | None
    measurement_settings: Mapping[str, Any]
    measurement_settings_source: str
    stations: tuple[StationResult, ...]
    stations_counted: int
    stations_not_measured: int
    stations_never_in_full_view: int
    coverage_min: float | None
    coverage_median: float | None
    coverage_by_sector_min: Mapping[str, float] | None
    area_vs_design_pct_median: float | None
    deviation_vs_design_m_max_abs: float | None
    area_error_pct_median: float | None
    area_error_pct_p95: float | None
    area_error_pct_max: float | None
    area_error_pct_median_prior_scale: float | Literal["n/a"] | None
    flown_stretch_m: tuple[float | None, float | None] | None
    area_error_pct_median_lidar: float | Literal["n/a"] | None
    stations_lidar: tuple[StationResult, ...] | Literal["n/a"]
    c2m_median_m: float | None
    c2m_p95_m: float | None
    fscore_2cm: float | None
    fscore_5cm: float | None
    fscore_10cm: float | None
    groundtruth_dense: GroundTruthResult | None
    groundtruth_sparse: GroundTruthResult | None
    per_image: tuple[PerImageResult, ...]
    tie_points_vs_distance: tuple[TieBin, ...]
    confidence: ConfidenceSummary
    centring: CentringSummary
    exports: Exports
    timings_s: Mapping[str, Any] = field(default_factory=dict)
    files: Mapping[str, str] = field(default_factory=dict)

    def json_fields(self) -> dict[str, Any]:
        """The fields, ``schema_version`` first (see :mod:`services.runtime.results`)."""
        return {"schema_version": REPORT_SCHEMA_VERSION,
                **{k: getattr(self, k) for k in self.__dataclass_fields__}}


# ------------------------------------------------------------------------------ figures


@dataclass(frozen=True)
class CentringSeries:
    """Camera centres against the ``reference`` (see :class:`CentringSummary`): station
    ``station_m``, lateral offset ``lateral_m`` (+ left; unsigned distance for a fitted line)
    and ``height_m`` (above the road; world z for a fitted line), each ``(N,)`` [m]."""

    station_m: NDArray[np.float64]
    lateral_m: NDArray[np.float64]
    height_m: NDArray[np.float64]
    reference: str


@dataclass(frozen=True)
class ConfidenceArrays:
    """Per sparse point ``(P,)``: class index ``klass`` (into
    :data:`~services.inspection.pipeline.CONFIDENCE_CLASSES`), ``gsd`` [m/px] (NaN when no
    camera sees it in front), ``track`` (images), ``angle`` [deg] (largest triangulation
    angle), ``error`` [px] (mean reprojection error)."""

    klass: NDArray[np.int64]
    gsd: NDArray[np.float64]
    track: NDArray[np.int64]
    angle: NDArray[np.float64]
    error: NDArray[np.float64]


@dataclass(frozen=True)
class FigureData:
    """What the figures draw (not written to ``report.json``): the recorded poses'
    ``centring`` and the SfM centres' ``centring_sfm`` (:class:`CentringSeries`), the dense and
    LiDAR ``sections`` / ``lidar_sections`` (:class:`~services.inspection.sections.
    SectionMeasurement`), the sparse points' ``confidence`` (:class:`ConfidenceArrays`), the
    ``tie_bins``, ``per_image`` (name -> :class:`~services.inspection.reconstruct.ImageStats`)
    and the ``registered`` image names in flight order, and the ``dense_points (N, 3)`` [m]."""

    centring: CentringSeries
    centring_sfm: CentringSeries
    sections: tuple[Any, ...]
    lidar_sections: tuple[Any, ...]
    confidence: ConfidenceArrays
    tie_bins: tuple[TieBin, ...]
    per_image: Mapping[str, Any]
    registered: tuple[str, ...]
    dense_points: NDArray[np.float64]
