"""Ground-truth files: written from a driven vehicle, read back exactly, documented header, clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tunnelbot.hil_mocks.errors import SimError
from tunnelbot.hil_mocks.groundtruth import (
    COLUMNS,
    FORMAT,
    GroundTruthWriter,
    matrix_from_quat,
    quat_from_matrix,
    read_ground_truth,
)
from tunnelbot.hil_mocks.vehicle import TrackedVehicle, VehicleParams
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import DebrisPile, default_world_config


@pytest.fixture(scope="module")
def world() -> TunnelWorld:
    return TunnelWorld(default_world_config(length=12.0, curvature=0.05, slope=0.05, support_kind="none",
                                            debris=[DebrisPile(s=9.0, offset=0.9, height=0.2)]))  # fmt: skip


def test_roundtrip_of_a_driven_run(tmp_path, world):
    p = VehicleParams()
    veh = TrackedVehicle(p, world, seed=4, start_s=1.0)
    path = tmp_path / "run.gt.csv"
    samples = []
    with GroundTruthWriter(path, world_truth=world.truth(), meta={"seed": 4, "params": p.__dict__}) as gt:
        for k in range(2000):
            veh.step(0.001, 7.0, 8.0, (0.0, 0.0, -0.3, -0.3))
            if k % 10 == 9:
                s = veh.truth_sample(host_time_ns=1_700_000_000_123_456_789 + k)
                gt.write(s)
                samples.append(s)
    back = read_ground_truth(path)
    assert len(back) == len(samples) == 200
    assert back["t"][-1] == pytest.approx(2.0)
    assert back["host_time_ns"].dtype == np.int64 and back["host_time_ns"][-1] == 1_700_000_000_123_456_789 + 1999
    poses = back.poses()
    for s, T in zip(samples[::37], poses[::37], strict=False):
        assert np.allclose(T, s.T_world_base, atol=1e-7)
    assert back["sprocket_right"][-1] == pytest.approx(8.0 * 2.0, rel=1e-6)
    assert back["distance"][-1] == pytest.approx(veh.distance_travelled, rel=1e-6)
    assert back.units["omega"] == "rad/s" and back.units["host_time_ns"] == "ns"
    assert back.world["debris"][0]["volume_m3"] == pytest.approx(world.debris[0]["volume_m3"])
    assert back.meta["seed"] == 4
    T_mid = back.pose_at(1.005)
    assert np.allclose(T_mid[:3, 3], 0.5 * (poses[99, :3, 3] + poses[100, :3, 3]), atol=1e-6)
    tum = tmp_path / "gt.tum"
    back.to_tum(tum)
    rows = np.loadtxt(tum)
    assert rows.shape == (200, 8) and np.allclose(rows[:, 1:4], poses[:, :3, 3], atol=1e-6)


def test_header_documents_every_column(tmp_path, world):
    path = tmp_path / "x.gt.csv"
    with GroundTruthWriter(path, world_truth={}) as gt:
        veh = TrackedVehicle(VehicleParams(), world, seed=0, start_s=2.0)
        gt.write(veh.truth_sample())
    text = path.read_text().splitlines()
    assert text[0] == f"# format: {FORMAT}"
    documented = [ln.split()[2] for ln in text if ln.startswith("# column:")]
    header = next(ln for ln in text if not ln.startswith("#"))
    assert documented == header.split(",") == [c[0] for c in COLUMNS]


def test_truncated_last_line_is_tolerated_but_corruption_is_not(tmp_path, world):
    path = tmp_path / "y.gt.csv"
    veh = TrackedVehicle(VehicleParams(), world, seed=0, start_s=2.0)
    with GroundTruthWriter(path) as gt:
        for _ in range(3):
            veh.step(0.01, 5.0, 5.0)
            gt.write(veh.truth_sample())
    text = path.read_text()
    path.write_text(text + "1.0,2,3")  # a run killed mid-row
    assert len(read_ground_truth(path)) == 3
    lines = text.splitlines()
    lines[-2] = lines[-2].replace(lines[-2].split(",")[3], "abc", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(SimError, match=r"line \d+: not a number"):
        read_ground_truth(path)
    path.write_text("t,x\n1,2\n")
    with pytest.raises(SimError, match="format"):
        read_ground_truth(path)
    with pytest.raises(SimError, match="cannot read"):
        read_ground_truth(tmp_path / "missing.csv")


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.3, -0.2, 2.5), (math.pi, 0.1, -0.1), (0.0, 1.5, 0.0)])
def test_quaternion_roundtrip(angles):
    from tunnelbot.hil_mocks.vehicle import _rot

    R = _rot(*angles)
    q = quat_from_matrix(R)
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(matrix_from_quat(*q), R, atol=1e-12)
