"""Assert helpers for users' own tests: compare radiance maps and inverse responses with torchhdr.metrics.

They raise :class:`AssertionError` with the measured numbers (per image) when a threshold is missed.
"""

from __future__ import annotations

import torch

from .. import metrics

__all__ = ["assert_radiance_close", "assert_response_close"]


def _fmt(x: torch.Tensor) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in x.detach().double().cpu().flatten().tolist()) + "]"


def assert_radiance_close(
    estimate: torch.Tensor,
    reference: torch.Tensor,
    *,
    min_psnr_mu: float | None = 35.0,
    min_psnr_l: float | None = None,
    max_log_rmse: float | None = None,
    mask: torch.Tensor | None = None,
    mu: float = 5000.0,
) -> dict[str, torch.Tensor]:
    """Assert that a radiance estimate matches the reference up to scale, for every image of the batch.

    ``(B, C, H, W), (B, C, H, W)``. Checks PSNR-mu >= ``min_psnr_mu``, PSNR-L >= ``min_psnr_l`` and log2-radiance
    RMSE <= ``max_log_rmse`` (each skipped when None) as defined in :mod:`torchhdr.metrics`.

    Args:
        estimate: ``(B, C, H, W)`` radiance estimate (any scale).
        reference: ``(B, C, H, W)`` ground-truth radiance.
        min_psnr_mu: lower bound on PSNR-mu in dB.
        min_psnr_l: lower bound on PSNR-L in dB.
        max_log_rmse: upper bound on the log2-radiance RMSE in stops.
        mask: optional bool ``(B, 1, H, W)`` of the pixels compared.
        mu: mu of the mu-law.

    Returns:
        dict of the measured ``(B,)`` metrics (``psnr_mu``, ``psnr_l``, ``log_rmse``), for logging.

    Raises:
        AssertionError: a bound is missed; the message lists every measured value per image.
        ShapeError, DTypeError, ValueRangeError: bad inputs (from the metrics).

    Example:
        >>> ref = torch.rand(1, 3, 8, 8) + 0.01
        >>> _ = assert_radiance_close(2.0 * ref, ref, min_psnr_mu=60.0)
    """
    m = {
        "psnr_mu": metrics.psnr_mu(estimate, reference, mu=mu, mask=mask),
        "psnr_l": metrics.psnr_l(estimate, reference, mask=mask),
        "log_rmse": metrics.log_radiance_rmse(estimate, reference, mask=mask),
    }
    failures = []
    if min_psnr_mu is not None and not bool((m["psnr_mu"] >= min_psnr_mu).all()):
        failures.append(f"PSNR-mu {_fmt(m['psnr_mu'])} dB < {min_psnr_mu} dB")
    if min_psnr_l is not None and not bool((m["psnr_l"] >= min_psnr_l).all()):
        failures.append(f"PSNR-L {_fmt(m['psnr_l'])} dB < {min_psnr_l} dB")
    if max_log_rmse is not None and not bool((m["log_rmse"] <= max_log_rmse).all()):
        failures.append(f"log2-radiance RMSE {_fmt(m['log_rmse'])} stops > {max_log_rmse}")
    if failures:
        raise AssertionError(
            "radiance not close: " + "; ".join(failures) + f" (measured PSNR-mu {_fmt(m['psnr_mu'])} dB, "
            f"PSNR-L {_fmt(m['psnr_l'])} dB, log2 RMSE {_fmt(m['log_rmse'])} stops)"
        )
    return m


def assert_response_close(est_lut: torch.Tensor, true_lut: torch.Tensor, *, max_rmse: float = 0.02) -> torch.Tensor:
    """Assert that an estimated inverse response matches the truth: inverse-CRF RMSE <= ``max_rmse`` per stack.

    ``(B, C, L) or (C, L), (B, C, L') or (C, L')``; see :func:`torchhdr.metrics.inverse_crf_rmse` (truth normalised
    to ``g(1) = 1``, estimate scaled to it by least squares per channel).

    Args:
        est_lut: estimated inverse response (any scale).
        true_lut: true inverse response.
        max_rmse: upper bound on the RMSE (normalised units).

    Returns:
        the measured ``(B,)`` RMSE.

    Raises:
        AssertionError: a stack exceeds ``max_rmse``; the message lists every value.

    Example:
        >>> z = torch.linspace(0, 1, 256)
        >>> _ = assert_response_close(3.0 * z.pow(2.2).expand(3, 256), z.pow(2.2).expand(3, 256), max_rmse=1e-6)
    """
    rmse = metrics.inverse_crf_rmse(est_lut, true_lut)
    if not bool((rmse <= max_rmse).all()):
        raise AssertionError(f"response not close: inverse-CRF RMSE {_fmt(rmse)} > {max_rmse}")
    return rmse
