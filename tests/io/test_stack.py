"""read_stack / find_stacks / batch_stacks on the real stacks and on temp folders for every error case."""

from __future__ import annotations

from fractions import Fraction

import pytest
import torch
import yaml
from PIL import Image, TiffImagePlugin

from torchhdr.core.errors import StackReadError
from torchhdr.io import (
    Stack,
    batch_stacks,
    find_stacks,
    list_frames,
    read_image,
    read_stack,
    write_image,
)


def _frames(folder, names, *, size=(4, 6), channels=3):
    folder.mkdir(parents=True, exist_ok=True)
    h, w = size
    for i, name in enumerate(names):
        write_image(folder / name, torch.full((channels, h, w), (i + 1) / (len(names) + 1)))
    return folder


def _sidecar(folder, **data):
    (folder / "stack.yaml").write_text(yaml.safe_dump(data))


def _jpeg(path, exposure_time=None, value=100):
    exif = Image.Exif()
    if exposure_time is not None:
        f = Fraction(exposure_time).limit_denominator(100000)
        exif.get_ifd(0x8769)[0x829A] = TiffImagePlugin.IFDRational(f.numerator, f.denominator)
    Image.new("RGB", (6, 4), (value, value, value)).save(path, exif=exif)


# ------------------------------------------------------------------------------------------------ real data


def test_memorial_sidecar(data_dir):
    folder = data_dir / "stacks" / "memorial"
    s = read_stack(folder)
    assert isinstance(s, Stack) and len(s) == 16
    assert s.images.shape == (16, 3, 768, 512) and s.images.dtype == torch.float32
    assert s.exposure.dtype == torch.float64
    expected = torch.tensor([32.0 * 2.0**-k for k in range(16)], dtype=torch.float64)
    assert torch.equal(s.exposure, expected)
    assert s.names == [f"memorial{61 + k:04d}.png" for k in range(16)]
    assert s.reference == 8
    assert s.metadata["source"] == "sidecar" and s.metadata["order"] == "decreasing"
    assert s.metadata["sort_index"] == list(range(15, -1, -1))
    assert s.metadata["bits"] == [8] * 16
    assert torch.equal(s.images[3], read_image(folder / s.names[3]))
    assert float(s.images.min()) >= 0 and float(s.images.max()) <= 1
    # the sidecar agrees with the independent copy of the times shipped with the data ("1/8"-style seconds)
    shutter = folder / "shutter_times.txt"
    if shutter.exists():
        times = [float(Fraction(t)) for t in shutter.read_text().split()]
        assert torch.equal(s.exposure, torch.tensor(times, dtype=torch.float64))


def test_frobisher_exif(data_dir):
    s = read_stack(data_dir / "stacks" / "frobisher_001")
    assert s.images.shape == (3, 3, 426, 640)
    assert s.exposure.tolist() == pytest.approx([0.125, 1.0, 8.0], rel=1e-12)
    assert s.metadata["source"] == "exif" and s.metadata["order"] == "increasing"
    assert [e["FNumber"] for e in s.metadata["exif"]] == pytest.approx([8.0] * 3)
    assert s.reference is None


def test_find_stacks_real(data_dir):
    root = data_dir / "stacks"
    found = find_stacks(root)
    assert found == sorted(found)
    assert {p.name for p in found} >= {"memorial", "frobisher_001"}
    assert find_stacks(root / "memorial") == [root / "memorial"]


def test_batch_real(data_dir):
    s = read_stack(data_dir / "stacks" / "frobisher_001")
    images, exposure = batch_stacks([s, s])
    assert images.shape == (2, 3, 3, 426, 640) and exposure.shape == (2, 3)
    assert torch.equal(images[1], s.images) and torch.equal(exposure[0], s.exposure)


# ------------------------------------------------------------------------------------------ exposure sources


def test_explicit_exposures_sorted_file_order(tmp_path):
    folder = _frames(tmp_path / "s", ["c.png", "a.png", "b.png"])
    (folder / "notes.txt").write_text("ignored")
    (folder / ".hidden.png").write_bytes(b"ignored too")
    s = read_stack(folder, exposures=[0.5, "1/8", 2])
    assert s.names == ["a.png", "b.png", "c.png"]
    assert s.exposure.tolist() == [0.5, 0.125, 2.0]
    assert s.metadata["source"] == "explicit" and s.metadata["order"] == "unordered"
    assert s.metadata["sort_index"] == [1, 0, 2]
    assert torch.equal(s.images[0], read_image(folder / "a.png"))


def test_case_insensitive_suffixes_and_mixed_formats(tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    write_image(folder / "A.PNG", torch.full((3, 4, 6), 0.2))
    write_image(folder / "B.Tif", torch.full((3, 4, 6), 0.4), bits=16)
    write_image(folder / "C.JPEG", torch.full((3, 4, 6), 0.6))
    assert list_frames(folder) == ["A.PNG", "B.Tif", "C.JPEG"]
    s = read_stack(folder, exposures=[1, 2, 4])
    assert s.metadata["bits"] == [8, 16, 8] and s.metadata["formats"] == ["PNG", "TIFF", "JPEG"]
    assert s.metadata["order"] == "increasing"


def test_sidecar_times_only_uses_sorted_files(tmp_path):
    folder = _frames(tmp_path / "s", ["f2.png", "f1.png"])
    _sidecar(folder, exposure_times=[0.01, 0.1])
    s = read_stack(folder)
    assert s.names == ["f1.png", "f2.png"] and s.exposure.tolist() == [0.01, 0.1]
    assert s.metadata["source"] == "sidecar" and s.reference is None


def test_sidecar_order_is_kept(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png", "b.png", "c.png", "extra.png"])
    _sidecar(folder, images=["c.png", "a.png", "b.png"], exposure_times=[4, 1, 2], reference=2)
    s = read_stack(folder)
    assert s.names == ["c.png", "a.png", "b.png"]
    assert s.exposure.tolist() == [4.0, 1.0, 2.0] and s.reference == 2
    assert s.metadata["ignored_files"] == ["extra.png"]
    assert torch.equal(s.images[0], read_image(folder / "c.png"))


def test_sidecar_images_with_explicit_exposures(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png", "b.png"])
    _sidecar(folder, images=["b.png", "a.png"])
    s = read_stack(folder, exposures=[0.25, 0.5])
    assert s.names == ["b.png", "a.png"] and s.exposure.tolist() == [0.25, 0.5]
    assert s.metadata["source"] == "explicit"


def test_sidecar_times_win_over_explicit_with_warning(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png", "b.png"])
    _sidecar(folder, exposure_times=[1, 2])
    with pytest.warns(UserWarning, match="exposures argument is ignored"):
        s = read_stack(folder, exposures=[5, 6])
    assert s.exposure.tolist() == [1.0, 2.0]


def test_exif_source_with_iso(tmp_path):
    folder = tmp_path / "e"
    folder.mkdir()
    for name, t in (("x1.jpg", 1 / 4), ("x2.jpg", 1 / 2)):
        _jpeg(folder / name, t)
    s = read_stack(folder)
    assert s.exposure.tolist() == pytest.approx([0.25, 0.5])
    assert s.metadata["source"] == "exif"


def test_grey_stack(tmp_path):
    folder = _frames(tmp_path / "g", ["a.png", "b.png"], channels=1)
    s = read_stack(folder, exposures=[1, 3])
    assert s.images.shape == (2, 1, 4, 6)


# -------------------------------------------------------------------------------------------------- errors


def test_no_frames(tmp_path):
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(StackReadError, match="no frames found"):
        read_stack(tmp_path, exposures=[1])
    with pytest.raises(StackReadError, match="expected a stack folder"):
        read_stack(tmp_path / "readme.txt")
    with pytest.raises(StackReadError, match="missing path"):
        read_stack(tmp_path / "nowhere")


def test_unreadable_frame_is_named(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png", "b.png"], size=(32, 32))
    data = (folder / "b.png").read_bytes()
    (folder / "b.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(StackReadError, match=r"frame b\.png unreadable"):
        read_stack(folder, exposures=[1, 2])


def test_size_mismatch_names_both(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png"], size=(4, 6))
    write_image(folder / "b.png", torch.zeros(3, 5, 6))
    with pytest.raises(StackReadError, match=r"a\.png is 6x4 \(WxH\) but b\.png is 6x5"):
        read_stack(folder, exposures=[1, 2])


def test_channel_mismatch_names_both(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png"])
    write_image(folder / "b.png", torch.zeros(1, 4, 6))
    with pytest.raises(StackReadError, match=r"a\.png has 3 channel\(s\) but b\.png has 1"):
        read_stack(folder, exposures=[1, 2])


@pytest.mark.parametrize("source", ["explicit", "sidecar"])
def test_exposure_count_mismatch(tmp_path, source):
    folder = _frames(tmp_path / "s", ["a.png", "b.png", "c.png"])
    if source == "sidecar":
        _sidecar(folder, exposure_times=[1, 2])
        with pytest.raises(StackReadError, match=r"stack\.yaml: exposure count mismatch: 2 .* 3 frame"):
            read_stack(folder)
    else:
        with pytest.raises(StackReadError, match="exposure count mismatch: 4 exposure time.* 3 frame"):
            read_stack(folder, exposures=[1, 2, 3, 4])


def test_missing_exif_exposure_names_frame(tmp_path):
    folder = tmp_path / "e"
    folder.mkdir()
    _jpeg(folder / "one.jpg", 0.5)
    _jpeg(folder / "two.jpg", None)
    with pytest.raises(StackReadError, match=r"missing exposure for frame two\.jpg"):
        read_stack(folder)


def test_optional_exposure(tmp_path):
    folder = _frames(tmp_path / "none", ["a.png", "b.png", "c.png"])
    with pytest.raises(StackReadError, match=r"missing exposure for frame a\.png"):
        read_stack(folder)
    s = read_stack(folder, require_exposure=False)
    assert s.exposure is None and s.metadata["source"] == "none" and s.metadata["order"] == "unknown"
    assert s.images.shape == (3, 3, 4, 6)
    # times that exist are still used, and a partial EXIF set is still an error
    assert read_stack(folder, exposures=[1, 2, 4], require_exposure=False).exposure.tolist() == [1, 2, 4]
    partial = tmp_path / "partial"
    partial.mkdir()
    _jpeg(partial / "one.jpg", 0.5)
    _jpeg(partial / "two.jpg", None)
    with pytest.raises(StackReadError, match=r"missing exposure for frame two\.jpg"):
        read_stack(partial, require_exposure=False)


@pytest.mark.parametrize(
    "times,match",
    [
        ([1, 0], r"exposure time of b\.png must be > 0"),
        ([1, -2], r"exposure time of b\.png must be > 0"),
        ([float("nan"), 1], r"exposure time of a\.png is not finite"),
        ([1, float("inf")], r"exposure time of b\.png is not finite"),
        ([2, 2], r"duplicate exposure time 2\.0 s for a\.png and b\.png"),
        (["fast", 1], r"exposures\[0\]: expected an exposure time"),
        ([True, 1], r"exposures\[0\]: expected an exposure time"),
    ],
)
def test_bad_exposure_values(tmp_path, times, match):
    folder = _frames(tmp_path / "s", ["a.png", "b.png"])
    with pytest.raises(StackReadError, match=match):
        read_stack(folder, exposures=times)


def test_bad_exposures_type(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png"])
    with pytest.raises(StackReadError, match="expected a sequence of seconds"):
        read_stack(folder, exposures="1,2")


def test_sidecar_errors(tmp_path):
    folder = _frames(tmp_path / "s", ["a.png", "b.png"])
    _sidecar(folder, images=["a.png", "zzz.png"], exposure_times=[1, 2])
    with pytest.raises(StackReadError, match=r"listed image 'zzz\.png' not found"):
        read_stack(folder)
    _sidecar(folder, exposure_times=[1, 2], shutter=[1, 2])
    with pytest.raises(StackReadError, match=r"unknown key\(s\) 'shutter'; valid keys: images, exposure_times, reference"):
        read_stack(folder)
    (folder / "stack.yaml").write_text("images: [a.png\n  exposure_times: : :")
    with pytest.raises(StackReadError, match="invalid YAML"):
        read_stack(folder)
    (folder / "stack.yaml").write_text("- just\n- a list\n")
    with pytest.raises(StackReadError, match="expected a mapping"):
        read_stack(folder)
    _sidecar(folder, exposure_times=[1, 2], reference=2)
    with pytest.raises(StackReadError, match=r"reference: expected an index in \[0, 1\], got 2"):
        read_stack(folder)
    _sidecar(folder, exposure_times=[1, 2], reference="mid")
    with pytest.raises(StackReadError, match="reference: expected an int"):
        read_stack(folder)
    _sidecar(folder, images=["a.png", "a.png"], exposure_times=[1, 2])
    with pytest.raises(StackReadError, match=r"listed more than once: a\.png"):
        read_stack(folder)
    _sidecar(folder, exposure_times=[1, 0])
    with pytest.raises(StackReadError, match=r"stack\.yaml: exposure time of b\.png must be > 0"):
        read_stack(folder)


# ---------------------------------------------------------------------------------------- find / batch


def test_find_stacks_collection(tmp_path):
    _frames(tmp_path / "zeta", ["a.png"])
    _frames(tmp_path / "alpha", ["a.png"])
    (tmp_path / "empty").mkdir()
    (tmp_path / "top.txt").write_text("")
    assert find_stacks(tmp_path) == [tmp_path / "alpha", tmp_path / "zeta"]
    assert find_stacks(tmp_path / "alpha") == [tmp_path / "alpha"]
    with pytest.raises(StackReadError, match="no stack found"):
        find_stacks(tmp_path / "empty")
    with pytest.raises(StackReadError, match="expected a stack folder"):
        find_stacks(tmp_path / "top.txt")


def test_batch_stacks(tmp_path):
    s1 = read_stack(_frames(tmp_path / "one", ["a.png", "b.png"]), exposures=[1, 2])
    s2 = read_stack(_frames(tmp_path / "two", ["a.png", "b.png"]), exposures=[3, 4])
    images, exposure = batch_stacks([s1, s2])
    assert images.shape == (2, 2, 3, 4, 6) and exposure.dtype == torch.float64
    assert torch.equal(images[1], s2.images) and exposure.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    # batched == per item
    for b, s in enumerate((s1, s2)):
        single_images, single_exposure = batch_stacks([s])
        assert torch.equal(images[b : b + 1], single_images) and torch.equal(exposure[b : b + 1], single_exposure)


def test_read_stack_codes(tmp_path, data_dir):
    """codes=True keeps 8-bit frames as their uint8 codes (z = round(255 x) of the float frames); a stack with a
    16-bit frame comes back float32, equal to the default read."""
    g = torch.Generator().manual_seed(2)
    folder = tmp_path / "eight"
    folder.mkdir()
    for n in range(3):
        write_image(folder / f"f{n}.png", torch.rand(3, 5, 7, generator=g), bits=8)
    plain = read_stack(folder, exposures=[1, 2, 4])
    coded = read_stack(folder, exposures=[1, 2, 4], codes=True)
    assert coded.images.dtype == torch.uint8 and coded.images.shape == plain.images.shape == (3, 3, 5, 7)
    assert torch.equal(coded.images.to(torch.float32) / 255.0, plain.images)
    assert torch.equal(coded.exposure, plain.exposure) and coded.metadata["bits"] == [8, 8, 8]
    write_image(folder / "f1.png", torch.rand(3, 5, 7, generator=g), bits=16)  # now one 16-bit frame
    mixed = read_stack(folder, exposures=[1, 2, 4], codes=True)
    assert mixed.images.dtype == torch.float32 and mixed.metadata["bits"] == [8, 16, 8]
    assert torch.equal(mixed.images, read_stack(folder, exposures=[1, 2, 4]).images)
    memorial = data_dir / "stacks" / "memorial"
    if memorial.is_dir():  # a real 16-frame PNG stack
        real = read_stack(memorial, codes=True)
        assert real.images.dtype == torch.uint8
        assert torch.equal(real.images.to(torch.float32) / 255.0, read_stack(memorial).images)


def test_batch_stacks_without_exposure_times(tmp_path):
    """Stacks read with require_exposure=False (exposure fusion needs no times): exposure None, images batched."""
    s1 = read_stack(_frames(tmp_path / "one", ["a.png", "b.png"]), require_exposure=False)
    s2 = read_stack(_frames(tmp_path / "two", ["a.png", "b.png"]), exposures=[3, 4])
    assert s1.exposure is None and s1.metadata["source"] == "none"
    images, exposure = batch_stacks([s1, s2])
    assert exposure is None and images.shape == (2, 2, 3, 4, 6) and torch.equal(images[0], s1.images)
    assert batch_stacks([s2])[1].tolist() == [[3.0, 4.0]]


def test_batch_stacks_mismatch(tmp_path):
    s1 = read_stack(_frames(tmp_path / "one", ["a.png", "b.png"]), exposures=[1, 2])
    s3 = read_stack(_frames(tmp_path / "three", ["a.png", "b.png", "c.png"]), exposures=[1, 2, 3])
    s4 = read_stack(_frames(tmp_path / "big", ["a.png", "b.png"], size=(5, 6)), exposures=[1, 2])
    with pytest.raises(StackReadError, match=r"one has \(2, 3, 4, 6\) but .*three has \(3, 3, 4, 6\)"):
        batch_stacks([s1, s3])
    with pytest.raises(StackReadError, match=r"big has \(2, 3, 5, 6\)"):
        batch_stacks([s1, s4])
    with pytest.raises(StackReadError, match="empty list"):
        batch_stacks([])
