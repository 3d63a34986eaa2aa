"""Image enhancement for mine lighting: the source's measures move the right way on a synthetic lamp-lit frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from tunnelbot.recon import enhance as en
from tunnelbot.recon.errors import InputDataError


def mine_lit(h=240, w=320, seed=0):
    """Rock texture under a cap lamp: a dim frame with a clipped hot spot and sensor noise."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((h, w), np.float32)
    for s in (1, 3, 10):
        tex += cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), s) * s**0.5
    tex = 0.5 + 0.12 * tex / tex.std()
    yy, xx = np.mgrid[0:h, 0:w]
    lamp = 2.5 * np.exp(-((xx - 0.75 * w) ** 2 + (yy - 0.35 * h) ** 2) / (2 * (0.1 * w) ** 2)) + 0.04
    rad = np.clip(tex * lamp + rng.normal(size=(h, w)) * 0.005, 0, None)
    g = np.clip(rad ** (1 / 2.2) * 150, 0, 255).astype(np.uint8)
    return cv2.merge([g, (g * 0.95).astype(np.uint8), (g * 0.9).astype(np.uint8)])


def test_measures_of_known_images():
    flat = np.full((50, 50), 77, np.uint8)
    assert en.mean_pixel_value(flat) == pytest.approx(77)
    assert en.entropy(flat) == 0.0
    two = np.zeros((50, 50), np.uint8)
    two[:, 25:] = 255
    assert en.entropy(two) == pytest.approx(1.0)
    noisy = np.clip(128 + np.random.default_rng(0).normal(scale=10, size=(200, 200)), 0, 255).astype(np.uint8)
    assert en.noise_sigma(noisy) == pytest.approx(10, rel=0.15)


def test_enhancement_measures_move_the_right_way():
    img = mine_lit()
    before = en.measure(img)
    he, cl, wv = (en.measure(f(img)) for f in (en.equalize, en.clahe, en.wavelet_enhance))
    # every method brightens the dim frame
    # (the wavelet method halves the stops of under-exposure by default, and has no global stretch)
    assert he.mean > before.mean + 20 and cl.mean > before.mean + 5 and wv.mean > before.mean + 10
    # a global point mapping cannot add information; the local methods do
    assert he.entropy <= before.entropy + 1e-9
    assert cl.entropy > before.entropy and wv.entropy > before.entropy
    # the source's claim for the wavelet method: brighter without amplifying noise as much as HE
    assert wv.noise < he.noise


def test_wavelet_lifts_shadows_and_keeps_colour_and_shape():
    img = mine_lit(seed=1)
    out = en.wavelet_enhance(img)
    assert out.shape == img.shape and out.dtype == np.uint8
    g0, g1 = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)
    dark = g0 < np.quantile(g0, 0.3)
    # under-exposed part lifted: about sqrt(band edge / local mean) at the default strength 0.5
    assert g1[dark].mean() > 1.5 * g0[dark].mean()
    # the hot spot is compressed, not blown out: hardly any pixel saturates, its texture is kept
    assert np.mean(g1 >= 250) < 0.01
    spot = g0 >= np.quantile(g0, 0.98)
    assert g1[spot].std() > 0.5 * g0[spot].std()
    grey = en.wavelet_enhance(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert grey.ndim == 2
    # odd sizes survive the DWT round trip
    assert en.wavelet_enhance(img[:101, :77]).shape == (101, 77, 3)


def test_bad_image_is_one_clear_error():
    with pytest.raises(InputDataError, match="8-bit"):
        en.equalize(np.zeros((10, 10), np.float32))
    with pytest.raises(InputDataError, match="levels"):
        en.wavelet_enhance(np.zeros((10, 10), np.uint8), levels=0)


def test_on_real_kitchen_frames():
    from conftest import shared_data

    d = shared_data("7scenes-kitchen-a")
    img = cv2.imread(str(d / "frame-000000.color.jpg"))
    before = en.measure(img)
    cl = en.measure(en.clahe(img))
    assert cl.entropy >= before.entropy - 0.05
    assert en.measure(en.equalize(img)).entropy <= before.entropy + 1e-9


def test_exposure_target_lifts_compresses_and_keeps_the_well_exposed():
    from hypothesis import given
    from hypothesis import strategies as st

    lo, hi = en.WELL_EXPOSED
    assert 0.25 < lo < 0.35 and 0.7 < hi < 0.78  # ±1.5 stops around 18 % grey at gamma 2.2

    @given(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 0.9))
    def prop(a, b, strength):
        m = np.array([min(a, b), max(a, b)])
        t = en.exposure_target(m, strength=strength)
        assert t[0] <= t[1] + 1e-12  # monotone: no region overtakes a brighter one
        mc = np.clip(m, 1e-3, 1 - 1e-3)
        for x, y in zip(mc, t, strict=True):
            if x < lo:
                assert x - 1e-9 <= y <= lo + 1e-9  # lifted, not past the band
            elif x > hi:
                assert hi - 1e-9 <= y <= x + 1e-9  # compressed, not past the band
            else:
                assert y == pytest.approx(x)

    prop()


def test_well_exposed_image_is_left_nearly_unchanged():
    img = mine_lit()
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    mid = np.clip(128 + 0.4 * (g - g.mean()), 0, 255).astype(np.uint8)  # same texture, mid-grey, no lamp
    out = en.wavelet_enhance(mid)
    assert abs(float(out.mean()) - float(mid.mean())) < 1.5
    assert en.entropy(out) >= en.entropy(mid) - 0.02


def test_wavelet_on_real_frames_raises_mean_and_entropy_not_noise():
    from conftest import shared_data

    d = shared_data("7scenes-kitchen-a")
    for k in (0, 20, 40):
        img = cv2.imread(str(d / f"frame-{k:06d}.color.jpg"))
        before, wv, he = en.measure(img), en.measure(en.wavelet_enhance(img)), en.measure(en.equalize(img))
        assert wv.mean >= before.mean and wv.entropy >= before.entropy
        assert wv.noise <= he.noise
