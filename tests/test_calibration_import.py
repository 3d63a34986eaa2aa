"""Importing an iai_kinect2 calibration into the robot config."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml
from conftest import DEFAULT_CONFIG, run_cli, shared_data
from tunnelbot.robot.calibration_import import (
    CalibrationImportError,
    check_pose_direction,
    import_kinect2,
    read_iai_kinect2,
    read_opencv_yaml,
)
from tunnelbot.robot.config import load_config

SERIAL = "196605135147"
# the numbers as written in ../shared/data/iai-kinect2-calib/196605135147/*.yaml
IR_K = (3.6694757270064110e02, 3.6479117165721783e02, 2.4298551682775121e02, 2.0769853575457685e02)
IR_D = (9.6558110377123016e-02, -2.8298244017989416e-01, 1.5889951609432634e-04, -5.0751483524871712e-04,
        1.0523948765859192e-01)  # fmt: skip
COLOR_K = (1.0599465578241038e03, 1.0539326808799726e03, 9.5488326677588441e02, 5.2373858291060583e02)
COLOR_D = (5.6268441170930321e-02, -7.4199141308694802e-02, 1.4250797540545752e-03, -1.6951722389720336e-03,
           2.4107681263086548e-02)  # fmt: skip
POSE_R = np.array([9.9979883926593693e-01, -1.6871335541758126e-02, -1.0846153213119176e-02,
                   1.6891097527572209e-02, 9.9985583336600126e-01, 1.7330055664057141e-03,
                   1.0815351441312036e-02, -1.9158603854556545e-03, 9.9993967700666042e-01]).reshape(3, 3)  # fmt: skip
POSE_T = np.array([-5.2052476112081990e-02, -4.6313865353939110e-04, 8.8806735554907584e-04])
DEPTH_SHIFT_MM = -1.3354238655403018e01


@pytest.fixture
def calib_dir():
    return shared_data("iai-kinect2-calib", SERIAL)


def test_import_reproduces_the_files_numbers(calib_dir):
    cfg, text, _ = import_kinect2(calib_dir, DEFAULT_CONFIG)
    k = cfg.kinect_calibration
    assert (k.depth.fx, k.depth.fy, k.depth.cx, k.depth.cy) == IR_K
    assert (k.depth.k1, k.depth.k2, k.depth.p1, k.depth.p2, k.depth.k3) == IR_D
    assert (k.color.fx, k.color.fy, k.color.cx, k.color.cy) == COLOR_K
    assert (k.color.k1, k.color.k2, k.color.p1, k.color.p2, k.color.k3) == COLOR_D
    assert (k.depth.width, k.depth.height, k.color.width, k.color.height) == (512, 424, 1920, 1080)
    assert k.depth_shift == pytest.approx(DEPTH_SHIFT_MM / 1000, rel=1e-15)
    # calib_pose maps IR points into the color frame; ours maps color points into depth
    np.testing.assert_allclose(np.reshape(k.R_depth_color, (3, 3)), POSE_R.T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(k.t_depth_color, -POSE_R.T @ POSE_T, rtol=0, atol=1e-15)
    p_ir = np.array([0.3, -0.2, 1.7])
    p_color = POSE_R @ p_ir + POSE_T
    np.testing.assert_allclose((k.T_depth_color() @ np.append(p_color, 1))[:3], p_ir, atol=1e-12)
    # the color camera sits ~52 mm to the IR camera's +x (right, in the un-mirrored image)
    assert k.t_depth_color[0] == pytest.approx(0.052, abs=0.001)
    assert "iai_kinect2" in k.source and SERIAL in k.source
    # the rest of the config is untouched, comments included
    assert "# The three slave boards on the CAN bus" in text
    assert cfg.geometry == load_config(DEFAULT_CONFIG).geometry


def test_pose_direction_is_read_from_the_files_own_fundamental_matrix(calib_dir, tmp_path):
    cal = read_iai_kinect2(calib_dir)
    assert check_pose_direction(cal) == "ir->color"
    assert np.allclose(cal.R, POSE_R) and np.allclose(cal.T, POSE_T)
    # a calib_pose written the other way round (color->IR) is refused, not silently inverted
    d = tmp_path / "swapped"
    shutil.copytree(calib_dir, d)
    R, T = POSE_R.T, -POSE_R.T @ POSE_T
    tx = np.array([[0, -T[2], T[1]], [T[2], 0, -T[0]], [-T[1], T[0], 0]])
    E = tx @ R
    Kc = np.array([[COLOR_K[0], 0, COLOR_K[2]], [0, COLOR_K[1], COLOR_K[3]], [0, 0, 1]])
    Ki = np.array([[IR_K[0], 0, IR_K[2]], [0, IR_K[1], IR_K[3]], [0, 0, 1]])
    F = np.linalg.inv(Ki).T @ E @ np.linalg.inv(Kc)
    (d / "calib_pose.yaml").chmod(0o644)
    (d / "calib_pose.yaml").write_text(_pose_yaml(R, T, E, F / F[2, 2]))
    assert check_pose_direction(read_iai_kinect2(d)) == "color->ir"
    with pytest.raises(CalibrationImportError, match="color to IR"):
        import_kinect2(d, DEFAULT_CONFIG)


def _mat(name: str, m: np.ndarray) -> str:
    m = np.atleast_2d(m)
    data = ", ".join(repr(float(x)) for x in m.ravel())
    return f"{name}: !!opencv-matrix\n   rows: {m.shape[0]}\n   cols: {m.shape[1]}\n   dt: d\n   data: [ {data} ]\n"


def _pose_yaml(R, T, E, F) -> str:
    return (
        "%YAML:1.0\n"
        + _mat("rotation", R)
        + _mat("translation", T.reshape(3, 1))
        + _mat("essential", E)
        + _mat("fundamental", F)
    )


@pytest.mark.slow
def test_cli_writes_a_config_that_validates(calib_dir, tmp_path):
    out = tmp_path / "robot.yaml"
    r = run_cli("calibration", "import-kinect2", str(calib_dir), "--config", str(DEFAULT_CONFIG), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "baseline 52.1 mm" in r.stderr
    assert run_cli("config", "check", str(out)).returncode == 0
    cfg = load_config(out)
    assert cfg.kinect_calibration.depth.fx == IR_K[0]
    # without --out the config goes to standard output
    r = run_cli("-q", "calibration", "import-kinect2", str(calib_dir))
    assert r.returncode == 0 and r.stderr == ""
    assert yaml.safe_load(r.stdout)["kinect_calibration"]["color"]["cx"] == COLOR_K[2]


def test_bad_directories_give_one_line(tmp_path):
    r = run_cli("calibration", "import-kinect2", str(tmp_path))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "missing calib_color.yaml" in r.stderr
    d = tmp_path / "broken"
    d.mkdir()
    (d / "calib_color.yaml").write_text("%YAML:1.0\ncameraMatrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n"
                                         "   dt: d\n   data: [ 1., 2. ]\n")  # fmt: skip
    (d / "calib_ir.yaml").write_text("%YAML:1.0\n" + _mat("cameraMatrix", np.eye(3)))
    (d / "calib_pose.yaml").write_text("%YAML:1.0\n" + _mat("rotation", np.eye(3)))
    with pytest.raises(CalibrationImportError, match=r"calib_color\.yaml.*malformed opencv-matrix"):
        read_iai_kinect2(d)
    (d / "calib_color.yaml").write_text("%YAML:1.0\n" + _mat("cameraMatrix", np.eye(3)))
    with pytest.raises(CalibrationImportError) as err:
        read_iai_kinect2(d)
    assert str(err.value).endswith("calib_pose.yaml: translation: expected a 3 matrix, found no such key")
    (d / "calib_pose.yaml").write_text(
        "%YAML:1.0\n" + _mat("rotation", 2 * np.eye(3)) + _mat("translation", np.zeros(3))
    )
    with pytest.raises(CalibrationImportError, match="rotation: expected a rotation matrix"):
        read_iai_kinect2(d)


def test_tolerant_loader_reads_opencv_yaml(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("%YAML:1.0\n---\nrows_not_matrix: 3\n" + _mat("m", np.arange(6.0).reshape(2, 3)))
    data = read_opencv_yaml(p)
    assert data["rows_not_matrix"] == 3
    np.testing.assert_array_equal(data["m"], np.arange(6.0).reshape(2, 3))
