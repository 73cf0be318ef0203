"""What SPG costs, measured side by side: ``python -m spg_motion.verify.bench`` prints one table.

The denoiser is MDM-sized (a seq-first TransformerEncoder, 8 layers, d=512, 4 heads,
ff 1024, 263 features in and out, a timestep token, T=196, layout ``[B, 263, 1, T]``,
x0 prediction) and runs in eval mode under ``torch.no_grad``. A guided-diffusion-style
DDPM step (``Diffusion.p_sample``) calls ``spg_core.spg`` the way the patches do. All
variants of a section are timed interleaved in one run (round r starts at variant r;
whole sampling runs advance in lockstep, step by step), after warm-up; ratios are
medians of the per-round pairs, spread is the IQR.
``--upstream mdm=PATH`` also times the real MDM sampler of a checkout (with the runtime
adapter, and with ``spg_motion/patches/mdm.patch`` applied to a temporary copy when it exists).
"""

import argparse
import contextlib
import copy
import enum
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn

import spg_core
from spg_motion.patches import patch_file

try:
    from tqdm import tqdm
except ImportError:  # pragma: no cover - tqdm is in both environments
    tqdm = None


# MDM's HumanML3D model: 263 features, 196 frames (the evaluation length).
MDM_SIZE = dict(features=263, frames=196, dim=512, layers=8, heads=4, ff=1024)
KERNELS = (3, 5, 7, 9, 11, 15, 21, 31)
SCALE, KERNEL = spg_core.PRESETS["mdm-humanml3d"]["scale"], 5
CFG_SCALE = 2.5
# Diffusion steps of the per-step section; the step timed is t = STEPS // 2.
STEPS = 1000
MAX_RATIO = 2.03  # issue 7: SPG/none at most 2.03 (the floor is 2.00: one extra call)
MAX_SMOOTH_SHARE = 0.01  # issue 7: smoothing under 1% of a forward
INTERVAL_TOL = 0.05  # the interval run's ratio must be within this of 1 + guided share


class Row(NamedTuple):
    """One line of the table: a median with its interquartile range over n samples."""

    section: str
    case: str
    batch: int
    median: float
    q1: float
    q3: float
    n: int
    unit: str  # "ms", "x" (a ratio), "%" (a share), "MiB"
    expect: str = ""
    ok: Optional[bool] = None


# ----------------------------------------------------------------------------- model


class Denoiser(nn.Module):
    """MDM's trans_enc denoiser at a given size: x [B, F, 1, T], timesteps [B], y dict -> x0 [B, F, 1, T]."""

    def __init__(self, features, frames, dim, layers, heads, ff, cond_dim=512):
        super().__init__()
        self.features, self.frames, self.cond_dim = features, frames, cond_dim
        position = torch.arange(5000, dtype=torch.float32)[:, None]
        div = torch.exp(torch.arange(0, dim, 2).float() * (-math.log(10000.0) / dim))
        pe = torch.zeros(5000, dim)
        pe[:, 0::2], pe[:, 1::2] = torch.sin(position * div), torch.cos(position * div)
        self.register_buffer("pe", pe[:, None, :])  # [5000, 1, d], as MDM
        self.time_embed = nn.Sequential(
            nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim)
        )
        self.embed_text = nn.Linear(cond_dim, dim)
        self.input_process = nn.Linear(features, dim)
        layer = nn.TransformerEncoderLayer(dim, heads, ff, 0.1, activation="gelu")
        try:  # seq-first like MDM; torch 2.x would warn about nested tensors
            self.encoder = nn.TransformerEncoder(
                layer, layers, enable_nested_tensor=False
            )
        except TypeError:  # torch < 1.12
            self.encoder = nn.TransformerEncoder(layer, layers)
        self.output_process = nn.Linear(dim, features)

    def forward(self, x, timesteps, y=None):
        """MDM's forward: [timestep + text token, frames] through the encoder, the token dropped."""
        bs, njoints, nfeats, nframes = x.shape
        emb = self.time_embed(self.pe[timesteps]).permute(1, 0, 2)  # [1, B, d]
        text = y["text_embed"]
        if y.get("uncond", False):
            text = torch.zeros_like(text)
        emb = emb + self.embed_text(text)[None]
        h = self.input_process(x.permute(3, 0, 1, 2).reshape(nframes, bs, -1))
        h = torch.cat((emb, h), 0)
        h = h + self.pe[: h.shape[0]]
        h = self.encoder(h)[1:]
        out = self.output_process(h).reshape(nframes, bs, njoints, nfeats)
        return out.permute(1, 2, 3, 0)


class CFG(nn.Module):
    """Classifier-free guidance as MDM's utils/sampler_util.py: two calls, uncond + s * (cond - uncond)."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, x, timesteps, y=None):
        y_uncond = copy.deepcopy(y)
        y_uncond["uncond"] = True
        out = self.model(x, timesteps, y)
        out_uncond = self.model(x, timesteps, y_uncond)
        return out_uncond + (y["scale"].view(-1, 1, 1, 1) * (out - out_uncond))


class Counted(nn.Module):
    """model, counting its calls in .calls."""

    def __init__(self, model):
        super().__init__()
        self.model, self.calls = model, 0

    def forward(self, *args, **kwargs):
        self.calls += 1
        return self.model(*args, **kwargs)


def make_model(size: Dict[str, int], device) -> nn.Module:
    """The denoiser at size, seeded, in eval mode on device."""
    torch.manual_seed(0)
    return Denoiser(**size).to(device).eval()


def make_batch(size: Dict[str, int], batch: int, device, t: int = STEPS // 2):
    """(x [B, F, 1, T], t [B], model_kwargs) with MDM's y: bool mask [B, 1, 1, T] (3 of 4 samples padded)."""
    g = torch.Generator().manual_seed(1)
    frames = size["frames"]
    x = torch.randn(batch, size["features"], 1, frames, generator=g)
    lengths = frames - (torch.arange(batch) % 4) * (frames // 8)
    mask = (torch.arange(frames)[None, :] < lengths[:, None]).view(batch, 1, 1, frames)
    y = {
        "mask": mask.to(device),
        "lengths": lengths.to(device),
        "text_embed": torch.randn(batch, 512, generator=g).to(device),
        "scale": torch.full((batch,), CFG_SCALE, device=device),
    }
    return x.to(device), torch.full((batch,), t, dtype=torch.long, device=device), y


# ------------------------------------------------------------------------- diffusion


class MeanType(enum.Enum):
    START_X = enum.auto()
    EPSILON = enum.auto()


class VarType(enum.Enum):
    FIXED_SMALL = enum.auto()
    FIXED_LARGE = enum.auto()


def cosine_betas(steps: int) -> np.ndarray:
    """guided-diffusion's cosine schedule (MDM's), float64 [steps]."""

    def f(u):
        return math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2

    return np.array(
        [min(1 - f((i + 1) / steps) / f(i / steps), 0.999) for i in range(steps)]
    )


class Diffusion:
    """A guided-diffusion-like sampler (x0 prediction, fixed small variance) with the patch's SPG hook.

    It has what ``spg_motion/adapters/guided_diffusion.py`` needs (``num_timesteps``, numpy
    ``alphas_cumprod``, ``model_mean_type`` / ``model_var_type`` enums, the x0/eps
    conversions, ``p_mean_variance(model, x, t, ..., model_kwargs)``), so the adapter can be
    enabled on an instance made with ``spg_scale=0``.
    """

    def __init__(
        self, steps=STEPS, spg_scale=0.0, spg_kernel=5, spg_start=0.0, spg_stop=1.0
    ):
        spg_core.check(spg_scale, spg_kernel, spg_start, spg_stop)
        self.spg_scale, self.spg_kernel = spg_scale, spg_kernel
        self.spg_start, self.spg_stop = spg_start, spg_stop
        self.num_timesteps = steps
        self.model_mean_type, self.model_var_type = (
            MeanType.START_X,
            VarType.FIXED_SMALL,
        )
        b = cosine_betas(steps)
        a = np.cumprod(1.0 - b)
        ap = np.append(1.0, a[:-1])
        var = b * (1.0 - ap) / (1.0 - a)
        self.alphas_cumprod = a
        self.sqrt_recip_alphas_cumprod = np.sqrt(1.0 / a)
        self.sqrt_recipm1_alphas_cumprod = np.sqrt(1.0 / a - 1)
        self.posterior_mean_coef1 = b * np.sqrt(ap) / (1.0 - a)
        self.posterior_mean_coef2 = (1.0 - ap) * np.sqrt(1.0 - b) / (1.0 - a)
        self.posterior_log_variance_clipped = np.log(np.append(var[1], var[1:]))
        self._tables = {}  # (name, device) -> float32 tensor

    def _at(self, name: str, t: torch.Tensor, ndim: int) -> torch.Tensor:
        """getattr(self, name)[t] as float32 [B, 1, ...] with ndim dims (tables cached per device)."""
        key = (name, t.device)
        if key not in self._tables:
            arr = getattr(self, name)
            self._tables[key] = torch.from_numpy(arr).to(t.device).float()
        return self._tables[key][t].view((-1,) + (1,) * (ndim - 1))

    def _scale_timesteps(self, t):
        return t

    def _predict_xstart_from_eps(self, x_t, t, eps):
        return (
            self._at("sqrt_recip_alphas_cumprod", t, x_t.dim()) * x_t
            - self._at("sqrt_recipm1_alphas_cumprod", t, x_t.dim()) * eps
        )

    def _predict_eps_from_xstart(self, x_t, t, pred_xstart):
        return (
            self._at("sqrt_recip_alphas_cumprod", t, x_t.dim()) * x_t - pred_xstart
        ) / self._at("sqrt_recipm1_alphas_cumprod", t, x_t.dim())

    def p_mean_variance(
        self, model, x, t, clip_denoised=False, denoised_fn=None, model_kwargs=None
    ):
        """One model call (two with SPG on a guided step): mean, log variance and x0, all like x."""
        model_kwargs = {} if model_kwargs is None else model_kwargs
        model_output = model(x, self._scale_timesteps(t), **model_kwargs)
        model_output = self._spg(model, x, t, model_output, model_kwargs)
        pred_xstart = model_output
        if clip_denoised:
            pred_xstart = pred_xstart.clamp(-1, 1)
        mean = (
            self._at("posterior_mean_coef1", t, x.dim()) * pred_xstart
            + self._at("posterior_mean_coef2", t, x.dim()) * x
        )
        log_variance = self._at("posterior_log_variance_clipped", t, x.dim())
        return {"mean": mean, "log_variance": log_variance, "pred_xstart": pred_xstart}

    def _spg(self, model, x, t, out, model_kwargs):
        """The patch's hook (START_X): out guided by SPG at spaced step t, or out itself."""
        if self.spg_scale == 0:
            return out
        n = self.num_timesteps
        if (self.spg_start, self.spg_stop) != (0.0, 1.0):  # host read only here
            if not spg_core.guided_step(
                n - 1 - int(t[0]), n, self.spg_start, self.spg_stop
            ):
                return out

        def denoise(x_t):
            with torch.no_grad():
                return model(x_t, self._scale_timesteps(t), **model_kwargs)

        alpha_bar = self._at("alphas_cumprod", t, x.dim())  # [B, 1, 1, 1]
        mask = model_kwargs["y"].get("mask")
        return spg_core.spg(
            denoise, out, alpha_bar, self.spg_scale, self.spg_kernel, dim=-1, mask=mask
        )

    def p_sample(self, model, x, t, clip_denoised=False, model_kwargs=None):
        """guided-diffusion's ancestral step: mean + [t != 0] * exp(log_var / 2) * randn_like(x)."""
        out = self.p_mean_variance(
            model, x, t, clip_denoised=clip_denoised, model_kwargs=model_kwargs
        )
        noise = torch.randn_like(x)
        nonzero_mask = (t != 0).float().view(-1, *([1] * (len(x.shape) - 1)))
        sample = (
            out["mean"] + nonzero_mask * torch.exp(0.5 * out["log_variance"]) * noise
        )
        return {"sample": sample, "pred_xstart": out["pred_xstart"]}

    def p_sample_loop(self, model, x, model_kwargs=None):
        """The whole run from x = x_T, t = N-1 down to 0, as guided-diffusion's loop; returns x_0."""
        for i in reversed(range(self.num_timesteps)):
            t = torch.tensor([i] * x.shape[0], device=x.device)
            x = self.p_sample(model, x, t, model_kwargs=model_kwargs)["sample"]
        return x


def _adapter():
    """spg_motion.adapters.guided_diffusion, or None while it does not exist."""
    try:
        from spg_motion.adapters import guided_diffusion
    except ImportError:
        return None
    return guided_diffusion


# ---------------------------------------------------------------------------- timing


def timer(device) -> Callable[[Callable[[], object]], float]:
    """A function timing fn() in seconds: CUDA events on cuda, perf_counter on cpu."""
    if torch.device(device).type == "cuda":

        def run(fn):
            torch.cuda.synchronize(device)
            start = torch.cuda.Event(enable_timing=True)
            end = torch.cuda.Event(enable_timing=True)
            start.record()
            fn()
            end.record()
            end.synchronize()
            return start.elapsed_time(end) / 1000.0

        return run

    def run(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    return run


def interleave(
    fns: Dict[str, Callable[[], object]],
    repeats: int,
    warmup: int,
    clock: Callable,
    bar=None,
) -> Dict[str, List[float]]:
    """Seconds per call of every fn over repeats rounds; round r runs them starting at the r-th."""
    names = list(fns)
    times = {k: [] for k in names}
    for r in range(warmup + repeats):
        for j in range(len(names)):
            k = names[(r + j) % len(names)]
            s = clock(fns[k])
            if r >= warmup:
                times[k].append(s)
        if bar is not None:
            bar.update(1)
    return times


def stats(values: Sequence[float]) -> Tuple[float, float, float]:
    """(median, first quartile, third quartile)."""
    q1, med, q3 = np.percentile(np.asarray(values, dtype=np.float64), [25, 50, 75])
    return float(med), float(q1), float(q3)


def _row(section, case, batch, values, unit, scale=1.0, expect="", ok=None) -> Row:
    med, q1, q3 = stats([v * scale for v in values])
    return Row(section, case, batch, med, q1, q3, len(values), unit, expect, ok)


def _ratio_row(section, case, batch, num, den, limit=None) -> Row:
    r = [a / b for a, b in zip(num, den)]
    med = stats(r)[0]
    if limit is None:
        return _row(section, case, batch, r, "x")
    return _row(section, case, batch, r, "x", expect="<= %.2f" % limit, ok=med <= limit)


# -------------------------------------------------------------------------- sections


def bench_steps(model, size, batch, device, repeats, warmup, bar=None) -> List[Row]:
    """One sampling step: none, SPG, CFG, CFG+SPG (and SPG through the adapter), interleaved."""
    x, t, y = make_batch(size, batch, device)
    kw = {"model_kwargs": {"y": y}}
    off, on = Diffusion(), Diffusion(spg_scale=SCALE, spg_kernel=KERNEL)
    cfg = CFG(model)
    fns = {
        "none": lambda: off.p_sample(model, x, t, **kw),
        "SPG": lambda: on.p_sample(model, x, t, **kw),
        "CFG": lambda: off.p_sample(cfg, x, t, **kw),
        "CFG+SPG": lambda: on.p_sample(cfg, x, t, **kw),
    }
    adapter = _adapter()
    if adapter is not None:
        via = adapter.enable_spg(Diffusion(), SCALE, KERNEL)
        fns["SPG (adapter)"] = lambda: via.p_sample(model, x, t, **kw)
    with torch.no_grad():
        times = interleave(fns, repeats, warmup, timer(device), bar)
    rows = [_row("step", k, batch, v, "ms", 1e3) for k, v in times.items()]
    rows.append(
        _ratio_row("step", "SPG / none", batch, times["SPG"], times["none"], MAX_RATIO)
    )
    rows.append(
        _ratio_row(
            "step", "CFG+SPG / CFG", batch, times["CFG+SPG"], times["CFG"], MAX_RATIO
        )
    )
    if adapter is not None:
        rows.append(
            _ratio_row(
                "step",
                "SPG (adapter) / none",
                batch,
                times["SPG (adapter)"],
                times["none"],
                MAX_RATIO,
            )
        )
    return rows


def bench_smooth(
    model, size, device, repeats, kernels, inner=10, bar=None
) -> List[Row]:
    """smooth, spg's other math and the step's own math as shares of one forward on [4, F, 1, T].

    Also SPG / none predicted from those parts, robust to a busy machine (short, repeated
    calls): none = F + D and SPG = F + D + (F + S), so SPG / none = 2 + (S - D) / (F + D),
    with F one forward, S spg()'s math around the weak call and D the DDPM step's math.
    """
    batch = 4
    x, t, y = make_batch(size, batch, device)
    with torch.no_grad():
        x0 = model(x, t, y)
    mask = y["mask"]
    off = Diffusion()
    abar = off._at("alphas_cumprod", t, x.dim())
    # as guided-diffusion's _extract_into_tensor(.., x.shape)
    abar_full = abar.expand(x.shape)

    def many(fn):
        def run():
            for _ in range(inner):
                fn()

        return run

    def spg_math(a):
        return many(
            lambda: spg_core.spg(lambda z: z, x0, a, SCALE, KERNEL, dim=-1, mask=mask)
        )

    def fixed(x_t, ts, **kwargs):
        return x0

    fns = {"forward": lambda: model(x, t, y)}
    for k in kernels:
        fns["smooth k=%d" % k] = many(lambda k=k: spg_core.smooth(x0, k))
        fns["smooth k=%d mask" % k] = many(
            lambda k=k: spg_core.smooth(x0, k, mask=mask)
        )
    # spg() with the weak call replaced by the identity: smooth + randn + renoise + guide.
    spg_key = "spg math k=%d mask (S)" % KERNEL
    fns[spg_key] = spg_math(abar)
    fns["spg math k=%d mask, abar expanded" % KERNEL] = spg_math(abar_full)
    # The unguided step without its model call: posterior mean, randn_like, variance.
    step_key = "DDPM step math (D)"
    fns[step_key] = many(lambda: off.p_sample(fixed, x, t, model_kwargs={"y": y}))
    with torch.no_grad():
        times = interleave(fns, repeats, 1, timer(device), bar)
    fwd = times.pop("forward")
    rows = [_row("smooth", "forward (F)", batch, fwd, "ms", 1e3)]
    shares = {}
    for k, v in times.items():
        share = shares[k] = [s / inner / f for s, f in zip(v, fwd)]
        med = stats(share)[0]
        if k.startswith("smooth"):
            rows.append(
                _row(
                    "smooth",
                    k + " / forward",
                    batch,
                    share,
                    "%",
                    100.0,
                    "< %g%%" % (100 * MAX_SMOOTH_SHARE),
                    med < MAX_SMOOTH_SHARE,
                )
            )
        else:
            rows.append(_row("smooth", k + " / forward", batch, share, "%", 100.0))
    parts = [2 + (s - d) / (1 + d) for s, d in zip(shares[spg_key], shares[step_key])]
    med = stats(parts)[0]
    rows.append(
        _row(
            "smooth",
            "SPG / none from parts: 2 + (S - D) / (F + D)",
            batch,
            parts,
            "x",
            expect="<= %.2f" % MAX_RATIO,
            ok=med <= MAX_RATIO,
        )
    )
    return rows


def lockstep(
    runs: Dict[str, "Diffusion"],
    model,
    x: torch.Tensor,
    model_kwargs,
    repeats: int,
    warmup: int,
    clock: Callable,
    bar=None,
) -> Dict[str, List[List[float]]]:
    """Seconds of every step of whole sampling runs, the runs advanced in lockstep: {run: [[step s] per round]}.

    Step i of every run is taken back to back (the order rotates with the step and the
    round), so a slow spell on a shared machine lands on all runs alike. Each run is
    guided-diffusion's loop from the same x_T, steps listed from the first (noisiest).
    """
    names = list(runs)
    n = runs[names[0]].num_timesteps
    times = {k: [] for k in names}
    for r in range(warmup + repeats):
        xs = dict.fromkeys(names, x)
        steps = {k: [] for k in names}
        for i in reversed(range(n)):
            t = torch.tensor([i] * x.shape[0], device=x.device)
            for j in range(len(names)):
                k = names[(r + i + j) % len(names)]

                def step(k=k):
                    out = runs[k].p_sample(model, xs[k], t, model_kwargs=model_kwargs)
                    xs[k] = out["sample"]

                steps[k].append(clock(step))
        if r >= warmup:
            for k in names:
                times[k].append(steps[k])
        if bar is not None:
            bar.update(1)
    return times


def bench_interval(model, size, batch, device, steps, repeats, bar=None) -> List[Row]:
    """Whole sampling runs of `steps` steps: none and SPG with stop 1, 0.5, 0.25 (ratio ~ 1 + guided share).

    A run's ratio to the unguided run is the mean over its steps of step / the unguided
    run's same step (measured back to back): the whole run's time ratio at a steady
    machine speed, unbiased by the machine changing speed between the early (guided)
    and the late steps of a round.
    """
    x, _, y = make_batch(size, batch, device)
    runs = {"none": Diffusion(steps)}
    for stop in (1.0, 0.5, 0.25):
        runs["stop=%g" % stop] = Diffusion(steps, SCALE, KERNEL, 0.0, stop)
    with torch.no_grad():
        times = lockstep(runs, model, x, {"y": y}, repeats, 1, timer(device), bar)
    base = times["none"]
    rows = [
        _row(
            "interval",
            "run none (%d steps)" % steps,
            batch,
            [sum(r) for r in base],
            "ms",
            1e3,
        )
    ]
    for stop in (1.0, 0.5, 0.25):
        k = "stop=%g" % stop
        guided = sum(spg_core.guided_step(i, steps, 0.0, stop) for i in range(steps))
        want = 1.0 + guided / steps
        r = [
            sum(v / b for v, b in zip(run, ref)) / steps
            for run, ref in zip(times[k], base)
        ]
        med = stats(r)[0]
        rows.append(
            _row(
                "interval",
                "run SPG %s (%d/%d guided) / none" % (k, guided, steps),
                batch,
                r,
                "x",
                expect="%.2f +- %.2f" % (want, INTERVAL_TOL),
                ok=abs(med - want) <= INTERVAL_TOL,
            )
        )
    return rows


@contextlib.contextmanager
def _quiet_stderr():
    """Send fd 2 to a temporary file for the duration; replay it if the body raises."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        except BaseException:
            os.dup2(saved, 2)
            tmp.seek(0)
            sys.stderr.write(tmp.read().decode("utf-8", "replace"))
            raise
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def peak_bytes(fn: Callable[[], object], device) -> Tuple[float, str]:
    """(peak bytes allocated by torch during fn() above what was allocated before, how it was measured)."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)
        base = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        out = fn()
        torch.cuda.synchronize(device)
        peak = torch.cuda.max_memory_allocated(device) - base
        del out
        return float(peak), "torch.cuda.max_memory_allocated"
    # CPU: the profiler's allocation records ([memory] events, +bytes / -bytes) in time order.
    # (torch.autograd.profiler: torch.profiler.profile spends seconds probing for a GPU.)
    with _quiet_stderr():  # the profiler logs start/stop lines on fd 2
        with torch.autograd.profiler.profile(profile_memory=True) as prof:
            out = fn()
    del out
    if not hasattr(prof, "kineto_results"):  # torch < 1.8: net bytes per top-level op
        live = peak = 0
        top = [e for e in prof.function_events if e.cpu_parent is None]
        for e in sorted(top, key=lambda e: e.cpu_interval.start):
            peak = max(peak, live + max(e.cpu_memory_usage, 0))
            live += e.cpu_memory_usage
        return float(peak), "the profiler's net bytes per top-level op (a lower bound)"
    records = []
    for e in prof.kineto_results.events():
        if e.name() == "[memory]":
            when = e.start_ns() if hasattr(e, "start_ns") else e.start_us()
            records.append((when, e.nbytes()))
    records.sort(key=lambda r: r[0])
    live = peak = 0
    for _, n in records:
        live += n
        peak = max(peak, live)
    return float(peak), "the profiler's CPU allocation records (profile_memory=True)"


def bench_memory(model, size, batch, device) -> Tuple[List[Row], str]:
    """Peak memory of one step, none vs SPG, and the difference in units of one prediction."""
    x, t, y = make_batch(size, batch, device)
    kw = {"model_kwargs": {"y": y}}
    off, on = Diffusion(), Diffusion(spg_scale=SCALE, spg_kernel=KERNEL)
    with torch.no_grad():
        off.p_sample(model, x, t, **kw)  # warm
        on.p_sample(model, x, t, **kw)
        a, how = peak_bytes(lambda: off.p_sample(model, x, t, **kw), device)
        b, _ = peak_bytes(lambda: on.p_sample(model, x, t, **kw), device)
    mib = 2.0**-20
    pred = x.numel() * x.element_size()
    rows = [
        Row("memory", "peak step none", batch, a * mib, a * mib, a * mib, 1, "MiB"),
        Row("memory", "peak step SPG", batch, b * mib, b * mib, b * mib, 1, "MiB"),
        Row(
            "memory",
            "peak SPG - none, in predictions (%.2f MiB each)" % (pred * mib),
            batch,
            (b - a) / pred,
            (b - a) / pred,
            (b - a) / pred,
            1,
            "x",
        ),
    ]
    return rows, how


# -------------------------------------------------------------------------- upstream

_UPSTREAM_STUBS = {
    # Imported by MDM's diffusion/gaussian_diffusion.py for training losses and target
    # conditioning only; the real ones pull in scipy. The sampling step never calls them.
    "data_loaders.humanml.scripts.motion_process": ("get_target_location",),
    "utils.loss_util": ("masked_l2", "masked_goal_l2"),
}


def _stub(name: str, attrs: Sequence[str]):
    import types

    mod = types.ModuleType(name)

    def unused(*args, **kwargs):
        raise RuntimeError("stub of %s called by the benchmark" % name)

    for a in attrs:
        setattr(mod, a, unused)
    sys.modules[name] = mod


@contextlib.contextmanager
def _tree(path: str):
    """Import from the upstream tree at path; on exit forget every module loaded from it (classes stay usable)."""
    before = set(sys.modules)
    sys.path.insert(0, path)
    for name, attrs in _UPSTREAM_STUBS.items():
        _stub(name, attrs)
    try:
        yield
    finally:
        sys.path.remove(path)
        for name in set(sys.modules) - before:
            del sys.modules[name]


def _mdm_diffusion(path: str, **spg):
    """MDM's SpacedDiffusion as create_gaussian_diffusion builds it (cosine, 1000 steps, x0, sigma small)."""
    with _tree(path), warnings.catch_warnings():
        warnings.simplefilter(
            "ignore"
        )  # its torch.cuda.amp decorators warn on torch 2.x
        from diffusion import gaussian_diffusion as gd
        from diffusion.respace import SpacedDiffusion, space_timesteps

        return SpacedDiffusion(
            use_timesteps=space_timesteps(STEPS, [STEPS]),
            betas=gd.get_named_beta_schedule("cosine", STEPS, 1.0),
            model_mean_type=gd.ModelMeanType.START_X,
            model_var_type=gd.ModelVarType.FIXED_SMALL,
            loss_type=gd.LossType.MSE,
            rescale_timesteps=False,
            data_rep="hml_vec",
            **spg,
        )


def _patched_copy(name: str, path: str, work: str) -> Optional[str]:
    """A copy of path with spg_motion/patches/NAME.patch applied (git apply, no fuzz), or None without a patch."""
    patch = patch_file(name)
    if not os.path.exists(patch):
        return None
    tree = os.path.join(work, "patched")
    shutil.copytree(path, tree, ignore=shutil.ignore_patterns(".git"))
    for args in (["--check"], []):
        subprocess.run(
            ["git", "apply"] + args + [patch],
            cwd=tree,
            check=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
    return tree


def bench_upstream(
    name, path, model, size, batch, device, repeats, warmup, bar=None
) -> List[Row]:
    """MDM's own p_sample: none, SPG via the adapter (and via the patch), CFG, CFG+SPG."""
    section = "upstream %s" % name
    if name != "mdm":
        raise ValueError(
            "--upstream: only mdm is supported by the benchmark, got %r" % name
        )
    if not os.path.isfile(os.path.join(path, "diffusion", "gaussian_diffusion.py")):
        raise ValueError("--upstream %s=%s: not an MDM checkout" % (name, path))
    adapter = _adapter()
    x, t, y = make_batch(size, batch, device)
    kw = {"clip_denoised": False, "model_kwargs": {"y": y}}
    off = _mdm_diffusion(path)
    cfg = CFG(model)
    fns = {
        "none": lambda: off.p_sample(model, x, t, **kw),
        "CFG": lambda: off.p_sample(cfg, x, t, **kw),
    }
    if adapter is not None:
        via = adapter.enable_spg(_mdm_diffusion(path), SCALE, KERNEL)
        fns["SPG (adapter)"] = lambda: via.p_sample(model, x, t, **kw)
        fns["CFG+SPG (adapter)"] = lambda: via.p_sample(cfg, x, t, **kw)
    with tempfile.TemporaryDirectory() as work:
        tree = _patched_copy(name, path, work)
        if tree is not None:
            pat = _mdm_diffusion(tree, spg_scale=SCALE, spg_kernel=KERNEL)
            fns["SPG (patch)"] = lambda: pat.p_sample(model, x, t, **kw)
            fns["CFG+SPG (patch)"] = lambda: pat.p_sample(cfg, x, t, **kw)
    with torch.no_grad():
        times = interleave(fns, repeats, warmup, timer(device), bar)
    rows = [_row(section, k, batch, v, "ms", 1e3) for k, v in times.items()]
    for route in ("adapter", "patch"):
        if "SPG (%s)" % route in times:
            rows.append(
                _ratio_row(
                    section,
                    "SPG (%s) / none" % route,
                    batch,
                    times["SPG (%s)" % route],
                    times["none"],
                    MAX_RATIO,
                )
            )
            rows.append(
                _ratio_row(
                    section,
                    "CFG+SPG (%s) / CFG" % route,
                    batch,
                    times["CFG+SPG (%s)" % route],
                    times["CFG"],
                    MAX_RATIO,
                )
            )
    return rows


# ------------------------------------------------------------------------------ run


def _repeats(repeats: int, batch: int) -> int:
    """Rounds at this batch: repeats up to batch 4, fewer (at least 3) for larger batches."""
    return repeats if batch <= 4 else max(3, int(math.ceil(repeats * 4.0 / batch)))


def _bar(total, desc, progress):
    if tqdm is None or not progress:
        return None
    return tqdm(total=total, desc=desc, file=sys.stderr, leave=False)


def run(
    device="cpu",
    batches=(1, 4, 32),
    repeats=25,
    kernels=KERNELS,
    interval_steps=8,
    upstream=(),
    size=None,
    progress=True,
) -> Tuple[List[Row], List[str]]:
    """All sections; returns (rows, notes on how things were measured)."""
    size = dict(MDM_SIZE if size is None else size)
    model = make_model(size, device)
    rows, notes = [], []
    mid = 4 if 4 in batches else min(batches)
    with torch.no_grad():
        for b in batches:
            n, w = _repeats(repeats, b), 2 if b <= 4 else 1
            bar = _bar(n + w, "step batch %d" % b, progress)
            rows += bench_steps(model, size, b, device, n, w, bar)
            if bar is not None:
                bar.close()
        n = min(repeats, 15)  # short calls: 15 rounds already give a tight IQR
        bar = _bar(n + 1, "smooth", progress)
        rows += bench_smooth(model, size, device, n, kernels, bar=bar)
        if bar is not None:
            bar.close()
        n = max(3, min(5, repeats // 3))  # whole runs: the most expensive rounds
        bar = _bar(n + 1, "interval batch %d" % mid, progress)
        rows += bench_interval(model, size, mid, device, interval_steps, n, bar)
        if bar is not None:
            bar.close()
        for b in batches:
            r, how = bench_memory(model, size, b, device)
            rows += r
        notes.append("memory: peak above the step's start, measured with " + how)
        for name, path in upstream:
            bar = _bar(repeats + 2, "upstream %s" % name, progress)
            rows += bench_upstream(
                name, path, model, size, mid, device, repeats, 2, bar
            )
            if bar is not None:
                bar.close()
    return rows, notes


def _fmt(v: float, unit: str) -> str:
    if unit == "ms":
        return "%.2f ms" % v if v < 100 else "%.1f ms" % v
    if unit == "x":
        return "%.3fx" % v
    if unit == "%":
        return "%.3f %%" % v
    return "%.2f %s" % (v, unit)


def render(rows: Sequence[Row], header: Sequence[str] = ()) -> str:
    """The table as aligned plain text, header lines first."""
    cols = ["section", "case", "batch", "median", "IQR (q1 .. q3)", "n", "target", ""]
    body = []
    for r in rows:
        spread = (
            "-" if r.n < 2 else "%s .. %s" % (_fmt(r.q1, r.unit), _fmt(r.q3, r.unit))
        )
        verdict = "" if r.ok is None else ("ok" if r.ok else "MISSED")
        body.append(
            [
                r.section,
                r.case,
                str(r.batch),
                _fmt(r.median, r.unit),
                spread,
                str(r.n),
                r.expect,
                verdict,
            ]
        )
    w = [
        max(len(c), *(len(b[i]) for b in body)) if body else len(c)
        for i, c in enumerate(cols)
    ]
    right = {2, 3, 4, 5}

    def line(cells):
        return "  ".join(
            c.rjust(w[i]) if i in right else c.ljust(w[i]) for i, c in enumerate(cells)
        ).rstrip()

    out = list(header) + [line(cols), "  ".join("-" * n for n in w)]
    return "\n".join(out + [line(b) for b in body])


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("model name"):
                    return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown cpu"


def _parse(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.verify.bench", description=__doc__.splitlines()[0]
    )
    p.add_argument(
        "--device",
        choices=("cpu", "cuda"),
        default="cuda" if torch.cuda.is_available() else "cpu",
    )
    p.add_argument("--batch", type=int, nargs="+", default=None, help="default 1 4 32")
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timed rounds of a step (default 25, --quick 3); batches above 4 get fewer,"
        " smoothing at most 15, whole runs at most 5",
    )
    p.add_argument(
        "--quick", action="store_true", help="few rounds, batch 4, 3 kernels"
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch.set_num_threads (default: the CPUs this process may use)",
    )
    p.add_argument(
        "--upstream",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="also time the real sampler of this checkout (mdm)",
    )
    a = p.parse_args(argv)
    ups = []
    for u in a.upstream:
        name, sep, path = u.partition("=")
        if not sep or not name or not path:
            p.error("--upstream wants NAME=PATH, got %r" % u)
        ups.append((name, os.path.abspath(path)))
    a.upstream = ups
    if a.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: CUDA is not available")
    if a.batch is None:
        a.batch = [4] if a.quick else [1, 4, 32]
    if a.repeats is None:
        a.repeats = 3 if a.quick else 25
    if a.repeats < 1 or min(a.batch) < 1:
        p.error("--repeats and --batch must be positive")
    if a.threads is None:
        try:
            a.threads = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            a.threads = os.cpu_count() or 1
    return a


def main(argv=None) -> int:
    a = _parse(argv)
    t0 = time.perf_counter()
    torch.set_num_threads(a.threads)
    kernels = (3, 5, 31) if a.quick else KERNELS
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows, notes = run(
        a.device,
        tuple(a.batch),
        a.repeats,
        kernels,
        4 if a.quick else 8,
        a.upstream,
    )
    wall = time.perf_counter() - t0
    dev = (
        torch.cuda.get_device_name(a.device)
        if a.device == "cuda"
        else "cpu (%s, %d cpus visible)" % (_cpu_name(), os.cpu_count() or 0)
    )
    header = [
        "SPG benchmark (python -m spg_motion.verify.bench): %s" % dev,
        "torch %s, python %s, torch.set_num_threads(%d) -> %d threads, float32, load average %.2f at start"
        % (
            torch.__version__,
            platform.python_version(),
            a.threads,
            torch.get_num_threads(),
            load,
        ),
        "model: MDM-sized TransformerEncoder (8 layers, d=512, 4 heads, ff 1024, 263 features, T=196),"
        " eval, no_grad; step = DDPM p_sample at t=%d/%d; SPG scale %g kernel %d; CFG scale %g (two calls)"
        % (STEPS // 2, STEPS, SCALE, KERNEL, CFG_SCALE),
        "mask [B,1,1,T]: 3 of every 4 samples padded; ratios = medians of per-round pairs; timing: %s"
        % ("CUDA events" if a.device == "cuda" else "time.perf_counter"),
    ] + notes
    missed = [
        "%s %s (batch %d)" % (r.section, r.case, r.batch) for r in rows if r.ok is False
    ]
    print(render(rows, header))
    print("targets: " + ("all met" if not missed else "missed: " + "; ".join(missed)))
    end = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print("wall time %.1f s, load average %.2f at the end" % (wall, end))
    return 0


if __name__ == "__main__":
    sys.exit(main())
