"""The simulated Kinect v2: noise statistics against the literature model, distortion, defects, shapes and units.

The expected geometry is computed here independently of the renderer: OpenCV undistorts each
pixel and the ray is intersected with the known plane analytically.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import open3d as o3d
import pytest
from tunnelbot.hil_mocks.errors import SimError
from tunnelbot.hil_mocks.kinect_camera import DEFAULT_DEPTH_INTRINSICS
from tunnelbot.hil_mocks.kinect_sim import KinectNoise, KinectSim
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import load_world
from tunnelbot.hil_mocks.world_raycast import CLASS_NAMES, MeshWorld

DI = DEFAULT_DEPTH_INTRINSICS.scaled(0.5)  # the flat-wall tests run at half resolution (statistics are per pixel)
K = DI.matrix()
DIST = np.array(DI.distortion)
H, W = DI.height, DI.width


def fankhauser_sigma_mm(z, theta):
    """σz[mm] = 1.5 − 0.5z + 0.3z² + 0.1·z^1.5·θ²/(π/2−θ)² (Fankhauser et al. 2015), z in m."""
    return 1.5 - 0.5 * z + 0.3 * z**2 + 0.1 * z**1.5 * theta**2 / (math.pi / 2 - theta) ** 2


def pixel_rays_cv(intr=DI) -> np.ndarray:
    """(h*w, 3) undistorted rays (x, y, 1) of every pixel, by OpenCV."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], axis=1)[:, None, :]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    und = cv2.undistortPoints(pts, intr.matrix(), np.array(intr.distortion), criteria=crit)
    xy = und[:, 0, :]
    return np.column_stack([xy, np.ones(len(xy))])


RAYS = pixel_rays_cv()


def wall(z0: float, angle: float, offset_x: float | None = None) -> tuple[MeshWorld, np.ndarray, np.ndarray]:
    """A 30 m plane at depth z0 on the optical axis, turned by ``angle`` about the camera's y axis."""
    box = o3d.geometry.TriangleMesh.create_box(30.0, 30.0, 0.01)
    box.translate([-15.0, -15.0, 0.0])
    R = o3d.geometry.get_rotation_matrix_from_xyz([0.0, angle, 0.0])
    box.rotate(R, center=(0, 0, 0))
    box.translate([0.0, 0.0, z0])
    n = R @ np.array([0.0, 0.0, 1.0])
    return MeshWorld({"wall": box}), n, np.array([0.0, 0.0, z0])


def sim(world, **noise) -> KinectSim:
    return KinectSim(
        world, T_base_kinect=np.eye(4), depth_intrinsics=DI, seed=11, color=False, noise=KinectNoise(**noise)
    )


@pytest.mark.parametrize(("z0", "angle_deg"), [(1.0, 0), (2.5, 0), (4.0, 0), (2.0, 40), (1.5, 65)])
def test_axial_noise_matches_fankhauser_on_a_flat_wall(z0, angle_deg):
    world, n, p0 = wall(z0, math.radians(angle_deg))
    ks = sim(world, lateral_px=0.0, flying_pixel_prob=0.0)
    frames = [ks.render(np.eye(4), 0.1 * k) for k in range(2)]
    # expected depth and incidence per pixel
    z_true = (n @ p0) / (RAYS @ n)
    rn = RAYS / np.linalg.norm(RAYS, axis=1, keepdims=True)
    theta = np.arccos(np.abs(rn @ n))
    res, sig = [], []
    for f in frames:
        d = f.depth.ravel().astype(np.float64) / 1000.0
        ok = d > 0
        assert ok.mean() > 0.5
        res.append((d - z_true)[ok] * 1000.0)
        sig.append(fankhauser_sigma_mm(z_true[ok], theta[ok]))
    r = np.concatenate(res) / np.concatenate(sig)
    assert abs(r.mean()) < 0.03  # unbiased
    assert r.std() == pytest.approx(1.0, abs=0.04)  # σ as the model says, at this distance and angle
    # the absolute noise at the image centre is the model's
    win = np.zeros((H, W), dtype=bool)
    win[H // 2 - 10 : H // 2 + 10, W // 2 - 10 : W // 2 + 10] = True
    win = win.ravel()
    centre = np.concatenate([f.depth.ravel()[win] / 1000.0 - z_true[win] for f in frames])
    zc = float(z_true.reshape(H, W)[H // 2, W // 2])
    assert centre.std() * 1000 == pytest.approx(fankhauser_sigma_mm(zc, math.radians(angle_deg)), rel=0.15)


def test_invalid_outside_the_range_and_at_grazing_angles():
    near, _, _ = wall(0.4, 0.0)
    assert not sim(near).render(np.eye(4), 0.0).depth.any()
    far, _, _ = wall(5.0, 0.0)
    assert not sim(far).render(np.eye(4), 0.0).depth.any()
    graze, n, p0 = wall(2.0, math.radians(80.0))
    f = sim(graze, lateral_px=0.0, flying_pixel_prob=0.0).render(np.eye(4), 0.0)
    rn = RAYS / np.linalg.norm(RAYS, axis=1, keepdims=True)
    theta = np.degrees(np.arccos(np.abs(rn @ n))).reshape(H, W)
    z_true = ((n @ p0) / (RAYS @ n)).reshape(H, W)
    inrange = (z_true > 0.6) & (z_true < 4.4)
    assert not f.depth[inrange & (theta > 85.5)].any()
    assert (f.depth[inrange & (theta < 74.0)] > 0).mean() > 0.99
    mid = inrange & (theta > 77) & (theta < 83)
    assert 0.1 < (f.depth[mid] > 0).mean() < 0.9  # ramped dropout


def step_scene() -> MeshWorld:
    """A near plane at 1.5 m covering x < -0.6 m (left of the image) and a far plane at 3 m behind it."""
    near = o3d.geometry.TriangleMesh.create_box(10.0, 10.0, 0.01)
    near.translate([-10.6, -5.0, 1.5])
    far = o3d.geometry.TriangleMesh.create_box(20.0, 20.0, 0.01)
    far.translate([-10.0, -10.0, 3.0])
    return MeshWorld({"obstacle": near, "wall": far})


def test_lens_distortion_bends_a_straight_edge_as_the_brown_model_says():
    world = step_scene()
    f = sim(world, lateral_px=0.0, axial_scale=0.0, flying_pixel_prob=0.0).render(np.eye(4), 0.0)
    rows = np.arange(20, H - 20, 10)
    measured = np.array([np.argmax(f.depth[r] > 2000.0) for r in rows], dtype=float)  # first far pixel
    # project the 3D edge line x=-0.6, z=1.5 with OpenCV (distortion on) and without
    ys = np.linspace(-1.5, 1.5, 4001)
    pts = np.column_stack([np.full_like(ys, -0.6), ys, np.full_like(ys, 1.5)])
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, DIST)
    uv = uv[:, 0, :]
    expect = np.interp(rows, uv[:, 1], uv[:, 0])
    assert np.all(np.abs(measured - np.ceil(expect)) <= 1.0)
    pinhole = K[0, 2] - 0.6 / 1.5 * K[0, 0]
    assert (
        np.abs(expect - pinhole).max() > 1.0
    )  # (half resolution) the edge is visibly bent: undistortion has work to do


def test_flying_pixels_only_at_depth_edges():
    world = step_scene()
    f = sim(world, lateral_px=0.0, axial_scale=0.0, flying_pixel_prob=0.6).render(np.eye(4), 0.0)
    d = f.depth
    mixed = (d > 1600) & (d < 2900)
    assert 0.3 * H < mixed.sum() < 3 * H
    near = d < 1600
    near_cols = [np.flatnonzero(near[r] & (d[r] > 0)).max() for r in range(H)]
    rr, cc = np.nonzero(mixed)
    assert np.all(np.abs(cc - np.array(near_cols)[rr]) <= 2)


def test_lateral_noise_jitters_edges_by_the_configured_pixels():
    world = step_scene()
    sigma = 0.8
    ks = sim(world, lateral_px=sigma, axial_scale=0.0, flying_pixel_prob=0.0)
    ref = sim(world, lateral_px=0.0, axial_scale=0.0, flying_pixel_prob=0.0).render(np.eye(4), 0.0).depth > 2000
    wrong = []
    for k in range(2):
        d = ks.render(np.eye(4), float(k)).depth
        wrong.append(((d > 2000) != ref)[20:-20].sum(axis=1))
    per_row = np.concatenate(wrong).mean()
    # a pixel at distance δ (px) from the edge lands on the other side with probability Φ(−|δ|/σ):
    # summed over both sides and a uniform sub-pixel edge position that is 2σ/√(2π) per row
    assert per_row == pytest.approx(2 * sigma / math.sqrt(2 * math.pi), rel=0.25)


@pytest.fixture(scope="module")
def tunnel_frame():
    world = TunnelWorld(
        load_world(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs/worlds/short.yaml")
    )
    T = world.centerline(2.0)
    T_wb = np.eye(4)
    T_wb[:3, :3] = np.array(
        [[math.cos(a := float(world.heading(2.0))), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    )
    T_wb[:3, 3] = T[:3, 3]
    ks = KinectSim(world, seed=3)
    return ks, ks.render(T_wb, 1.25), T_wb


def test_frame_shapes_dtypes_units(tunnel_frame):
    ks, f, T_wb = tunnel_frame
    assert f.depth.shape == (424, 512) and f.depth.dtype == np.float32
    assert f.ir.shape == (424, 512) and f.ir.dtype == np.float32
    assert f.color.shape == (1080, 1920, 3) and f.color.dtype == np.uint8
    assert f.labels.shape == (424, 512) and f.labels.dtype == np.uint8
    assert f.time == 1.25 and f.sequence == 1
    valid = f.depth > 0
    assert valid.mean() > 0.3
    # millimetres, 0.5–4.5 m (+ noise, which reaches centimetres at grazing incidence)
    assert f.depth[valid].min() >= 450 and np.percentile(f.depth[valid], 99.9) <= 4530 and f.depth.max() < 4800
    assert f.ir.min() >= 0 and f.ir.max() <= 65535
    assert np.allclose(f.T_world_depth, T_wb @ ks.T_base_kinect)
    # every surface class of the tunnel appears in the labels
    seen = {CLASS_NAMES[c] for c in np.unique(f.labels)}
    assert {"wall", "floor", "support"} <= seen


def test_depth_is_consistent_with_the_world_geometry(tunnel_frame):
    ks, f, _ = tunnel_frame
    v, u = np.nonzero(f.depth > 0)
    pick = np.random.default_rng(0).choice(len(v), 300, replace=False)
    v, u = v[pick], u[pick]
    full = DEFAULT_DEPTH_INTRINSICS
    rays = pixel_rays_cv(full).reshape(full.height, full.width, 3)[v, u]
    z = f.depth[v, u] / 1000.0
    p_cam = rays * z[:, None]
    p_w = p_cam @ f.T_world_depth[:3, :3].T + f.T_world_depth[:3, 3]
    # back-projected points lie on the world surface (ray cast from the camera to them)
    o = np.tile(f.T_world_depth[:3, 3], (len(v), 1))
    dirs = p_w - o
    t, _ = ks.world.raycast(o, dirs)
    err = np.abs(t - np.linalg.norm(dirs, axis=1))
    assert np.median(err) < 0.01  # lateral jitter, axial noise and flying pixels included


def test_color_has_mine_lighting(tunnel_frame):
    _, f, _ = tunnel_frame
    gray = cv2.cvtColor(f.color, cv2.COLOR_BGR2GRAY)
    assert (gray < 25).mean() > 0.05  # dark regions beyond the lamp
    assert (gray > 250).mean() > 0.001  # burnt-out highlights close to the lamp
    # texture: the walls are not flat colour
    assert cv2.Laplacian(gray, cv2.CV_64F).std() > 2.0


def test_bad_inputs_fail_clearly():
    world, _, _ = wall(2.0, 0.0)
    with pytest.raises(SimError, match="T_base_kinect"):
        KinectSim(world, T_base_kinect=np.ones((4, 4)))
    with pytest.raises(SimError, match="depth intrinsics lack 'fx'"):
        KinectSim(world, depth_intrinsics={"width": 512, "height": 424, "fy": 1.0, "cx": 1.0, "cy": 1.0})
    with pytest.raises(SimError, match="raycast"):
        KinectSim(object())


def test_frames_are_reproducible_per_seed_with_parallel_color_shading(tunnel_frame):
    ks, f, T_wb = tunnel_frame
    a = KinectSim(ks.world, seed=3).render(T_wb, 1.25)
    assert np.array_equal(a.depth, f.depth) and np.array_equal(a.ir, f.ir) and np.array_equal(a.color, f.color)
    b = KinectSim(ks.world, seed=4).render(T_wb, 1.25)
    assert not np.array_equal(b.depth, f.depth) and not np.array_equal(b.color, f.color)
    # a depth-only frame draws the same depth noise as a frame with color (color has its own stream)
    c = KinectSim(ks.world, seed=3, color=False).render(T_wb, 1.25)
    assert np.array_equal(c.depth, f.depth) and c.color is None


class _NoTables:
    """The tunnel world without its mesh parts: the renderer must evaluate the texture per pixel."""

    def __init__(self, world):
        self._w = world

    def __getattr__(self, name):
        if name == "_parts":
            raise AttributeError(name)
        return getattr(self._w, name)


def test_texture_tables_interpolate_what_the_per_pixel_evaluation_gives(tunnel_frame):
    """The per-triangle-corner tables (barycentric on the ray caster's u, v) agree with direct evaluation."""
    ks, _, T_wb = tunnel_frame
    world = ks.world
    fast = KinectSim(world, seed=3, color=False)
    slow = KinectSim(_NoTables(world), seed=3, color=False)
    assert fast._tri is not None and slow._tri is None
    T_wd = T_wb @ fast.T_base_kinect
    d_w = fast._dcam @ T_wd[:3, :3].T
    rays = np.hstack([np.broadcast_to(T_wd[:3, 3], d_w.shape), d_w]).astype(np.float32)
    hits = fast._cast(rays)
    ok = np.isfinite(hits.t)
    pts = (T_wd[:3, 3] + d_w * np.where(ok, hits.t, 0.0)[:, None]).astype(np.float32)
    cls = np.where(ok, hits.cls, 0).astype(np.uint8)
    a_tab, c_tab = fast._attrs(hits, pts, cls)
    direct = fast.texture.smooth_attrs(pts, cls)
    wall = ok & ((cls == CLASS_NAMES.index("wall")) | (cls == CLASS_NAMES.index("face")))
    assert wall.mean() > 0.1
    assert np.percentile(np.abs(a_tab - direct[:, 0])[wall], 99) < 0.01  # height above the floor line, m
    assert np.percentile(np.abs(c_tab - direct[:, 1])[wall], 99) < 0.02  # coarse noise (0..1)
    # the IR image from the tables matches the per-pixel texture (1 octave, smooth at mesh scale)
    quiet = KinectNoise(axial_scale=0, lateral_px=0, flying_pixel_prob=0, ir_noise=0)
    ir_fast = KinectSim(world, seed=3, color=False, noise=quiet).render(T_wb, 0.0).ir
    ir_slow = KinectSim(_NoTables(world), seed=3, color=False, noise=quiet).render(T_wb, 0.0).ir
    lit = ir_slow > 20
    rel = np.abs(ir_fast - ir_slow)[lit] / ir_slow[lit]
    assert np.median(rel) < 0.05 and abs(np.median(ir_fast[lit] / ir_slow[lit]) - 1) < 0.02


def test_value_noise_is_trilinear_on_a_periodic_lattice():
    from scipy.ndimage import map_coordinates
    from tunnelbot.hil_mocks.kinect_texture import ValueNoise

    vn = ValueNoise(np.random.default_rng(0))
    p = np.random.default_rng(1).uniform(-60, 60, (5000, 3)).astype(np.float32)
    ref = map_coordinates(vn.grid, (p.astype(np.float64) * 6.0).T % vn.n, order=1, mode="grid-wrap")
    assert np.abs(vn(p, 6.0) - ref).max() < 1e-4


def test_read_noise_table_samples_truncated_gaussian_dn():
    from tunnelbot.hil_mocks.kinect_sim import _gaussian_dn_lut

    rng = np.random.default_rng(0)
    lut = _gaussian_dn_lut(2.0)
    drawn = lut.take(rng.integers(0, 1 << 16, 400_000, dtype=np.uint16)).astype(float)
    ref = np.trunc(2.0 * rng.standard_normal(400_000))
    assert abs(drawn.mean()) < 0.01
    assert drawn.std() == pytest.approx(ref.std(), rel=0.01)
    for k in range(4):
        assert np.mean(np.abs(drawn) == k) == pytest.approx(np.mean(np.abs(ref) == k), abs=0.004)
