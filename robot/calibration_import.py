"""Import an iai_kinect2 (ROS kinect2_bridge) calibration into the robot configuration.

ROS users of kinect2_bridge already have a calibrated sensor on disk: a directory named
after the serial holding ``calib_color.yaml``, ``calib_ir.yaml`` (camera matrix and the 5
OpenCV distortion coefficients k1 k2 p1 p2 k3), ``calib_pose.yaml`` (the IR-color
extrinsics from ``cv::stereoCalibrate``) and ``calib_depth.yaml`` (a depth offset).

Two conversions matter:

* **Direction.** kinect2_calibration calls ``stereoCalibrate`` with the IR points as
  camera 1 and the color points as camera 2, so ``calib_pose``'s R, T map IR-frame
  points into the color frame (``p_color = R p_ir + T``; kinect2_bridge projects depth
  into color with exactly that). The file's own essential and fundamental matrices
  confirm it (``F = K_color^-T [T]x R K_ir^-1``; :func:`check_pose_direction`). Our
  ``R_depth_color``/``t_depth_color`` map color points into the depth (IR) frame, so the
  import stores the inverse: ``R_depth_color = R^T``, ``t_depth_color = -R^T T``.
* **Units.** ``depthShift`` is millimetres added to the depth; ours is metres.

The files are OpenCV FileStorage YAML (``%YAML:1.0`` header, ``!!opencv-matrix`` tags),
which PyYAML refuses as is; a small tolerant loader reads them (this OpenCV build's
``cv2.FileStorage`` fails on some of them).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..typed_yaml import SchemaError, read_yaml
from .config import Config, ConfigError, default_config_path, parse_config
from .errors import RobotError

__all__ = [
    "CalibrationImportError",
    "IaiKinect2Calibration",
    "check_pose_direction",
    "import_kinect2",
    "kinect_calibration_mapping",
    "read_iai_kinect2",
    "read_opencv_yaml",
]

COLOR_SIZE = (1920, 1080)
IR_SIZE = (512, 424)
FILES = ("calib_color.yaml", "calib_ir.yaml", "calib_pose.yaml", "calib_depth.yaml")


class CalibrationImportError(RobotError):
    """A calibration directory or file is missing, unreadable or inconsistent."""


class _OpenCVLoader(yaml.SafeLoader):
    """SafeLoader that understands OpenCV's ``!!opencv-matrix`` (rows, cols, dt, data)."""


def _opencv_matrix(loader: _OpenCVLoader, node: yaml.MappingNode) -> np.ndarray:
    m = loader.construct_mapping(node, deep=True)
    try:
        return np.asarray(m["data"], dtype=np.float64).reshape(int(m["rows"]), int(m["cols"]))
    except (KeyError, ValueError, TypeError) as err:
        raise yaml.constructor.ConstructorError(
            None, None, f"malformed opencv-matrix ({err})", node.start_mark
        ) from None


_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)  # type: ignore[arg-type]
_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", _opencv_matrix)  # type: ignore[arg-type]


def read_opencv_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """An OpenCV FileStorage YAML file as a dict (matrices as float64 arrays)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationImportError(f"{p}: no such file (an iai_kinect2 calibration has {', '.join(FILES)})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise CalibrationImportError(f"{p}: cannot read ({err})") from None
    text = re.sub(r"\A\s*%YAML[: ]\d+\.\d+[^\n]*\n", "", text)
    if text.lstrip().startswith("---"):
        text = text.lstrip()[3:]
    try:
        data = yaml.load(text, Loader=_OpenCVLoader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise CalibrationImportError(
            f"{p}: not OpenCV FileStorage YAML{where}: {getattr(err, 'problem', err)}"
        ) from None
    if not isinstance(data, dict):
        raise CalibrationImportError(f"{p}: expected a mapping of named matrices, found {type(data).__name__}")
    return data


def _matrix(data: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    if key not in data:
        raise CalibrationImportError(f"{path}: {key}: expected a {'x'.join(map(str, shape))} matrix, found no such key")
    m = np.asarray(data[key], dtype=np.float64)
    if m.size != int(np.prod(shape)):
        raise CalibrationImportError(
            f"{path}: {key}: expected a {'x'.join(map(str, shape))} matrix, found {m.size} value(s)"
        )
    m = m.reshape(shape)
    if not np.all(np.isfinite(m)):
        raise CalibrationImportError(f"{path}: {key}: expected finite numbers, found NaN or infinity")
    return m


@dataclass(frozen=True)
class IaiKinect2Calibration:
    """The numbers of one iai_kinect2 calibration directory, as the files state them."""

    directory: Path
    K_color: np.ndarray  # 3x3
    dist_color: np.ndarray  # k1 k2 p1 p2 k3
    K_ir: np.ndarray
    dist_ir: np.ndarray
    R: np.ndarray  # calib_pose rotation: IR -> color
    T: np.ndarray  # calib_pose translation (m): IR -> color
    essential: np.ndarray | None
    fundamental: np.ndarray | None
    depth_shift_mm: float

    @property
    def T_color_ir(self) -> np.ndarray:
        out = np.eye(4)
        out[:3, :3] = self.R
        out[:3, 3] = self.T
        return out

    @property
    def T_depth_color(self) -> np.ndarray:
        """Color-frame points into the depth (IR) frame: the inverse of calib_pose."""
        out = np.eye(4)
        out[:3, :3] = self.R.T
        out[:3, 3] = -self.R.T @ self.T
        return out


def _dist(data: dict, path: Path) -> np.ndarray:
    d = np.asarray(data.get("distortionCoefficients", np.zeros(5)), dtype=np.float64).ravel()
    if d.size < 5:
        d = np.concatenate([d, np.zeros(5 - d.size)])
    if d.size > 5 and np.any(d[5:] != 0):
        raise CalibrationImportError(
            f"{path}: distortionCoefficients: expected the 5-term model (k1 k2 p1 p2 k3), found {d.size} non-zero terms"
        )
    return d[:5]


def read_iai_kinect2(directory: str | os.PathLike[str]) -> IaiKinect2Calibration:
    """Read ``calib_{color,ir,pose,depth}.yaml`` from ``directory`` (calib_depth is optional)."""
    d = Path(directory)
    if not d.is_dir():
        raise CalibrationImportError(f"{d}: expected an iai_kinect2 calibration directory, found no such directory")
    missing = [f for f in FILES[:3] if not (d / f).is_file()]
    if missing:
        raise CalibrationImportError(f"{d}: expected {', '.join(FILES)}; missing {', '.join(missing)}")
    color = read_opencv_yaml(d / "calib_color.yaml")
    ir = read_opencv_yaml(d / "calib_ir.yaml")
    pose = read_opencv_yaml(d / "calib_pose.yaml")
    shift = 0.0
    if (d / "calib_depth.yaml").is_file():
        depth = read_opencv_yaml(d / "calib_depth.yaml")
        try:
            shift = float(depth.get("depthShift", 0.0))
        except (TypeError, ValueError):
            raise CalibrationImportError(
                f"{d / 'calib_depth.yaml'}: depthShift: expected a number (mm), found {depth.get('depthShift')!r}"
            ) from None
    cal = IaiKinect2Calibration(
        directory=d,
        K_color=_matrix(color, "cameraMatrix", (3, 3), d / "calib_color.yaml"),
        dist_color=_dist(color, d / "calib_color.yaml"),
        K_ir=_matrix(ir, "cameraMatrix", (3, 3), d / "calib_ir.yaml"),
        dist_ir=_dist(ir, d / "calib_ir.yaml"),
        R=_matrix(pose, "rotation", (3, 3), d / "calib_pose.yaml"),
        T=_matrix(pose, "translation", (3,), d / "calib_pose.yaml"),
        essential=_matrix(pose, "essential", (3, 3), d / "calib_pose.yaml") if "essential" in pose else None,
        fundamental=_matrix(pose, "fundamental", (3, 3), d / "calib_pose.yaml") if "fundamental" in pose else None,
        depth_shift_mm=shift,
    )
    err = float(np.abs(cal.R @ cal.R.T - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(cal.R) < 0:
        raise CalibrationImportError(f"{d / 'calib_pose.yaml'}: rotation: expected a rotation matrix, off by {err:.3g}")
    if np.linalg.norm(cal.T) > 0.5:
        raise CalibrationImportError(
            f"{d / 'calib_pose.yaml'}: translation: expected metres (about 0.05 for a Kinect v2), found"
            f" |T| = {np.linalg.norm(cal.T):.3g}"
        )
    return cal


def check_pose_direction(cal: IaiKinect2Calibration) -> str | None:
    """Which way calib_pose maps, judged from its own fundamental matrix; None without one.

    Returns ``"ir->color"`` (what kinect2_calibration writes) or ``"color->ir"``.
    """
    if cal.essential is None or cal.fundamental is None or abs(cal.fundamental[2, 2]) < 1e-12:
        return None
    F = cal.fundamental / cal.fundamental[2, 2]

    def mismatch(K1: np.ndarray, K2: np.ndarray) -> float:
        Fh = np.linalg.inv(K2).T @ cal.essential @ np.linalg.inv(K1)
        return float(np.abs(Fh / Fh[2, 2] - F).max() / np.abs(F).max())

    return "ir->color" if mismatch(cal.K_ir, cal.K_color) <= mismatch(cal.K_color, cal.K_ir) else "color->ir"


def _camera(K: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> dict[str, Any]:
    k1, k2, p1, p2, k3 = (float(x) for x in dist)
    return {
        "width": size[0],
        "height": size[1],
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "k1": k1,
        "k2": k2,
        "p1": p1,
        "p2": p2,
        "k3": k3,
    }


def kinect_calibration_mapping(
    cal: IaiKinect2Calibration, *, depth_min: float = 0.5, depth_max: float = 4.5
) -> dict[str, Any]:
    """The robot config's ``kinect_calibration`` section for ``cal`` (plain data)."""
    T = cal.T_depth_color
    return {
        "source": f"iai_kinect2 calibration {cal.directory.name} (calib_pose IR->color inverted to color->depth)",
        "depth": _camera(cal.K_ir, cal.dist_ir, IR_SIZE),
        "color": _camera(cal.K_color, cal.dist_color, COLOR_SIZE),
        "R_depth_color": [float(x) for x in T[:3, :3].ravel()],
        "t_depth_color": [float(x) for x in T[:3, 3]],
        "depth_shift": cal.depth_shift_mm / 1000.0,
        "depth_min": depth_min,
        "depth_max": depth_max,
    }


def _dump_section(section: dict[str, Any]) -> str:
    def num(x: float) -> str:
        return repr(float(x)) if isinstance(x, float) else str(x)

    lines = ["kinect_calibration:", f"  source: {yaml.safe_dump(section['source'], default_style=chr(34)).strip()}"]
    for cam in ("depth", "color"):
        lines.append(f"  {cam}:")
        lines += [f"    {k}: {num(v)}" for k, v in section[cam].items()]
    r = section["R_depth_color"]
    lines.append(f"  R_depth_color: [{', '.join(num(x) for x in r[0:3])},")
    lines.append(f"                  {', '.join(num(x) for x in r[3:6])},")
    lines.append(f"                  {', '.join(num(x) for x in r[6:9])}]")
    lines.append(f"  t_depth_color: [{', '.join(num(x) for x in section['t_depth_color'])}]   # m")
    lines.append(f"  depth_shift: {num(section['depth_shift'])}   # m, added to every depth reading")
    lines.append(f"  depth_min: {num(section['depth_min'])}   # m")
    lines.append(f"  depth_max: {num(section['depth_max'])}   # m")
    return "\n".join(lines) + "\n"


_TOP_KEY = re.compile(r"^kinect_calibration\s*:\s*(#.*)?$")


def _replace_section(text: str, new_section: str, header: str) -> str | None:
    """``text`` with its top-level ``kinect_calibration:`` block replaced (comments elsewhere kept).

    The comment block right above the key described the old numbers; ``header`` replaces it.
    """
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if _TOP_KEY.match(line)), None)
    if start is None:
        return None
    above = start
    while above > 0 and lines[above - 1].startswith("#"):
        above -= 1
    end = start + 1
    while end < len(lines) and (lines[end].strip() == "" or lines[end][0] in " \t#"):
        end += 1
    # comments and blank lines just before the next key belong to that key
    while end > start + 1 and (lines[end - 1].strip() == "" or lines[end - 1].startswith("#")):
        end -= 1
    return "".join(lines[:above]) + header + new_section + "".join(lines[end:])


def import_kinect2(
    directory: str | os.PathLike[str], config_path: str | os.PathLike[str] | None = None
) -> tuple[Config, str, IaiKinect2Calibration]:
    """(validated config, its YAML text, the calibration read) with ``directory`` imported.

    The rest of ``config_path`` (the shipped default without one) is kept as written,
    comments included; only its ``kinect_calibration`` block is replaced.
    """
    cal = read_iai_kinect2(directory)
    direction = check_pose_direction(cal)
    if direction == "color->ir":
        raise CalibrationImportError(
            f"{cal.directory / 'calib_pose.yaml'}: its fundamental matrix says R, T map color to IR, unlike"
            " kinect2_calibration's IR to color; refusing to guess the direction"
        )
    src = Path(config_path) if config_path is not None else default_config_path()
    try:
        data = read_yaml(src)
        text = src.read_text(encoding="utf-8")
    except SchemaError as err:
        raise ConfigError(err.source, err.key, err.expected, err.found) from None
    old = data.get("kinect_calibration", {}) if isinstance(data, dict) else {}
    section = kinect_calibration_mapping(
        cal,
        depth_min=float(old.get("depth_min", 0.5)) if isinstance(old, dict) else 0.5,
        depth_max=float(old.get("depth_max", 4.5)) if isinstance(old, dict) else 4.5,
    )
    header = (
        f"# Kinect v2 calibration imported from the iai_kinect2 files in {cal.directory}\n"
        "# by `tunnelbot calibration import-kinect2`: calib_pose's IR->color R, T inverted into the\n"
        "# color->depth R_depth_color / t_depth_color; depthShift (mm) as depth_shift (m).\n"
    )
    new_text = _replace_section(text, _dump_section(section), header)
    if new_text is None:
        if not isinstance(data, dict):
            raise ConfigError(str(src), "(top level)", "a mapping", type(data).__name__)
        data["kinect_calibration"] = section
        new_text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    try:
        parsed = yaml.safe_load(new_text)
    except yaml.YAMLError as err:  # pragma: no cover - our own writer's bug
        raise CalibrationImportError(f"writing the imported config produced invalid YAML: {err}") from None
    cfg = parse_config(parsed, f"{src} + {cal.directory}")
    return cfg, new_text, cal
