"""Tunnel measurements on synthetic point clouds of known geometry (no simulator needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tunnelbot.recon.debris import PileGrid, debris_piles, match_debris, volume_from_depth
from tunnelbot.recon.errors import ReconError
from tunnelbot.recon.floor import Plane, fit_floor
from tunnelbot.recon.measure import measure_tunnel
from tunnelbot.recon.sections import cross_sections

W, WALL_H, RISE = 4.0, 2.0, 1.0  # arch: vertical walls to 2 m, half-elliptic roof of 1 m rise
AREA = W * WALL_H + math.pi * (W / 2) * RISE / 2


def arch_tunnel(length=10.0, density=4000, rng=None, cone=None, tilt=0.0):
    """Points on an arched tunnel along +x (floor z=0), optionally with a cone on the floor."""
    rng = rng or np.random.default_rng(0)
    a = W / 2
    per = 2 * WALL_H + math.pi * math.sqrt((a * a + RISE * RISE) / 2)  # ellipse perimeter approx
    n_wall = int(length * per * density)
    t = rng.uniform(0, per, n_wall)
    x = rng.uniform(0, length, n_wall)
    y = np.empty(n_wall)
    z = np.empty(n_wall)
    left = t < WALL_H
    y[left], z[left] = a, t[left]
    right = (t >= WALL_H) & (t < 2 * WALL_H)
    y[right], z[right] = -a, t[right] - WALL_H
    roof = t >= 2 * WALL_H
    ph = rng.uniform(0, math.pi, roof.sum())
    y[roof], z[roof] = a * np.cos(ph), WALL_H + RISE * np.sin(ph)
    n_floor = int(length * W * density)
    fx, fy = rng.uniform(0, length, n_floor), rng.uniform(-a, a, n_floor)
    fz = np.zeros(n_floor)
    if cone is not None:
        cx, cy, r, h = cone
        d = np.hypot(fx - cx, fy - cy)
        fz = np.where(d < r, h * (1 - d / r), 0.0)
    pts = np.column_stack([np.concatenate([x, fx]), np.concatenate([y, fy]), np.concatenate([z, fz])])
    if tilt:
        c, s = math.cos(tilt), math.sin(tilt)
        pts = pts @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]]).T  # a climbing roadway
    return pts


def test_floor_plane_is_found_not_the_roof():
    pts = arch_tunnel(tilt=0.1)
    floor = fit_floor(pts)
    assert floor.normal @ np.array([-math.sin(0.1), 0, math.cos(0.1)]) > math.cos(np.deg2rad(0.5))
    assert abs(floor.offset) < 0.01


def test_cross_section_of_an_arched_tunnel():
    pts = arch_tunnel(density=2500, rng=np.random.default_rng(1))
    pts += np.random.default_rng(2).normal(scale=0.005, size=pts.shape)  # 5 mm map noise
    m = measure_tunnel(pts)
    secs = [s for s in m.sections if 1.0 <= s.s <= m.line.length - 1.0]
    assert len(secs) >= 6
    for s in secs:
        assert s.area_m2 == pytest.approx(AREA, rel=0.02)
        assert s.width_m == pytest.approx(W, abs=0.03)
        assert s.height_m == pytest.approx(WALL_H + RISE, abs=0.03)
    assert m.line.length == pytest.approx(10.0, abs=0.3)
    assert abs(m.line.tangent[:, 0]).min() > 0.999


@pytest.mark.slow
def test_volume_of_a_cone_pile_on_the_floor():
    r, h = 0.6, 0.4
    true = math.pi * r * r * h / 3
    pts = arch_tunnel(cone=(5.0, 0.5, r, h), density=6000, rng=np.random.default_rng(3))
    pts += np.random.default_rng(4).normal(scale=0.003, size=pts.shape)
    m = measure_tunnel(pts)
    assert len(m.objects) == 1
    obj = m.objects[0]
    assert obj.volume_m3 == pytest.approx(true, rel=0.05)
    assert obj.centre[0] == pytest.approx(5.0, abs=0.05) and obj.centre[1] == pytest.approx(0.5, abs=0.05)
    assert obj.max_height_m == pytest.approx(h, abs=0.05)


def test_per_frame_volume_from_a_depth_map():
    """A camera 2 m above the floor looking straight down at a paraboloid pile (the 001 setting)."""
    fx = fy = 365.0
    w, hgt = 512, 424
    cx, cy = 256.0, 212.0
    r, h = 0.5, 0.3
    true = math.pi * r * r * h / 2  # paraboloid: half the cylinder
    u, v = np.meshgrid(np.arange(w), np.arange(hgt))
    # camera optical z points down at the floor: a floor point at depth 2 has height 2 - z
    z = np.full((hgt, w), 2.0)
    for _ in range(5):  # fixed point: depth where the ray meets the pile surface
        X, Y = (u - cx) / fx * z, (v - cy) / fy * z
        d2 = X**2 + Y**2
        z = 2.0 - np.where(d2 < r * r, h * (1 - d2 / (r * r)), 0.0)
    floor = Plane(normal=np.array([0.0, 0.0, -1.0]), offset=2.0)  # height = 2 - z
    objs = volume_from_depth(z.astype(np.float32), fx, fy, cx, cy, floor)
    assert len(objs) == 1
    assert objs[0].volume_m3 == pytest.approx(true, rel=0.05)


def test_clearance_sees_a_low_beam_and_a_prop():
    pts = arch_tunnel(rng=np.random.default_rng(5))
    rng = np.random.default_rng(6)
    beam = np.column_stack([rng.uniform(4.9, 5.1, 4000), rng.uniform(-2, 2, 4000), np.full(4000, 2.2)])
    prop = np.column_stack(
        [7.0 + 0.05 * np.cos(t := rng.uniform(0, 6.3, 3000)), -1.5 + 0.05 * np.sin(t), rng.uniform(0, 2.2, 3000)]
    )
    m = measure_tunnel(np.vstack([pts, beam, prop]))
    summ = m.clearance.summary()
    assert summ["overhead"]["min_m"] == pytest.approx(2.2, abs=0.02)
    assert summ["overhead"]["at_s_m"] == pytest.approx(5.0 - m.line.xyz[0, 0], abs=0.3)
    assert summ["right"]["min_m"] == pytest.approx(1.45, abs=0.05)
    assert summ["left"]["min_m"] == pytest.approx(2.0, abs=0.05)


def test_measurements_serialise_and_bad_input_is_clear():
    import json

    m = measure_tunnel(arch_tunnel(length=4.0, density=2000))
    json.dumps(m.to_dict())
    with pytest.raises(ReconError, match=r"\(N, 3\)"):
        measure_tunnel(np.zeros((10, 2)))
    with pytest.raises(ReconError, match="up"):
        fit_floor(arch_tunnel(length=4.0, density=500), up=(1.0, 0.0, 0.0))


@pytest.mark.slow
def test_pile_on_a_bumpy_floor_is_measured_against_the_floor_under_it():
    """The floor's 1 cm bumps continue under the pile; the volume is within 3σ of the truth and σ is reported."""
    r, h = 0.6, 0.3
    true = math.pi * r * r * h / 3
    rng = np.random.default_rng(11)
    k = rng.uniform(2 * math.pi / 2.0, 2 * math.pi / 0.3, 24) * np.exp(1j * rng.uniform(0, 2 * math.pi, 24))
    ph = rng.uniform(0, 2 * math.pi, 24)

    def bumps(x, y):
        return 0.01 * np.sqrt(2 / 24) * np.cos(np.outer(x, k.real) + np.outer(y, k.imag) + ph).sum(axis=1)

    pts = arch_tunnel(cone=(5.0, 0.5, r, h), density=4000, rng=np.random.default_rng(12))
    floor = pts[:, 2] < 0.5  # floor and cone points (walls start at z = 0 too, but bumps there do no harm)
    pts[floor, 2] += bumps(pts[floor, 0], pts[floor, 1])
    m = measure_tunnel(pts)
    (obj,) = m.objects
    assert obj.volume_sigma_m3 is not None and 0 < obj.volume_sigma_m3 < 0.15 * true
    assert abs(obj.volume_m3 - true) < 3 * obj.volume_sigma_m3
    plane = debris_piles(pts, m.floor, floor_method="plane")[0]
    assert plane.volume_sigma_m3 is not None and plane.volume_sigma_m3 > obj.volume_sigma_m3  # kriging is tighter


def _station_near(m, x):
    return min(m.sections, key=lambda s: abs(s.centre[0] - x))


def test_a_hole_in_the_slab_is_bridged_not_measured_as_the_beam_in_front_of_it():
    """A fused map misses the roof right behind a support beam: the area still reaches the rock."""
    pts = arch_tunnel(density=2500, rng=np.random.default_rng(21))
    hole = (np.abs(pts[:, 0] - 5.0) < 0.2) & (pts[:, 2] > 2.3)  # no roof seen over 0.4 m
    rng = np.random.default_rng(22)
    beam = np.column_stack([rng.uniform(4.9, 5.1, 6000), rng.uniform(-2, 2, 6000), rng.uniform(2.1, 2.3, 6000)])
    pts = np.vstack([pts[~hole], beam])
    m = measure_tunnel(pts)
    sec = _station_near(m, 5.0)
    assert abs(sec.centre[0] - 5.0) < 0.35
    assert sec.area_m2 == pytest.approx(AREA, rel=0.02)
    assert sec.height_m == pytest.approx(WALL_H + RISE, abs=0.05)
    assert sec.coverage < 0.9  # and it says the slab did not see all of it
    full = [s for s in m.sections if abs(s.centre[0] - 5.0) > 0.8 and 1.0 <= s.s <= m.line.length - 1.0]
    assert min(s.coverage for s in full) > 0.95
    # without the window along the axis the slab alone cannot tell the rock
    thin = cross_sections(pts, m.floor, m.line, thickness=0.05, window=0.025)
    assert abs(min(thin, key=lambda s: abs(s.centre[0] - 5.0)).area_m2 / AREA - 1) > 0.05


@pytest.mark.slow
def test_excavated_and_clear_area_of_a_section_through_a_pile():
    r, h = 0.6, 0.4
    pts = arch_tunnel(cone=(5.0, 0.5, r, h), density=4000, rng=np.random.default_rng(23))
    m = measure_tunnel(pts)
    sec = _station_near(m, 5.0)
    d = abs(sec.centre[0] - 5.0)  # the station's plane misses the apex by d: the cut is a hyperbola
    y = np.linspace(-r, r, 20001)
    cut = float(np.trapezoid(np.clip(h * (1 - np.hypot(d, y) / r), 0, None), y))
    assert sec.area_m2 == pytest.approx(AREA, rel=0.02)
    assert AREA - sec.clear_area_m2 == pytest.approx(cut, rel=0.2)


@pytest.mark.slow
def test_a_floor_bump_is_not_an_object():
    pts = arch_tunnel(cone=(5.0, 0.5, 0.5, 0.04), density=3000, rng=np.random.default_rng(24))
    assert measure_tunnel(pts).objects == []


@pytest.mark.parametrize("face_x", [6.3, 7.0])
def test_a_stop_and_scan_path_of_few_poses_is_carried_on_over_the_map_ahead_but_not_into_the_face(face_x):
    """Three stops at x = 1, 2, 3 m looking ahead at a map that ends at a face."""
    pts = arch_tunnel(length=face_x, density=2500, rng=np.random.default_rng(5))
    yy, zz = np.meshgrid(np.linspace(-W / 2, W / 2, 80), np.linspace(0, WALL_H, 40))
    face = np.column_stack([np.full(yy.size, face_x), yy.ravel(), zz.ravel()])  # the heading's face
    path = np.array([[1.0, 0.0, 0.5], [2.0, 0.0, 0.5], [3.0, 0.0, 0.5]])
    m = measure_tunnel(np.vstack([pts, face]), path=path)
    xs = [s.centre[0] for s in m.sections]
    assert m.line.xyz[0][0] == pytest.approx(0.0, abs=0.3) and m.line.xyz[-1][0] == pytest.approx(face_x, abs=0.3)
    assert min(xs) < 1.0 and max(xs) > face_x - 1.5  # sections over all the map, not only where it drove
    assert all(x <= face_x - 0.25 for x in xs)  # none in the face
    for s in m.sections:
        assert s.area_m2 == pytest.approx(AREA, rel=0.02), s.centre
    summ = m.clearance.summary()  # the face across the axis is not a wall beside the robot
    assert summ["left"]["min_m"] == pytest.approx(2.0, abs=0.05) and summ["right"]["min_m"] == pytest.approx(
        2.0, abs=0.05
    )
    assert summ["overhead"]["min_m"] > 2.5


def test_a_path_of_one_pose_is_refused_clearly():
    with pytest.raises(ReconError, match="path: expected at least 2 finite points, got 1"):
        measure_tunnel(arch_tunnel(length=3.0, density=500), path=np.array([[1.0, 0.0, 0.5]]))


@pytest.mark.slow
def test_the_unseen_back_of_a_pile_is_reported_not_hidden():
    r, h = 0.6, 0.4
    pts = arch_tunnel(cone=(5.0, 0.5, r, h), density=6000, rng=np.random.default_rng(3))
    seen_all = measure_tunnel(pts).objects[0]
    # the far side (x > 5.15) of the pile and the floor just behind it, as a forward-looking camera leaves it
    back = (pts[:, 0] > 5.15) & (pts[:, 0] < 5.8) & (np.hypot(pts[:, 0] - 5.0, pts[:, 1] - 0.5) < r + 0.15)
    front_only = measure_tunnel(pts[~back]).objects[0]
    assert seen_all.unseen_fraction < 0.02
    assert 0.15 < front_only.unseen_fraction < 0.6
    assert front_only.to_dict()["unseen_fraction"] == front_only.unseen_fraction
    # the back holds a good part of the volume; the fill is said, in the volume's own units
    assert abs(seen_all.filled_volume_m3) < 0.01 * seen_all.volume_m3
    assert 0.1 * front_only.volume_m3 < front_only.filled_volume_m3 < 0.7 * front_only.volume_m3


@pytest.mark.slow
def test_pile_grids_are_the_cells_the_volume_sums_and_sit_where_the_pile_is():
    """A bench splits the volume error using these grids: they must be exactly what was integrated."""
    r, h = 0.6, 0.4
    pts = arch_tunnel(cone=(5.0, 0.5, r, h), density=6000, rng=np.random.default_rng(3))
    back = (pts[:, 0] > 5.15) & (pts[:, 0] < 5.8) & (np.hypot(pts[:, 0] - 5.0, pts[:, 1] - 0.5) < r + 0.15)
    pts = pts[~back]
    floor = fit_floor(pts, np.array([0.0, 0.0, 1.0]))
    grids: list[PileGrid] = []
    (obj,) = debris_piles(pts, floor, grids=grids)
    (g,) = grids
    assert g.index == obj.index
    summed = float(np.sum((g.filled - g.floor)[g.region]) * g.cell**2)
    assert summed == pytest.approx(obj.volume_m3, rel=1e-12)
    seen = np.isfinite(g.height)
    assert np.array_equal(g.filled[seen], g.height[seen])  # the fill touches only the unseen cells
    assert np.count_nonzero(g.region & ~seen) / np.count_nonzero(g.region) == pytest.approx(obj.unseen_fraction)
    unseen = g.region & ~seen
    assert float(np.sum((g.filled - g.floor)[unseen]) * g.cell**2) == pytest.approx(obj.filled_volume_m3, rel=1e-12)
    assert not (g.footprint & ~g.region).any()
    # the cell centres at their map heights lie on the cone: the highest cell is at its apex
    top = np.unravel_index(np.nanargmax(np.where(g.footprint, g.height, np.nan)), g.height.shape)
    apex = g.world_points(np.nan_to_num(g.height))[top]
    assert np.hypot(apex[0] - 5.0, apex[1] - 0.5) < 0.08 and apex[2] == pytest.approx(h, abs=0.05)


@pytest.mark.slow
def test_the_same_map_in_another_point_order_measures_the_same():
    """open3d writes a fused map's points in a different order on each run: the numbers must not move."""
    pts = arch_tunnel(length=6.0, cone=(3.0, 0.5, 0.6, 0.3), density=2500, rng=np.random.default_rng(8))
    pts[:, 2] += np.random.default_rng(9).normal(0, 0.004, len(pts))  # sensor noise: many planes fit nearly as well
    a = measure_tunnel(pts)
    b = measure_tunnel(pts[np.random.default_rng(10).permutation(len(pts))])
    assert np.array_equal(a.floor.normal, b.floor.normal) and a.floor.offset == b.floor.offset
    assert [o.volume_m3 for o in a.objects] == pytest.approx([o.volume_m3 for o in b.objects], rel=1e-9)
    assert [s.area_m2 for s in a.sections] == pytest.approx([s.area_m2 for s in b.sections], rel=1e-9)


def test_match_debris_gives_each_true_pile_its_nearest_untaken_object():
    found = [(1.0, 0.0, 0.0), (0.3, 0.0, 0.0), None, (5.0, 5.0, 0.0)]
    truth = [(0.0, 0.0), (0.9, 0.1), (5.0, 4.0), None]
    pairs = match_debris(found, truth, radius=0.8)
    assert pairs[0] == (1, pytest.approx(0.3))  # the nearer of two
    assert pairs[1] == (0, pytest.approx(math.hypot(0.1, 0.1)))  # the one left
    assert pairs[2] is None and pairs[3] is None  # 1 m away; no centre
