"""Smooth Perturbation Guidance (SPG, arXiv 2503.02577): the math, in one module.

Denoiser contract: ``denoise(x) -> x0`` takes a noisy sample at the current step and
returns the model's clean prediction, same shape and layout. Time is the axis ``dim``
of every tensor (``-1`` for MDM's ``[B, C, 1, T]``, ``1`` for ``[B, T, C]``). ``mask``
is True (or nonzero) on real frames and broadcasts to the sample.

One guided step: ``x0_guided = spg(denoise, x0_hat, alpha_bar_t, scale, kernel, mask=m)``,
i.e. ``x0_hat + s * (x0_hat - g(sqrt(abar) * smooth(x0_hat) + sqrt(1 - abar) * eps))``.
Runs on Python 3.7 / torch 1.7.1 and newer; this file is vendored into every patch.
"""

import math
from typing import Callable, Optional, Tuple, Union

import torch
import torch.nn.functional as F

__version__ = "0.1.0"

Number = Union[int, float]

# The paper's Table 7 (CFG rows use the upstream CFG scale 2.5, the paper's 1.5).
PRESETS = {
    "mdm-humanml3d": {"scale": 0.3, "kernel": 5},
    "mdm-kit": {"scale": 0.1, "kernel": 7},
    "mdm-a2m": {"scale": 0.2, "kernel": 3},
    "mdm-unconstrained": {"scale": 0.7, "kernel": 5},
    "motionclr": {"scale": 0.1, "kernel": 11},
    "motionclr-cfg": {"scale": 0.1, "kernel": 9},
    "gmd": {"scale": 0.1, "kernel": 7},
    "gmd-cfg": {"scale": 0.25, "kernel": 3},
    "omnicontrol-spatial": {"scale": 0.1, "kernel": 3},
    "omnicontrol-spatial-prompt": {"scale": 0.2, "kernel": 3},
}


def _low(x: torch.Tensor) -> torch.Tensor:
    """x in float32 if it is float16/bfloat16 (CPU kernels and accuracy), else x."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def check_kernel(kernel: int, name: str = "kernel") -> int:
    """Return kernel if it is an odd positive int (not a bool, not a float)."""
    if (
        isinstance(kernel, bool)
        or not isinstance(kernel, int)
        or kernel < 1
        or kernel % 2 == 0
    ):
        raise ValueError("%s must be an odd positive int, got %r" % (name, kernel))
    return kernel


def check_scale(scale: Number, name: str = "scale") -> Number:
    """Return scale if it is a finite Python number."""
    if (
        isinstance(scale, bool)
        or not isinstance(scale, (int, float))
        or not math.isfinite(scale)
    ):
        raise ValueError("%s must be a finite number, got %r" % (name, scale))
    return scale


def check_interval(start: float, stop: float, prefix: str = "") -> Tuple[float, float]:
    """Return (start, stop) if 0 <= start <= stop <= 1."""
    for name, v in (("start", start), ("stop", stop)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise ValueError("%s%s must be in [0, 1], got %r" % (prefix, name, v))
    if start > stop:
        raise ValueError(
            "%sstart must be <= %sstop, got %r > %r" % (prefix, prefix, start, stop)
        )
    return start, stop


def check(
    scale: Number, kernel: int, start: float = 0.0, stop: float = 1.0, prefix: str = ""
):
    """Validate all SPG settings at once; prefix="--spg_" makes errors name the CLI flags."""
    check_scale(scale, prefix + "scale")
    check_kernel(kernel, prefix + "kernel")
    check_interval(start, stop, prefix)


def resolve(
    preset: Optional[str] = None,
    scale: Optional[Number] = None,
    kernel: Optional[int] = None,
):
    """(scale, kernel) from a PRESETS name, explicit values winning; defaults (0, 5) = off."""
    base = {"scale": 0.0, "kernel": 5}
    if preset:
        if preset not in PRESETS:
            raise ValueError(
                "preset must be one of %s, got %r" % (sorted(PRESETS), preset)
            )
        base = PRESETS[preset]
    return (base["scale"] if scale is None else scale), (
        base["kernel"] if kernel is None else kernel
    )


def guided_step(i: int, n: int, start: float = 0.0, stop: float = 1.0) -> bool:
    """Whether step i of n (i = 0 the first, noisiest) is guided: floor(start*n) <= i < floor(stop*n)."""
    # The 1e-9 keeps decimal fractions exact: 0.29 * 100 is 28.999999999999996 in binary.
    return int(start * n + 1e-9) <= i < int(stop * n + 1e-9)


def _valid(mask: Optional[torch.Tensor], x: torch.Tensor) -> Optional[torch.Tensor]:
    """mask as a bool tensor with x.dim() dims that broadcasts to x, or None."""
    if mask is None:
        return None
    if not torch.is_tensor(mask):
        raise ValueError("mask must be a tensor or None, got %r" % type(mask).__name__)
    shape = tuple(mask.shape)
    if len(shape) > x.dim() or any(
        m not in (1, n) for m, n in zip(shape[::-1], x.shape[::-1])
    ):
        raise ValueError(
            "mask of shape %s does not broadcast to x of shape %s"
            % (list(shape), list(x.shape))
        )
    mask = mask.reshape((1,) * (x.dim() - len(shape)) + shape)
    return mask if mask.dtype == torch.bool else mask != 0


def _acc(x: torch.Tensor) -> torch.dtype:
    """The dtype sums are accumulated in: float64 (float32 on MPS, which has no float64)."""
    return torch.float32 if x.device.type == "mps" else torch.float64


def _window_sum(v: torch.Tensor, kernel: int) -> torch.Tensor:
    """Sums of v over the windows [i - k//2, i + k//2] clipped to [0, T), by prefix sums: [..., T] -> [..., T]."""
    c = F.pad(v, (kernel // 2 + 1, kernel // 2)).cumsum(
        -1
    )  # zeros outside: the window shrinks
    return c[..., kernel:] - c[..., :-kernel]


def smooth(
    x: torch.Tensor, kernel: int, dim: int = -1, mask: Optional[torch.Tensor] = None
) -> torch.Tensor:
    """Eq. 4: mean of the valid frames in the window [i - k//2, i + k//2] along dim; invalid frames pass through."""
    check_kernel(kernel)
    if not -x.dim() <= dim < x.dim():
        raise ValueError(
            "dim must be in [%d, %d) for x of shape %s, got %r"
            % (-x.dim(), x.dim(), list(x.shape), dim)
        )
    if not x.is_floating_point():
        raise ValueError("x must be a floating point tensor, got %s" % x.dtype)
    valid = _valid(mask, x)
    if kernel == 1 or x.numel() == 0:
        return x
    acc = x.to(_acc(x)).transpose(dim, -1)
    if valid is None:
        y = _window_sum(acc, kernel) / _window_sum(acc.new_ones(acc.shape[-1]), kernel)
        return y.transpose(dim, -1).to(x.dtype)
    v = valid.transpose(dim, -1)
    v = v.expand(v.shape[:-1] + acc.shape[-1:])
    count = _window_sum(v.to(acc.dtype), kernel).masked_fill(~v, 1.0)
    y = torch.where(v, _window_sum(acc.masked_fill(~v, 0.0), kernel) / count, acc)
    return y.transpose(dim, -1).to(x.dtype)


def renoise(
    x0: torch.Tensor, alpha_bar: Union[float, torch.Tensor], noise: torch.Tensor
) -> torch.Tensor:
    """Eq. 5: sqrt(abar) * x0 + sqrt(1 - abar) * noise; abar a float or a tensor broadcastable to x0."""
    a, x, n = alpha_bar, _low(x0), _low(noise)
    if torch.is_tensor(a):
        a = a.to(device=x.device, dtype=x.dtype)
        return (a.sqrt() * x + (1 - a).sqrt() * n).to(x0.dtype)
    return (math.sqrt(a) * x + math.sqrt(1 - a) * n).to(x0.dtype)


def guide(
    x0_hat: torch.Tensor, weak: torch.Tensor, scale: Union[float, torch.Tensor]
) -> torch.Tensor:
    """Eq. 6: x0_hat + scale * (x0_hat - weak), computed in at least float32, in x0_hat's dtype."""
    x = _low(x0_hat)
    return (x + scale * (x - _low(weak))).to(x0_hat.dtype)


def posterior_noise(
    x_t: torch.Tensor, x0_hat: torch.Tensor, alpha_bar: Union[float, torch.Tensor]
) -> torch.Tensor:
    """SAG's deterministic noise (x_t - sqrt(abar) * x0_hat) / sqrt(1 - abar), for the paper's ablation."""
    a, x, x0 = alpha_bar, _low(x_t), _low(x0_hat)
    if torch.is_tensor(a):
        a = a.to(device=x.device, dtype=x.dtype)
        return ((x - a.sqrt() * x0) / (1 - a).sqrt()).to(x_t.dtype)
    return ((x - math.sqrt(a) * x0) / math.sqrt(1 - a)).to(x_t.dtype)


def spg(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    alpha_bar: Union[float, torch.Tensor],
    scale: Number,
    kernel: int,
    *,
    dim: int = -1,
    mask: Optional[torch.Tensor] = None,
    noise: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """Eqs. 4-6: x0_hat guided away from denoise(renoise(smooth(x0_hat))); scale 0 = x0_hat, no call, no draw."""
    check_scale(scale)
    check_kernel(kernel)
    if scale == 0:
        return x0_hat
    if noise is None:
        noise = torch.randn(x0_hat.shape, dtype=x0_hat.dtype, device=x0_hat.device)
    x_t = renoise(smooth(x0_hat, kernel, dim, mask), alpha_bar, noise)
    del noise  # only x_t stays alive during the weak call (peak memory)
    return guide(x0_hat, denoise(x_t), scale)
