"""Color enhancement for mine lighting (dim, with hot spots from cap lamps and point lights).

The primary source enhances RGB frames before reconstruction and judges the result by two
objective measures: the mean pixel value (brightness) and the image entropy (information).
Three methods, all on the luminance only (chroma kept, so colors do not shift):

* :func:`equalize` — global histogram equalization (the source's spatial-domain baseline).
* :func:`clahe` — contrast-limited adaptive HE (OpenCV), the usual practical choice.
* :func:`wavelet_enhance` — the source's wavelet method: 2-D DWT, rebalance the low-frequency
  (LL) band so under-exposed parts are lifted and over-exposed parts compressed, boost the
  detail bands (after shrinking the noise out of them), reconstruct.

Note on the measures: a global point mapping of 8-bit levels (HE) cannot raise the 256-bin
entropy — it can only merge levels — so HE raises the mean but not the entropy; the local
methods can raise both. :func:`noise_sigma` reports the noise level too, since the source's
claim is that the mean rises "without increasing the noise".
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pywt

from .errors import InputDataError

__all__ = [
    "ImageMeasures",
    "clahe",
    "entropy",
    "equalize",
    "mean_pixel_value",
    "measure",
    "noise_sigma",
    "wavelet_enhance",
]


def _as_u8(img: np.ndarray, name: str = "image") -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3) or a.size == 0:
        raise InputDataError(
            f"{name}: expected an 8-bit grey (H, W) or BGR (H, W, 3) image, got dtype {a.dtype} shape {a.shape}"
        )
    return a


def _gray(img: np.ndarray) -> np.ndarray:
    a = _as_u8(img)
    return a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)


def _on_luma(img: np.ndarray, fn) -> np.ndarray:
    """Apply ``fn`` (uint8 grey -> uint8 grey) to the luminance, keep the chroma."""
    a = _as_u8(img)
    if a.ndim == 2:
        return fn(a)
    ycc = cv2.cvtColor(a, cv2.COLOR_BGR2YCrCb)
    ycc[..., 0] = fn(np.ascontiguousarray(ycc[..., 0]))
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)


# ---------------------------------------------------------------------------- measures


def mean_pixel_value(img: np.ndarray) -> float:
    """Mean grey level (0..255): the source's brightness measure."""
    return float(_gray(img).mean())


def entropy(img: np.ndarray) -> float:
    """Shannon entropy of the 256-bin grey histogram, in bits (0..8): the source's information measure."""
    hist = np.bincount(_gray(img).ravel(), minlength=256).astype(np.float64)
    p = hist[hist > 0] / hist.sum()
    return float(-(p * np.log2(p)).sum())


def noise_sigma(img: np.ndarray) -> float:
    """Noise standard deviation (grey levels) by Donoho's MAD estimate on the finest diagonal wavelet band."""
    _, (_, _, hh) = pywt.dwt2(_gray(img).astype(np.float32), "db1")
    return float(np.median(np.abs(hh)) / 0.6745)


@dataclass(frozen=True, kw_only=True)
class ImageMeasures:
    """The objective measures of one image."""

    mean: float
    entropy: float
    noise: float

    def to_dict(self) -> dict:
        return {"mean": self.mean, "entropy": self.entropy, "noise": self.noise}


def measure(img: np.ndarray) -> ImageMeasures:
    """Mean pixel value, entropy and noise of an image."""
    return ImageMeasures(mean=mean_pixel_value(img), entropy=entropy(img), noise=noise_sigma(img))


# ---------------------------------------------------------------------------- methods


def equalize(img: np.ndarray) -> np.ndarray:
    """Global histogram equalization of the luminance."""
    return _on_luma(img, cv2.equalizeHist)


def clahe(img: np.ndarray, *, clip_limit: float = 2.0, tiles: int = 8) -> np.ndarray:
    """Contrast-limited adaptive histogram equalization of the luminance (OpenCV)."""
    op = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=(tiles, tiles))
    return _on_luma(img, op.apply)


#: well-exposed band of local mean display values: ±1.5 stops around mid-grey (18 % linear) at
#: display gamma 2.2, i.e. 0.064..0.51 linear. Regions inside keep their brightness.
WELL_EXPOSED = ((0.18 / 2**1.5) ** (1 / 2.2), (0.18 * 2**1.5) ** (1 / 2.2))


def exposure_target(m: np.ndarray, *, strength: float = 0.5, band: tuple[float, float] = WELL_EXPOSED) -> np.ndarray:
    """Target local mean for a region of local mean ``m`` (display values 0..1).

    Identity inside the well-exposed ``band``; below it the distance to the band edge in
    stops is shrunk by ``1 − strength`` (lift); above it the same on the complement 1 − m
    (compress toward the band, never past it). Monotone and continuous, so no region
    overtakes a brighter one.
    """
    lo, hi = band
    m = np.clip(m, 1e-3, 1.0 - 1e-3)
    p = 1.0 - strength
    under = lo * (np.minimum(m, lo) / lo) ** p
    over = 1.0 - (1.0 - hi) * ((1.0 - np.maximum(m, hi)) / (1.0 - hi)) ** p
    return np.where(m < lo, under, np.where(m > hi, over, m))


def _rebalance(ll: np.ndarray, strength: float, blur_sigma: float) -> np.ndarray:
    """Exposure-driven gain on the normalised LL band (the illumination).

    Each pixel is scaled by T(m)/m, m its local mean and T :func:`exposure_target`: a region
    of mean m ends at mean T(m), and its relative (Weber) contrast is kept, as a local
    change of exposure would do (under-exposed parts gain > 1, over-exposed ones < 1,
    well-exposed ones exactly 1). A gamma instead would squeeze the lifted shadows' contrast
    and pile them up at mid-grey, which lowers the entropy.
    """
    m = np.clip(cv2.GaussianBlur(ll, (0, 0), blur_sigma), 1e-3, 1.0 - 1e-3)
    return ll * (exposure_target(m, strength=strength) / m).astype(np.float32)


def wavelet_enhance(
    img: np.ndarray,
    *,
    wavelet: str = "db2",
    levels: int = 3,
    strength: float = 0.5,
    detail_gain: float = 1.6,
    max_gain: float = 4.0,
    denoise: float = 1.0,
) -> np.ndarray:
    """The source's wavelet enhancement of the luminance (Fig. 6 of the primary source).

    1. ``levels``-level 2-D DWT of the luminance L ∈ [0, 1].
    2. Rebalance LL (the illumination) by the local exposure (:func:`_rebalance`): lift the
       under-exposed parts, compress the over-exposed ones, leave well-exposed ones alone.
    3. Details: soft-threshold at ``denoise`` × the noise level (so the mean rises without
       raising the noise), then scale by ``detail_gain`` × the local brightening ratio LL'/LL
       (capped at ``max_gain``), so texture in lifted shadows keeps its relative contrast.
    4. Inverse DWT, clipped to the 8-bit range (no global stretch: that would undo step 2's
       choice of which parts keep their brightness).
    """
    if levels < 1:
        raise InputDataError(f"wavelet_enhance: expected levels >= 1, got {levels}")

    def fn(y: np.ndarray) -> np.ndarray:
        L = y.astype(np.float32) * np.float32(1.0 / 255.0)
        lv = max(1, min(levels, pywt.dwt_max_level(min(L.shape), pywt.Wavelet(wavelet).dec_len)))
        coeffs = pywt.wavedec2(L, wavelet, level=lv, mode="symmetric")
        scale = np.float32(2.0**lv)  # orthonormal DWT scales LL by 2 per level
        ll = coeffs[0] / scale
        sigma = float(np.median(np.abs(coeffs[-1][2])) / 0.6745)  # noise in the finest diagonal band
        ll_new = _rebalance(ll, strength, blur_sigma=max(2.0, min(ll.shape) / 16))
        ratio = np.clip(ll_new / np.maximum(ll, 1e-3), 1.0 / max_gain, max_gain).astype(np.float32)
        out = [ll_new * scale]
        t = np.float32(denoise * sigma)
        for details in coeffs[1:]:
            r = cv2.resize(ratio, (details[0].shape[1], details[0].shape[0]), interpolation=cv2.INTER_LINEAR)
            r *= np.float32(detail_gain)
            # soft threshold where the details are amplified, in proportion: output noise stays
            # ~σ·(g − 1)+ … at gain g, and a part left at gain 1 is left exactly as it was
            tl = t * np.maximum(0.0, 1.0 - 1.0 / r) if t > 0 else None
            band = []
            for c in details:
                if tl is not None:
                    c = np.sign(c) * np.maximum(np.abs(c) - tl, 0)
                band.append(c * r)
            out.append(tuple(band))
        rec = pywt.waverec2(out, wavelet, mode="symmetric")[: L.shape[0], : L.shape[1]]
        return np.clip(rec * 255.0 + 0.5, 0, 255).astype(np.uint8)

    return _on_luma(img, fn)


METHODS = {"HE": equalize, "CLAHE": clahe, "wavelet": wavelet_enhance}
