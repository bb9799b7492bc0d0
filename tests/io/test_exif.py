"""read_exif / exposure_from_exif."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
from PIL import Image, TiffImagePlugin

from torchhdr.core.errors import StackReadError
from torchhdr.io import exposure_from_exif, read_exif


def _jpeg_with_exif(path, **tags):
    """Write a tiny JPEG with the given Exif sub-IFD tags (name -> value)."""
    ids = {"ExposureTime": 0x829A, "FNumber": 0x829D, "ISO": 0x8827, "ShutterSpeedValue": 0x9201,
           "ApertureValue": 0x9202, "ExposureBiasValue": 0x9204}
    exif = Image.Exif()
    sub = exif.get_ifd(0x8769)
    for name, value in tags.items():
        if isinstance(value, Fraction):
            value = TiffImagePlugin.IFDRational(value.numerator, value.denominator)
        sub[ids[name]] = value
    exif[0x010F] = "TestCam"
    Image.new("RGB", (8, 6), (10, 20, 30)).save(path, exif=exif)
    return path


def test_frobisher_exif(data_dir):
    folder = data_dir / "stacks" / "frobisher_001"
    expected = {"IMG_2600.jpg": 1 / 8, "IMG_2601.jpg": 1.0, "IMG_2602.jpg": 8.0}
    for name, t in expected.items():
        exif = read_exif(folder / name)
        assert exif["ExposureTime"] == pytest.approx(t, rel=1e-12)
        assert exif["ISO"] == 100.0
        assert exif["FNumber"] == pytest.approx(8.0)
        assert exif["Make"] == "Canon" and exif["Model"] == "EOS 5D Mark II"
        assert exposure_from_exif(exif) == pytest.approx(t, rel=1e-12)


def test_synthetic_exposure_iso_aperture(tmp_path):
    p = _jpeg_with_exif(tmp_path / "a.jpg", ExposureTime=Fraction(1, 30), ISO=400, FNumber=Fraction(28, 10))
    exif = read_exif(p)
    assert exif["ExposureTime"] == pytest.approx(1 / 30, rel=1e-12)
    assert exif["ISO"] == 400.0 and exif["FNumber"] == pytest.approx(2.8)
    assert exif["Make"] == "TestCam"
    assert exposure_from_exif(exif) == pytest.approx(4 / 30, rel=1e-12)


def test_no_iso_gives_time_alone_and_no_exif_gives_none(tmp_path):
    p = _jpeg_with_exif(tmp_path / "t.jpg", ExposureTime=Fraction(1, 4))
    exif = read_exif(p)
    assert "ISO" not in exif
    assert exposure_from_exif(exif) == 0.25
    q = tmp_path / "plain.png"
    Image.new("L", (3, 3)).save(q)
    assert read_exif(q) == {}
    assert exposure_from_exif(read_exif(q)) is None


def test_apex_fallbacks(tmp_path):
    p = _jpeg_with_exif(tmp_path / "apex.jpg", ShutterSpeedValue=Fraction(5, 1), ApertureValue=Fraction(4, 1))
    exif = read_exif(p)
    assert exif["ExposureTime"] == pytest.approx(1 / 32)
    assert exif["ExposureTimeSource"] == "ShutterSpeedValue"
    assert exif["FNumber"] == pytest.approx(4.0)


@pytest.mark.parametrize("bad", [{}, {"ExposureTime": 0.0}, {"ExposureTime": -1.0}, {"ExposureTime": math.nan},
                                 {"ExposureTime": math.inf}, {"ISO": 100.0}])
def test_exposure_from_exif_unusable(bad):
    assert exposure_from_exif(bad) is None


def test_exposure_from_exif_ignores_bad_iso():
    assert exposure_from_exif({"ExposureTime": 0.5, "ISO": 0}) == 0.5
    assert exposure_from_exif({"ExposureTime": 0.5, "ISO": 200}) == 1.0


def test_errors(tmp_path):
    with pytest.raises(StackReadError, match=r"missing\.jpg.*not found"):
        read_exif(tmp_path / "missing.jpg")
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"not an image at all")
    with pytest.raises(StackReadError, match=r"junk\.jpg: cannot read EXIF"):
        read_exif(junk)
