"""``torchhdr tonemap``: radiance files (EXR, Radiance HDR) in, display PNGs out, equal to the op; presets and
``--set``; per-file errors; video sequences whose batches carry the temporal key smoothing exactly."""

from __future__ import annotations

import json
import pathlib

import pytest
import torch

from torchhdr.cli.main import _sequence_chunks, main
from torchhdr.io import read_image, read_image_info, write_exr, write_hdr
from torchhdr.tonemap import tonemap_drago2003, tonemap_reinhard2002, tonemap_reinhard2005


def _radiance(seed: int, size=(18, 26), scale: float = 20.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(3, *size, generator=g).pow(3).mul(scale)


def _close_to_png(path: pathlib.Path, ldr: torch.Tensor, bits: int = 8) -> None:
    """The PNG holds ``ldr`` rounded to the nearest code (write_image's quantisation)."""
    got = read_image(path)
    assert got.shape == ldr.shape
    assert float((got - ldr.clamp(0, 1)).abs().max()) <= 0.5 / (2**bits - 1) + 1e-6


def test_tonemap_writes_one_png_per_radiance_file_equal_to_the_op(tmp_path, capsys):
    folder = tmp_path / "in"
    folder.mkdir()
    xs = {"a": _radiance(0), "b": _radiance(1, scale=300.0)}
    write_exr(folder / "a.exr", xs["a"])
    write_exr(folder / "b.exr", xs["b"])
    (folder / "notes.txt").write_text("not a radiance file: ignored in a folder")
    single = tmp_path / "c.hdr"
    write_hdr(single, _radiance(2))
    from torchhdr.io import read_hdr

    xs["c"] = read_hdr(single)  # RGBE keeps 8 bits of mantissa: the op sees what the file holds
    out = tmp_path / "out"
    assert main(["tonemap", str(folder), str(single), "--out", str(out)]) == 0
    assert "3/3 images written" in capsys.readouterr().out
    for name, x in xs.items():
        _close_to_png(out / f"{name}.png", tonemap_reinhard2002(x[None])[0])
    report = json.loads((out / "tonemap.json").read_text())
    assert report["op"] == "tonemap.reinhard2002" and not report["sequence"]
    assert [s["output"] for s in report["images"]] == ["a.png", "b.png", "c.png"]
    assert all(s["status"] == "ok" for s in report["images"]) and report["threads"] >= 1


def test_tonemap_preset_names_the_op_and_set_overrides_it(tmp_path):
    x = _radiance(3, scale=80.0)
    write_exr(tmp_path / "x.exr", x)
    out = tmp_path / "out"
    assert main(["tonemap", str(tmp_path / "x.exr"), "--out", str(out), "--preset", "drago_opencv",
                 "--set", "bias=0.7", "--bits", "16", "--quiet"]) == 0
    want = tonemap_drago2003(x[None], variant="opencv", gamma=1.0, saturation=1.0, bias=0.7)[0]
    assert read_image_info(out / "x.png").bits == 16
    _close_to_png(out / "x.png", want, bits=16)
    report = json.loads((out / "tonemap.json").read_text())
    assert report["op"] == "tonemap.drago2003" and report["args"]["bias"] == 0.7


def test_tonemap_reports_bad_files_and_still_writes_the_others(tmp_path, capsys):
    folder = tmp_path / "in"
    folder.mkdir()
    write_exr(folder / "good.exr", _radiance(4))
    bad = _radiance(5)
    bad[0, 3, 4] = -1.0  # negative radiance (write_exr refuses NaN itself)
    write_exr(folder / "neg.exr", bad)
    bad[0, 3, 4] = float("inf")
    write_exr(folder / "inf.exr", bad)
    data = (folder / "good.exr").read_bytes()
    (folder / "short.exr").write_bytes(data[: len(data) // 3])  # truncated
    odd = tmp_path / "frame.png"
    odd.write_bytes(b"\x89PNG")
    out = tmp_path / "out"
    assert main(["tonemap", str(folder), str(odd), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    for name in ("neg.exr", "inf.exr", "short.exr", "frame.png"):
        assert name in err
    assert "ValueRangeError" in err and "StackReadError" in err
    assert "expected a radiance file" in err
    assert (out / "good.png").is_file()
    assert not any((out / f"{n}.png").exists() for n in ("neg", "inf", "short"))
    statuses = {s["output"]: s["status"] for s in json.loads((out / "tonemap.json").read_text())["images"]}
    assert statuses == {"good.png": "ok", "inf.png": "error", "neg.png": "error", "short.png": "error",
                        "frame.png": "error"}


@pytest.mark.parametrize("op,temporal", [("reinhard2002", 2), ("reinhard2002", 3), ("drago2003", 2),
                                         ("reinhard2002", 0.6), ("reinhard2005", 3)])
def test_tonemap_sequence_batches_carry_the_temporal_key_exactly(tmp_path, op, temporal):
    """Frames of one video in batches of 2: every frame is tone mapped as in ONE batch of the whole sequence
    (an int window re-reads the frames before each batch; a float memory makes the sequence one batch)."""
    frames = [_radiance(10 + i, scale=5.0 * 2.0**i).pow(1.0 + 0.4 * i) for i in range(5)]  # keys differ
    folder = tmp_path / "video"
    folder.mkdir()
    for i, x in enumerate(frames):
        write_exr(folder / f"frame_{i:03d}.exr", x)
    out = tmp_path / "out"
    assert main(["tonemap", str(folder), "--out", str(out), "--op", op, "--set", f"temporal={temporal}",
                 "--sequence", "--batch-size", "2", "--bits", "16", "--quiet"]) == 0
    fn = {"reinhard2002": tonemap_reinhard2002, "drago2003": tonemap_drago2003, "reinhard2005": tonemap_reinhard2005}[op]
    whole = fn(torch.stack(frames), temporal=temporal)
    alone = fn(frames[4][None])[0]
    for i in range(5):
        _close_to_png(out / f"frame_{i:03d}.png", whole[i], bits=16)
    assert float((whole[4] - alone).abs().max()) > 1e-3  # the smoothing matters (16-bit codes resolve 8e-6)
    assert json.loads((out / "tonemap.json").read_text())["sequence"]


@pytest.mark.parametrize("fmt,bits", [("tif", 16), ("jpg", 8)])
def test_tonemap_other_formats(tmp_path, fmt, bits):
    ramp = torch.linspace(0.01, 40.0, 32)
    x = torch.stack([ramp.outer(torch.linspace(0.2, 1.0, 24)).t() * f for f in (1.0, 0.7, 0.4)])  # smooth: JPEG
    write_exr(tmp_path / "x.exr", x)
    out = tmp_path / "out"
    assert main(["tonemap", str(tmp_path / "x.exr"), "--out", str(out), "--format", fmt, "--bits", str(bits),
                 "--quiet"]) == 0
    info = read_image_info(out / f"x.{fmt}")
    assert info.bits == bits and info.channels == 3
    want = tonemap_reinhard2002(x[None])[0]
    got = read_image(out / f"x.{fmt}")
    if fmt == "tif":
        assert float((got - want).abs().max()) <= 0.5 / 65535 + 1e-6
    else:  # lossy, quality 95
        assert float((got - want).abs().mean()) <= 2 / 255


def test_sequence_chunks():
    assert _sequence_chunks(5, 2, None) == [(0, 0, 2), (2, 2, 4), (4, 4, 5)]
    assert _sequence_chunks(5, 2, 2) == [(0, 0, 2), (1, 2, 4), (3, 4, 5)]
    assert _sequence_chunks(5, 2, 3) == [(0, 0, 2), (0, 2, 4), (2, 4, 5)]
    assert _sequence_chunks(5, 2, 0.5) == [(0, 0, 5)]
    assert _sequence_chunks(3, 8, 4) == [(0, 0, 3)]


def test_tonemap_user_errors_exit_2_before_any_work(tmp_path, capsys):
    folder = tmp_path / "in"
    folder.mkdir()
    write_exr(folder / "a.exr", _radiance(6))
    write_hdr(folder / "a.hdr", _radiance(7))
    write_exr(tmp_path / "b.exr", _radiance(8, size=(10, 12)))
    (tmp_path / "empty").mkdir()
    out = str(tmp_path / "out")
    cases = [
        (["--preset", "reinhard2002_video"], "add --sequence"),
        (["--op", "nope"], "expected one of drago2003"),
        (["--op", "merge.debevec"], "expected one of"),
        (["--preset", "missing_preset"], "presets for 'tonemap': drago_opencv"),
        (["--set", "key"], "expected ARG=VALUE"),
        (["--set", "no_such_arg=1"], "no_such_arg"),
    ]
    for extra, needle in cases:
        assert main(["tonemap", str(tmp_path / "b.exr"), "--out", out, "--quiet", *extra]) == 2, extra
        assert needle in capsys.readouterr().err, extra
    assert main(["tonemap", str(folder), "--out", out, "--quiet"]) == 2  # a.exr and a.hdr -> a.png
    assert "would both be written" in capsys.readouterr().err
    assert main(["tonemap", str(tmp_path / "empty"), "--out", out]) == 2
    assert "no radiance files" in capsys.readouterr().err
    assert main(["tonemap", str(tmp_path / "missing.exr"), "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["tonemap", str(folder / "a.exr"), str(tmp_path / "b.exr"), "--out", out, "--sequence",
                 "--quiet"]) == 2
    assert "must have one size" in capsys.readouterr().err
    assert main(["tonemap", str(tmp_path / "b.exr"), "--out", out, "--sequence", "--batch-size", "0"]) == 2
    assert "--batch-size" in capsys.readouterr().err
    assert main(["tonemap", str(tmp_path / "b.exr"), "--out", out, "--format", "jpg", "--bits", "16"]) == 2
    assert "JPEG files are 8-bit" in capsys.readouterr().err
    assert not (tmp_path / "out" / "b.png").exists()


def test_tonemap_sequence_reads_each_frame_once_and_holds_one_batch(tmp_path, monkeypatch):
    """A long video is not read whole: every file is read once, and besides the batch only the frames the next
    batch's window re-uses stay in memory."""
    import sys

    cli = sys.modules[main.__module__]
    folder = tmp_path / "video"
    folder.mkdir()
    for i in range(7):
        write_exr(folder / f"f{i}.exr", _radiance(30 + i))
    reads: list[str] = []
    held = []
    real_read, real_op = cli.read_radiance, cli._tonemap_op

    def counting_read(path):
        reads.append(path.name)
        return real_read(path)

    def spying_op(*a, **k):
        op = real_op(*a, **k)
        forward = op.forward

        def fwd(x):
            held.append(x.shape[0])
            return forward(x)

        op.forward = fwd
        return op

    monkeypatch.setattr(cli, "read_radiance", counting_read)
    monkeypatch.setattr(cli, "_tonemap_op", spying_op)
    assert main(["tonemap", str(folder), "--out", str(tmp_path / "out"), "--set", "temporal=3", "--sequence",
                 "--batch-size", "2", "--quiet"]) == 0
    assert reads == [f"f{i}.exr" for i in range(7)]
    assert held == [2, 4, 4, 3]  # batches of 2 plus the 2 frames before each: (0-1), (0-3), (2-5), (4-6)
