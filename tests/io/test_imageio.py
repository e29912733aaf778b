"""Tests of scatterscan.io.imageio and scatterscan.fileutil."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from scatterscan.fileutil import atomic_path, atomic_write_bytes, atomic_write_text
from scatterscan.io.imageio import (
    ImageError,
    read_image,
    write_float_tiff,
    write_png,
    write_uint_tiff,
)

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
SAMPLE = SHARED / "samples" / "mitsuba-plate"


def _rgb(h: int = 6, w: int = 8, top: int = 255) -> np.ndarray:
    """R, G, B planes with distinct constant values."""
    a = np.zeros((h, w, 3), dtype=np.uint16 if top > 255 else np.uint8)
    a[..., 0], a[..., 1], a[..., 2] = top // 5, top // 3, top // 2
    return a


# ---------------------------------------------------------------- fileutil
def test_atomic_path_replaces(tmp_path: Path) -> None:
    dest = tmp_path / "a.txt"
    dest.write_text("old")
    with atomic_path(dest) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".txt" and not tmp.exists()
        tmp.write_text("new")
        assert dest.read_text() == "old"
    assert dest.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_path_failure_leaves_destination(tmp_path: Path) -> None:
    dest = tmp_path / "a.txt"
    dest.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert dest.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_path_nothing_written(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError), atomic_path(tmp_path / "a.bin"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_helpers(tmp_path: Path) -> None:
    assert atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
    assert atomic_write_text(tmp_path / "t.txt", "é\n").read_bytes() == "é\n".encode()


# ------------------------------------------------------------------ TIFF
def test_float_tiff_roundtrip(tmp_path: Path) -> None:
    a = np.random.default_rng(1).normal(size=(5, 7)).astype(np.float32)
    p = write_float_tiff(tmp_path / "f.tif", a)
    with tifffile.TiffFile(p) as tif:
        assert tif.pages[0].compression == tifffile.COMPRESSION.ADOBE_DEFLATE
        assert tif.pages[0].dtype == np.float32
    im = read_image(p)
    assert im.data.dtype == np.float32 and im.data.shape == (5, 7)
    np.testing.assert_array_equal(im.data, a)
    assert (im.linear, im.bit_depth, im.max_value) == (True, None, None)


def test_float64_compressed_tiff(tmp_path: Path) -> None:
    a = np.linspace(0, 1, 12, dtype=np.float64).reshape(3, 4)
    tifffile.imwrite(tmp_path / "d.tiff", a, compression="lzma")
    im = read_image(tmp_path / "d.tiff")
    np.testing.assert_allclose(im.data, a, rtol=1e-7)
    assert im.data.dtype == np.float32 and im.linear


@pytest.mark.parametrize("bits", [8, 16])
def test_uint_tiff(tmp_path: Path, bits: int) -> None:
    top = 2**bits - 1
    a = np.array([[0, 1, top], [top // 2, 3, 7]])
    p = write_uint_tiff(tmp_path / "u.tif", a, bits)
    im = read_image(p)
    np.testing.assert_array_equal(im.data, a)
    assert im.bit_depth == bits and im.max_value == top
    assert im.linear is (bits == 16)  # 16-bit: linear by default, 8-bit: camera output
    assert read_image(p, response="linear").linear is True
    assert read_image(p, response="nonlinear").linear is False


def test_rgb_tiff_channels(tmp_path: Path) -> None:
    a = _rgb(top=65535)
    p = write_uint_tiff(tmp_path / "c.tif", a, 16)
    r, g, b = (int(a[0, 0, i]) for i in range(3))
    assert read_image(p, "r").data[0, 0] == r
    assert read_image(p, "g").data[0, 0] == g
    assert read_image(p, "b").data[0, 0] == b
    assert read_image(p).data[0, 0] == pytest.approx((r + g + b) / 3)


def test_planar_rgb_tiff(tmp_path: Path) -> None:
    a = np.moveaxis(_rgb().astype(np.float32), -1, 0)  # (3, H, W)
    tifffile.imwrite(tmp_path / "p.tif", a, photometric="rgb", planarconfig="separate")
    im = read_image(tmp_path / "p.tif", "b")
    assert im.data.shape == (6, 8) and im.data[0, 0] == a[2, 0, 0]


def test_uppercase_extension(tmp_path: Path) -> None:
    write_float_tiff(tmp_path / "x.tif", np.ones((2, 3)))
    (tmp_path / "x.tif").rename(tmp_path / "X.TIF")
    assert read_image(tmp_path / "X.TIF").data.shape == (2, 3)


def test_write_uint_rejects(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="clip first"):
        write_uint_tiff(tmp_path / "x.tif", np.array([[256.0]]), 8)
    with pytest.raises(ValueError, match="clip first"):
        write_uint_tiff(tmp_path / "x.tif", np.array([[-1]]), 16)
    with pytest.raises(ValueError, match="bits must be 8 or 16"):
        write_uint_tiff(tmp_path / "x.tif", np.zeros((2, 2)), 12)
    with pytest.raises(ValueError, match="NaN"):
        write_uint_tiff(tmp_path / "x.tif", np.array([[np.nan]]), 16)
    with pytest.raises(ValueError, match="shape"):
        write_float_tiff(tmp_path / "x.tif", np.zeros(4))
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------- PNG / JPEG
@pytest.mark.parametrize("bits", [8, 16])
def test_png_channels_bgr(tmp_path: Path, bits: int) -> None:
    top = 2**bits - 1
    rgb = _rgb(top=top)
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    assert cv2.imwrite(str(tmp_path / "c.png"), bgr)  # written the OpenCV way (BGR)
    for i, ch in enumerate("rgb"):
        im = read_image(tmp_path / "c.png", ch)
        assert im.data[0, 0] == rgb[0, 0, i], ch
        assert im.bit_depth == bits and im.max_value == top
    assert read_image(tmp_path / "c.png").data[0, 0] == pytest.approx(rgb[0, 0].mean())
    # write_png takes RGB
    write_png(tmp_path / "w.png", rgb, bits)
    assert read_image(tmp_path / "w.png", "r").data[0, 0] == rgb[0, 0, 0]


def test_png_rgba_and_grey(tmp_path: Path) -> None:
    rgba = np.dstack([_rgb()[..., ::-1], np.full((6, 8), 7, np.uint8)])  # BGRA
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    assert read_image(tmp_path / "a.png", "r").data[0, 0] == _rgb()[0, 0, 0]
    mask = np.zeros((4, 5), bool)
    mask[1:3, 2:4] = True
    write_png(tmp_path / "m.png", mask)
    im = read_image(tmp_path / "m.png")
    np.testing.assert_array_equal(im.data, mask * 255.0)
    assert (im.linear, im.bit_depth, im.max_value) == (False, 8, 255.0)


def test_jpeg(tmp_path: Path) -> None:
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 0] = 200
    assert cv2.imwrite(str(tmp_path / "j.jpg"), rgb[..., ::-1].copy())
    im = read_image(tmp_path / "j.jpg", "r")
    assert abs(float(im.data.mean()) - 200) < 3
    assert read_image(tmp_path / "j.jpg", "b").data.mean() < 5
    assert im.bit_depth == 8 and not im.linear


# ------------------------------------------------------------------- NPY
def test_npy(tmp_path: Path) -> None:
    a = np.arange(12, dtype=np.float64).reshape(3, 4)
    np.save(tmp_path / "a.npy", a)
    im = read_image(tmp_path / "a.npy")
    np.testing.assert_array_equal(im.data, a)
    assert im.linear and im.bit_depth is None
    c = np.stack([a, 2 * a, 4 * a], axis=-1)
    np.save(tmp_path / "c.npy", c)
    np.testing.assert_array_equal(read_image(tmp_path / "c.npy", "g").data, 2 * a)
    np.testing.assert_allclose(read_image(tmp_path / "c.npy").data, 7 * a / 3, rtol=1e-6)


@pytest.mark.parametrize(
    ("array", "message"),
    [
        (np.zeros((3, 4), np.int32), "must hold floating-point values"),
        (np.zeros((3, 4, 4)), r"expected an H x W or H x W x 3 array, got shape \(3, 4, 4\)"),
        (np.zeros(5), r"got shape \(5,\)"),
        (np.array([[1.0, np.nan]]), "NaN or infinite"),
    ],
)
def test_npy_bad(tmp_path: Path, array: np.ndarray, message: str) -> None:
    np.save(tmp_path / "b.npy", array)
    with pytest.raises(ImageError, match=message) as info:
        read_image(tmp_path / "b.npy")
    assert str(info.value).startswith(str(tmp_path / "b.npy"))


def test_npy_pickle_refused(tmp_path: Path) -> None:
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ImageError, match="cannot read image"):
        read_image(tmp_path / "o.npy")


# ------------------------------------------------------------------- EXR
def test_exr_with_openexr(tmp_path: Path) -> None:
    OpenEXR = pytest.importorskip("OpenEXR")
    rgb = np.random.default_rng(2).random((4, 5, 3)).astype(np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": rgb}) as f:
        f.write(str(tmp_path / "c.exr"))
    np.testing.assert_array_equal(read_image(tmp_path / "c.exr", "r").data, rgb[..., 0])
    np.testing.assert_array_equal(read_image(tmp_path / "c.exr", "b").data, rgb[..., 2])
    y = rgb[..., 1].astype(np.float16)
    with OpenEXR.File(header, {"Y": y}) as f:
        f.write(str(tmp_path / "y.exr"))
    im = read_image(tmp_path / "y.exr")
    np.testing.assert_array_equal(im.data, y.astype(np.float32))
    assert im.linear and im.bit_depth is None


def test_exr_without_openexr(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "OpenEXR", None)  # import fails
    monkeypatch.delenv("OPENCV_IO_ENABLE_OPENEXR", raising=False)
    (tmp_path / "x.exr").write_bytes(b"not an exr")
    with pytest.raises(ImageError, match="OpenEXR"):
        read_image(tmp_path / "x.exr")


# ------------------------------------------------------------------- RAW
class _FakeRaw:
    calls: list[dict] = []

    def __init__(self, path: str) -> None:
        self.path = path

    def __enter__(self) -> _FakeRaw:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def postprocess(self, **kw: object) -> np.ndarray:
        _FakeRaw.calls.append(kw)
        return _rgb(top=65535)


def test_raw_linear(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = types.ModuleType("rawpy")
    fake.imread = _FakeRaw  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "rawpy", fake)
    (tmp_path / "a.NEF").write_bytes(b"raw")
    im = read_image(tmp_path / "a.NEF", "g")
    assert im.data[0, 0] == _rgb(top=65535)[0, 0, 1]
    assert (im.linear, im.bit_depth, im.max_value) == (True, 16, 65535.0)
    kw = _FakeRaw.calls[-1]
    assert kw["gamma"] == (1, 1) and kw["no_auto_bright"] is True and kw["output_bps"] == 16
    assert "user_wb" not in kw
    # RAW stays linear even when asked for camera-output handling of integer files
    assert read_image(tmp_path / "a.NEF", response="nonlinear").linear


def test_raw_without_rawpy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rawpy", None)
    (tmp_path / "a.dng").write_bytes(b"raw")
    with pytest.raises(ImageError, match=r"needs the rawpy package \(pip install"):
        read_image(tmp_path / "a.dng")


def test_raw_unreadable_with_real_rawpy(tmp_path: Path) -> None:
    pytest.importorskip("rawpy")
    (tmp_path / "a.cr2").write_bytes(b"garbage" * 10)
    with pytest.raises(ImageError, match="cannot read image"):
        read_image(tmp_path / "a.cr2")


# ---------------------------------------------------------------- errors
def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ImageError) as info:
        read_image(tmp_path / "none.tif")
    assert str(info.value) == f"{tmp_path / 'none.tif'}: file not found"


def test_unsupported_extension(tmp_path: Path) -> None:
    (tmp_path / "x.bmp").write_bytes(b"BM")
    with pytest.raises(ImageError, match=r"x\.bmp: unsupported image extension '\.bmp'"):
        read_image(tmp_path / "x.bmp")


@pytest.mark.parametrize("name", ["bad.png", "bad.tif", "bad.jpg"])
def test_corrupt_files(tmp_path: Path, name: str) -> None:
    (tmp_path / name).write_bytes(b"\x00garbage" * 8)
    with pytest.raises(ImageError, match="cannot read"):
        read_image(tmp_path / name)


def test_wrong_dims(tmp_path: Path) -> None:
    tifffile.imwrite(tmp_path / "stack.tif", np.zeros((5, 6, 7), np.float32))
    with pytest.raises(ImageError, match=r"expected an H x W or H x W x 3 image"):
        read_image(tmp_path / "stack.tif")


def test_unsupported_dtype(tmp_path: Path) -> None:
    tifffile.imwrite(tmp_path / "i.tif", np.zeros((3, 3), np.int32))
    with pytest.raises(ImageError, match="unsupported sample type int32"):
        read_image(tmp_path / "i.tif")


def test_nonfinite_float(tmp_path: Path) -> None:
    write_float_tiff(tmp_path / "n.tif", np.array([[1.0, np.inf]]))
    with pytest.raises(ImageError, match="NaN or infinite"):
        read_image(tmp_path / "n.tif")


def test_expected_shape(tmp_path: Path) -> None:
    write_float_tiff(tmp_path / "s.tif", np.zeros((4, 6)))
    assert read_image(tmp_path / "s.tif", shape=(4, 6)).data.shape == (4, 6)
    with pytest.raises(ImageError, match="image is 6 x 4 px, expected 5 x 4"):
        read_image(tmp_path / "s.tif", shape=(4, 5))


def test_bad_arguments(tmp_path: Path) -> None:
    write_float_tiff(tmp_path / "s.tif", np.zeros((2, 2)))
    with pytest.raises(ValueError, match="channel"):
        read_image(tmp_path / "s.tif", "x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="response"):
        read_image(tmp_path / "s.tif", response="gamma")  # type: ignore[arg-type]


# ------------------------------------------------------------ real sample
@pytest.mark.skipif(not SAMPLE.is_dir(), reason="shared samples not present")
def test_sample_images() -> None:
    im = read_image(SAMPLE / "front" / "s01.tif", shape=(480, 640))
    assert im.data.dtype == np.float32 and im.linear and im.bit_depth is None
    assert np.all(np.isfinite(im.data)) and im.data.max() > 0
    mask = read_image(SAMPLE / "front" / "mask.png")
    assert mask.data.shape == (480, 640) and mask.bit_depth == 8
    assert set(np.unique(mask.data)) == {0.0, 255.0}
    assert 0.1 < (mask.data > 0).mean() < 0.3
