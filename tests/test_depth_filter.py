"""Depth preprocessing on synthetic depth with known truth: masks, MRF denoiser, bilateral baseline."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.recon import depth_filter as df
from tunnelbot.recon.errors import InputDataError

H, W = 424, 512
FX = FY = 365.0
CX, CY = 256.0, 212.0


def plane_depth(normal, dist, h=H, w=W):
    """Depth of the plane n·p = dist seen by the pinhole camera (metres)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = (np.arange(w) - CX) / FX
    v = (np.arange(h) - CY) / FY
    U, V = np.meshgrid(u, v)
    return (dist / (n[0] * U + n[1] * V + n[2])).astype(np.float32)


def kinect_noise(z, rng):
    """Axial noise growing ~z², about 1.7 mm at 1 m and 6 mm at 3 m (Kinect v2 figures)."""
    return (z + rng.normal(size=z.shape) * (0.0012 + 0.0005 * z**2)).astype(np.float32)


def box_scene(step=1.2):
    """A tilted back wall and a box ``step`` metres nearer; returns truth, box mask, grey image."""
    back = plane_depth([0.3, 0.0, 1.0], 3.0)
    box = np.zeros((H, W), bool)
    box[120:320, 150:350] = True
    truth = np.where(box, back - step, back).astype(np.float32)
    grey = np.where(box, 150, 80).astype(np.uint8)
    return truth, box, grey


def near_edge(box, px=3):
    import cv2

    edge = cv2.morphologyEx(box.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    return cv2.dilate(edge.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def rms(e):
    return float(np.sqrt(np.mean(e**2)))


def test_flying_pixels_are_flagged_and_real_edges_kept():
    truth, _, _ = box_scene()
    rng = np.random.default_rng(1)
    d = kinect_noise(truth, rng)
    # a ToF camera mixes foreground and background in the column right of the box edge
    col = 350
    alpha = rng.uniform(0.2, 0.8, size=200)
    d[120:320, col] = alpha * truth[120:320, col - 1] + (1 - alpha) * truth[120:320, col + 1]
    spikes = (rng.integers(10, H - 10, 50), rng.integers(10, 140, 50))
    d[spikes] += 0.4
    fly = df.flying_pixel_mask(d, FX, FY)
    assert fly[120:320, col].mean() > 0.95
    assert fly[spikes].mean() > 0.95
    # the true edge pixels on both sides survive: each has a continuous neighbour on its own surface
    assert fly[125:315, col - 1].mean() < 0.02
    assert fly[125:315, col + 1].mean() < 0.02
    others = np.ones((H, W), bool)
    others[:, col] = False
    others[spikes] = False
    assert fly[others].mean() < 0.005


@settings(max_examples=15, deadline=None)
@given(angle=st.floats(0.0, 80.0), dist=st.floats(0.8, 5.0))
def test_incidence_angle_of_a_plane(angle, dist):
    a = np.deg2rad(angle)
    z = plane_depth([np.sin(a), 0.0, np.cos(a)], dist)
    z[(z <= 0) | (z > 100)] = 0
    ang = df.incidence_angle(z, FX, FY, CX, CY)
    # at the principal point the ray is the optical axis, so the incidence equals the tilt
    assert np.rad2deg(ang[int(CY), int(CX)]) == pytest.approx(angle, abs=0.5)
    mask = df.incidence_mask(z, FX, FY, CX, CY, np.deg2rad(80.0))
    assert mask[int(CY), int(CX)] == (angle < 79.5) or abs(angle - 80.0) < 0.5


def test_incidence_mask_keeps_both_sides_of_a_discontinuity():
    truth, _, _ = box_scene()
    mask = df.incidence_mask(truth, FX, FY, CX, CY, np.deg2rad(75.0))
    # the back wall is tilted 17°, the box face 17°: nothing grazing, edges included
    assert mask.all()


def test_range_mask():
    d = np.array([[0.0, 0.3, 0.6, 4.0, 9.0]], np.float32)
    assert df.range_mask(d, 0.5, 8.0).tolist() == [[False, False, True, True, False]]


def test_mrf_lowers_error_below_none_and_bilateral_without_rounding_edges():
    truth, box, grey = box_scene()
    d = kinect_noise(truth, np.random.default_rng(2))
    edge = near_edge(box, 3)
    out_mrf = df.MRFDenoiser()(d, grey)
    out_bil = df.bilateral_filter(d)
    e_none, e_mrf, e_bil = d - truth, out_mrf - truth, out_bil - truth
    assert rms(e_mrf[~edge]) < 0.5 * rms(e_none[~edge])
    assert rms(e_mrf[~edge]) < rms(e_bil[~edge])
    assert rms(e_mrf[edge]) < rms(e_none[edge])
    # no pixel near the 1.2 m step is pulled towards the other surface
    assert np.abs(e_mrf[edge]).max() < 0.05


def test_mrf_keeps_a_small_step_sharp_where_bilateral_rounds_it():
    """A 4 cm step (a rock edge on the floor) at 1.5 m: 10-90 % step width in pixels."""
    truth = np.full((H, W), 1.5, np.float32)
    truth[:, W // 2 :] -= 0.04
    d = kinect_noise(truth, np.random.default_rng(3))
    grey = np.where(truth < 1.5, 140, 90).astype(np.uint8)

    def width(img):
        prof = np.median(img[100:300], axis=0)  # median over rows: the step response
        lo, hi = 1.5 - 0.9 * 0.04, 1.5 - 0.1 * 0.04
        return int(np.sum((prof > lo) & (prof < hi)))

    assert width(df.MRFDenoiser()(d, grey)) <= 1
    assert width(df.MRFDenoiser()(d)) <= 1  # the depth term alone holds a step of ~12 noise sigmas
    assert width(df.bilateral_filter(d, sigma_depth=0.03)) >= 2


def test_invalid_pixels_stay_invalid_and_do_not_pull_neighbours():
    truth = np.full((60, 80), 2.0, np.float32)
    d = truth.copy()
    d[20:40, 30:50] = 0.0
    out = df.mrf_denoise(d)
    assert (out[20:40, 30:50] == 0).all()
    np.testing.assert_allclose(out[d > 0], 2.0, atol=1e-5)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), lam=st.floats(0.0, 20.0), iters=st.integers(0, 6))
def test_mrf_is_a_weighted_mean(seed, lam, iters):
    """Every update is a convex combination, so the output stays within the input's range."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.5, 4.0, size=(30, 40)).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = 0.0
    out = df.MRFDenoiser(lam=lam, iterations=iters)(d, rng.integers(0, 255, d.shape).astype(np.uint8))
    v = d > 0
    assert (out[~v] == 0).all()
    assert out[v].min() >= d[v].min() - 1e-5 and out[v].max() <= d[v].max() + 1e-5


def _reference_mrf(d, g8, lam=4.0, iters=4, sigma_depth=0.004, sigma_color=12.0):
    """The energy's Jacobi update written plainly (float64, np.roll over a padded frame): the oracle."""
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float64)
    valid = d > 0
    med = cv2.medianBlur(d.astype(np.float32), 3).astype(np.float64)
    med = np.where(np.abs(med - d) < 3 * sigma_depth * d * d, med, d)
    G = np.where(valid, 1.0 / (sigma_depth * np.maximum(med, 0.3)), 1e6)
    Gp, Dp = np.pad(G, 1, constant_values=1e6), np.pad(d, 1)
    inside = np.pad(np.ones(d.shape, bool), 1)
    gp = None if g8 is None else np.pad(g8.astype(np.float64), 1)
    core = (slice(1, -1), slice(1, -1))
    nbrs = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]

    def shift(a, dr, dc):  # a[r + dr, c + dc]
        return np.roll(a, (-dr, -dc), axis=(0, 1))

    W = {}
    for dr, dc in nbrs:
        w = lam / np.hypot(dr, dc) / (1.0 + (Gp - shift(Gp, dr, dc)) ** 2)
        if gp is not None:
            w = w / (1.0 + (np.abs(gp - shift(gp, dr, dc)) / sigma_color) ** 2)
        W[(dr, dc)] = np.where(inside & shift(inside, dr, dc), w, 0.0)
    den = valid + sum(W[k][core] for k in nbrs)
    x = Dp.copy()
    for _ in range(iters):
        num = d + sum(W[(dr, dc)][core] * shift(x, dr, dc)[core] for dr, dc in nbrs)
        x[core] = num / np.maximum(den, 1e-12)
    return np.where(valid, x[core], 0.0)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    color=st.booleans(),
    iters=st.integers(0, 5),
)
def test_mrf_matches_the_energy_written_plainly(seed, h, w, color, iters):
    """The compiled loops against the update written as whole-array numpy (any size, down to one pixel;
    0, NaN, inf and negative depth are all invalid)."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.8, 3.0, size=(h, w)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] += 0.3  # steps
    bad = rng.random(d.shape)
    d[bad < 0.05] = 0.0
    d[(bad >= 0.05) & (bad < 0.07)] = np.nan
    d[(bad >= 0.07) & (bad < 0.08)] = np.inf
    d[(bad >= 0.08) & (bad < 0.09)] = -1.0
    g8 = rng.integers(0, 255, d.shape).astype(np.uint8) if color else None
    out = df.MRFDenoiser(iterations=iters)(d, g8)
    np.testing.assert_allclose(out, _reference_mrf(d, g8, iters=iters), atol=2e-5)


def _reference_flying(d, fx, fy, angle):
    """The flying-pixel test written plainly (float64 numpy over the four grid lines): the oracle.
    Also returns where a jump is within rounding of its threshold (float32 may decide those either way)."""
    z = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float64)
    h, w = z.shape
    fly = np.zeros((h, w), bool)
    tie = np.zeros((h, w), bool)
    if h < 3 or w < 3:
        return fly, tie
    c = z[1:-1, 1:-1]
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = z[1 + dr : h - 1 + dr, 1 + dc : w - 1 + dc]
        b = z[1 - dr : h - 1 - dr, 1 - dc : w - 1 - dc]
        step = c * np.hypot(dc / fx, dr / fy) / np.tan(angle)
        jump = np.minimum(np.abs(a - c), np.abs(b - c))
        both = (a > 0) & (b > 0)
        fly[1:-1, 1:-1] |= both & (jump > step)
        tie[1:-1, 1:-1] |= both & (np.abs(jump - step) < 1e-5 * c)
    return fly & (z > 0), tie


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    h=st.integers(1, 30),
    w=st.integers(1, 30),
    angle=st.floats(np.deg2rad(3.0), np.deg2rad(40.0)),
)
def test_flying_pixels_match_the_test_written_plainly(seed, h, w, angle):
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.8, 3.0, size=(h, w)).astype(np.float32)
    d[rng.random(d.shape) < 0.2] += rng.uniform(-0.5, 0.5)  # steps and spikes
    bad = rng.random(d.shape)
    d[bad < 0.08] = 0.0
    d[(bad >= 0.08) & (bad < 0.1)] = np.nan
    d[(bad >= 0.1) & (bad < 0.11)] = -1.0
    got = df.flying_pixel_mask(d, FX, FY, angle)
    want, tie = _reference_flying(d, FX, FY, angle)
    assert not np.any((got != want) & ~tie), (np.argwhere((got != want) & ~tie), got.sum(), want.sum())


def test_one_denoiser_over_many_frames_gives_each_the_result_of_a_fresh_one():
    rng = np.random.default_rng(8)
    m = df.MRFDenoiser()
    for k in range(4):  # validity and steps change frame to frame: nothing of one frame leaks into the next
        d = rng.uniform(1.0, 3.0, size=(48, 64)).astype(np.float32)
        d[rng.random(d.shape) < 0.1 * k] = 0.0
        g8 = rng.integers(0, 255, d.shape).astype(np.uint8)
        np.testing.assert_array_equal(m(d, g8 if k % 2 else None), df.MRFDenoiser()(d, g8 if k % 2 else None))


def test_denoiser_reuses_buffers_across_sizes():
    m = df.MRFDenoiser()
    a = m(np.full((40, 50), 1.0, np.float32))
    b = m(np.full((30, 20), 2.0, np.float32))
    c = m(np.full((40, 50), 3.0, np.float32))
    assert a.shape == (40, 50) and b.shape == (30, 20) and np.allclose(c, 3.0) and np.allclose(a, 1.0)


def test_preprocess_chain():
    truth, box, grey = box_scene()
    d = kinect_noise(truth, np.random.default_rng(4))
    d[5, 5] = 12.0  # beyond range
    out = df.preprocess_depth(d, FX, FY, CX, CY, color=grey)
    assert out[5, 5] == 0
    assert (out > 0).mean() > 0.97
    assert rms((out - truth)[(out > 0) & ~near_edge(box)]) < 0.5 * rms((d - truth)[~near_edge(box)])


def test_bad_input_is_one_clear_error():
    with pytest.raises(InputDataError, match="millimetre"):
        df.mrf_denoise(np.ones((10, 10), np.uint16))
    with pytest.raises(InputDataError, match="registered"):
        df.mrf_denoise(np.ones((10, 10), np.float32), np.zeros((5, 5, 3), np.uint8))
    with pytest.raises(InputDataError, match="2-D"):
        df.flying_pixel_mask(np.ones(10, np.float32), FX, FY)
    with pytest.raises(InputDataError, match="sigma_depth"):
        df.MRFDenoiser(sigma_depth=0.0)


def test_preprocessor_keeps_the_callers_frame_and_gives_the_same_answer_twice():
    truth, _, grey = box_scene()
    d = kinect_noise(truth, np.random.default_rng(3))
    before = d.copy()
    chain = df.DepthPreprocessor(FX, FY, CX, CY)
    a, b = chain(d, grey), chain(d, grey)
    np.testing.assert_array_equal(d, before)
    np.testing.assert_array_equal(a, b)
    assert rms((a - truth)[(a > 0) & ~near_edge(truth > 0)]) < rms((d - truth)[truth > 0])
    off = df.DepthPreprocessor(FX, FY, CX, CY, df.DepthFilterConfig(mrf=False, flying_angle=0.0))(d)
    np.testing.assert_array_equal(off, d)  # every stage off: the frame as it came


@pytest.mark.parametrize(
    ("section", "key", "expected"),
    [
        ({"min_range": 3.0, "max_range": 2.0}, "depth_filter.min_range", "less than max_range"),
        ({"max_incidence": 2.0}, "depth_filter.max_incidence", "<= 1.5708"),
        ({"registration": "yes"}, "depth_filter.registration", "true or false"),
        ({"mrf_lambdas": 3.0}, "depth_filter.mrf_lambdas", "mrf_lambda"),
    ],
)
def test_a_bad_depth_filter_section_is_one_clear_error(section, key, expected):
    from tunnelbot.recon.pipeline import ReconConfig
    from tunnelbot.typed_yaml import from_mapping

    with pytest.raises(Exception) as err:
        from_mapping(ReconConfig, {"depth_filter": section}, source="recon.yaml")
    msg = str(err.value)
    assert "\n" not in msg and key in msg and expected in msg, msg


@pytest.mark.parametrize(
    ("info", "phrase"),
    [
        (None, None),
        ({"registration": False, "fusion": False, "median_ms": None}, "off (raw depth)"),
        ({"registration": True, "fusion": False, "median_ms": 10.94}, "on the frames registered, 10.9 ms/frame"),
        (
            {"registration": True, "fusion": True, "median_ms": 12.0},
            "on the frames registered and fused, 12.0 ms/frame",
        ),
        ({"registration": False, "fusion": True, "median_ms": None}, "on the frames fused"),
        (
            {"registration": "custom hook", "fusion": "custom hook", "median_ms": None},
            "a preprocessing hook of the caller's",
        ),
    ],
)
def test_the_metrics_phrase_says_where_the_filter_ran(info, phrase):
    assert df.describe_depth_filter(info) == phrase
