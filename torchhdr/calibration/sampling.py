"""Pixel sample selection for response calibration (Debevec & Malik, Robertson, ...).

Two kinds of sub-steps, both batched over the stacks ``B``:

* **location samplers** return LONG flat pixel indices ``(B, P)`` into ``H * W`` (``index = y * W + x``), the same
  positions in every frame and channel: :func:`sample_grid` (OpenCV's regular grid) and :func:`sample_random`.
  :func:`gather_samples` turns them into values.
* **value samplers** return sample VALUES directly: :func:`sample_histogram` (Grossberg & Nayar 2003) picks values
  at evenly spaced levels of each frame's cumulative histogram, so its samples are not pixel locations.

The common sample layout handed to the solvers (e.g. :func:`torchhdr.calibration.debevec.solve_debevec`) is a value
tensor ``Z`` of shape ``(B, P, N, C)`` in [0, 1]: sample ``p`` of stack ``b`` as seen in frame ``n``, channel ``c``.
"""

from __future__ import annotations

import math

import torch

from ..core.checks import check_int, check_stack, check_tensor
from ..core.errors import ConfigError, DTypeError, ShapeError

__all__ = ["grid_points", "sample_grid", "sample_random", "gather_samples", "sample_histogram"]


def grid_points(height: int, width: int, *, samples: int = 70) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates of OpenCV's regular sampling grid (``CalibrateDebevec`` with ``random=false``).

    With integer arithmetic as in OpenCV: ``x_points = int(sqrt(samples * W / H))``, ``y_points = samples //
    x_points``, ``step_x = W // x_points``, ``step_y = H // y_points``; the points are ``x = step_x // 2 + i * step_x``
    (``i < x_points``) and ``y = step_y // 2 + j * step_y`` (``j < y_points``), ordered x-major (all ``y`` of the first
    column, then the next column). ``x_points * y_points <= samples`` points in all ("about ``samples``").

    Args:
        height, width: image size in pixels.
        samples: requested number of points (>= 1).

    Returns:
        ``(y, x)``: two LONG tensors of shape ``(P,)`` on the CPU.

    Raises:
        ConfigError: when the grid is empty or denser than the image (``x_points`` or ``y_points`` 0 or larger than
            the width / height).

    Example:
        >>> y, x = grid_points(4, 6, samples=6)
        >>> x.tolist(), y.tolist()
        ([1, 1, 3, 3, 5, 5], [1, 3, 1, 3, 1, 3])
    """
    check_int(samples, "samples", minimum=1)
    check_int(height, "height", minimum=1)
    check_int(width, "width", minimum=1)
    x_points = int(math.sqrt(samples * width / height))
    if x_points < 1 or x_points > width:
        raise ConfigError(
            f"samples: a grid of {samples} points on a {height}x{width} image needs 1 <= x_points <= {width}, "
            f"got x_points = int(sqrt({samples} * {width} / {height})) = {x_points}; change samples"
        )
    y_points = samples // x_points
    if y_points < 1 or y_points > height:
        raise ConfigError(
            f"samples: a grid of {samples} points on a {height}x{width} image needs 1 <= y_points <= {height}, "
            f"got y_points = {samples} // {x_points} = {y_points}; change samples"
        )
    step_x, step_y = width // x_points, height // y_points
    xs = step_x // 2 + step_x * torch.arange(x_points)
    ys = step_y // 2 + step_y * torch.arange(y_points)
    # x-major order as in OpenCV's loop (outer x, inner y); all points are inside the image by construction.
    return ys.repeat(x_points), xs.repeat_interleave(y_points)


def sample_grid(images: torch.Tensor, *, samples: int = 70) -> torch.Tensor:
    """Regular grid of about ``samples`` pixel locations, as OpenCV's ``CalibrateDebevec(random=false)``.

    ``(B, N, C, H, W) -> (B, P)`` LONG flat pixel indices ``y * W + x`` (the same grid for every stack); see
    :func:`grid_points` for the exact positions. Use :func:`gather_samples` to read the values.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` (only its shape and device are used).
        samples: requested number of points (>= 1); the grid holds ``x_points * y_points <= samples``.

    Returns:
        LONG tensor ``(B, P)`` on the device of ``images``.

    Raises:
        ShapeError: ``images`` is not 5-D.
        ConfigError: bad ``samples`` (see :func:`grid_points`).

    Example:
        >>> sample_grid(torch.rand(2, 3, 3, 48, 64), samples=70).shape
        torch.Size([2, 63])
    """
    _check_5d(images)
    b, _, _, h, w = images.shape
    ys, xs = grid_points(h, w, samples=samples)
    idx = (ys * w + xs).to(images.device)
    return idx.unsqueeze(0).expand(b, -1).contiguous()


def sample_random(images: torch.Tensor, *, samples: int = 70, generator: torch.Generator | None = None) -> torch.Tensor:
    """Uniform random pixel locations, drawn independently for each stack.

    ``(B, N, C, H, W) -> (B, P)`` LONG flat pixel indices ``y * W + x`` with ``P = samples`` (drawn with
    replacement, like OpenCV's ``CalibrateDebevec(random=true)``).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` (only its shape and device are used).
        samples: number of locations (>= 1).
        generator: random generator; the indices are drawn on its device and moved to the device of ``images``.
            ``None`` uses torch's global generator (reproducible under ``torch.manual_seed``).

    Returns:
        LONG tensor ``(B, samples)`` on the device of ``images``.

    Raises:
        ShapeError: ``images`` is not 5-D or has no pixels.
        ConfigError: bad ``samples``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> sample_random(torch.rand(1, 3, 3, 8, 8), samples=5, generator=g).shape
        torch.Size([1, 5])
    """
    _check_5d(images)
    check_int(samples, "samples", minimum=1)
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ConfigError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")
    b, _, _, h, w = images.shape
    if h * w == 0:
        raise ShapeError(f"images: expected at least one pixel, got shape {tuple(images.shape)}")
    dev = generator.device if generator is not None else torch.device("cpu")
    idx = torch.randint(0, h * w, (b, samples), generator=generator, device=dev)
    return idx.to(images.device)


def gather_samples(images: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Values of a stack at flat pixel locations, in the solvers' sample layout.

    ``(B, N, C, H, W), (B, P) -> (B, P, N, C)``.

    Args:
        images: exposure stack ``(B, N, C, H, W)``.
        indices: LONG flat pixel indices ``y * W + x`` in ``[0, H * W)``, shape ``(B, P)`` (or ``(P,)``, shared).

    Returns:
        sample values ``Z`` of shape ``(B, P, N, C)``, dtype and device of ``images``.

    Raises:
        ShapeError: bad shapes or indices out of range.
        DTypeError: ``indices`` is not an integer tensor.

    Example:
        >>> x = torch.rand(1, 2, 3, 4, 5)
        >>> gather_samples(x, torch.tensor([[0, 7]]))[0, 1, :, 2].tolist() == x[0, :, 2, 1, 2].tolist()
        True
    """
    _check_5d(images)
    check_tensor(indices, "indices")
    if indices.dtype not in (torch.int64, torch.int32, torch.int16, torch.uint8, torch.int8):
        raise DTypeError(f"indices: expected an integer (long) tensor of flat pixel indices, got dtype {indices.dtype}")
    b, n, c, h, w = images.shape
    if indices.dim() == 1:
        indices = indices.unsqueeze(0).expand(b, -1)
    if indices.dim() != 2 or indices.shape[0] != b:
        raise ShapeError(f"indices: expected shape (B, P) with B = {b} (or (P,)), got {tuple(indices.shape)}")
    indices = indices.to(device=images.device, dtype=torch.long)
    if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= h * w):
        raise ShapeError(
            f"indices: expected flat pixel indices in [0, {h * w}) for a {h}x{w} image, "
            f"got range [{int(indices.min())}, {int(indices.max())}]"
        )
    # advanced indexing reads only the P pixels, whatever the memory layout (no copy of the stack);
    # the two index tensors are separated by slices, so their (B, P) dims come first: (B, P, N, C)
    rows = torch.arange(b, device=images.device).unsqueeze(1)
    return images[rows, :, :, indices // w, indices % w]


def sample_histogram(images: torch.Tensor, *, samples: int = 1000, levels: int = 256) -> torch.Tensor:
    """Histogram-based sample values (Grossberg & Nayar 2003), as colour-hdri's ``samples_Grossberg2003``.

    ``(B, N, C, H, W) -> (B, P, N, C)`` sample VALUES (not locations), ``P = samples``.

    For each stack, frame and channel, the values are binned into ``levels`` equal bins over [0, 1] (bin edges
    ``k / levels``, the last bin closed, as ``numpy.histogram``); the normalised cumulative histogram ``F`` is then
    read at ``samples`` evenly spaced levels ``u_p = p / (samples - 1)``: sample ``p`` is the bin ``k`` minimising
    ``|F(k) - u_p|`` (first such bin). Bin ``k`` is returned as the value ``k / (levels - 1)``, so that 8-bit data
    with ``levels = 256`` give back exact 8-bit values and ``round(Z * (levels - 1))`` recovers the bin. Because
    the cumulative histogram is monotone, the samples of one ``p`` across the frames are pixel values related by
    the intensity mapping function between the exposures, which is all the Debevec solver needs.

    Vectorised: one ``scatter_add`` histogram for the whole batch and a ``searchsorted`` on the CDFs.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1].
        samples: number of CDF levels ``P`` (>= 2).
        levels: number of histogram bins (>= 2).

    Returns:
        sample values ``(B, samples, N, C)`` in [0, 1], dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack (see :func:`torchhdr.core.checks.check_stack`).
        ConfigError: bad ``samples`` or ``levels``.

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003. F. Banterle and L. Benedetti, "PICCANTE: An Open and Portable Library for HDR
        Imaging", 2014. Seed file 002 (section on radiometric calibration).

    Example:
        >>> z = sample_histogram(torch.rand(1, 3, 3, 16, 16), samples=100)
        >>> z.shape
        torch.Size([1, 100, 3, 3])
    """
    check_stack(images)
    check_int(samples, "samples", minimum=2)
    check_int(levels, "levels", minimum=2)
    b, n, c, h, w = images.shape
    if h * w == 0:
        raise ShapeError(f"images: expected at least one pixel, got shape {tuple(images.shape)}")
    dev = images.device
    rows = b * n * c
    x = images.reshape(rows, h * w)
    # Bin index floor(x * levels) (values >= 0, so truncation is floor), last bin closed.
    k = (x * levels).to(torch.int32).clamp_(0, levels - 1)
    if levels & (levels - 1):
        # levels not a power of two: x * levels may round across an edge; correct against the edges k / levels
        # computed as numpy.histogram does (k * (1 / levels)).
        step = 1.0 / levels
        k = k - (x < k.to(x.dtype) * step).to(torch.int32)
        k = k + ((x >= (k + 1).to(x.dtype) * step) & (k < levels - 1)).to(torch.int32)
    k = k + (torch.arange(rows, device=dev, dtype=torch.int32) * levels).unsqueeze(1)
    hist = torch.bincount(k.reshape(-1), minlength=rows * levels).to(torch.float64)
    cdf = hist.reshape(rows, levels).cumsum(dim=1)
    cdf = cdf / cdf[:, -1:]
    # u_p = p * (1 / (samples - 1)), last exactly 1 (numpy.linspace's arithmetic).
    u = torch.arange(samples, dtype=torch.float64, device=dev) * (1.0 / (samples - 1))
    u[-1] = 1.0
    u = u.expand(rows, samples).contiguous()
    # First bin with F >= u, and the start of the plateau just below it; pick the nearer (lower on ties).
    hi = torch.searchsorted(cdf, u, side="left").clamp(max=levels - 1)
    lo_val = torch.gather(cdf, 1, (hi - 1).clamp(min=0))
    lo = torch.searchsorted(cdf, lo_val, side="left")
    d_hi = (torch.gather(cdf, 1, hi) - u).abs()
    d_lo = (lo_val - u).abs()
    pick = torch.where((hi > 0) & (d_lo <= d_hi), lo, hi)
    vals = pick.to(images.dtype) / (levels - 1)
    return vals.reshape(b, n, c, samples).permute(0, 3, 1, 2).contiguous()


def _check_5d(images: torch.Tensor) -> None:
    check_tensor(images, "images")
    if images.dim() != 5:
        raise ShapeError(f"images: expected a 5-D tensor (B, N, C, H, W), got shape {tuple(images.shape)}")
