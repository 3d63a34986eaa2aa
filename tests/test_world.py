"""The procedural tunnel world: loading, geometry, analytic floor vs mesh, truth numbers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import DebrisPile, default_world_config, load_world
from tunnelbot.hil_mocks.world_raycast import CLASS_NAMES
from tunnelbot.hil_mocks.world_section import profile_samples, section_profile
from tunnelbot.typed_yaml import SchemaError

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ROOT / "configs" / "worlds"


@pytest.fixture(scope="module")
def short_world() -> TunnelWorld:
    return TunnelWorld(load_world(WORLDS / "short.yaml"))


@pytest.fixture(scope="module")
def curved_world() -> TunnelWorld:
    cfg = default_world_config(
        length=30.0, curvature=-0.05, curve_start=5.0, curve_length=15.0, slope=0.05, cross_slope=0.03,
        support_kind="none", wall_resolution=0.2, floor_resolution=0.1,
    )  # fmt: skip
    return TunnelWorld(cfg)


def test_shipped_worlds_load_and_meet_the_brief():
    cfg = load_world(WORLDS / "roadway.yaml")
    assert cfg.length >= 60.0
    span = cfg.featureless_span
    assert span is not None and span[1] - span[0] >= 15.0
    assert cfg.curvature != 0.0 and cfg.slope != 0.0
    assert cfg.support_kind == "props" and len(cfg.debris) >= 2 and len(cfg.obstacles) >= 1
    assert load_world(WORLDS / "short.yaml").length < 20.0


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("length: 50\nwidht: 4\n", "widht"),
        ("length: -5\n", "length"),
        ("section: oval\n", "section"),
        ("debris:\n  - {s: 5, offset: 3.0}\n", "debris[0].offset"),
        ("featureless_start: 50\nfeatureless_length: 20\n", "featureless_length"),
        ("featureless_start: 3\nfeatureless_length: 5\ndebris:\n  - {s: 5}\n", "debris[0].s"),
        ("obstacles:\n  - {s: 5, kind: pyramid}\n", "obstacles[0].kind"),
    ],
)
def test_bad_world_file_fails_with_one_line_naming_the_key(tmp_path, text, key):
    p = tmp_path / "w.yaml"
    p.write_text(text)
    with pytest.raises(SchemaError) as err:
        load_world(p)
    msg = str(err.value)
    assert "\n" not in msg
    assert str(p) in msg and key in msg


def test_centreline_is_continuous_with_unit_speed(curved_world):
    s = np.linspace(0.0, curved_world.length, 3001)
    x, y = curved_world.path.centre_xy(s)
    step = np.hypot(np.diff(x), np.diff(y))
    assert np.allclose(step, s[1] - s[0], rtol=1e-6)
    # heading matches the direction of travel
    psi = curved_world.heading(s[:-1] + (s[1] - s[0]) / 2)
    assert np.allclose(np.arctan2(np.diff(y), np.diff(x)), psi, atol=1e-4)
    T = curved_world.centerline(12.0)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(s=st.floats(0.0, 30.0), d=st.floats(-1.9, 1.9))
def test_project_inverts_path_coordinates(curved_world, s, d):
    x, y = curved_world.path.xy_of(np.array([s]), np.array([d]))
    s2, d2 = curved_world.project(x, y)
    assert s2[0] == pytest.approx(s, abs=1e-9)
    assert d2[0] == pytest.approx(d, abs=1e-9)


def test_analytic_floor_matches_the_mesh(curved_world, short_world):
    for w in (curved_world, short_world):
        rng = np.random.default_rng(3)
        s = rng.uniform(0.5, w.length - 0.5, 400)
        d = rng.uniform(-1.0, 1.0, 400)
        x, y = w.path.xy_of(s, d)
        z = w.floor_height(x, y)
        t, n, cls = w.raycast_full(np.column_stack([x, y, z + 1.0]), np.tile([0.0, 0.0, -1.0], (400, 1)))
        ok = cls == CLASS_NAMES.index("floor")
        assert ok.mean() > 0.95  # a few rays land on a prop foot or an obstacle
        # the mesh is a piecewise-linear sample of the analytic floor: millimetres on the floor,
        # a few centimetres at most on the rough debris (relief wavelengths down to 8 cm)
        err = np.abs((1.0 - t)[ok])
        assert np.percentile(err, 95) < 0.005 and err.max() < 0.05
        up = np.abs(n[ok, 2])
        assert np.median(up) > 0.99 and np.all(up > 0.5)


def test_rays_from_inside_always_hit_and_normals_are_unit(short_world):
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(2000, 3))
    origin = short_world.centerline(6.0)[:3, 3] + [0, 0, 1.2]
    t, n = short_world.raycast(np.tile(origin, (2000, 1)), dirs)
    assert np.all(np.isfinite(t)) and np.all(t > 0.0) and np.all(t < 15.0)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)


def test_debris_volume_known_exactly_for_a_smooth_pile():
    pile = DebrisPile(s=5.0, offset=0.5, length=1.6, width=1.0, height=0.4, roughness=0.0)
    w = TunnelWorld(default_world_config(length=10.0, debris=[pile], support_kind="none"))
    (d,) = w.debris
    analytic = math.pi * 0.4 * 0.8 * 0.5 * (0.5 - 2 / math.pi**2)
    assert d["volume_envelope_m3"] == pytest.approx(analytic, rel=1e-12)
    assert d["volume_m3"] == pytest.approx(analytic, rel=1e-5)


def test_debris_volume_truth_matches_the_generated_mesh():
    pile = DebrisPile(s=5.0, offset=-0.4, length=1.8, width=1.2, height=0.45, roughness=0.35)
    cfg = default_world_config(length=10.0, debris=[pile], support_kind="none", floor_resolution=0.02)
    w = TunnelWorld(cfg)
    (d,) = w.debris
    # integrate the meshed floor above the debris-free floor by vertical rays on a 1 cm grid
    cx, cy, _ = d["centre"]
    g = np.arange(-1.0, 1.0, 0.01) + 0.005
    X, Y = np.meshgrid(cx + g, cy + g)
    x, y = X.ravel(), Y.ravel()
    base = w.floor_height(x, y, debris=False)
    t, _ = w.raycast(np.column_stack([x, y, base + 2.0]), np.tile([0.0, 0.0, -1.0], (len(x), 1)))
    mesh_vol = float(np.clip(2.0 - t, 0, None).sum() * 0.01**2)
    assert mesh_vol == pytest.approx(d["volume_m3"], rel=0.02)
    # and the relief really changes the surface (not just the smooth envelope)
    smooth = TunnelWorld(default_world_config(length=10.0, support_kind="none",
                                              debris=[DebrisPile(**{**pile.__dict__, "roughness": 0.0})]))  # fmt: skip
    h_rough = w.floor_height(x, y) - base
    h_smooth = smooth.floor_height(x, y) - smooth.floor_height(x, y, debris=False)
    assert np.abs(h_rough - h_smooth).max() > 0.05


def test_truth_is_json_and_cross_sections_match_the_nominal_shape(short_world):
    truth = json.loads(json.dumps(short_world.truth()))
    cfg = short_world.config
    assert truth["featureless_span"] == {"start_s": 7.5, "end_s": 11.5}
    assert len(truth["stations"]) == int(cfg.length / cfg.station_spacing) + 1
    nominal = truth["nominal_section"]["area_m2"]
    for sec in truth["stations"]:
        assert sec["area_m2"] == pytest.approx(nominal, rel=0.05)
        assert sec["width_m"] == pytest.approx(cfg.width, abs=0.2)
        assert sec["height_m"] == pytest.approx(cfg.height, abs=0.2)
    # inside the featureless span the walls are smooth: the section is the nominal one
    mid = [s for s in truth["stations"] if 8.5 <= s["s"] <= 10.5]
    assert mid and all(abs(s["area_m2"] - nominal) < 0.02 * nominal for s in mid)
    assert all(abs(s["width_m"] - cfg.width) < 1e-3 for s in mid)
    # debris reduces the clear area at its station
    pile = truth["debris"][0]
    at = short_world.cross_section(pile["s"])
    assert at["area_m2"] - at["clear_area_m2"] == pytest.approx(0.5 * pile["height_m"] * pile["width_m"], rel=0.3)
    # supports: none inside the featureless span
    for sup in truth["supports"]:
        assert not 7.0 <= sup["s"] <= 12.0


def test_cross_section_area_of_a_smooth_rectangular_tunnel_is_exact():
    w = TunnelWorld(default_world_config(length=6.0, section="rectangular", width=3.0, height=2.5, wall_roughness=0.0,
                                         support_kind="none"))  # fmt: skip
    sec = w.cross_section(3.0)
    assert sec["area_m2"] == pytest.approx(7.5, rel=1e-6)
    assert sec["width_m"] == pytest.approx(3.0, abs=1e-9)
    assert sec["height_m"] == pytest.approx(2.5, abs=1e-9)


def test_featureless_span_has_smooth_walls_and_no_supports(short_world):
    cfg = short_world.config
    m = profile_samples(cfg)
    rough_in = short_world._ring(np.array([9.5]), m)
    nominal = section_profile(cfg, m)
    assert np.allclose(rough_in[0][0], nominal[1]) and np.allclose(rough_in[1][0], nominal[2])
    rough_out = short_world._ring(np.array([2.5]), m)
    dev = np.hypot(rough_out[0][0] - nominal[1], rough_out[1][0] - nominal[2])
    assert dev.std() > 0.3 * cfg.wall_roughness
    # no prop is hit by a ray along the axis at prop height inside the span
    origin = short_world.centerline(8.0)[:3, 3] + [0, cfg.prop_offset - 0.02, 1.0]
    t, _, cls = short_world.raycast_full(origin[None, :], short_world.centerline(8.0)[:3, 0][None, :])
    assert t[0] > 3.4 or cls[0] != CLASS_NAMES.index("support")


def test_same_seed_same_world_other_seed_other_walls():
    a = TunnelWorld(default_world_config(length=5.0, seed=3, support_kind="none"))
    b = TunnelWorld(default_world_config(length=5.0, seed=3, support_kind="none"))
    c = TunnelWorld(default_world_config(length=5.0, seed=4, support_kind="none"))
    va, vb, vc = (np.asarray(w.mesh_legacy().vertices) for w in (a, b, c))
    assert np.array_equal(va, vb)
    assert not np.allclose(va, vc)
