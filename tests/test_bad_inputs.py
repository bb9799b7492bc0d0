"""Every class of bad input named in the developers' guide, through the public entry points, gets its typed error.

Wrong shape or dtype, NaN/Inf, zero / negative / missing exposure times, mismatched frame sizes, unreadable or
truncated files, unknown config keys. (Each area's own tests go deeper; this file is the checklist.)
"""

from __future__ import annotations

import pytest
import torch

from torchhdr.calibration import calibrate_debevec
from torchhdr.core.errors import (
    ConfigError,
    DTypeError,
    ExposureError,
    ShapeError,
    StackReadError,
    ValueRangeError,
)
from torchhdr.io import read_exr, read_image, read_stack, write_image
from torchhdr.merge import merge_debevec, merge_linear
from torchhdr.pipeline import Pipeline
from torchhdr.tonemap import tonemap_reinhard2002

IMAGES = torch.rand(1, 3, 3, 8, 8)
EXPOSURE = torch.tensor([[0.25, 1.0, 4.0]])
RESPONSE = torch.linspace(0, 1, 256).expand(1, 3, 256).contiguous()


def _ops():
    return [
        ("calibrate_debevec", lambda im, ex: calibrate_debevec(im, ex)),
        ("merge_debevec", lambda im, ex: merge_debevec(im, ex, RESPONSE)),
        ("merge_linear", lambda im, ex: merge_linear(im, ex, RESPONSE)),
    ]


@pytest.mark.parametrize("name,op", _ops(), ids=[n for n, _ in _ops()])
@pytest.mark.parametrize(
    "images, exposure, err, msg",
    [
        (IMAGES[0], EXPOSURE, ShapeError, r"5-D tensor \(B, N, C, H, W\), got shape \(3, 3, 8, 8\)"),
        ((IMAGES * 255).to(torch.int16), EXPOSURE, DTypeError, "floating-point.*int16"),
        (IMAGES.clone().index_fill_(3, torch.tensor([2]), float("nan")), EXPOSURE, ValueRangeError, "NaN"),
        (IMAGES.clone().index_fill_(3, torch.tensor([2]), float("inf")), EXPOSURE, ValueRangeError, "Inf|<= 1"),
        (IMAGES, torch.tensor([[0.25, 0.0, 4.0]]), ExposureError, "> 0"),
        (IMAGES, torch.tensor([[0.25, -1.0, 4.0]]), ExposureError, "> 0"),
        (IMAGES, torch.tensor([[0.25, float("nan"), 4.0]]), ExposureError, "finite"),
        (IMAGES, None, ExposureError, "required, got None"),
        (IMAGES, torch.tensor([[0.25, 1.0]]), ExposureError, r"\(1, 3\)"),
    ],
)
def test_tensor_inputs(name, op, images, exposure, err, msg):
    before = images.clone() if isinstance(images, torch.Tensor) else None
    with pytest.raises(err, match=msg):
        op(images, exposure)
    if before is not None:
        assert torch.equal(images, before) or torch.isnan(before).any()


def test_tonemap_rejects_nan_and_negative_radiance():
    with pytest.raises(ValueRangeError, match="NaN"):
        tonemap_reinhard2002(torch.full((1, 3, 4, 4), float("nan")))
    with pytest.raises(ValueRangeError, match=">= 0"):
        tonemap_reinhard2002(-torch.ones(1, 3, 4, 4))
    with pytest.raises(ShapeError, match=r"\(B, C, H, W\)"):
        tonemap_reinhard2002(torch.ones(3, 4, 4))


def _stack_dir(tmp_path, sizes, times=(0.25, 1.0, 4.0)):
    import yaml

    d = tmp_path / "stack"
    d.mkdir()
    names = []
    for i, (h, w) in enumerate(sizes):
        names.append(f"f{i}.png")
        write_image(d / names[-1], torch.rand(3, h, w), bits=8)
    (d / "stack.yaml").write_text(yaml.safe_dump({"images": names, "exposure_times": list(times)}))
    return d


def test_mismatched_frame_sizes_name_both_files(tmp_path):
    d = _stack_dir(tmp_path, [(8, 8), (8, 8), (8, 10)])
    with pytest.raises(StackReadError, match=r"f2.png.*f0.png|f0.png.*f2.png"):
        read_stack(d)


@pytest.mark.parametrize(
    "times, msg", [((0.25, 0.0, 4.0), "f1.png"), ((0.25, -1.0, 4.0), "f1.png"), ((0.25, 1.0), "3 frames.*2|2.*3")]
)
def test_bad_exposure_times_on_disk(tmp_path, times, msg):
    d = _stack_dir(tmp_path, [(8, 8)] * 3, times)
    with pytest.raises(StackReadError, match=msg):
        read_stack(d)


def test_missing_exposure_times(tmp_path):
    d = tmp_path / "noexp"
    d.mkdir()
    for i in range(2):
        write_image(d / f"f{i}.png", torch.rand(3, 8, 8), bits=8)  # PNG: no EXIF, no sidecar
    with pytest.raises(StackReadError, match="exposure"):
        read_stack(d)


def test_unreadable_and_truncated_files(tmp_path):
    good = tmp_path / "good.png"
    write_image(good, torch.rand(3, 16, 16), bits=16)
    cut = tmp_path / "cut.png"
    cut.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(StackReadError, match="cut.png"):
        read_image(cut)
    with pytest.raises(StackReadError, match="nope.png"):
        read_image(tmp_path / "nope.png")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"not an exr at all")
    with pytest.raises(StackReadError, match="junk.exr"):
        read_exr(junk)


def test_unknown_config_keys():
    cfg = {"version": 1, "inputs": ["images", "exposure"], "outputs": ["radiance"],
           "steps": [{"op": "calibration.debevec"}, {"op": "merge.debevec", "args": {"weight": "hat"}}]}
    with pytest.raises(ConfigError, match=r"unknown argument\(s\) weight; valid arguments: weights, weight_mode"):
        Pipeline.from_config(cfg)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) extra"):
        Pipeline.from_config({**cfg, "extra": 1})
