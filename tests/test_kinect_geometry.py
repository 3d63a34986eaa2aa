"""Depth undistortion and depth-to-color registration against independent OpenCV geometry."""

from __future__ import annotations

from dataclasses import fields

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.recon.errors import InputDataError
from tunnelbot.recon.kinect_geometry import (
    COLOR_Q,
    DEPTH_Q,
    ColorCamera,
    DepthCamera,
    FactoryColorParams,
    Registration,
    camera_from,
    distort_pixels,
    mirror_camera,
    undistort_pixels,
)

# the real Kinect v2 of ../shared/data/iai-kinect2-calib/196605135147 (rounded)
IR = DepthCamera(fx=366.948, fy=364.791, cx=242.986, cy=207.699, k1=0.0965581, k2=-0.282982, p1=1.589e-4,
                 p2=-5.075e-4, k3=0.105239)  # fmt: skip
COLOR = ColorCamera(fx=1059.95, fy=1053.93, cx=954.883, cy=523.739, k1=0.0562684, k2=-0.0741991, p1=1.425e-3,
                    p2=-1.695e-3, k3=0.0241077)  # fmt: skip
T_DEPTH_COLOR = np.eye(4)
T_DEPTH_COLOR[:3, 3] = (0.052, 0.0005, -0.0009)  # color camera 52 mm to the depth camera's right
WALL_Z, BOX_Z, BOX_HALF = 2.0, 1.0, 0.15  # m
WALL_ID, BOX_ID = 50, 200


def _rays(cam: DepthCamera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Normalized ray (x, y) of raw pixels, by OpenCV (independent of the module under test)."""
    pts = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float64)[:, None, :]
    out = cv2.undistortPoints(pts, cam.matrix(), cam.distortion, criteria=(3, 100, 1e-12))
    return out[:, 0, :].reshape(*u.shape, 2)


def _hits_box(x: np.ndarray, y: np.ndarray, z: float) -> np.ndarray:
    return (np.abs(x * z) <= BOX_HALF) & (np.abs(y * z) <= BOX_HALF)


def _scene():
    """Raw depth (mm) seen by the IR camera and a color image whose red channel names the object."""
    v, u = np.mgrid[0 : IR.height, 0 : IR.width].astype(np.float64)
    ray = _rays(IR, u, v)
    depth = np.where(_hits_box(ray[..., 0], ray[..., 1], BOX_Z), BOX_Z, WALL_Z) * 1000.0
    vc, uc = np.mgrid[0 : COLOR.height, 0 : COLOR.width].astype(np.float64)
    rc = _rays(COLOR, uc, vc)
    d = np.stack([rc[..., 0], rc[..., 1], np.ones_like(rc[..., 0])], axis=-1) @ T_DEPTH_COLOR[:3, :3].T
    o = T_DEPTH_COLOR[:3, 3]
    s = (BOX_Z - o[2]) / d[..., 2]
    px, py = o[0] + s * d[..., 0], o[1] + s * d[..., 1]
    box = (np.abs(px) <= BOX_HALF) & (np.abs(py) <= BOX_HALF)
    color = np.zeros((COLOR.height, COLOR.width, 3), np.uint8)
    color[..., 2] = np.where(box, BOX_ID, WALL_ID)  # BGR: red names the object
    color[..., 1] = 99
    return depth.astype(np.float32), color


@pytest.fixture(scope="module")
def scene():
    return _scene()


def test_undistortion_recovers_scene_depth(scene):
    depth, _ = scene
    reg = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR)
    und = reg.undistort(depth)
    v, u = np.mgrid[0 : IR.height, 0 : IR.width].astype(np.float64)
    x, y = (u - IR.cx) / IR.fx, (v - IR.cy) / IR.fy
    expected = np.where(_hits_box(x, y, BOX_Z), BOX_Z, WALL_Z) * 1000.0
    # away from the box outline (nearest-neighbour resampling may pick either side there)
    margin = 2.5 / IR.fx * BOX_Z
    near_edge = (np.abs(np.abs(x * BOX_Z) - BOX_HALF) < margin) | (np.abs(np.abs(y * BOX_Z) - BOX_HALF) < margin)
    check = (und > 0) & ~near_edge
    assert check.sum() > 0.8 * und.size
    np.testing.assert_array_equal(und[check], expected[check])
    # strongly distorted corners fall outside the raw image and are invalid, not garbage
    assert und[0, 0] == 0 or und[0, 0] in (1000.0, 2000.0)


def test_registration_maps_points_onto_their_color_pixels(scene):
    depth, color = scene
    reg = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR)
    res = reg.apply(depth, color)
    valid = res.undistorted > 0
    v, u = np.nonzero(valid)
    z = res.undistorted[valid].astype(np.float64) / 1000.0
    P = np.stack([(u - IR.cx) / IR.fx * z, (v - IR.cy) / IR.fy * z, z], axis=-1)
    T_cd = np.linalg.inv(T_DEPTH_COLOR)
    proj, _ = cv2.projectPoints(P @ T_cd[:3, :3].T + T_cd[:3, 3], np.zeros(3), np.zeros(3), COLOR.matrix(),
                                COLOR.distortion)  # fmt: skip
    cu, cv_ = np.floor(proj[:, 0, 0] + 0.5).astype(int), np.floor(proj[:, 0, 1] + 0.5).astype(int)
    inside = (cu >= 0) & (cu < COLOR.width) & (cv_ >= 0) & (cv_ < COLOR.height)
    expected = np.where(inside, cv_ * COLOR.width + cu, -1)
    got = res.color_index[valid]
    assert (got == expected).mean() > 0.999
    assert inside.mean() > 0.8  # the scene really lands in the color image


def test_occlusion_filter_removes_points_the_color_camera_cannot_see(scene):
    depth, color = scene
    reg = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR)
    with_filter = reg.apply(depth, color)
    without = reg.apply(depth, color, enable_filter=False)
    own = np.where(with_filter.undistorted == BOX_Z * 1000, BOX_ID, WALL_ID)

    def wrong(res):
        has = res.registered[..., 1] == 99  # got a color
        return has & (res.registered[..., 2] != own), has

    # pixels on the box outline are mixed by nearest-neighbour resampling (half a depth
    # pixel, about 1.5 color pixels): they may land on either side; judge the rest
    und = with_filter.undistorted
    lo = cv2.erode(und, np.ones((3, 3), np.uint8))
    hi = cv2.dilate(und, np.ones((3, 3), np.uint8))
    interior = lo == hi
    wrong_unfiltered = wrong(without)[0] & interior
    wrong_filtered, has = wrong(with_filter)
    # a 52 mm baseline, box at 1 m, wall at 2 m: a shadow about 9 depth columns wide
    assert wrong_unfiltered.sum() > 800
    assert (wrong_filtered & interior).sum() < 0.02 * wrong_unfiltered.sum()
    # the filter removes the hidden wall points and keeps almost everything visible
    assert with_filter.occluded[wrong_unfiltered].mean() > 0.98
    assert with_filter.occluded.sum() < 1.5 * wrong_unfiltered.sum()
    assert has.sum() > 0.95 * (has | with_filter.occluded).sum()
    # the z-buffer at color resolution holds the nearest depth
    big = reg.apply(depth, color, bigdepth=True).bigdepth
    assert big.shape == (COLOR.height, COLOR.width)
    box_px = color[..., 2] == BOX_ID
    assert np.median(big[box_px & (big > 0)]) == pytest.approx(BOX_Z * 1000)


def _linear_factory(ir: DepthCamera, color: ColorCamera, baseline_mm: float, shift_d: float = 863.0):
    """Factory parameters equivalent to a distortion-free pinhole pair with a pure x baseline."""
    zero = {f"{a}_{b}": 0.0 for a in ("mx", "my") for b in ("x3y0", "x0y3", "x2y1", "x1y2", "x2y0", "x0y2", "x1y1")}
    return FactoryColorParams(
        fx=color.fx, fy=color.fy, cx=color.cx, cy=color.cy, shift_d=shift_d, shift_m=baseline_mm,
        mx_x1y0=color.fx * COLOR_Q / (DEPTH_Q * ir.fx), mx_x0y1=0.0,
        mx_x0y0=color.fx * COLOR_Q * baseline_mm / shift_d,
        my_x1y0=0.0, my_x0y1=color.fy * COLOR_Q / (DEPTH_Q * ir.fy), my_x0y0=0.0,
        **zero,
    )  # fmt: skip


def test_factory_polynomial_model_agrees_with_rigid_model(scene):
    depth, _ = scene
    pinhole = ColorCamera(fx=COLOR.fx, fy=COLOR.fy, cx=COLOR.cx, cy=COLOR.cy)
    T = np.eye(4)
    T[0, 3] = -0.052  # libfreenect2's +shift_m/z: the color frame sits at x = -52 mm in its raw images
    rigid = Registration(IR, pinhole, T_depth_color=T).apply(depth)
    factory = Registration(IR, factory=_linear_factory(IR, pinhole, 52.0), factory_mirrored=False).apply(depth)
    np.testing.assert_array_equal(factory.undistorted, rigid.undistorted)
    # libfreenect2 truncates toward zero, so rows in (-1, 0) count as row 0: compare the rest
    both = (rigid.color_index >= 0) & (rigid.undistorted > 0)
    assert both.sum() > 0.8 * both.size
    assert (factory.color_index[both] == rigid.color_index[both]).mean() > 0.999


def test_factory_mirrored_parameters_apply_to_flipped_frames(scene):
    depth, color = scene
    fac = _linear_factory(IR, COLOR, 52.0)
    raw = Registration(IR, factory=fac, factory_mirrored=False).apply(depth, color)
    # what our freenect2 backend delivers: flipped images, intrinsics described for them
    flipped = Registration(mirror_camera(IR), factory=fac, factory_mirrored=True).apply(depth[:, ::-1], color[:, ::-1])
    np.testing.assert_array_equal(flipped.undistorted, raw.undistorted[:, ::-1])
    np.testing.assert_array_equal(flipped.registered, raw.registered[:, ::-1])
    # flat color indices refer to the flipped color image
    flat = np.flatnonzero(flipped.color_index >= 0)
    idx = flipped.color_index.ravel()[flat]
    r, c = idx // COLOR.width, idx % COLOR.width
    raw_idx = raw.color_index[:, ::-1].ravel()[flat]
    np.testing.assert_array_equal(r * COLOR.width + (COLOR.width - 1 - c), raw_idx)


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0, IR.width - 1), v=st.floats(0, IR.height - 1))
def test_undistort_inverts_distort_and_matches_opencv(u, v):
    ud, vd = distort_pixels(np.array([u]), np.array([v]), IR)
    ru, rv = undistort_pixels(ud, vd, IR)
    assert ru[0] == pytest.approx(u, abs=1e-6) and rv[0] == pytest.approx(v, abs=1e-6)
    # distortion agrees with OpenCV's projection of the same ray
    ray = np.array([[(u - IR.cx) / IR.fx, (v - IR.cy) / IR.fy, 1.0]])
    proj, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), IR.matrix(), IR.distortion)
    assert ud[0] == pytest.approx(proj[0, 0, 0], abs=1e-7) and vd[0] == pytest.approx(proj[0, 0, 1], abs=1e-7)
    # and undistortion agrees with cv2.undistortPoints
    cvu = cv2.undistortPoints(np.array([[[ud[0], vd[0]]]]), IR.matrix(), IR.distortion, P=IR.matrix(),
                              criteria=(3, 100, 1e-12))  # fmt: skip
    assert ru[0] == pytest.approx(cvu[0, 0, 0], abs=1e-5) and rv[0] == pytest.approx(cvu[0, 0, 1], abs=1e-5)


def test_parameters_from_any_object_and_bad_input():
    class Cfg:  # e.g. the robot config's CameraIntrinsics
        width, height, fx, fy, cx, cy, k1, k2, p1, p2, k3 = 512, 424, 365.0, 365.0, 256.0, 212.0, 0.1, -0.2, 0, 0, 0

    cam = camera_from(Cfg(), DepthCamera)
    assert cam.fx == 365.0 and cam.k2 == -0.2
    assert camera_from({"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0}, ColorCamera).width == 1920
    with pytest.raises(InputDataError, match="incomplete"):
        camera_from({"fx": 1.0}, DepthCamera)
    reg = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR)
    with pytest.raises(InputDataError, match="640x480"):
        reg.apply(np.zeros((480, 640), np.float32))
    with pytest.raises(InputDataError, match="T_depth_color"):
        Registration(IR, COLOR)


def test_depth_shift_is_added_to_valid_pixels_only(scene):
    depth, _ = scene
    und = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR, depth_shift=-0.0134).undistort(depth)
    ref = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR).undistort(depth)
    np.testing.assert_allclose(und[ref > 0], ref[ref > 0] - 13.4, atol=1e-3)
    assert np.all(und[ref == 0] == 0)


def test_registration_from_the_robot_config_and_a_camera_calibration(scene):
    from tunnelbot.drivers.camera import CameraCalibration, CameraModel
    from tunnelbot.robot.config import load_config

    depth, color = scene
    k = load_config().kinect_calibration  # plain numbers of the shipped config
    reg = Registration.from_calibration(k)
    assert reg.depth.fx == k.depth.fx and reg.color.cx == k.color.cx
    np.testing.assert_allclose(np.linalg.inv(reg.T_color_depth), k.T_depth_color())
    cam = CameraCalibration(
        depth=CameraModel(**{f.name: getattr(IR, f.name) for f in fields(IR)}),
        color=CameraModel(**{f.name: getattr(COLOR, f.name) for f in fields(COLOR)}),
        T_depth_color=T_DEPTH_COLOR,
    )
    direct = Registration(IR, COLOR, T_depth_color=T_DEPTH_COLOR).apply(depth, color)
    via = Registration.from_calibration(cam).apply(depth, color)
    np.testing.assert_array_equal(via.color_index, direct.color_index)
    with pytest.raises(InputDataError, match="no color camera"):
        Registration.from_calibration({"depth": IR})
