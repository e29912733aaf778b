"""The lens PSF (scatterscan.physics.psf): the kernel's energy and shape, the FFT convolution
against a direct sum, and the removal of the tail."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from scatterscan.physics.psf import PSF, convolve, psf_kernel, remove_tail, tail_iterations


def test_densities_integrate_to_one() -> None:
    psf = PSF(0.8, 0.1, 4.0, 1.7)
    for f in (psf.core_density, psf.tail_density, psf.density):
        total = integrate.quad(lambda r, f=f: 2 * math.pi * r * f(r), 0, np.inf, limit=400)[0]
        assert total == pytest.approx(1.0, abs=1e-7)
    # the share within R, in closed form
    inside = integrate.quad(lambda r: 2 * math.pi * r * psf.tail_density(r), 0, 30.0)[0]
    assert inside == pytest.approx(float(psf.tail_within(30.0)), rel=1e-9)


def test_kernel_sums_to_one_less_what_lies_beyond() -> None:
    # a steep tail (p = 3): all but 1e-8 of its light within 200 px
    k = psf_kernel(PSF(0.7, 0.2, 3.0, 3.0), (200, 200))
    assert k.sum() == pytest.approx(1.0, abs=1e-7)
    # the held-out lens: what lies beyond the square is between the disc's and the circumscribed disc's
    psf = PSF(0.7, 0.005, 15.0, 1.5)
    beyond = 1.0 - psf_kernel(psf, (100, 100), "tail").sum()
    assert 1 - psf.tail_within(100 * math.sqrt(2)) < beyond < 1 - psf.tail_within(100)


def test_core_kernel_is_the_box_filtered_gaussian() -> None:
    k = psf_kernel(PSF(1.0), (12, 12))
    assert k.sum() == pytest.approx(1.0, abs=1e-12)
    d = np.arange(-12, 13)
    # per axis: the Gaussian's variance plus the pixel's box (1/12), to the sampling's aliasing
    assert float((k.sum(axis=0) * d**2).sum()) == pytest.approx(1.0 + 1.0 / 12.0, abs=3e-8)
    assert k[12, 12] == pytest.approx(math.erf(0.5 / math.sqrt(2)) ** 2, rel=1e-12)
    # a zero core is a point: the identity
    assert np.array_equal(psf_kernel(PSF(0.0), (2, 2)), np.pad([[1.0]], 2))


def test_kernel_shape() -> None:
    psf = PSF(0.7, 0.05, 6.0, 1.5)
    k = psf_kernel(psf, (40, 40))
    for flipped in (k[::-1], k[:, ::-1], k.T):
        assert np.allclose(flipped, k, rtol=1e-12, atol=0)
    row = k[40, 40:]
    assert np.all(np.diff(row) < 0)  # falls from the centre
    # far out the box filter adds laplacian / 24 to the density: 2.2e-4 of it at 40 px
    x2 = (40.0 / 6.0) ** 2
    box = -4 * 1.5 / 36.0 * (1 - 1.5 * x2) / (1 + x2) ** 2 / 24
    assert box == pytest.approx(2.2e-4, rel=0.01)
    assert k[40, 80] == pytest.approx(0.05 * float(psf.tail_density(40.0)) * (1 + box), rel=1e-6)


@pytest.mark.parametrize(("dy", "dx", "rel"), [(0, 0, 2e-3), (1, 0, 1e-3), (3, 4, 3e-4), (10, 2, 1e-5)])
def test_tail_is_box_filtered(dy: int, dx: int, rel: float) -> None:
    psf = PSF(0.0, 0.1, 2.0, 1.5)
    k = psf_kernel(psf, (12, 12), "tail")
    exact = integrate.dblquad(lambda y, x: float(psf.tail_density(math.hypot(y, x))),
                              dx - 0.5, dx + 0.5, dy - 0.5, dy + 0.5, epsabs=1e-14)[0]
    assert k[12 + dy, 12 + dx] == pytest.approx(exact, rel=rel)


def test_convolution_is_the_direct_sum() -> None:
    rng = np.random.default_rng(1)
    img = rng.random((13, 17))
    psf = PSF(0.7, 0.05, 3.0, 1.5)
    k = psf_kernel(psf, (12, 16))
    direct = np.zeros_like(img)
    for i in range(13):
        for j in range(17):
            direct[i, j] = (img * k[12 + i - np.arange(13)[:, None], 16 + j - np.arange(17)[None, :]]).sum()
    out = convolve(img, psf)
    assert np.abs(out - direct).max() < 1e-14
    tail = convolve(img, psf, "tail")
    assert np.abs(tail - convolve(img, PSF(0.0, 0.49, 3.0, 1.5), "tail")).max() < 1e-15  # epsilon not in it
    assert convolve(img.astype(np.float32), psf).dtype == np.float32


def test_convolution_keeps_the_light_within_the_frame() -> None:
    img = np.zeros((31, 41))
    img[15, 20] = 1.0
    psf = PSF(0.5, 0.02, 5.0, 2.0)
    out = convolve(img, psf)
    assert out.sum() == pytest.approx(psf_kernel(psf, (15, 20)).sum(), rel=1e-12)
    assert out.min() > -1e-17


def test_remove_tail_inverts_a_lens_without_core() -> None:
    rng = np.random.default_rng(2)
    img = rng.random((40, 50)) ** 8  # a few bright pixels on a dark field
    psf = PSF(0.0, 0.05, 4.0, 1.5)
    back = remove_tail(convolve(img, psf), psf, tol=1e-12)
    assert np.abs(back - img).max() < 1e-12 * img.max()


def test_remove_tail_leaves_the_core() -> None:
    img = np.zeros((120, 160))
    img[60, 70] = 1.0
    img[30:34, 100:140] = 1e-3  # a faint bar beside a bright point
    psf = PSF(0.7, 0.005, 15.0, 1.5)
    out = remove_tail(convolve(img, psf), psf)
    core = convolve(img, PSF(0.7))
    glare = convolve(img, psf) - core
    # what is left of the glare: the core's blur of the tail, (0.7 / 15)^2 of it
    assert np.abs(out - core).max() < 3e-3 * np.abs(glare).max()
    assert remove_tail(img, PSF(0.7)) is img


def test_tail_iterations() -> None:
    assert tail_iterations(0.0) == 0
    assert tail_iterations(0.005) == 2  # (0.005 / 0.995)^2 = 2.5e-5 <= 1e-4
    assert tail_iterations(0.005, 1e-6) == 3
    assert tail_iterations(0.4) == math.ceil(math.log(1e-4) / math.log(0.4 / 0.6))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"core_px": -1.0}, "psf.core_px: must be >= 0, got -1.0"),
    ({"tail_fraction": 0.5}, "psf.tail_fraction: must be in [0, 0.5), got 0.5"),
    ({"tail_fraction": math.nan}, "psf.tail_fraction: must be in [0, 0.5), got nan"),
    ({"tail_px": 0.0}, "psf.tail_px: must be > 0, got 0.0"),
    ({"tail_power": 1.0}, "psf.tail_power: must be > 1 (the tail's light must be finite), got 1.0"),
])
def test_bad_psf(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as info:
        PSF(**kwargs)
    assert str(info.value) == message


def test_bad_image() -> None:
    with pytest.raises(ValueError, match="image must be 2-D, got shape"):
        convolve(np.zeros(5), PSF(1.0))


@settings(max_examples=25, deadline=None)
@given(eps=st.floats(0.0, 0.3), s=st.floats(0.5, 20.0), p=st.floats(1.05, 4.0),
       core=st.floats(0.0, 2.0), seed=st.integers(0, 2**16))
def test_convolution_is_linear_and_positive(eps: float, s: float, p: float, core: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = rng.random((9, 11)), rng.random((9, 11))
    psf = PSF(core, eps, s, p)
    ca, cb = convolve(a, psf), convolve(b, psf)
    assert np.allclose(convolve(2.0 * a + b, psf), 2.0 * ca + cb, rtol=1e-12, atol=1e-14)
    assert ca.min() > -1e-14 and ca.sum() <= a.sum() * (1 + 1e-12)


def test_as_dict_names_the_manifest_keys() -> None:
    psf = PSF(0.7, 0.005, 15.0, 1.5)
    assert psf.as_dict() == {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}
    assert PSF(**psf.as_dict()) == psf


def test_float32_images_in_single_precision() -> None:
    img = np.zeros((60, 80))
    img[30, 20] = 1e4
    img += np.random.default_rng(3).random(img.shape) * 1e-2
    psf = PSF(0.7, 0.005, 15.0, 1.5)
    for f in (lambda x: convolve(x, psf), lambda x: remove_tail(x, psf)):
        ref, single = f(img), f(img.astype(np.float32))
        assert single.dtype == np.float32
        assert np.abs(single - ref).max() < 1e-6 * ref.max()
