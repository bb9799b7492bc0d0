"""read_exr / write_exr / read_exr_header: every sample file, multipart, windows, luminance-chroma, round trips."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, StackReadError, ValueRangeError
from torchhdr.io import luminance_weights, read_exr, read_exr_header, write_exr

OpenEXR = pytest.importorskip("OpenEXR")

_SURVEY = textwrap.dedent(
    """
    import json, sys, pathlib
    from torchhdr.core.errors import StackReadError
    from torchhdr.io import read_exr, read_exr_header
    files = [pathlib.Path(a) for a in sys.argv[1:]]
    for f in files:
        print("START", f, flush=True)
        rec = {"file": str(f)}
        try:
            info = read_exr_header(f)
            rec["parts"] = len(info.parts)
            rec["shapes"] = []
            for k in range(len(info.parts)):
                x, names = read_exr(f, part=k, return_channels=True)
                rec["shapes"].append([list(x.shape), names, str(x.dtype)])
        except StackReadError as exc:
            rec["error"] = "StackReadError"
            rec["message"] = str(exc)
        except BaseException as exc:
            rec["error"] = type(exc).__name__
            rec["message"] = str(exc)
        print("RESULT", json.dumps(rec), flush=True)
    """
)


def _exr_files(data_dir):
    files = sorted((data_dir / "exr").rglob("*.exr"))
    if not files:
        pytest.skip(f"no EXR sample files under {data_dir / 'exr'}")
    return files


@pytest.fixture(scope="module")
def broken_exrs(tmp_path_factory, data_dir):
    d = tmp_path_factory.mktemp("broken_exr")
    src = (data_dir / "exr" / "ScanLines" / "Cannon.exr").read_bytes()
    (d / "truncated.exr").write_bytes(src[: len(src) // 2])
    (d / "header_only.exr").write_bytes(src[:200])
    (d / "garbage.exr").write_bytes(b"this is not an EXR file" * 10)
    return sorted(d.iterdir())


@pytest.fixture(scope="module")
def survey(data_dir, broken_exrs):
    """Read every sample file (and some broken ones) in a subprocess first: a crash there cannot kill pytest."""
    files = _exr_files(data_dir) + broken_exrs
    proc = subprocess.run(
        [sys.executable, "-c", _SURVEY, *map(str, files)], capture_output=True, text=True, timeout=300
    )
    results = {}
    last = None
    for line in proc.stdout.splitlines():
        if line.startswith("START "):
            last = line[6:]
        elif line.startswith("RESULT "):
            rec = json.loads(line[7:])
            results[rec["file"]] = rec
    if proc.returncode != 0:
        pytest.fail(f"EXR survey subprocess died with code {proc.returncode} while reading {last}:\n{proc.stderr[-2000:]}")
    return results


def test_every_sample_file_reads_in_a_subprocess(survey, data_dir):
    files = _exr_files(data_dir)
    for f in files:
        rec = survey[str(f)]
        assert "error" not in rec, f"{f}: {rec.get('error')}: {rec.get('message')}"
        for shape, names, dt in rec["shapes"]:
            assert dt == "torch.float32" and len(shape) == 3 and shape[0] == len(names)


def test_broken_files_raise_stack_read_error(survey, broken_exrs):
    for f in broken_exrs:
        rec = survey[str(f)]
        assert rec.get("error") == "StackReadError", f"{f}: {rec}"
        assert f.name in rec["message"]


def test_sample_files_in_process(survey, data_dir):
    """After the subprocess proved it safe: shapes follow the header's data window and channel rules."""
    for f in _exr_files(data_dir):
        info = read_exr_header(f).parts[0]
        x, names = read_exr(f, return_channels=True)
        assert x.dtype == torch.float32
        assert x.shape[1:] == (info.height, info.width)
        chans = set(info.channels)
        if {"R", "G", "B"} <= chans or {"Y", "RY", "BY"} <= chans:
            assert names == ["R", "G", "B"]
        elif "Y" in chans:
            assert names == ["Y"]
        else:
            assert names == list(info.channels)


@pytest.mark.parametrize(
    "rel,names",
    [
        ("ScanLines/Cannon.exr", ["R", "G", "B"]),
        ("ScanLines/Desk.exr", ["R", "G", "B"]),
        ("Tiles/GoldenGate.exr", ["R", "G", "B"]),
        ("LuminanceChroma/Garden.exr", ["Y"]),
        ("TestImages/WideFloatRange.exr", ["G"]),
        ("TestImages/BrightRingsNanInf.exr", ["R", "G", "B"]),
    ],
)
def test_values_equal_openexr_planes(survey, data_dir, rel, names):
    """Pixel values are the library's own planes, converted to float32 (NaN / Inf kept as-is)."""
    p = data_dir / "exr" / rel
    if not p.exists():
        pytest.skip(f"missing {p}")
    f = OpenEXR.File(str(p), separate_channels=True)
    ref = np.stack([f.channels()[n].pixels.astype(np.float32) for n in names])
    x = read_exr(p)
    assert np.array_equal(x.numpy(), ref, equal_nan=True)


def test_nan_inf_returned_as_is(survey, data_dir):
    p = data_dir / "exr" / "TestImages" / "BrightRingsNanInf.exr"
    if not p.exists():
        pytest.skip(f"missing {p}")
    x = read_exr(p)
    assert int(torch.isnan(x).sum()) > 0 and int(torch.isinf(x).sum()) > 0
    clean = read_exr(data_dir / "exr" / "TestImages" / "BrightRings.exr")
    ok = torch.isfinite(x)
    assert torch.equal(x[ok], clean[ok])


def test_luminance_chroma_flowers(survey, data_dir):
    p = data_dir / "exr" / "LuminanceChroma" / "Flowers.exr"
    if not p.exists():
        pytest.skip(f"missing {p}")
    info = read_exr_header(p).parts[0]
    assert info.sampling["RY"] == (2, 2) and info.sampling["Y"] == (1, 1)
    rgb, names = read_exr(p, return_channels=True)
    assert names == ["R", "G", "B"] and rgb.shape == (3, 734, 784)
    assert bool(torch.isfinite(rgb).all())
    y, ry, by = (read_exr(p, channels=[c]) for c in ("Y", "RY", "BY"))  # raw planes, chroma upsampled
    w = torch.tensor(luminance_weights(info.chromaticities)).reshape(3, 1, 1)
    # luminance of the converted RGB is the stored Y
    assert torch.allclose((w * rgb).sum(0, keepdim=True), y, rtol=1e-4, atol=1e-5)
    # on the chroma sample grid (even x, y) the upsampled chroma is the stored sample and R / Y - 1 = RY
    raw = OpenEXR.File(str(p), separate_channels=True).channels()
    assert np.array_equal(ry[0, ::2, ::2].numpy(), raw["RY"].pixels.astype(np.float32))
    big = y[0, ::2, ::2] > 0.05
    r_over_y = rgb[0, ::2, ::2] / y[0, ::2, ::2] - 1
    b_over_y = rgb[2, ::2, ::2] / y[0, ::2, ::2] - 1
    assert torch.allclose(r_over_y[big], ry[0, ::2, ::2][big], atol=1e-4)
    assert torch.allclose(b_over_y[big], by[0, ::2, ::2][big], atol=1e-4)


def test_luminance_chroma_synthetic_full_resolution(tmp_path, generator):
    rgb = torch.rand(3, 6, 10, generator=generator, dtype=torch.float64) + 0.1
    w = torch.tensor(luminance_weights(), dtype=torch.float64).reshape(3, 1, 1)
    y = (w * rgb).sum(0)
    planes = {"Y": y, "RY": (rgb[0] - y) / y, "BY": (rgb[2] - y) / y}
    OpenEXR.File({}, {k: v.numpy().astype(np.float32) for k, v in planes.items()}).write(str(tmp_path / "yc.exr"))
    out, names = read_exr(tmp_path / "yc.exr", return_channels=True)
    assert names == ["R", "G", "B"]
    assert torch.allclose(out.double(), rgb, rtol=1e-5, atol=1e-6)


def test_luminance_weights():
    assert luminance_weights() == pytest.approx((0.2126, 0.7152, 0.0722), abs=1e-4)
    xyz = luminance_weights((1, 0, 0, 1, 0, 0, 1 / 3, 1 / 3))
    assert xyz == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    with pytest.raises(ConfigError, match="8 numbers"):
        luminance_weights((0.64, 0.33))
    with pytest.raises(ConfigError, match="white point with non-zero y"):
        luminance_weights((0.64, 0.33, 0.3, 0.6, 0.15, 0.06, 0.3127, 0.0))
    with pytest.raises(ConfigError, match="collinear"):
        luminance_weights((0.1, 0.1, 0.2, 0.2, 0.3, 0.3, 0.3127, 0.329))


def test_display_window_real(survey, data_dir):
    p = data_dir / "exr" / "DisplayWindow" / "t08.exr"
    if not p.exists():
        pytest.skip(f"missing {p}")
    info = read_exr_header(p).parts[0]
    (x0, y0), (x1, y1) = info.data_window
    (dx0, dy0), (dx1, dy1) = info.display_window
    data = read_exr(p)
    disp = read_exr(p, window="display")
    assert disp.shape == (3, dy1 - dy0 + 1, dx1 - dx0 + 1)
    assert torch.equal(disp[:, y0 - dy0 : y1 - dy0 + 1, x0 - dx0 : x1 - dx0 + 1], data)
    mask = torch.ones(disp.shape[1:], dtype=torch.bool)
    mask[y0 - dy0 : y1 - dy0 + 1, x0 - dx0 : x1 - dx0 + 1] = False
    assert float(disp[:, mask].abs().max()) == 0.0


def test_display_window_synthetic_partial_overlap(tmp_path):
    r = np.arange(20, dtype=np.float32).reshape(4, 5) + 1
    hdr = {
        "dataWindow": (np.array([-2, 1], np.int32), np.array([2, 4], np.int32)),
        "displayWindow": (np.array([0, 0], np.int32), np.array([5, 2], np.int32)),
    }
    OpenEXR.File(hdr, {"Y": r}).write(str(tmp_path / "w.exr"))
    assert torch.equal(read_exr(tmp_path / "w.exr"), torch.from_numpy(r)[None])
    disp = read_exr(tmp_path / "w.exr", window="display")
    expected = np.zeros((3, 6), np.float32)
    expected[1:3, 0:3] = r[0:2, 2:5]  # data rows y=1..2 and columns x=0..2 fall inside the display window
    assert np.array_equal(disp[0].numpy(), expected)


def test_multipart(survey, data_dir):
    p = data_dir / "exr" / "Beachball" / "multipart.0001.exr"
    if not p.exists():
        pytest.skip(f"missing {p}")
    info = read_exr_header(p)
    assert len(info.parts) == 10
    names = [q.name for q in info.parts]
    k = names.index("forward_left")
    by_index, chans = read_exr(p, part=k, return_channels=True)
    assert chans == ["forward.u", "forward.v"]
    assert torch.equal(read_exr(p, part="forward_left"), by_index)
    assert read_exr(p, part="depth_left").shape[0] == 1
    with pytest.raises(StackReadError, match=r"part 10 out of range; the file has 10 part\(s\)"):
        read_exr(p, part=10)
    with pytest.raises(StackReadError, match=r"no part named 'nope'; parts: 'rgba_right'"):
        read_exr(p, part="nope")


def test_explicit_channels(survey, data_dir):
    p = data_dir / "exr" / "ScanLines" / "CandleGlass.exr"
    if not p.exists():
        pytest.skip(f"missing {p}")
    a, names = read_exr(p, channels=["A", "R"], return_channels=True)
    rgb = read_exr(p)
    assert names == ["A", "R"] and torch.equal(a[1], rgb[0])
    with pytest.raises(StackReadError, match=r"channel\(s\) 'Z' not found; available: A, B, G, R"):
        read_exr(p, channels=["Z"])


# ------------------------------------------------------------------------------------------------ writing


@pytest.mark.parametrize("channels", [1, 3])
def test_round_trip_float_exact(tmp_path, device, dtype, channels, generator):
    x = (torch.randn(channels, 7, 9, generator=generator) * 1e3).to(dtype)
    x[0, 0, 0] = float("inf")
    x[0, 0, 1] = 3.4e38 if dtype == torch.float32 else 1e30
    xd = x.to(device)
    before = xd.clone()
    p = write_exr(tmp_path / "f.exr", xd)
    y, names = read_exr(p, return_channels=True)
    assert names == (["R", "G", "B"] if channels == 3 else ["Y"])
    assert torch.equal(y, x.float())
    assert torch.equal(xd, before)


def test_round_trip_half(tmp_path, generator):
    x = torch.rand(3, 16, 16, generator=generator) * 1000
    x[0, 0, 0] = 65504.0
    x[0, 0, 1] = 1e-6  # subnormal in half
    y = read_exr(write_exr(tmp_path / "h.exr", x[None], half=True))
    assert torch.equal(y, x.half().float())  # round to nearest half, like torch
    normal = x.abs() >= 2.0**-14
    rel = ((y - x).abs() / x.abs())[normal]
    assert float(rel.max()) <= 2.0**-11


@pytest.mark.parametrize("compression", ["none", "rle", "zips", "zip", "piz"])
def test_lossless_compressions(tmp_path, compression, generator):
    x = torch.rand(3, 20, 24, generator=generator)
    y = read_exr(write_exr(tmp_path / f"{compression}.exr", x, compression=compression))
    assert torch.equal(y, x)


def test_custom_channels_round_trip(tmp_path):
    x = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)
    p = write_exr(tmp_path / "uv.exr", x, channels=["flow.u", "flow.v"])
    y, names = read_exr(p, return_channels=True)
    assert names == ["flow.u", "flow.v"] and torch.equal(y, x)


def test_write_errors(tmp_path):
    x = torch.rand(3, 4, 4)
    with pytest.raises(ValueRangeError, match=r"n\.exr.*NaN"):
        write_exr(tmp_path / "n.exr", torch.where(x > 0.5, float("nan"), x))
    with pytest.raises(ValueRangeError, match="half-float range"):
        write_exr(tmp_path / "big.exr", x * 1e5, half=True)
    with pytest.raises(ConfigError, match="needs explicit channel names"):
        write_exr(tmp_path / "c2.exr", torch.rand(2, 4, 4))
    with pytest.raises(ConfigError, match="expected 3 names"):
        write_exr(tmp_path / "c3.exr", x, channels=["R", "G"])
    with pytest.raises(ConfigError, match="unique"):
        write_exr(tmp_path / "c3.exr", x, channels=["R", "R", "B"])
    with pytest.raises(ConfigError, match="compression"):
        write_exr(tmp_path / "c.exr", x, compression="jpeg")
    with pytest.raises(DTypeError, match="floating-point"):
        write_exr(tmp_path / "i.exr", torch.ones(3, 4, 4, dtype=torch.int32))
    with pytest.raises(ShapeError):
        write_exr(tmp_path / "s.exr", torch.rand(4, 4))
    assert list(tmp_path.iterdir()) == []


def test_read_errors(tmp_path):
    with pytest.raises(StackReadError, match=r"missing\.exr.*not found"):
        read_exr(tmp_path / "missing.exr")
    p = write_exr(tmp_path / "ok.exr", torch.rand(3, 2, 2))
    with pytest.raises(ConfigError, match="window"):
        read_exr(p, window="full")
    with pytest.raises(ConfigError, match="part"):
        read_exr(p, part=1.5)
    with pytest.raises(ConfigError, match="channels"):
        read_exr(p, channels="R")
