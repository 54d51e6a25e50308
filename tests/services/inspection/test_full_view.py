"""Which stations a camera ever framed whole (services.inspection.pipeline.
stations_in_full_view): a forward camera taking off at the portal never frames the first
metres, so their coverage cannot count against the flight."""

from __future__ import annotations

import numpy as np
import pytest

from domain.camera import Intrinsics
from domain.design import highway_design
from messages.rotation import matrix_to_quat
from services.inspection.design import RunDesign
from services.inspection.pipeline import Frame, stations_in_full_view


def test_a_forward_camera_frames_a_station_whole_only_from_far_enough() -> None:
    d = highway_design(80.0)
    design = RunDesign(d.centreline, d.profiles, "built-in highway design")
    k = Intrinsics.from_hfov(640, 360, 69.0)
    # optical frame looking along +x (world): x_opt = -y_w, y_opt = -z_w, z_opt = x_w
    r = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    q = matrix_to_quat(r)
    frames = [Frame(i, b"", "jpeg", np.array([x, 0.0, 3.5]), np.asarray(q))
              for i, x in enumerate(np.arange(2.0, 30.0, 0.5))]
    seen = stations_in_full_view([5.0, 10.0, 15.0, 20.0, 40.0, 45.0], design, frames, k)
    # the crown is 3.5 m above the camera, the half vertical FoV ~21 deg: ~9-10 m ahead
    assert seen == {15.0, 20.0, 40.0, 45.0}  # ahead of the last camera too (not its job)
    assert stations_in_full_view([20.0], design, [], k) == set()


def test_stations_never_in_view_are_listed_not_counted() -> None:
    """A station no camera framed whole is neither counted nor in the coverage statistics;
    the error against the truth is over the counted stations only."""
    from domain.profiles import highway_profile
    from services.inspection.pipeline import _sections_block
    from services.inspection.sections import measure_section
    from tests.services.inspection.test_sections import surface_samples

    yz, _, _ = surface_samples(40_000, seed=1)
    secs = [measure_section(yz, highway_profile(), station=s) for s in (5.0, 10.0, 15.0)]
    truth = {5.0: 70.0, 10.0: 70.8, 15.0: 70.6}
    b = _sections_block(secs, (0.0, 20.0), truth, {10.0, 15.0})
    assert b.counted == 2 and b.never_in_view == 1
    rows = {r.station_m: r for r in b.rows}
    assert not rows[5.0].in_full_view and not rows[5.0].counted
    assert rows[5.0].in_flown_stretch and rows[5.0].area_error_pct is not None  # still listed
    errs = [abs(rows[s].area_error_pct) for s in (10.0, 15.0)]
    assert b.error[0] == pytest.approx(np.median(errs), abs=1e-4)  # rows are rounded
    assert b.error[2] == pytest.approx(max(errs), abs=1e-4)
    assert b.error[2] < abs(rows[5.0].area_error_pct)  # the 70.0 "truth" is not in them
