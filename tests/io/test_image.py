"""read_image / write_image / read_image_info: 8/16-bit PNG, TIFF, JPEG."""

from __future__ import annotations

import struct
import sys
import zlib

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, StackReadError, ValueRangeError
from torchhdr.io import read_image, read_image_info, write_image
from torchhdr.io import image as image_mod

cv2 = pytest.importorskip("cv2")


def _grid_image(c, h, w, bits, seed=0):
    """Random image exactly on the code grid of the bit depth (so a round trip must be exact)."""
    peak = 2**bits - 1
    rng = np.random.default_rng(seed)
    codes = rng.integers(0, peak + 1, size=(c, h, w))
    return torch.from_numpy((codes / peak).astype(np.float32)), codes


def _png_raw(path, arr, depth, ctype):
    """Test-local PNG writer (filter 0) for layouts the library writers do not produce (e.g. grey+alpha)."""
    h = arr.shape[0]
    rows = (arr.astype(">u2").reshape(h, -1).view(np.uint8) if depth == 16 else arr.astype(np.uint8).reshape(h, -1))
    data = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()

    def chunk(kind, payload):
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", arr.shape[1], h, depth, ctype, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(data)) + chunk(b"IEND", b""))


def _cv2_rgb(path):
    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a.ndim == 2:
        return a[None]
    return a[..., 2::-1].transpose(2, 0, 1) if a.shape[2] >= 3 else a.transpose(2, 0, 1)


# --------------------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("suffix", [".png", ".tif", ".tiff"])
@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("bits", [8, 16])
def test_round_trip_exact_on_code_grid(tmp_path, suffix, channels, bits):
    x, codes = _grid_image(channels, 13, 21, bits)
    p = write_image(tmp_path / f"img{suffix}", x, bits=bits)
    y, info = read_image(p, return_info=True)
    assert y.dtype == torch.float32 and y.shape == (channels, 13, 21)
    assert torch.equal(y, x)
    assert info.bits == bits and info.channels == channels and (info.height, info.width) == (13, 21)
    assert info.format == ("PNG" if suffix == ".png" else "TIFF")
    assert read_image_info(p) == info
    if bits == 16:  # real 16-bit values, not an 8-bit reduction
        assert len(np.unique(np.rint(y.numpy() * 65535))) > 256


@pytest.mark.parametrize("bits", [8, 16])
def test_round_trip_off_grid_within_half_code(tmp_path, bits, generator):
    x = torch.rand(3, 9, 11, generator=generator)
    y = read_image(write_image(tmp_path / "a.png", x, bits=bits))
    err = (y - x).abs().max().item()
    assert err <= 0.5 / (2**bits - 1) + 1e-7


def test_write_accepts_batch_of_one_device_and_dtype(tmp_path, device, dtype):
    x, _ = _grid_image(3, 5, 7, 16, seed=3)
    xd = x.to(device=device, dtype=dtype)[None]
    before = xd.clone()
    y = read_image(write_image(tmp_path / "b.tif", xd, bits=16))
    assert torch.equal(y, x)
    assert torch.equal(xd, before)  # input not modified


def test_values_are_clipped_and_rounded(tmp_path):
    x = torch.tensor([-0.5, 0.0, 0.4, 1.0, 1.7, float("inf"), -float("inf")]).reshape(1, 1, 7)
    y = read_image(write_image(tmp_path / "c.png", x))
    expected = torch.tensor([0.0, 0.0, 102 / 255, 1.0, 1.0, 1.0, 0.0]).reshape(1, 1, 7)
    assert torch.allclose(y, expected, atol=1e-7)


def test_jpeg_round_trip_smooth_image(tmp_path):
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 32), torch.linspace(0, 1, 48), indexing="ij")
    x = torch.stack([xx, yy, (xx + yy) / 2])
    p = write_image(tmp_path / "s.jpg", x, quality=95)
    y, info = read_image(p, return_info=True)
    assert info.format == "JPEG" and info.bits == 8 and y.shape == (3, 32, 48)
    assert (y - x).abs().mean().item() < 2.0 / 255  # lossy, but close on a smooth image
    g = read_image(write_image(tmp_path / "g.jpeg", x[:1]))
    assert g.shape == (1, 32, 48)


# ------------------------------------------------------------------------------------- 16-bit PNG decoding


@pytest.mark.parametrize("layout", ["rgb", "rgba", "grey"])
def test_png16_written_by_libpng_matches_cv2(tmp_path, layout):
    """PNGs written by OpenCV (libpng, adaptive filters) read back with the exact 16-bit values."""
    rng = np.random.default_rng(1)
    n = {"rgb": 3, "rgba": 4, "grey": 1}[layout]
    a = np.cumsum(rng.integers(0, 700, size=(40, 57, n)), axis=1).astype(np.uint16)  # smooth rows -> filters
    a[:10] = rng.integers(0, 65536, size=(10, 57, n))
    p = tmp_path / f"{layout}.png"
    bgr = a[..., 0] if n == 1 else (a[..., [2, 1, 0]] if n == 3 else a[..., [2, 1, 0, 3]])
    assert cv2.imwrite(str(p), np.ascontiguousarray(bgr))
    y, info = read_image(p, return_info=True)
    expected = a[..., : min(n, 3)].transpose(2, 0, 1).astype(np.float32) / np.float32(65535)
    assert info.bits == 16 and info.alpha == (layout == "rgba")
    assert np.array_equal(y.numpy(), expected)
    assert np.array_equal(np.rint(y.numpy() * 65535).astype(np.uint16), _cv2_rgb(p)[: min(n, 3)])


def test_png16_grey_alpha(tmp_path):
    rng = np.random.default_rng(2)
    la = rng.integers(0, 65536, size=(6, 9, 2)).astype(np.uint16)
    p = tmp_path / "la16.png"
    _png_raw(p, la, 16, 4)
    y, info = read_image(p, return_info=True)
    assert info.mode == "LA" and info.alpha and info.channels == 1 and info.bits == 16
    assert np.array_equal(np.rint(y.numpy()[0] * 65535).astype(np.uint16), la[..., 0])
    assert np.array_equal(cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[..., 0], la[..., 0])
    assert read_image_info(p) == info


def test_png16_falls_back_to_cv2_when_pillow_route_fails(tmp_path, monkeypatch):
    x, _ = _grid_image(3, 8, 10, 16, seed=5)
    p = write_image(tmp_path / "f.png", x, bits=16)

    def fail(*args, **kwargs):
        raise ValueError("simulated Pillow change")

    monkeypatch.setattr(image_mod, "_png16_colour_pillow", fail)
    assert torch.equal(read_image(p), x)


def test_png16_builtin_encoder_without_cv2(tmp_path, monkeypatch):
    x, codes = _grid_image(3, 11, 12, 16, seed=6)
    monkeypatch.setitem(sys.modules, "cv2", None)  # "import cv2" raises ImportError
    p = write_image(tmp_path / "nocv.png", x, bits=16)
    monkeypatch.undo()
    assert torch.equal(read_image(p), x)
    assert np.array_equal(_cv2_rgb(p), codes.astype(np.uint16))


# ---------------------------------------------------------------------------------------- other layouts


def test_palette_alpha_and_low_bit_grey(tmp_path):
    from PIL import Image

    pal = Image.fromarray(np.array([[0, 1, 2]], np.uint8), "P")
    pal.putpalette([255, 0, 0, 0, 255, 0, 10, 20, 30])
    pal.save(tmp_path / "p.png")
    y, info = read_image(tmp_path / "p.png", return_info=True)
    assert info.mode == "P" and y.shape == (3, 1, 3)
    assert torch.equal(torch.round(y * 255).to(torch.uint8)[:, 0, 2], torch.tensor([10, 20, 30], dtype=torch.uint8))

    rgba = np.zeros((2, 3, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 200, 7
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    y, info = read_image(tmp_path / "a.png", return_info=True)
    assert info.alpha and y.shape == (3, 2, 3) and torch.allclose(y[0], torch.full((2, 3), 200 / 255))

    Image.fromarray(np.array([[0, 85, 170, 255]], np.uint8)).save(tmp_path / "g2.png", bits=2)
    y, info = read_image(tmp_path / "g2.png", return_info=True)
    assert info.bits == 8 and torch.allclose(y[0, 0], torch.tensor([0, 1 / 3, 2 / 3, 1.0]), atol=1e-6)

    pal.save(tmp_path / "pt.png", transparency=1)
    y, info = read_image(tmp_path / "pt.png", return_info=True)
    assert info.mode == "P" and info.alpha and y.shape == (3, 1, 3)

    for name in ("p.png", "a.png", "g2.png", "pt.png"):  # the header-only description agrees with decoding
        assert read_image_info(tmp_path / name) == read_image(tmp_path / name, return_info=True)[1]


def test_tiff_planar_and_with_alpha(tmp_path):
    import tifffile

    rng = np.random.default_rng(7)
    planar = rng.integers(0, 65536, size=(3, 5, 6)).astype(np.uint16)
    tifffile.imwrite(tmp_path / "planar.tif", planar, photometric="rgb", planarconfig="separate")
    y = read_image(tmp_path / "planar.tif")
    assert np.array_equal(np.rint(y.numpy() * 65535).astype(np.uint16), planar)

    rgba = rng.integers(0, 256, size=(5, 6, 4)).astype(np.uint8)
    tifffile.imwrite(tmp_path / "rgba.tif", rgba, photometric="rgb", extrasamples=["unassalpha"])
    y, info = read_image(tmp_path / "rgba.tif", return_info=True)
    assert info.alpha and y.shape == (3, 5, 6)
    assert np.array_equal(np.rint(y.numpy() * 255).astype(np.uint8), rgba[..., :3].transpose(2, 0, 1))
    for name in ("planar.tif", "rgba.tif"):
        assert read_image_info(tmp_path / name) == read_image(tmp_path / name, return_info=True)[1]


def test_tiff_fallback_to_pillow_for_palette(tmp_path):
    from PIL import Image

    pal = Image.fromarray(np.array([[0, 1], [1, 0]], np.uint8), "P")
    pal.putpalette([0, 0, 0, 250, 100, 50])
    pal.save(tmp_path / "pal.tif")
    y, info = read_image(tmp_path / "pal.tif", return_info=True)
    assert info.format == "TIFF" and info.mode == "P" and y.shape == (3, 2, 2)
    assert torch.allclose(y[:, 0, 1], torch.tensor([250, 100, 50]) / 255.0)
    assert read_image_info(tmp_path / "pal.tif") == info


# ------------------------------------------------------------------------------------------------ real data


def test_memorial_png_matches_cv2(data_dir):
    p = data_dir / "stacks" / "memorial" / "memorial0061.png"
    y, info = read_image(p, return_info=True)
    assert y.shape == (3, 768, 512) and info.bits == 8 and info.format == "PNG"
    assert np.array_equal(np.rint(y.numpy() * 255).astype(np.uint8), _cv2_rgb(p))


def test_frobisher_jpeg_close_to_cv2(data_dir):
    p = data_dir / "stacks" / "frobisher_001" / "IMG_2600.jpg"
    y, info = read_image(p, return_info=True)
    assert y.shape == (3, 426, 640) and info.format == "JPEG"
    ref = cv2.imread(str(p), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)[..., ::-1].transpose(2, 0, 1)
    diff = np.abs(np.rint(y.numpy() * 255) - ref)
    # two libjpeg builds may differ by an IDCT / upsampling rounding step, never by more than a few codes
    assert diff.mean() < 0.5 and diff.max() <= 8


# ------------------------------------------------------------------------------------------------ bad input


def test_missing_and_folder(tmp_path):
    with pytest.raises(StackReadError, match=r"nope\.png.*file not found"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(StackReadError, match="expected a file, got a folder"):
        read_image(tmp_path)


@pytest.mark.parametrize("suffix,bits", [(".png", 8), (".png", 16), (".tif", 16), (".jpg", 8)])
def test_truncated_file(tmp_path, suffix, bits):
    x = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(0))
    p = write_image(tmp_path / f"full{suffix}", x, bits=bits)
    data = p.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(StackReadError, match=rf"cut\{suffix}: cannot read"):
        read_image(cut)


def test_not_an_image(tmp_path):
    p = tmp_path / "text.png"
    p.write_text("definitely not a PNG")
    with pytest.raises(StackReadError, match=r"text\.png: cannot read"):
        read_image(p)
    q = tmp_path / "empty.jpg"
    q.write_bytes(b"")
    with pytest.raises(StackReadError, match=r"empty\.jpg"):
        read_image(q)


def test_hdr_formats_are_redirected(tmp_path):
    from torchhdr.io import write_exr

    p = write_exr(tmp_path / "x.exr", torch.ones(3, 2, 2))
    with pytest.raises(StackReadError, match="read_exr"):
        read_image(p)


def test_float_tiff_rejected(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "f.tif", np.ones((3, 4), np.float32))
    with pytest.raises(StackReadError, match=r"f\.tif"):
        read_image(tmp_path / "f.tif")


def test_write_bad_arguments(tmp_path):
    x = torch.rand(3, 4, 4)
    with pytest.raises(ValueRangeError, match=r"n\.png.*3 NaN"):
        write_image(tmp_path / "n.png", torch.where(torch.arange(16).reshape(4, 4) == 3, float("nan"), x))
    with pytest.raises(DTypeError, match="floating-point"):
        write_image(tmp_path / "i.png", torch.zeros(3, 4, 4, dtype=torch.uint8))
    with pytest.raises(DTypeError, match="torch.Tensor"):
        write_image(tmp_path / "i.png", np.zeros((3, 4, 4)))
    with pytest.raises(ShapeError, match="C = 1 or 3"):
        write_image(tmp_path / "c2.png", torch.rand(2, 4, 4))
    with pytest.raises(ShapeError, match="batch of 2"):
        write_image(tmp_path / "b.png", torch.rand(2, 3, 4, 4))
    with pytest.raises(ShapeError, match=r"\(C, H, W\)"):
        write_image(tmp_path / "d.png", torch.rand(4, 4))
    with pytest.raises(ConfigError, match="bits: expected 8 or 16, got 12"):
        write_image(tmp_path / "x.png", x, bits=12)
    with pytest.raises(ConfigError, match="JPEG stores 8 bits only"):
        write_image(tmp_path / "x.jpg", x, bits=16)
    with pytest.raises(ConfigError, match=r"unsupported image suffix '\.bmp'"):
        write_image(tmp_path / "x.bmp", x)
    with pytest.raises(ConfigError, match="quality"):
        write_image(tmp_path / "x.jpg", x, quality=0)
    assert list(tmp_path.iterdir()) == []  # nothing written by any failed call
