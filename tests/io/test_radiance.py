"""read_hdr / write_hdr (Radiance RGBE), cross-checked against OpenCV's .hdr codec."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError, ShapeError, StackReadError, ValueRangeError
from torchhdr.io import read_hdr, rgbe_decode, rgbe_encode, write_hdr

cv2 = pytest.importorskip("cv2")


def _scene(h=40, w=64, seed=0):
    """Radiance-like test image: wide range noise plus flat areas (long runs) and black pixels."""
    rng = np.random.default_rng(seed)
    a = (rng.random((h, w, 3)) ** 4 * 5000).astype(np.float32)
    a[5:15, 10:50] = (2.5, 1.0, 0.25)
    a[20:22] = 0.0
    a[30, :, 1] = 1e-20  # below the RGBE floor -> black
    return a


def _cv2_read(path):
    bgr = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    assert bgr is not None and bgr.dtype == np.float32
    return np.ascontiguousarray(bgr[..., ::-1].transpose(2, 0, 1))


@pytest.mark.parametrize("compression", ["rle", "none"])
def test_reads_files_written_by_cv2(tmp_path, compression):
    a = _scene()
    p = tmp_path / "cv.hdr"
    flag = cv2.IMWRITE_HDR_COMPRESSION_RLE if compression == "rle" else cv2.IMWRITE_HDR_COMPRESSION_NONE
    assert cv2.imwrite(str(p), a[..., ::-1].copy(), [cv2.IMWRITE_HDR_COMPRESSION, flag])
    x, header = read_hdr(p, return_header=True)
    assert x.dtype == torch.float32 and x.shape == (3, 40, 64)
    assert header["format"] == "32-bit_rle_rgbe" and header["orientation"] == "-Y 40 +X 64"
    assert np.array_equal(x.numpy(), _cv2_read(p))


@pytest.mark.parametrize("rle", [True, False])
def test_files_we_write_are_read_by_cv2(tmp_path, rle, device, dtype):
    a = _scene(seed=1)
    src = torch.from_numpy(a.transpose(2, 0, 1).copy()).to(device=device, dtype=dtype)
    before = src.clone()
    p = write_hdr(tmp_path / "ours.hdr", src, rle=rle)
    assert torch.equal(src, before)
    assert p.read_bytes().startswith(b"#?RADIANCE\n")
    assert b"FORMAT=32-bit_rle_rgbe" in p.read_bytes()[:100] and b"\n-Y 40 +X 64\n" in p.read_bytes()[:100]
    y = read_hdr(p)
    assert np.array_equal(_cv2_read(p), y.numpy())
    # RGBE precision: truncation below the input by less than one step of the pixel's exponent (<= max / 128)
    x = a.transpose(2, 0, 1).astype(np.float64)
    err = x - y.numpy().astype(np.float64)
    assert err.min() >= 0
    assert np.all(err <= x.max(axis=0, keepdims=True) / 128 + 1e-30)


def test_rle_is_smaller_and_same_pixels(tmp_path):
    a = _scene(seed=2)
    t = torch.from_numpy(a.transpose(2, 0, 1).copy())
    rle = write_hdr(tmp_path / "rle.hdr", t, rle=True)
    flat = write_hdr(tmp_path / "flat.hdr", t, rle=False)
    assert rle.stat().st_size < flat.stat().st_size
    assert torch.equal(read_hdr(rle), read_hdr(flat))


def test_decode_encode_is_idempotent(tmp_path):
    a = _scene(seed=3)
    p = tmp_path / "cv.hdr"
    cv2.imwrite(str(p), a[..., ::-1].copy())
    x = read_hdr(p)
    q = write_hdr(tmp_path / "again.hdr", x)
    assert torch.equal(read_hdr(q), x)
    assert np.array_equal(rgbe_encode(x.numpy().transpose(1, 2, 0)), rgbe_encode(read_hdr(q).numpy().transpose(1, 2, 0)))


def test_rgbe_known_values():
    enc = rgbe_encode(np.array([[1.0, 0.5, 0.0], [0.0, 0.0, 0.0], [3.0, 3.0, 3.0], [1e-40, 0, 0]]))
    assert enc.tolist() == [[128, 64, 0, 129], [0, 0, 0, 0], [192, 192, 192, 130], [0, 0, 0, 0]]
    dec = rgbe_decode(enc)
    assert dec.tolist() == [[1.0, 0.5, 0.0], [0.0, 0.0, 0.0], [3.0, 3.0, 3.0], [0.0, 0.0, 0.0]]


def _flat_file(path, rgbe, resolution, extra=b""):
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n" + extra + b"\n" + resolution + b"\n" + rgbe.tobytes())


@pytest.mark.parametrize(
    "res,to_stored",
    [
        ("-Y {h} +X {w}", lambda a: a),
        ("+Y {h} +X {w}", lambda a: a[::-1]),
        ("-Y {h} -X {w}", lambda a: a[:, ::-1]),
        ("+Y {h} -X {w}", lambda a: a[::-1, ::-1]),
        ("+X {w} -Y {h}", lambda a: a.transpose(1, 0, 2)),  # scanlines are columns, left to right, top down
        ("-X {w} +Y {h}", lambda a: a.transpose(1, 0, 2)[::-1, ::-1]),  # columns right to left, bottom up
    ],
)
def test_orientations(tmp_path, res, to_stored):
    """The reader returns rows top to bottom, left to right, whatever order the file stores them in."""
    h, w = 3, 5
    img = np.arange(h * w * 3, dtype=np.float64).reshape(h, w, 3) + 1
    p = tmp_path / "o.hdr"
    _flat_file(p, rgbe_encode(np.ascontiguousarray(to_stored(img))), res.format(h=h, w=w).encode())
    out = read_hdr(p)
    assert out.shape == (3, h, w)
    assert np.array_equal(out.numpy().transpose(1, 2, 0), rgbe_decode(rgbe_encode(img)))


def test_header_variables(tmp_path):
    rgbe = rgbe_encode(np.ones((2, 3, 3)))
    p = tmp_path / "h.hdr"
    _flat_file(p, rgbe, b"-Y 2 +X 3", extra=b"EXPOSURE=2.0\n# comment\nEXPOSURE=0.5\nPRIMARIES=0.64 0.33 0.3 0.6 0.15 0.06 0.3127 0.329\n")
    x, header = read_hdr(p, return_header=True)
    assert torch.equal(x, torch.ones(3, 2, 3))  # EXPOSURE is reported, not applied
    assert header["exposure"] == 1.0 and header["variables"]["PRIMARIES"].startswith("0.64")
    assert header["program"] == "RADIANCE" and (header["height"], header["width"]) == (2, 3)


def test_narrow_image_written_flat(tmp_path):
    x = torch.rand(3, 4, 5, generator=torch.Generator().manual_seed(0))
    p = write_hdr(tmp_path / "n.hdr", x)  # W < 8 cannot be run-length encoded
    assert p.stat().st_size == len(p.read_bytes().split(b"+X 5\n", 1)[0]) + len(b"+X 5\n") + 4 * 5 * 4
    assert np.array_equal(_cv2_read(p), read_hdr(p).numpy())


def test_read_errors(tmp_path):
    a = _scene()
    p = tmp_path / "cv.hdr"
    cv2.imwrite(str(p), a[..., ::-1].copy())
    data = p.read_bytes()
    (tmp_path / "cut.hdr").write_bytes(data[: len(data) // 2])
    with pytest.raises(StackReadError, match=r"cut\.hdr: truncated pixel data at scanline"):
        read_hdr(tmp_path / "cut.hdr")
    (tmp_path / "head.hdr").write_bytes(data[:20])
    with pytest.raises(StackReadError, match=r"head\.hdr: truncated Radiance header"):
        read_hdr(tmp_path / "head.hdr")
    (tmp_path / "png.hdr").write_bytes(b"\x89PNG\r\n\x1a\n" + b"0" * 50)
    with pytest.raises(StackReadError, match="not a Radiance HDR file"):
        read_hdr(tmp_path / "png.hdr")
    (tmp_path / "xyz.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n\x80\x80\x80\x81")
    with pytest.raises(StackReadError, match="unsupported Radiance FORMAT '32-bit_rle_xyze'"):
        read_hdr(tmp_path / "xyz.hdr")
    (tmp_path / "res.hdr").write_bytes(b"#?RADIANCE\n\n-Y 1 -Y 1\n\x80\x80\x80\x81")
    with pytest.raises(StackReadError, match="invalid resolution line"):
        read_hdr(tmp_path / "res.hdr")
    with pytest.raises(StackReadError, match="not found"):
        read_hdr(tmp_path / "missing.hdr")


def test_write_errors(tmp_path):
    x = torch.rand(3, 4, 9)
    with pytest.raises(ValueRangeError, match=r"neg\.hdr.*>= 0"):
        write_hdr(tmp_path / "neg.hdr", x - 0.5)
    with pytest.raises(ValueRangeError, match="NaN"):
        write_hdr(tmp_path / "nan.hdr", torch.where(x > 0.5, float("nan"), x))
    with pytest.raises(ValueRangeError, match="Inf"):
        write_hdr(tmp_path / "inf.hdr", torch.where(x > 0.5, float("inf"), x))
    with pytest.raises(ValueRangeError, match="2\\*\\*127"):
        write_hdr(tmp_path / "huge.hdr", x.double() * 1e300)
    with pytest.raises(ShapeError, match="C = 3"):
        write_hdr(tmp_path / "grey.hdr", x[:1])
    with pytest.raises(ConfigError, match="rle"):
        write_hdr(tmp_path / "r.hdr", x, rle="yes")
    assert list(tmp_path.iterdir()) == []


def test_long_runs_and_literals_past_packet_limits(tmp_path):
    """Runs longer than 127 and literal stretches longer than 128 split into several packets."""
    rng = np.random.default_rng(4)
    a = np.full((3, 1000, 3), 7.0, np.float32)
    a[1, 300:700] = rng.random((400, 3)) * 100  # 400 distinct values: several literal packets
    p = tmp_path / "cv.hdr"
    cv2.imwrite(str(p), a[..., ::-1].copy())
    assert np.array_equal(read_hdr(p).numpy(), _cv2_read(p))
    q = write_hdr(tmp_path / "ours.hdr", torch.from_numpy(a.transpose(2, 0, 1).copy()))
    assert q.stat().st_size < 3 * 1000 * 4  # runs compress
    assert np.array_equal(_cv2_read(q), read_hdr(p).numpy())
