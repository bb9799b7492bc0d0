import pytest
import torch

from torchhdr.core import checks
from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    ExposureError,
    ShapeError,
    TorchHDRError,
    ValueRangeError,
)


def test_error_hierarchy():
    assert issubclass(ShapeError, ValueError) and issubclass(ShapeError, TorchHDRError)
    assert issubclass(DTypeError, TypeError)
    from torchhdr.core.errors import StackReadError, RegistryError

    assert issubclass(StackReadError, OSError)
    assert issubclass(RegistryError, ConfigError)


def test_check_stack_accepts_valid(dtype, device):
    x = torch.rand(2, 3, 1, 4, 5, dtype=dtype, device=device)
    assert checks.check_stack(x) is x


@pytest.mark.parametrize(
    "x, err, msg",
    [
        (torch.rand(3, 1, 4, 5), ShapeError, r"5-D tensor \(B, N, C, H, W\), got shape \(3, 1, 4, 5\)"),
        (torch.zeros(1, 2, 1, 4, 4, dtype=torch.uint8), DTypeError, "floating-point.*uint8"),
        (torch.full((1, 2, 1, 2, 2), float("nan")), ValueRangeError, "8 NaN"),
        (torch.full((1, 2, 1, 2, 2), 2.0), ValueRangeError, r"<= 1.0, got maximum 2"),
        (torch.full((1, 2, 1, 2, 2), -0.5), ValueRangeError, r">= 0.0, got minimum -0.5"),
        ([1, 2], DTypeError, "expected a torch.Tensor, got list"),
    ],
)
def test_check_stack_rejects(x, err, msg):
    with pytest.raises(err, match=msg):
        checks.check_stack(x)


def test_value_checks_can_be_disabled():
    x = torch.full((1, 2, 1, 2, 2), 2.0)
    with checks.value_checks(False):
        checks.check_stack(x)
    assert checks.value_checks_enabled()
    with pytest.raises(ValueRangeError):
        checks.check_stack(x)


@pytest.mark.parametrize(
    "exp, msg",
    [
        (None, "required, got None"),
        ([1.0, 2.0], r"expected a \(B, N\) = \(1, 2\) float tensor, got list"),
        (torch.tensor([[1, 2]]), "floating-point tensor of seconds, got dtype torch.int64"),
        (torch.tensor([1.0, 2.0]), r"expected shape \(B, N\) = \(1, 2\) matching the stack, got \(2,\)"),
        (torch.tensor([[1.0, 0.0]]), "> 0 seconds"),
        (torch.tensor([[1.0, -2.0]]), "> 0 seconds"),
        (torch.tensor([[1.0, float("inf")]]), "finite exposure"),
        (torch.tensor([[1.0, float("nan")]]), "finite exposure"),
    ],
)
def test_check_exposure_rejects(exp, msg):
    with pytest.raises(ExposureError, match=msg):
        checks.check_exposure(exp, 1, 2)


def test_check_exposure_distinct():
    with pytest.raises(ExposureError, match="distinct"):
        checks.check_exposure(torch.tensor([[0.5, 0.5]]), 1, 2, distinct=True)
    checks.check_exposure(torch.tensor([[0.5, 1.0]]), 1, 2, distinct=True)


def test_argument_checks():
    assert checks.check_int(3, "n", minimum=1) == 3
    with pytest.raises(ConfigError, match="n: expected an int >= 1, got 0"):
        checks.check_int(0, "n", minimum=1)
    with pytest.raises(ConfigError, match="expected an int, got bool"):
        checks.check_int(True, "n")
    with pytest.raises(ConfigError, match="finite number > 0"):
        checks.check_positive(float("nan"), "lam")
    with pytest.raises(ConfigError, match="one of 'a', 'b', got 'c'"):
        checks.check_choice("c", "mode", ["a", "b"])


def test_check_mask_and_device():
    m = torch.ones(1, 2, 1, 4, 4, dtype=torch.bool)
    assert checks.check_mask(m, (1, 2, 3, 4, 4)) is m
    with pytest.raises(DTypeError, match="bool"):
        checks.check_mask(m.float(), (1, 2, 3, 4, 4))
    with pytest.raises(ShapeError, match="broadcastable"):
        checks.check_mask(torch.ones(1, 3, 1, 4, 4, dtype=torch.bool), (1, 2, 3, 4, 4))
    a = torch.zeros(1)
    checks.check_same_device("a", a, "b", torch.zeros(1))
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            checks.check_same_device("a", a, "b", a.cuda())


def test_check_stack_one_pass_scan_reports_like_the_full_checks():
    x = torch.rand(1, 2, 1, 3, 3)
    assert checks.check_stack(x) is x
    assert checks.check_stack(x.to(memory_format=torch.channels_last_3d)) is not None
    for val, match in [(float("inf"), "1 Inf"), (-0.5, ">= 0"), (1.5, "<= 1"), (float("nan"), "1 NaN")]:
        y = x.clone()
        y[0, 1, 0, 2, 2] = val
        with pytest.raises(ValueRangeError, match=match):
            checks.check_stack(y)
        with checks.value_checks(False):
            checks.check_stack(y)  # value checks switched off


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("value", [0.0, 1.0, 0.5, -0.0, 1e-45, -1e-30, 1.0001, -0.5, 2.0, float("nan"), float("inf"),
                                   float("-inf")])
def test_unit_bits_check_agrees_with_float_comparisons(dtype, value):
    from torchhdr.core.checks import check_stack, in_unit_bits

    x = torch.full((1, 1, 1, 3, 3), 0.25, dtype=dtype)
    x[..., 1, 2] = value
    valid = bool(torch.isfinite(x).all() and (x >= 0).all() and (x <= 1).all())
    fast = in_unit_bits(x)
    assert not fast or valid  # the bit test never accepts a bad value
    if not (x == 0).any() or not torch.signbit(x).any():  # only -0.0 may fall back to the float scan
        assert fast == valid
    if valid:
        check_stack(x)
    else:
        with pytest.raises(ValueRangeError):
            check_stack(x)
