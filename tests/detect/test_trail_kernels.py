"""The trail detector's Numba kernels and shortcuts equal the straightforward NumPy/OpenCV
versions they replace (exactly, or to rounding where noted)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from scatterscan.detect import trail as T
from scatterscan.detect.trails import inpaint_bands


def _data(seed, shape=(203, 311)):
    rng = np.random.default_rng(seed)
    img = rng.gamma(2.0, 50.0, shape)
    valid = rng.random(shape) > 0.15
    valid[40:90, 100:180] = False
    return img, valid


@pytest.mark.parametrize("f", [2, 3, 7])
def test_reduce_is_the_block_mean_and_any(f):
    img, valid = _data(f)
    h2, w2 = img.shape[0] // f, img.shape[1] // f
    small, small_mask = T.reduce_blocks(img, ~valid, f)
    ref = img[: h2 * f, : w2 * f].reshape(h2, f, w2, f).mean(axis=(1, 3))
    np.testing.assert_allclose(small, ref, rtol=1e-14)
    np.testing.assert_array_equal(small_mask,
                                  (~valid)[: h2 * f, : w2 * f].reshape(h2, f, w2, f).any(axis=(1, 3)))


@pytest.mark.parametrize("theta", [0.0, 0.3, np.pi / 2, 2.0, 1e-12, np.pi / 2 + 1e-10])
def test_band_pixels_are_those_of_the_whole_image_test(theta):
    img, valid = _data(1)
    region_a = valid & (img > 100)
    line = T.ImageLine(np.array([151.3, 97.8]), np.array([np.cos(theta), np.sin(theta)]))
    band = T.band_pixels(img, valid, region_a, line, 17.5)
    h, w = img.shape
    u = np.arange(w, dtype=np.float64) - line.p0[0]
    v = np.arange(h, dtype=np.float64) - line.p0[1]
    rows, cols = np.nonzero(np.abs(v[:, None] * line.n[1] + u[None, :] * line.n[0]) <= 17.5)
    np.testing.assert_array_equal(band.coords, np.stack([cols, rows], -1).astype(float))
    np.testing.assert_array_equal(band.values, img[rows, cols])
    np.testing.assert_array_equal(band.ok, valid[rows, cols])
    np.testing.assert_array_equal(band.in_a, region_a[rows, cols])


@pytest.mark.parametrize("theta", [0.0, 0.7, np.pi / 2, 2.5])
def test_band_mask_equals_the_mgrid_version(theta):
    shape = (203, 311)
    d = np.array([np.cos(theta), np.sin(theta)])
    n = np.array([-d[1], d[0]])
    start = np.array([20.25, 180.5])
    stop = start + 150.0 * d
    got, (r0, r1, c0, c1) = T.band_and_box(shape, start, stop, d, n, 4.3)
    assert got[r0:r1, c0:c1].sum() == got.sum() > 100  # the box holds the band
    for f in (2, 3):
        h2, w2 = shape[0] // f, shape[1] // f
        np.testing.assert_array_equal(T.block_any(got, f, (h2, w2), (r0, r1, c0, c1)),
                                      T.block_any(got, f, (h2, w2)))
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w]
    rel_u, rel_v = uu - start[0], vv - start[1]
    t = rel_u * d[0] + rel_v * d[1]
    s = rel_u * n[0] + rel_v * n[1]
    length = float((stop - start) @ d)
    want = (np.abs(s) <= 4.3) & (t >= -4.3) & (t <= length + 4.3)
    np.testing.assert_array_equal(got, want)


def _block_sigma_reference(resid, valid, block):
    """The former NumPy implementation of ``block_sigma``."""
    h, w = resid.shape
    nby, nbx = -(-h // block), -(-w // block)
    pad = np.full((nby * block, nbx * block), np.nan)
    pad[:h, :w] = np.where(valid, resid, np.nan)
    tiles = pad.reshape(nby, block, nbx, block).transpose(0, 2, 1, 3).reshape(nby * nbx, -1)
    count = np.sum(~np.isnan(tiles), axis=-1)
    enough = count >= max(16, tiles.shape[-1] // 8)
    glob = T.MAD_TO_SIGMA * T.mad(resid[valid])
    sig = np.full(nby * nbx, glob)
    if enough.any():
        t, n = tiles[enough], count[enough]
        med = T.nan_median_rows(t, n)
        sig[enough] = T.MAD_TO_SIGMA * T.nan_median_rows(np.abs(t - med[:, None]), n)
    sig = np.maximum(sig, max(0.1 * glob, T.SIGMA_FLOOR)).reshape(nby, nbx)
    full = cv2.resize(sig, (nbx * block, nby * block), interpolation=cv2.INTER_LINEAR)
    return full[:h, :w]


@pytest.mark.parametrize("block", [16, 23, 40])
def test_block_sigma_equals_the_numpy_version(block):
    img, valid = _data(block)
    resid = np.log(img) - np.log(img).mean()
    np.testing.assert_array_equal(T.block_sigma(resid, valid, block),
                                  _block_sigma_reference(resid, valid, block))


def _local_linear_reference(values, weights, sigma):
    """The former implementation: nine 2D filters, then the solve in NumPy."""
    r = int(np.ceil(3.0 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float32) / np.float32(sigma)
    g = np.exp(-0.5 * x * x)
    kern = (g, x * g, x * x * g)
    sel = weights > 0
    offset = float(np.median(values[sel])) if sel.any() else 0.0
    w32 = weights.astype(np.float32)
    wf = (weights * (values - offset)).astype(np.float32)

    def conv(src, i, j):
        out = cv2.sepFilter2D(src, cv2.CV_32F, kern[i], kern[j], borderType=cv2.BORDER_CONSTANT)
        return out.astype(np.float64)

    m00 = conv(w32, 0, 0)
    m00 += 1e-6 * float(m00.max()) + 1e-30
    m10, m01, m11 = conv(w32, 1, 0), conv(w32, 0, 1), conv(w32, 1, 1)
    m20, m02 = conv(w32, 2, 0) + 1e-3 * m00, conv(w32, 0, 2) + 1e-3 * m00
    b0, b1, b2 = conv(wf, 0, 0), conv(wf, 1, 0), conv(wf, 0, 1)
    c0 = m20 * m02 - m11 * m11
    c1 = m01 * m11 - m10 * m02
    c2 = m10 * m11 - m01 * m20
    return (c0 * b0 + c1 * b1 + c2 * b2) / (m00 * c0 + m10 * c1 + m01 * c2) + offset


@pytest.mark.parametrize("sigma", [6.0, 14.8])
def test_local_linear_equals_the_nine_filter_version(sigma):
    img, valid = _data(int(sigma))
    values = np.log(img)
    np.testing.assert_array_equal(T.local_linear(values, valid.astype(np.float64), sigma),
                                  _local_linear_reference(values, valid.astype(np.float64), sigma))


def test_float32_values():
    x = np.random.default_rng(0).normal(size=(31, 17)) * 1e3
    np.testing.assert_array_equal(T.float32_values(x), x.astype(np.float32).astype(np.float64))


class _Tr:
    def __init__(self, mask):
        self.trail_mask = mask


def _fill_reference(img, band):
    """The bands' fill of ``inpaint_bands`` computed over the whole image."""
    out = img.copy()
    band = band.copy()
    sigma = max(2.0, float(cv2.distanceTransform(band, cv2.DIST_L2, 3).max()))
    for _ in range(4):
        w = (band == 0).astype(np.float64)
        k = int(2 * np.ceil(3 * sigma) + 1)
        num = cv2.GaussianBlur(np.where(w > 0, out, 0.0), (k, k), sigma,
                               borderType=cv2.BORDER_REFLECT)
        den = cv2.GaussianBlur(w, (k, k), sigma, borderType=cv2.BORDER_REFLECT)
        fill = (band > 0) & (den > 1e-3)
        out[fill] = num[fill] / den[fill]
        band[fill] = 0
        if not band.any():
            break
        sigma *= 2.0
    return out


def _bands(where, shape):
    masks = [np.zeros(shape, bool), np.zeros(shape, bool)]
    if where == "inside":
        masks[0][100:104, 60:250] = True
        masks[1][150:230, 200:203] = True
    else:
        masks[0][0:3, 0:400] = True
        masks[1][100:300, 395:400] = True
    band = np.zeros(shape, np.uint8)
    for m in masks:
        band |= m.astype(np.uint8)
    return [_Tr(m) for m in masks], cv2.dilate(band, np.ones((5, 5), np.uint8))


@pytest.mark.parametrize("where", ["inside", "edge"])
def test_inpaint_on_the_bands_box_equals_the_whole_image(where):
    img, _ = _data(5, (300, 400))
    trails, band = _bands(where, img.shape)
    want = _fill_reference(T.float32_values(img), band)
    got = inpaint_bands(T.float32_values(img), [t.trail_mask for t in trails])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    # outside the dilated bands nothing changes
    np.testing.assert_array_equal(got[band == 0], T.float32_values(img)[band == 0])


def test_band_fill_is_the_smooth_background():
    vv, uu = np.mgrid[0:300, 0:400].astype(np.float64)
    bg = 1e-8 * (1.0 + 0.001 * uu + 0.0005 * vv)  # radiance-like scale, a gentle ramp
    trails, band = _bands("inside", bg.shape)
    img = bg.copy()
    img[101:103, 60:250] *= 50.0  # a bright trail inside the first band
    got = inpaint_bands(img.copy(), [t.trail_mask for t in trails])
    inside = band > 0
    # the trail is gone and the fill follows the ramp (within 0.5 %: the weights are
    # one-sided at the bands' ends, where the ramp biases the mean)
    np.testing.assert_allclose(got[inside], bg[inside], rtol=5e-3)
    # a constant image is filled with the constant
    flat = np.full(bg.shape, 3e-9)
    np.testing.assert_allclose(inpaint_bands(flat.copy(), [t.trail_mask for t in trails]), flat, rtol=1e-12)


def _measure_slices_reference(band, line, core, outer):
    """The NumPy version of ``measure_slices`` (bincounts; the projections written out,
    as the kernel computes them)."""
    rel = band.coords - line.p0
    s = rel[:, 0] * line.n[0] + rel[:, 1] * line.n[1]
    t = rel[:, 0] * line.d[0] + rel[:, 1] * line.d[1]
    m = np.abs(s) <= outer
    s, t, v, good, in_a = s[m], t[m], band.values[m], band.ok[m], band.in_a[m]
    t0 = np.floor(t.min()) if t.size else 0.0
    idx = (t - t0).astype(np.int64)
    nb = int(idx.max()) + 1 if idx.size else 0
    ones = np.ones_like(s)

    def total(x, sel):
        return np.bincount(idx[sel], weights=x[sel], minlength=nb)

    wing = good & (np.abs(s) > core)
    res, fitted = T.slice_background(idx, nb, s, v, wing)
    noise = np.sqrt(total(res * res, wing) / np.maximum(total(ones, wing) - 2.0, 1.0))
    is_core = np.abs(s) <= core
    cm = is_core & good
    n_core, signal = total(ones, cm), total(res, cm)
    centroid = total(res * s, cm) / np.where(signal != 0, signal, 1.0)
    centres = t0 + np.arange(nb) + 0.5
    t_mean = np.where(n_core > 0, total(t, cm) / np.maximum(n_core, 1.0), centres)
    complete = ((total(ones, is_core & ~good) == 0) & fitted
                & (total(ones, wing & (s < 0)) >= 2) & (total(ones, wing & (s > 0)) >= 2)
                & (n_core >= 2) & T.core_inside(line, centres, core, band.size))
    noise = T.smooth_noise(noise, complete)
    snr = signal / np.maximum(noise * np.sqrt(np.maximum(n_core, 1.0)), 1e-300)
    usable = complete & (signal > 0) & (np.abs(centroid) <= core)
    spread = total((s - centroid[idx]) ** 2, cm)
    var = noise**2 * spread / np.where(signal > 0, signal, np.inf) ** 2
    in_core_a = total(in_a.astype(np.float64), cm) > 0
    return T.Slices(t_mean, centroid, snr, var, usable, in_core_a)


@pytest.mark.parametrize("theta", [0.0, 0.4, np.pi / 2, 2.2])
def test_measure_slices_equals_the_bincount_version(theta):
    img, valid = _data(int(10 * theta) + 3)
    p0 = np.array([150.2, 101.7])
    d = np.array([np.cos(theta), np.sin(theta)])
    n = np.array([-d[1], d[0]])
    uu, vv = np.meshgrid(np.arange(img.shape[1]), np.arange(img.shape[0]))
    across = (uu - p0[0]) * n[0] + (vv - p0[1]) * n[1]
    img = img + 4000.0 * np.exp(-0.5 * (across / 1.3) ** 2)  # a trail on the noise
    line = T.ImageLine(p0 + 0.3 * n, d)
    band = T.band_pixels(img, valid, valid & (img > 300), line, 14.0)
    for core, outer in ((3.0, 7.5), (1.2, 4.0), (6.0, 30.0)):
        got = T.measure_slices(band, line, core, outer)
        ref = _measure_slices_reference(band, line, core, outer)
        for name in ("t", "offset", "snr", "var", "usable", "in_a"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
        assert got.usable.sum() > 20  # the comparison covers usable slices


def test_measure_slices_of_an_empty_band():
    band = T.Band(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), (10, 10))
    got = T.measure_slices(band, T.ImageLine(np.zeros(2), np.array([1.0, 0.0])), 2.0, 5.0)
    assert got.t.size == 0 and got.usable.size == 0


@pytest.mark.parametrize("f", [2, 3, 7])
def test_block_any_is_the_reduced_mask(f):
    _, valid = _data(f + 20)
    mask = ~valid
    h2, w2 = mask.shape[0] // f, mask.shape[1] // f
    ref = mask[: h2 * f, : w2 * f].reshape(h2, f, w2, f).any(axis=(1, 3))
    np.testing.assert_array_equal(T.block_any(mask, f, (h2, w2)), ref)
    np.testing.assert_array_equal(T.block_any(mask, f, (h2, w2)), T.reduce_image(valid, mask, f)[1])


@pytest.mark.parametrize("margin", [0, 1, 3, 6])
def test_band_outside_equals_the_whole_image_dilation(margin):
    img, valid = _data(margin + 30)
    mask = np.zeros(img.shape, bool)
    mask[60:120, 150:230] = True
    mask[0:5, :] = True  # at the border
    exclude = np.zeros(img.shape, bool)
    exclude[100:110, :] = True
    line = T.ImageLine(np.array([180.0, 3.0]), np.array([0.2, 0.98]) / np.hypot(0.2, 0.98))
    got = T.band_outside(img, mask, margin, exclude, line, 12.0)
    full_valid = ~T.dilate(mask, margin) & ~exclude
    ref = T.band_pixels(img, full_valid, np.zeros(img.shape, bool), line, 12.0)
    for name in ("coords", "values", "ok", "in_a"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
    assert (~got.ok).sum() > 100 and got.ok.sum() > 100


def test_band_box_of_a_band_outside_the_image():
    empty, box = T.band_and_box((203, 311), np.array([-50.0, -50.0]), np.array([-40.0, -50.0]),
                                 np.array([1.0, 0.0]), np.array([0.0, 1.0]), 2.0)
    assert not empty.any() and box == (0, 0, 0, 0)
