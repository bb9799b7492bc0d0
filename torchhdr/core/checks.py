"""Input checks shared by all ops.

Each check raises a typed error from :mod:`torchhdr.core.errors` whose message names the argument, says what was
expected and what arrived. Shape/dtype checks are free; value checks (NaN/Inf, ranges, positivity) need one
device synchronisation each and can be switched off inside training loops with :func:`value_checks`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import torch

from .errors import ConfigError, DeviceError, DTypeError, ExposureError, ShapeError, ValueRangeError

__all__ = [
    "value_checks",
    "value_checks_enabled",
    "check_tensor",
    "check_float",
    "check_ndim",
    "check_stack",
    "check_frames",
    "check_image",
    "check_exposure",
    "check_response",
    "check_mask",
    "check_finite",
    "check_values",
    "check_range",
    "check_same_device",
    "check_int",
    "check_positive",
    "check_choice",
    "check_probability",
]

_VALUE_CHECKS = True


def value_checks_enabled() -> bool:
    """Whether value checks (NaN/Inf, ranges) currently run."""
    return _VALUE_CHECKS


@contextlib.contextmanager
def value_checks(enabled: bool) -> Iterator[None]:
    """Context manager that enables or disables value checks (shape and dtype checks always run).

    Example:
        >>> with value_checks(False):
        ...     pass  # ops skip the NaN/range scans that need a device sync
    """
    global _VALUE_CHECKS
    old = _VALUE_CHECKS
    _VALUE_CHECKS = bool(enabled)
    try:
        yield
    finally:
        _VALUE_CHECKS = old


def _describe(x: object) -> str:
    if isinstance(x, torch.Tensor):
        return f"tensor of shape {tuple(x.shape)}, dtype {x.dtype}, device {x.device}"
    return f"{type(x).__name__} {x!r}"[:200]


def check_tensor(x: object, name: str) -> torch.Tensor:
    """Check that ``x`` is a tensor."""
    if not isinstance(x, torch.Tensor):
        raise DTypeError(f"{name}: expected a torch.Tensor, got {_describe(x)}")
    return x


def check_float(x: torch.Tensor, name: str) -> torch.Tensor:
    """Check that ``x`` is a floating-point tensor."""
    check_tensor(x, name)
    if not x.is_floating_point():
        raise DTypeError(
            f"{name}: expected a floating-point tensor (float16/bfloat16/float32/float64), got dtype {x.dtype}; "
            "convert integer images with torchhdr.io or x.float() / 255"
        )
    return x


def check_ndim(x: torch.Tensor, ndim: int, name: str, layout: str) -> torch.Tensor:
    """Check the number of dimensions; ``layout`` is a description such as ``"(B, N, C, H, W)"``."""
    check_tensor(x, name)
    if x.dim() != ndim:
        raise ShapeError(f"{name}: expected a {ndim}-D tensor {layout}, got shape {tuple(x.shape)}")
    return x


def check_finite(x: torch.Tensor, name: str) -> torch.Tensor:
    """Check that ``x`` holds no NaN or Inf (skipped when value checks are off)."""
    if _VALUE_CHECKS and x.numel() and x.is_floating_point():
        bad = ~torch.isfinite(x)
        if bool(bad.any()):
            n_nan = int(torch.isnan(x).sum())
            n_inf = int(bad.sum()) - n_nan
            raise ValueRangeError(f"{name}: expected finite values, got {n_nan} NaN and {n_inf} Inf entries")
    return x


def check_range(x: torch.Tensor, name: str, low: float | None = None, high: float | None = None) -> torch.Tensor:
    """Check ``low <= x <= high`` (either bound optional; skipped when value checks are off)."""
    if _VALUE_CHECKS and x.numel():
        if low is not None:
            lo = float(x.detach().min())
            if lo < low:
                raise ValueRangeError(f"{name}: expected values >= {low}, got minimum {lo:.6g}")
        if high is not None:
            hi = float(x.detach().max())
            if hi > high:
                raise ValueRangeError(f"{name}: expected values <= {high}, got maximum {hi:.6g}")
    return x


def _scan(x: torch.Tensor) -> tuple[float, float]:
    """(min, max) in one pass; NaN propagates into both, +-Inf shows up at an end (one device sync)."""
    # reduce in memory order so channels-last or permuted tensors scan at contiguous speed
    order = sorted(range(x.dim()), key=lambda d: (-x.stride(d), -x.shape[d]))
    y = x.detach().permute(order)
    lo, hi = torch.stack(torch.aminmax(y if y.is_contiguous() else x.detach())).tolist()
    return float(lo), float(hi)


#: float dtype -> integer dtype of the same width (bit patterns of non-negative floats order as the floats do)
_INT_VIEW = {torch.float32: torch.int32, torch.float64: torch.int64, torch.float16: torch.int16,
             torch.bfloat16: torch.int16}


def float_bits(value: float, dtype: torch.dtype) -> int:
    """The bit pattern of ``value`` in ``dtype`` as a signed integer (see :func:`in_unit_bits`)."""
    return int(torch.tensor(value, dtype=dtype).view(_INT_VIEW[dtype]))


def in_unit_bits(x: torch.Tensor, high: float = 1.0) -> bool | None:
    """Fast exact test of "every value is finite and in ``[0, high]``" (``high`` finite, > 0) on the bit patterns:
    non-negative floats order as their bits read as signed integers, and every negative value, ``-0.0``, NaN and
    Inf falls outside ``[0, bits(high)]``. One integer ``aminmax`` (a cheaper kernel than the float one, which
    must propagate NaN). True: all values pass; False: some may not (``-0.0`` too: let the float scan decide);
    None: not applicable (dtype, layout)."""
    idt = _INT_VIEW.get(x.dtype)
    if idt is None or not x.is_contiguous() or not x.numel():
        return None
    lo, hi = torch.stack(torch.aminmax(x.detach().view(idt))).tolist()
    return lo >= 0 and hi <= float_bits(high, x.dtype)


def check_values(
    x: torch.Tensor, name: str, low: float | None = None, high: float | None = None
) -> torch.Tensor:
    """Finite values within ``[low, high]`` (bounds optional), checked with a single ``aminmax`` pass.

    About 10x cheaper than separate ``isfinite`` / ``min`` / ``max`` scans on CPU; only when the fast scan fails
    are the detailed counts computed for the message. Skipped when value checks are off.
    """
    if not _VALUE_CHECKS or not x.numel():
        return x
    if low == 0.0 and high is not None and 0.0 < high < float("inf") and in_unit_bits(x, high):
        return x  # the common LDR case, on the bit patterns
    lo, hi = _scan(x)
    finite = lo == lo and hi == hi and abs(lo) != float("inf") and abs(hi) != float("inf")
    if not finite:
        check_finite(x, name)
    if (low is not None and lo < low) or (high is not None and hi > high):
        check_range(x, name, low, high)
    return x


def check_stack(images: torch.Tensor, name: str = "images", *, ldr: bool = True) -> torch.Tensor:
    """Check an exposure stack ``(B, N, C, H, W)``: float, finite, and in [0, 1] when ``ldr`` (one value pass)."""
    check_float(images, name)
    check_ndim(images, 5, name, "(B, N, C, H, W)")
    if images.shape[1] < 1:
        raise ShapeError(f"{name}: expected at least one frame (N >= 1), got shape {tuple(images.shape)}")
    return check_values(images, name, 0.0 if ldr else None, 1.0 if ldr else None)


def check_frames(images: torch.Tensor, name: str = "images") -> torch.Tensor:
    """Check an exposure stack ``(B, N, C, H, W)`` for ops that also take 8-bit codes (the alignment ops): a float
    stack is checked as :func:`check_stack` (finite, in [0, 1]); a ``uint8`` stack holds the codes ``z = 255 x``
    as read from 8-bit files (every value is valid, so there is no value pass). Other dtypes raise DTypeError."""
    check_tensor(images, name)
    if images.dtype != torch.uint8:
        if not images.is_floating_point():
            raise DTypeError(
                f"{name}: expected a floating-point stack in [0, 1] or uint8 codes (0-255), got dtype {images.dtype}"
            )
        return check_stack(images, name)
    check_ndim(images, 5, name, "(B, N, C, H, W)")
    if images.shape[1] < 1:
        raise ShapeError(f"{name}: expected at least one frame (N >= 1), got shape {tuple(images.shape)}")
    return images


def check_image(image: torch.Tensor, name: str = "image", *, nonnegative: bool = True) -> torch.Tensor:
    """Check a single image / radiance ``(B, C, H, W)``: float, finite, and >= 0 when ``nonnegative``."""
    check_float(image, name)
    check_ndim(image, 4, name, "(B, C, H, W)")
    return check_values(image, name, 0.0 if nonnegative else None, None)


def check_exposure(
    exposure: object, batch: int, frames: int, name: str = "exposure", *, distinct: bool = False
) -> torch.Tensor:
    """Check exposure times ``(B, N)``: float, finite, strictly positive; optionally distinct per stack."""
    if exposure is None:
        raise ExposureError(f"{name}: exposure times are required, got None")
    if not isinstance(exposure, torch.Tensor):
        raise ExposureError(f"{name}: expected a (B, N) = ({batch}, {frames}) float tensor, got {_describe(exposure)}")
    if not exposure.is_floating_point():
        raise ExposureError(f"{name}: expected a floating-point tensor of seconds, got dtype {exposure.dtype}")
    if tuple(exposure.shape) != (batch, frames):
        raise ExposureError(
            f"{name}: expected shape (B, N) = ({batch}, {frames}) matching the stack, got {tuple(exposure.shape)}"
        )
    if _VALUE_CHECKS and exposure.numel():
        if not bool(torch.isfinite(exposure).all()):
            raise ExposureError(f"{name}: expected finite exposure times, got {exposure.tolist()}")
        if not bool((exposure > 0).all()):
            raise ExposureError(f"{name}: expected exposure times > 0 seconds, got {exposure.tolist()}")
        if distinct and frames > 1:
            s = exposure.sort(dim=1).values
            if bool((s[:, 1:] == s[:, :-1]).any()):
                raise ExposureError(f"{name}: expected distinct exposure times within each stack, got {exposure.tolist()}")
    return exposure


def check_response(response: torch.Tensor, batch: int, channels: int, name: str = "response") -> torch.Tensor:
    """Check an inverse response LUT ``(B, C, L)`` or ``(C, L)`` / ``(B, 1, L)`` broadcastable; returns ``(B, C, L)``."""
    check_float(response, name)
    if response.dim() == 2:
        response = response.unsqueeze(0)
    check_ndim(response, 3, name, "(B, C, L) or (C, L)")
    b, c, n_levels = response.shape
    if b not in (1, batch) or c not in (1, channels) or n_levels < 2:
        raise ShapeError(
            f"{name}: expected (B, C, L) with B in (1, {batch}), C in (1, {channels}), L >= 2, got {tuple(response.shape)}"
        )
    check_finite(response, name)
    return response.expand(batch, channels, n_levels)


def check_mask(mask: torch.Tensor | None, shape: Sequence[int], name: str = "mask") -> torch.Tensor | None:
    """Check a boolean mask broadcastable to ``shape`` (its channel dim may be 1)."""
    if mask is None:
        return None
    check_tensor(mask, name)
    if mask.dtype != torch.bool:
        raise DTypeError(f"{name}: expected a bool tensor (True = valid), got dtype {mask.dtype}")
    try:
        torch.broadcast_shapes(tuple(mask.shape), tuple(shape))
    except RuntimeError:
        raise ShapeError(f"{name}: expected a shape broadcastable to {tuple(shape)}, got {tuple(mask.shape)}") from None
    if mask.dim() != len(shape):
        raise ShapeError(f"{name}: expected {len(shape)} dims broadcastable to {tuple(shape)}, got {tuple(mask.shape)}")
    return mask


def check_same_device(name_a: str, a: torch.Tensor, name_b: str, b: torch.Tensor) -> None:
    """Check that two tensors are on the same device."""
    if a.device != b.device:
        raise DeviceError(f"{name_b} is on {b.device} but {name_a} is on {a.device}; move them to one device")


def check_int(value: object, name: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """Check a Python int argument (bools rejected)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name}: expected an int, got {_describe(value)}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name}: expected an int >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{name}: expected an int <= {maximum}, got {value}")
    return value


def check_positive(value: object, name: str, *, allow_zero: bool = False) -> float:
    """Check a finite positive (or non-negative) Python number argument."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name}: expected a number, got {_describe(value)}")
    v = float(value)
    if not (v == v) or v in (float("inf"), float("-inf")) or v < 0 or (v == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name}: expected a finite number {rel}, got {value!r}")
    return v


def check_probability(value: object, name: str) -> float:
    """Check a number in [0, 1]."""
    v = check_positive(value, name, allow_zero=True)
    if v > 1:
        raise ConfigError(f"{name}: expected a number in [0, 1], got {value!r}")
    return v


def check_choice(value: object, name: str, choices: Sequence[str]) -> str:
    """Check that ``value`` is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{name}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value  # type: ignore[return-value]


