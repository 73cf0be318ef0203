"""Independent float64 reference for SPG (arXiv 2503.02577, eqs. 1 and 4-6) and a whole sampler.

Written from the paper's and guided-diffusion's formulas only; it shares no code with spg_core.
Everything is computed in float64 with explicit loops, to be obviously right rather than fast.

Denoiser contract (used by `spg` and `sample`):
    ``model(x, ts, **model_kwargs) -> tensor``, x float64 of the sample's shape, ts a tensor [B]
    (long timesteps, or float32 when rescaled); the output has x's shape and is the clean
    prediction x0 (pred='x0') or the noise eps (pred='eps') at the noise level of ts.
    `spg` takes the one-argument form ``denoise(x_tilde) -> x0`` (always the clean prediction).

Public API:
    smooth(x, kernel, dim=-1, mask=None) -> float64 tensor
    renoise(x0, alpha_bar, noise) -> float64 tensor
    guide(x0_hat, weak, scale) -> float64 tensor
    posterior_noise(x_t, x0_hat, alpha_bar) -> float64 tensor
    spg(denoise, x0_hat, alpha_bar, scale, kernel, dim=-1, mask=None, noise=None) -> float64 tensor
    guided_step(i, n, start=0.0, stop=1.0) -> bool
    icg, sg, spg_posterior_noise, spg_both_axes: the testbed's comparison methods (below)
    betas_for(name, n) -> float64 numpy array [n]
    respace(betas, use_timesteps) -> (float64 numpy array [len(use_timesteps)], list of int)
    sample(model, shape, betas, timestep_map=None, *, method, var, pred, model_kwargs, spg,
           x_T, rescale_timesteps, step_noise, progress, original_num_steps) -> float64 tensor

sample() notes: step i = 0..N-1 runs at t = N-1-i; the model sees ts = timestep_map[t] (long), or
float32 ts * 1000 / original_num_steps when rescale_timesteps (original_num_steps defaults to N and
is required with a timestep_map). Draws from the global CPU generator, each
torch.randn(shape, dtype=float32) cast to float64: x_T (unless given), then per step the SPG noise
(guided steps with scale != 0 and noise 'fresh' only; 'posterior' = SAG's deterministic noise
(x_t - sqrt(abar) x0) / sqrt(1 - abar), no draw) and the step noise (every step, also t = 0 and DDIM, unless
step_noise=False, which draws none and adds none). progress: True (tqdm) or a callable wrapping
the step iterator. No clipping of x0 (the upstreams sample with clip_denoised=False).
"""

import math
import numbers
from fractions import Fraction
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

F64 = torch.float64
Scalar = Union[float, int, torch.Tensor]


def _f64(x: Any, like: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Any tensor-like value as a float64 tensor (on like's device when given)."""
    device = like.device if like is not None else None
    if torch.is_tensor(x):
        return x.to(device=device if device is not None else x.device, dtype=F64)
    return torch.as_tensor(np.asarray(x, dtype=np.float64), device=device)


# ---------------------------------------------------------------- eq. 4: smoothing


def smooth(
    x: torch.Tensor, kernel: int, dim: int = -1, mask: Optional[Any] = None
) -> torch.Tensor:
    """Centred box mean of width `kernel` along `dim` over valid frames only; x any layout, mask broadcastable to x (True/nonzero = real frame)."""
    if isinstance(kernel, bool) or not isinstance(kernel, numbers.Integral):
        raise ValueError("kernel must be an odd positive int, got %r" % (kernel,))
    kernel = int(kernel)
    if kernel < 1:
        raise ValueError("kernel must be an odd positive int, got %r" % (kernel,))
    if kernel % 2 != 1:
        raise ValueError("kernel must be an odd positive int, got %r" % (kernel,))
    x = _f64(x)
    nd = x.dim()
    if not -nd <= dim < nd:
        raise ValueError("dim %r out of range for a %d-d tensor" % (dim, nd))
    dim = dim % nd
    if mask is None:
        valid = torch.ones(x.shape, dtype=torch.bool, device=x.device)
    else:
        m = mask if torch.is_tensor(mask) else torch.as_tensor(np.asarray(mask))
        m = m.to(x.device) != 0
        if m.dim() > nd:
            raise ValueError(
                "mask of shape %s is not broadcastable to %s"
                % (tuple(m.shape), tuple(x.shape))
            )
        try:
            valid = m.expand(x.shape)
        except RuntimeError:
            raise ValueError(
                "mask of shape %s is not broadcastable to %s"
                % (tuple(m.shape), tuple(x.shape))
            )
    # Put time last: xs[..., j] is frame j of every series.
    xs = x.transpose(dim, nd - 1)
    vs = valid.transpose(dim, nd - 1)
    T = xs.shape[-1]
    half = kernel // 2
    out = xs.clone()
    zero = torch.zeros(xs.shape[:-1], dtype=F64, device=x.device)
    for i in range(T):
        total = zero.clone()
        count = zero.clone()
        for j in range(i - half, i + half + 1):
            if j < 0 or j >= T:
                continue
            vj = vs[..., j]
            # select (not multiply) so a NaN/inf in a padding frame cannot leak
            total = total + torch.where(vj, xs[..., j], zero)
            count = count + vj.to(F64)
        vi = vs[..., i]
        # count >= 1 wherever frame i itself is valid
        safe = torch.where(vi, count, torch.ones_like(count))
        out[..., i] = torch.where(vi, total / safe, xs[..., i])
    return out.transpose(dim, nd - 1).contiguous()


# ---------------------------------------------------------------- eqs. 1, 5, 6


def renoise(x0: torch.Tensor, alpha_bar: Scalar, noise: torch.Tensor) -> torch.Tensor:
    """q(x_t | x0) with given noise: sqrt(abar) x0 + sqrt(1 - abar) noise; abar a float or a tensor broadcastable to x0."""
    x0 = _f64(x0)
    a = _f64(alpha_bar, like=x0)
    return torch.sqrt(a) * x0 + torch.sqrt(1.0 - a) * _f64(noise, like=x0)


def guide(x0_hat: torch.Tensor, weak: torch.Tensor, scale: float) -> torch.Tensor:
    """Eq. 6: x0_hat + scale * (x0_hat - weak), same layout in and out."""
    x0_hat = _f64(x0_hat)
    return x0_hat + float(scale) * (x0_hat - _f64(weak, like=x0_hat))


def posterior_noise(
    x_t: torch.Tensor, x0_hat: torch.Tensor, alpha_bar: Scalar
) -> torch.Tensor:
    """The noise implied by x0_hat at x_t (SAG's deterministic noise): (x_t - sqrt(abar) x0_hat) / sqrt(1 - abar)."""
    x_t = _f64(x_t)
    a = _f64(alpha_bar, like=x_t)
    return (x_t - torch.sqrt(a) * _f64(x0_hat, like=x_t)) / torch.sqrt(1.0 - a)


def spg(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    alpha_bar: Scalar,
    scale: float,
    kernel: int,
    dim: int = -1,
    mask: Optional[Any] = None,
    noise: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """Guided clean prediction (eqs. 4-6); x0_hat any layout with time on `dim`, denoise(x_tilde) -> x0 of the same shape."""
    if scale == 0:
        return _f64(x0_hat)
    x0_hat = _f64(x0_hat)
    if noise is None:
        # drawn like the sampler under test (float32, global CPU generator) before denoise
        noise = torch.randn(tuple(x0_hat.shape), dtype=torch.float32)
    noise = _f64(noise, like=x0_hat)
    x_tilde = renoise(smooth(x0_hat, kernel, dim, mask), alpha_bar, noise)
    weak = _f64(denoise(x_tilde), like=x0_hat)
    return guide(x0_hat, weak, scale)


_spg = spg  # `sample` has an argument of the same name


# ---------------------------------------------------------------- comparison methods (spg_motion.compare)


def icg(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    scale: float,
    n_classes: int,
) -> torch.Tensor:
    """ICG (Sadat et al. 2024): x0_hat + s (x0_hat - D(x_t, c~)), c~ [B] uniform class labels drawn independently of x_t."""
    x0_hat = _f64(x0_hat)
    if scale == 0:
        return x0_hat
    # one label per sample, drawn like the method under test (global generator) before the call
    labels = torch.randint(n_classes, (x0_hat.shape[0],))
    return guide(x0_hat, denoise(labels), scale)


def random_embedding(emb: torch.Tensor) -> torch.Tensor:
    """ICG's independent text condition: N(0, I) (float32 draws, global generator) times the sample std of all of emb; float64."""
    e = [float(v) for v in emb.detach().reshape(-1).tolist()]
    mean = sum(e) / len(e)
    std = math.sqrt(sum((v - mean) ** 2 for v in e) / (len(e) - 1))
    return torch.randn(tuple(emb.shape), dtype=torch.float32).double() * std


def icg_embedding(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    scale: float,
    emb: torch.Tensor,
) -> torch.Tensor:
    """ICG with an embedding condition: x0_hat + s (x0_hat - D(x_t, random_embedding(emb)))."""
    x0_hat = _f64(x0_hat)
    if scale == 0:
        return x0_hat
    return guide(x0_hat, denoise(random_embedding(emb)), scale)


def sg(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    t: torch.Tensor,
    scale: float,
    shift: int,
    num_timesteps: int,
) -> torch.Tensor:
    """Self-Guidance (Li et al. 2024, official code's 'sg'): weak = D(x_t, t + shift), the timestep clipped to the last one."""
    x0_hat = _f64(x0_hat)
    if scale == 0:
        return x0_hat
    shifted = [min(int(v) + int(shift), int(num_timesteps) - 1) for v in t.reshape(-1)]
    return guide(x0_hat, denoise(torch.tensor(shifted, dtype=t.dtype)), scale)


def spg_posterior_noise(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    x_t: torch.Tensor,
    alpha_bar: Scalar,
    scale: float,
    kernel: int,
    dim: int = -1,
    mask: Optional[Any] = None,
) -> torch.Tensor:
    """SPG re-noised with SAG's deterministic noise (x_t - sqrt(abar) x0_hat) / sqrt(1 - abar) (paper's Fig. 3)."""
    if scale == 0:
        return _f64(x0_hat)
    noise = posterior_noise(x_t, x0_hat, alpha_bar)
    return spg(denoise, x0_hat, alpha_bar, scale, kernel, dim, mask, noise)


def spg_both_axes(
    denoise: Callable[[torch.Tensor], torch.Tensor],
    x0_hat: torch.Tensor,
    alpha_bar: Scalar,
    scale: float,
    kernel: int,
    dim: int = -1,
    feature_dim: int = 1,
    mask: Optional[Any] = None,
    noise: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """SPG smoothed by a box of width kernel along time (within mask) and along features (paper's Fig. 6)."""
    x0_hat = _f64(x0_hat)
    if scale == 0:
        return x0_hat
    if noise is None:
        noise = torch.randn(tuple(x0_hat.shape), dtype=torch.float32)
    both = smooth(smooth(x0_hat, kernel, dim, mask), kernel, feature_dim, mask)
    weak = _f64(denoise(renoise(both, alpha_bar, noise)), like=x0_hat)
    return guide(x0_hat, weak, scale)


# ---------------------------------------------------------------- step interval


def _exact(v: Any) -> Fraction:
    """A start/stop value as an exact fraction; floats are read as their shortest decimal (0.29 -> 29/100)."""
    if isinstance(v, bool):
        raise ValueError("interval bound must be a number, got %r" % (v,))
    if isinstance(v, (Fraction, int)):
        return Fraction(v)
    return Fraction(repr(float(v)))


def guided_step(i: int, n: int, start: float = 0.0, stop: float = 1.0) -> bool:
    """True iff step i of n (i = 0 is the noisiest) satisfies floor(start*n) <= i < floor(stop*n), decimals exact."""
    lo, hi = _exact(start), _exact(stop)
    if not (0 <= lo <= hi <= 1):
        raise ValueError(
            "need 0 <= start <= stop <= 1, got start=%r stop=%r" % (start, stop)
        )
    return math.floor(lo * n) <= i < math.floor(hi * n)


# ---------------------------------------------------------------- schedules


def betas_for(name: str, n: int) -> np.ndarray:
    """guided-diffusion's named beta schedule ('linear' or 'cosine') for n steps, float64 [n]."""
    if name == "linear":
        # Ho et al. from 1e-4 to 0.02 at 1000 steps, stretched to n steps
        s = 1000.0 / n
        first, last = s * 1e-4, s * 0.02
        if n == 1:
            return np.array([first], dtype=np.float64)
        return np.array(
            [first + (last - first) * k / (n - 1) for k in range(n)], dtype=np.float64
        )
    if name == "cosine":
        # Nichol & Dhariwal: abar(t) = cos^2(((t + s)/(1 + s)) * pi/2), s = 0.008,
        # beta_k = 1 - abar((k+1)/n) / abar(k/n), capped at 0.999
        def abar(t: float) -> float:
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        out = []
        for k in range(n):
            out.append(min(1.0 - abar((k + 1) / n) / abar(k / n), 0.999))
        return np.array(out, dtype=np.float64)
    raise ValueError("unknown beta schedule name %r" % (name,))


def _floats(betas: Any) -> List[float]:
    """A 1-D schedule (numpy, torch, list) as a list of Python floats."""
    if torch.is_tensor(betas):
        betas = betas.detach().cpu().to(F64).numpy()
    return [float(b) for b in np.asarray(betas, dtype=np.float64).reshape(-1)]


def _cumprod(betas: Sequence[float]) -> List[float]:
    """abar_t = prod_{s <= t} (1 - beta_s), by an explicit running product."""
    out, run = [], 1.0
    for b in betas:
        run = run * (1.0 - b)
        out.append(run)
    return out


def respace(betas: Any, use_timesteps: Iterable[int]) -> Tuple[np.ndarray, List[int]]:
    """Keep the given original steps: new beta_i = 1 - abar_i / abar_(previous kept); returns (betas [K], sorted kept indices)."""
    keep = set(int(t) for t in use_timesteps)
    b = _floats(betas)
    bad = [t for t in keep if not 0 <= t < len(b)]
    if bad:
        raise ValueError(
            "use_timesteps out of range [0, %d): %r" % (len(b), sorted(bad))
        )
    new_betas, timestep_map = [], []
    last = 1.0
    for i, a in enumerate(_cumprod(b)):
        if i in keep:
            new_betas.append(1.0 - a / last)
            last = a
            timestep_map.append(i)
    return np.array(new_betas, dtype=np.float64), timestep_map


# ---------------------------------------------------------------- whole sampler


def _to_x0(x_t: torch.Tensor, eps: torch.Tensor, ab: float) -> torch.Tensor:
    """Clean sample implied by eps at x_t: (x_t - sqrt(1 - abar) eps) / sqrt(abar)."""
    return (x_t - math.sqrt(1.0 - ab) * eps) / math.sqrt(ab)


def _randn(shape: Tuple[int, ...]) -> torch.Tensor:
    """One draw from the global CPU generator, float32 like the sampler under test, as float64."""
    return torch.randn(shape, dtype=torch.float32).to(F64)


def sample(
    model: Callable[..., torch.Tensor],
    shape: Sequence[int],
    betas: Any,
    timestep_map: Optional[Sequence[int]] = None,
    *,
    method: str = "ddpm",
    var: str = "small",
    pred: str = "x0",
    model_kwargs: Optional[Dict[str, Any]] = None,
    spg: Optional[Dict[str, Any]] = None,
    weak: Optional[Dict[str, Any]] = None,
    x_T: Optional[torch.Tensor] = None,
    rescale_timesteps: bool = False,
    step_noise: bool = True,
    progress: Any = None,
    original_num_steps: Optional[int] = None,
) -> torch.Tensor:
    """Reference DDPM (fixed small/large variance) or DDIM (eta=0) sampler with optional SPG; returns x_0, float64 [shape].

    weak: a comparison method instead of SPG, in the model's own output (see icg / sg):
    {'method': 'icg', 'scale': s, 'kwargs': f} with f(model_kwargs) -> the weak call's kwargs
    (its independent condition drawn there), or {'method': 'sg', 'scale': s, 'shift': k} with k in
    the model's original timesteps, clipped to original_num_steps - 1.
    """
    if method not in ("ddpm", "ddim"):
        raise ValueError("method must be 'ddpm' or 'ddim', got %r" % (method,))
    if var not in ("small", "large"):
        raise ValueError("var must be 'small' or 'large', got %r" % (var,))
    if pred not in ("x0", "eps"):
        raise ValueError("pred must be 'x0' or 'eps', got %r" % (pred,))
    shape = tuple(int(s) for s in shape)
    kwargs = {} if model_kwargs is None else model_kwargs
    b = _floats(betas)
    N = len(b)
    tmap = list(range(N)) if timestep_map is None else [int(t) for t in timestep_map]
    if len(tmap) != N:
        raise ValueError("timestep_map has %d entries for %d betas" % (len(tmap), N))
    if original_num_steps is None:
        if rescale_timesteps and timestep_map is not None:
            raise ValueError(
                "rescale_timesteps with a timestep_map needs original_num_steps"
            )
        original_num_steps = N
    g = _spg_settings(spg)
    if weak is not None and weak.get("method") not in ("icg", "sg"):
        raise ValueError("weak method must be 'icg' or 'sg', got %r" % (weak,))

    abar = _cumprod(b)
    abar_prev = [1.0] + abar[:-1]
    # posterior q(x_{t-1} | x_t, x0) variance (Ho et al. eq. 7)
    post_var = [b[t] * (1.0 - abar_prev[t]) / (1.0 - abar[t]) for t in range(N)]

    if x_T is not None and tuple(x_T.shape) != shape:
        raise ValueError("x_T of shape %s, expected %s" % (tuple(x_T.shape), shape))
    x = _randn(shape) if x_T is None else _f64(x_T).clone()
    B = shape[0]
    steps = range(N)
    if progress is True:
        from tqdm.auto import tqdm

        steps = tqdm(steps)
    elif callable(progress):
        steps = progress(steps)

    for i in steps:
        t = N - 1 - i
        ab, ab_prev, beta = abar[t], abar_prev[t], b[t]
        ts = torch.full((B,), tmap[t], dtype=torch.long)
        if rescale_timesteps:
            ts = ts.float() * (1000.0 / original_num_steps)

        def clean(x_in: torch.Tensor, at=None, kw=None) -> torch.Tensor:
            """The model's clean prediction at x_in (told timesteps `at`, with kwargs kw), at this step's abar."""
            out = _f64(
                model(x_in, ts if at is None else at, **(kwargs if kw is None else kw))
            )
            return out if pred == "x0" else _to_x0(x_in, out, ab)

        x0 = clean(x)
        if weak is not None and weak["scale"] != 0:
            # ICG, SG: the same x_t, so guiding x0 = guiding the model's own output
            if weak["method"] == "icg":
                w = clean(x, kw=weak["kwargs"](kwargs))
            else:
                last = original_num_steps - 1
                at = torch.full(
                    (B,), min(tmap[t] + int(weak["shift"]), last), dtype=torch.long
                )
                if rescale_timesteps:
                    at = at.float() * (1000.0 / original_num_steps)
                w = clean(x, at=at)
            x0 = guide(x0, w, weak["scale"])
        if (
            g is not None
            and g["scale"] != 0
            and guided_step(i, N, g["start"], g["stop"])
        ):
            # SPG noise is drawn inside, before the weak call; SAG's is x0's own noise at x
            fixed = posterior_noise(x, x0, ab) if g["noise"] == "posterior" else None
            x0 = _spg(
                clean, x0, ab, g["scale"], g["kernel"], g["dim"], g["mask"], fixed
            )
        noise = _randn(shape) if step_noise else None

        if method == "ddpm":
            c_x0 = beta * math.sqrt(ab_prev) / (1.0 - ab)
            c_xt = (1.0 - ab_prev) * math.sqrt(1.0 - beta) / (1.0 - ab)
            x = c_x0 * x0 + c_xt * x
            if t != 0 and noise is not None:
                # small: the posterior variance, log-clipped (at t = 0 only, never used)
                # large: [post_var[1], betas[1:]], i.e. beta_t for every t >= 1
                v = post_var[t] if var == "small" else b[t]
                x = x + math.exp(0.5 * math.log(v)) * noise
        else:
            # DDIM, eta = 0: the eps implied by the (guided) x0, then a deterministic jump
            eps = (x - math.sqrt(ab) * x0) / math.sqrt(1.0 - ab)
            x = math.sqrt(ab_prev) * x0 + math.sqrt(1.0 - ab_prev) * eps
    return x


def _spg_settings(spg: Optional[Dict[str, Any]]) -> Optional[Dict[str, Any]]:
    """Validate and complete the `spg` dict of `sample` ({scale, kernel, start, stop, dim, mask, noise})."""
    if spg is None:
        return None
    known = {"scale", "kernel", "start", "stop", "dim", "mask", "noise"}
    extra = set(spg) - known
    if extra:
        raise ValueError("unknown spg settings: %r" % (sorted(extra),))
    if "scale" not in spg or "kernel" not in spg:
        raise ValueError(
            "spg settings need 'scale' and 'kernel', got %r" % (sorted(spg),)
        )
    scale = float(spg["scale"])
    if not math.isfinite(scale):
        raise ValueError("spg scale must be finite, got %r" % (spg["scale"],))
    out = {"start": 0.0, "stop": 1.0, "dim": -1, "mask": None, "noise": "fresh"}
    out.update(spg)
    if out["noise"] not in ("fresh", "posterior"):
        raise ValueError(
            "spg noise must be 'fresh' or 'posterior', got %r" % (out["noise"],)
        )
    out["scale"] = scale
    guided_step(0, 1, out["start"], out["stop"])  # validates the interval
    return out
