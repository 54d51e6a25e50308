"""Cross-section measurement from point clouds (services.inspection.sections)."""

from __future__ import annotations

import numpy as np
import pytest

from domain.profiles import DESIGN_AREA_M2, highway_profile, polyline_cumulative_length
from services.inspection.sections import (
    SectionSettings,
    design_radius,
    measure_section,
    measure_sections,
    sections_summary,
)
from sim.worlds.tunnel import highway_tunnel

PROFILE = highway_profile()


def surface_samples(n, noise=0.01, seed=0):
    """``n`` points uniform by arc length on the highway profile (floor included), with
    Gaussian noise along the normal; also returns their angles about the centroid [deg]."""
    rng = np.random.default_rng(seed)
    p = PROFILE.points
    cum = polyline_cumulative_length(p)
    closed = np.vstack([p, p[:1]])
    t = rng.random(n) * cum[-1]
    yz = np.column_stack([np.interp(t, cum, closed[:, 0]), np.interp(t, cum, closed[:, 1])])
    edge = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(p) - 1)
    nrm = PROFILE.inward_normals()[edge]
    yz = yz + rng.normal(0.0, noise, n)[:, None] * nrm
    rel = yz - PROFILE.centroid
    ang = np.rad2deg(np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * np.pi))
    return yz, nrm, ang


# a gate that lets the sparse cloud through (its empty bins are interpolated from measured ones)
LENIENT = SectionSettings(min_coverage=0.5, max_gap_m=3.0, gap_min_deg=11.0)  # the old "> 10 deg"


@pytest.mark.parametrize(("n", "min_coverage"), [(1500, 0.6), (5000, 0.97), (50000, 0.999)])
def test_area_of_design_cloud_within_0p1_percent(n, min_coverage):
    yz, _, _ = surface_samples(n, seed=n)
    m = measure_section(yz, PROFILE, settings=LENIENT)
    assert m.design_area == pytest.approx(DESIGN_AREA_M2)
    assert m.area_measured and m.not_measured_reason is None
    assert abs(m.area_vs_design_pct) < 0.1
    assert m.area == pytest.approx(70.72, rel=1e-3)
    assert m.complete  # sparse clouds leave empty 1-deg bins, filled by interpolation
    assert m.coverage > min_coverage
    assert abs(m.stats["mean"]) < 0.005 and m.stats["p95_abs"] < 0.03
    # with the default gate (95 % of the perimeter) the sparse cloud is not measured
    d = measure_section(yz, PROFILE)
    assert d.area_measured == (m.coverage >= 0.95 and d.longest_gap_m <= 1.0)
    if not d.area_measured:
        assert np.isnan(d.area) and "coverage" in d.not_measured_reason
        assert d.to_dict()["area_m2"] is None and d.to_dict()["measured"] is False


def test_world_cloud_sections_every_5m():
    tun = highway_tunnel(50.0, curve_radius=400.0, curve_start=10.0, grade=0.02)
    rng = np.random.default_rng(3)
    yz, _, _ = surface_samples(300_000, seed=4)
    s = rng.uniform(0.0, 50.0, len(yz))
    pts = tun.centreline.section_to_world(s, yz)
    cfg = SectionSettings(station_spacing_m=5.0, slab_width_m=0.5)
    res = measure_sections(pts, tun, None, settings=cfg)
    assert [m.station for m in res] == pytest.approx(np.arange(5.0, 46.0, 5.0))
    for m in res:
        assert m.n_points > 2500
        assert m.area_measured
        assert abs(m.area_vs_design_pct) < 0.1
        assert m.coverage > 0.95
        assert min(m.coverage_by_sector.values()) > 0.8  # ~3000 points: a few empty bins
    summ = sections_summary(res)
    assert summ["n_sections"] == 9 and summ["n_measured"] == 9
    # a sparse slab leaves a few short unmeasured runs: reported, none longer than 0.3 m
    assert summ["n_incomplete"] == sum(bool(m.gaps) for m in res)
    assert max(m.longest_gap_m for m in res) < 0.3
    assert summ["area_vs_design_pct_max_abs"] < 0.1
    # the same with the centreline and a Profile explicitly
    res2 = measure_sections(pts, tun.centreline, PROFILE, stations=[20.0], settings=cfg)
    assert res2[0].area == pytest.approx(res[3].area)


def test_overbreak_bump_at_the_right_angle():
    yz, nrm, ang = surface_samples(40_000, seed=7)
    bump = np.abs(ang - 60.0) < 6.0
    yz[bump] -= 0.10 * nrm[bump]  # inward normals: minus = outwards
    m = measure_section(yz, PROFILE)
    at = np.abs(m.angles_deg - 60.0) < 4.0
    assert np.all(np.abs(m.deviation[at] - 0.10) < 0.02)
    assert 54.0 <= m.stats["max_overbreak_angle_deg"] <= 66.0
    assert m.stats["max"] == pytest.approx(0.10, abs=0.02)
    far = np.abs(m.angles_deg - 60.0) > 10.0
    assert np.nanmax(np.abs(m.deviation[far])) < 0.03
    assert m.area > PROFILE.area  # overbreak adds area
    # underbreak is negative
    yz2, nrm2, ang2 = surface_samples(40_000, seed=8)
    dent = np.abs(ang2 - 200.0) < 6.0
    yz2[dent] += 0.10 * nrm2[dent]
    m2 = measure_section(yz2, PROFILE)
    assert m2.stats["min"] == pytest.approx(-0.10, abs=0.02)
    assert 194.0 <= m2.stats["max_underbreak_angle_deg"] <= 206.0


def test_missing_crown_is_reported_and_never_filled_with_the_design():
    yz, _, ang = surface_samples(30_000, seed=9)
    keep = np.abs(ang - 90.0) > 20.0
    m = measure_section(yz[keep], PROFILE)
    assert not m.complete
    assert len(m.gaps) == 1
    g = m.gaps[0]
    assert 69.0 <= g.start_deg <= 71.0 and 109.0 <= g.end_deg <= 111.0
    # the crown arc between 70 and 110 deg about the centroid is ~12 % of the perimeter
    d = PROFILE.centroid
    arc = design_radius(PROFILE, d, np.deg2rad(np.arange(70.5, 110, 1.0)))
    frac = (arc * np.deg2rad(1.0)).sum() / PROFILE.perimeter
    assert g.length_m == pytest.approx(frac * PROFILE.perimeter, rel=0.05)
    assert m.coverage == pytest.approx(1.0 - frac, abs=0.03)
    assert m.coverage_by_sector["crown"] < 0.6 < m.coverage_by_sector["floor"]
    assert not np.any(m.measured[(m.angles_deg > 71) & (m.angles_deg < 109)])
    # 12 % of the perimeter missing: below the gate, so no area at all (not the design's)
    assert not m.area_measured and np.isnan(m.area)
    assert "coverage" in m.not_measured_reason
    row = m.to_dict()
    assert row["measured"] is False and row["area_m2"] is None
    assert row["area_vs_design_pct"] is None
    assert row["gaps"] == [{"start_deg": g.start_deg, "end_deg": g.end_deg,
                            "length_m": round(g.length_m, 3)}]
    # the gap's bins are interpolated between the measured ends, not the design's radius
    gap = (m.angles_deg > 71) & (m.angles_deg < 109)
    i0 = int(g.start_deg) - 1  # the measured bins either side of the gap
    i1 = int(g.end_deg) % 360
    ends = m.radius[[i0, i1]]
    assert np.all(np.isfinite(ends)) and not m.measured[i0 + 1] and not m.measured[i1 - 1]
    assert np.all((m.radius_filled[gap] >= ends.min() - 1e-9)
                  & (m.radius_filled[gap] <= ends.max() + 1e-9))
    assert np.abs(m.radius_filled[gap] - m.design_radius[gap]).max() > 0.08  # crown: 3.94 m
    # a gate that admits the gap gives the interpolated area, not the design's
    lax = measure_section(yz[keep], PROFILE, settings=SectionSettings(min_coverage=0.8,
                                                                       max_gap_m=5.0))
    assert lax.area_measured and lax.area > PROFILE.area + 0.15  # the chord over the crown


def test_known_as_built_deviation_and_gap_area_uses_no_design_point():
    """A built section 6 cm outside the design all round (its true area known exactly) with a
    6 deg gap in the crown: the measured area is the built one, and the gap is reported."""
    from domain.profiles import Profile, polygon_area

    # offset each vertex outwards along the mean of its two edges' normals
    nrm = PROFILE.inward_normals()
    vn = nrm + np.roll(nrm, 1, axis=0)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    built = Profile(PROFILE.points - 0.06 * vn)
    true_area = polygon_area(built.points)
    assert true_area - PROFILE.area > 1.5  # ~ perimeter x 6 cm
    rng = np.random.default_rng(21)
    bp = built.points
    cum = polyline_cumulative_length(bp)
    closed = np.vstack([bp, bp[:1]])
    t = rng.random(60_000) * cum[-1]
    yz = np.column_stack([np.interp(t, cum, closed[:, 0]), np.interp(t, cum, closed[:, 1])])
    yz += rng.normal(0.0, 0.005, yz.shape)
    rel = yz - PROFILE.centroid
    ang = np.rad2deg(np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * np.pi))
    keep = np.abs(ang - 90.0) > 3.0
    m = measure_section(yz[keep], PROFILE)
    assert m.area_measured and m.coverage > 0.95
    assert len(m.gaps) == 1 and 86.0 <= m.gaps[0].start_deg <= 88.0
    assert m.gaps[0].length_m == pytest.approx(np.deg2rad(6.0) * 3.94, abs=0.03)  # crown arc
    # the area is the built section's (a design-filled crown would lose ~0.06 m x 0.41 m)
    assert m.area == pytest.approx(true_area, abs=0.02)
    assert m.area_vs_design_pct == pytest.approx(100 * (true_area / PROFILE.area - 1), abs=0.03)
    assert m.stats["mean"] == pytest.approx(0.06, abs=0.005)
    gap = (m.angles_deg > 88) & (m.angles_deg < 92)
    assert np.all(m.radius_filled[gap] > m.design_radius[gap] + 0.05)


def test_small_gap_filled_and_outliers_rejected():
    yz, _, ang = surface_samples(30_000, seed=10)
    keep = np.abs(ang - 150.0) > 3.0  # a 6 deg hole: filled by interpolation
    rng = np.random.default_rng(11)
    junk = PROFILE.centroid + rng.uniform(-2.5, 2.5, (1000, 2))  # stuff inside the tunnel
    cable = np.column_stack([np.full(200, 5.2), np.full(200, 4.0)]) + rng.normal(0, 0.01, (200, 2))
    m = measure_section(np.vstack([yz[keep], junk, cable]), PROFILE)
    assert len(m.gaps) == 1 and m.coverage < 0.99  # the hole is a (reported) gap
    assert m.area_measured and abs(m.area_vs_design_pct) < 0.1


def test_design_radius_and_empty_section():
    c = PROFILE.centroid
    r = design_radius(PROFILE, c, np.deg2rad([0.0, 90.0, 270.0]))
    assert r[1] == pytest.approx(7.0 - c[1], abs=1e-6)
    assert r[2] == pytest.approx(c[1], abs=1e-9)
    # at the centroid height the ray meets the arch (springline 1.85 m < centroid 3.06 m)
    h = 7.0 - 5.1492
    assert r[0] == pytest.approx(6.0 * np.sqrt(1 - ((c[1] - h) / (7.0 - h)) ** 2), abs=0.01)
    m = measure_section(np.zeros((0, 2)), PROFILE)
    assert m.coverage == 0.0 and not m.complete and np.isnan(m.area)
    assert not m.area_measured and m.not_measured_reason == "no point measured"
    with pytest.raises(ValueError, match="min_coverage"):
        SectionSettings(min_coverage=1.5)
    with pytest.raises(ValueError,
                       match=r"inspection.toml: unknown section setting\(s\) slab_widht"):
        SectionSettings.from_mapping({"slab_widht": 1.0}, "inspection.toml")
    assert SectionSettings.from_mapping({"slab_width_m": 0.5}).slab_width_m == 0.5


def test_settings_from_a_file(tmp_path):
    from services.inspection.sections import settings_from_file

    f = tmp_path / "s.toml"
    f.write_text("[sections]\nslab_width_m = 0.5\nmin_coverage = 0.9\n")
    cfg = settings_from_file(f)
    assert cfg.slab_width_m == 0.5 and cfg.min_coverage == 0.9
    assert cfg.station_spacing_m == SectionSettings().station_spacing_m  # the rest: defaults
    f.write_text("[sections]\nmin_coverag = 0.9\n")
    with pytest.raises(ValueError, match=r"s.toml \[sections\]: unknown section setting"):
        settings_from_file(f)
    f.write_text("[other]\n")
    with pytest.raises(ValueError, match="no \\[sections\\] table"):
        settings_from_file(f)
    with pytest.raises(ValueError, match="cannot read"):
        settings_from_file(tmp_path / "nope.toml")
