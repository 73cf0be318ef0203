"""What the DiffusionConfig upstreams' harnesses share (GMD and CondMDI, its fork).

Both build ``SpacedDiffusion(use_timesteps, conf=DiffusionConfig(...))`` (1000-step
cosine schedule, respaced to ``[n]`` or ``'ddim100'``) and call the model under
``torch.cuda.amp.autocast(enabled=conf.fp16)`` (a recording stand-in here). Python 3.7.
"""

import argparse
import contextlib
import json
import os
import sys
from typing import Any, Callable, Dict, List, Sequence, Tuple, Union

import torch

from spg_motion.verify import reference as ref
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods

STEPS = 1000
LOOPS = {"ddpm": "p_sample_loop", "ddim": "ddim_sample_loop"}
Settings = Union[None, Tuple[float, int, float, float], Dict[str, Any]]
SPG_KEYS = ("spg_scale", "spg_kernel", "spg_start", "spg_stop")
# bad spg_* settings (scale, kernel, start, stop), the field the error names
BAD_CONFIG = [((0.1, 4, 0.0, 1.0), "spg_kernel"), ((0.1, 5, 0.0, 1.5), "spg_stop")]
BAD_CONFIG += [((float("inf"), 5, 0.0, 1.0), "spg_scale")]
BAD_CONFIG += [((0.1, 5, 0.7, 0.2), "spg_start")]


def use_timesteps(spacing) -> List[int]:
    """Kept original steps of a respacing ([n]: evenly rounded; ddim100: stride 10)."""
    if spacing == "ddim100":
        return list(range(0, STEPS, STEPS // 100))
    n = spacing[0]
    if n == STEPS:
        return list(range(STEPS))
    stride = (STEPS - 1) / (n - 1)
    return [int(round(k * stride)) for k in range(n)]


def diffusion(case: Dict[str, Any], settings: Settings, eps: bool, **conf_extra: Any):
    """The tree's SpacedDiffusion as create_gaussian_diffusion builds it (x0 or eps).

    settings: None (all off), SPG's (scale, kernel, start, stop) or config fields
    (methods.OFF's keys; SPG's kernel from case['spg_kernel'] when on)."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import DiffusionConfig, SpacedDiffusion, space_timesteps

    betas = gd.get_named_beta_schedule("cosine", STEPS, 1.0)
    mean = gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X
    conf = dict(betas=betas, model_mean_type=mean, loss_type=gd.LossType.MSE)
    conf.update(model_var_type=gd.ModelVarType.FIXED_SMALL, rescale_timesteps=False)
    conf.update(clip_range=6.0, fp16=bool(case.get("fp16")), abs_3d=True, **conf_extra)
    if isinstance(settings, dict):
        conf.update({k: v for k, v in settings.items() if k != "spg_scale" or v})
        if settings.get("spg_scale") and "spg_kernel" not in settings:
            conf["spg_kernel"] = case["spg_kernel"]
    elif settings is not None:
        conf.update(zip(SPG_KEYS, settings))
    kept = space_timesteps(STEPS, case["spacing"])
    return SpacedDiffusion(use_timesteps=kept, conf=DiffusionConfig(**conf))


def plain(spacing, settings: Settings = None):
    """The x0 SpacedDiffusion of the CLI checks at this spacing ([n] or 'ddim100')."""
    return diffusion(dict(spacing=spacing), settings, False)


def old_of(path: str) -> Callable[[], argparse.Namespace]:
    """contract.guided's old: a fresh old run's args of the model at path (old_args)."""
    return lambda: old_args(common.parse("generate_args", path, []))


def role_spg(role: str, make: Callable, enable_spg: Callable) -> Callable[[Any], Any]:
    """on(case): this role's SPG diffusion (base: the adapter on make(case, None))."""

    def on(case):
        if role == "base":
            return enable_spg(make(case, None), *common.settings_of(case.settings))
        return make(case, case.settings)

    return on


_AMP = []  # type: List[bool]


@contextlib.contextmanager
def _autocast(enabled: bool = True):
    """Recording stand-in of torch.cuda.amp.autocast (none on CPU)."""
    _AMP.append(bool(enabled))
    try:
        yield
    finally:
        _AMP.pop()


def in_autocast() -> bool:
    """Whether a call now is inside an enabled (stand-in) autocast."""
    return bool(_AMP) and _AMP[-1]


@contextlib.contextmanager
def recording_amp(on: bool):
    """gaussian_diffusion's ``amp`` is the recording stand-in in the block (if on)."""
    from diffusion import gaussian_diffusion as gd

    old = gd.amp
    if on:
        gd.amp = argparse.Namespace(autocast=_autocast)
    try:
        yield
    finally:
        gd.amp = old


class Mock(common.LoggingMock):
    """A LoggingMock logging (timesteps, grad, in autocast, float32 input) per call."""

    def record(self, x):
        return (in_autocast(), x.dtype == torch.float32)


def run_loop(d, x: Dict[str, Any], model, shape, kwargs, seed: int, **kw):
    """The sample of d's loop x['loop'], seeded, with stand-in amp if x['fp16']."""
    loop = d.p_sample_loop if x["loop"] == "ddpm" else d.ddim_sample_loop
    torch.manual_seed(seed)
    with recording_amp(x["fp16"]):
        out = loop(model, shape, model_kwargs=kwargs, progress=False, **kw)
    return out.detach().clone()


def cfg64(model: Callable, key: str) -> Callable:
    """CFG combined here (the reference's model): u + y[key] (per sample) (c - u)."""

    def cfg(z, ts, y=None, **kw):
        c, u = model(z, ts, y, **kw), model(z, ts, dict(y, uncond=True), **kw)
        return u + y[key].to(z.dtype).view(-1, 1, 1, 1) * (c - u)

    return cfg


def grad_ratio_err(fresh, shape, on, off, scale) -> float:
    """max |d(w.pred_xstart)/dx (on) - (1+s) d(..)/dx (off)| / max at a mid step.

    fresh() -> (a fresh model, its model_kwargs); on, off: the diffusions."""
    g = torch.Generator()
    g.manual_seed(9)
    x0, w = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
    t = torch.full((shape[0],), off.num_timesteps // 2, dtype=torch.long)
    grads = []
    for d in (on, off):
        model, kw = fresh()
        x = x0.clone().requires_grad_()
        torch.manual_seed(3)
        with torch.enable_grad():
            out = d.p_mean_variance(model, x, t, clip_denoised=False, model_kwargs=kw)
            grads.append(torch.autograd.grad((w * out["pred_xstart"]).sum(), x)[0])
    want = (1 + scale) * grads[1]
    return float((grads[0] - want).abs().max() / want.abs().max())


def step_err(d, shape, fresh, fp16: bool, want: Callable, also=None) -> float:
    """Max weighted rel. error of d's pred_xstart [B,C,1,T] at 6 steps from random x_t.

    fresh() -> (model, kwargs); want(i, t, x_t, kwargs) -> (float64 x0, weight),
    after the loop's seed; also(k, i, t, x_t, kwargs, pred_xstart, x0); t = n - 1 - i.
    """
    n, err = d.num_timesteps, 0.0
    for k, i in enumerate(sorted({0, 1, n // 3, n // 2, n - 2, n - 1})):
        t, g = n - 1 - i, torch.Generator()
        g.manual_seed(100 + k)
        x = torch.randn(shape, generator=g)
        model, kw = fresh()
        ts = torch.full((shape[0],), t, dtype=torch.long)
        torch.manual_seed(50 + k)
        with torch.no_grad(), recording_amp(fp16):
            out = d.p_mean_variance(model, x, ts, clip_denoised=False, model_kwargs=kw)
        torch.manual_seed(50 + k)
        x0, weight = want(i, t, x, kw)
        err = common.worst(err, common.rel_err(out["pred_xstart"], x0) * weight)
        if also is not None:
            also(k, i, t, x, kw, out["pred_xstart"], x0)
    return err


_SQRT_ABAR = []  # type: List[Any]


def sqrt_abar():
    """(sqrt(abar), sqrt(1 - abar)) float64 [1000] of the cosine schedule."""
    if not _SQRT_ABAR:
        abar = torch.from_numpy(ref.betas_for("cosine", STEPS)).neg().add(1).cumprod(0)
        _SQRT_ABAR.append((abar.sqrt(), (1 - abar).sqrt()))
    return _SQRT_ABAR[0]


def reference(case, seed, model, encode, shape, kwargs, pred, on=True) -> torch.Tensor:
    """reference.sample (float64) of a case, its method on (SPG: or off), seeded as
    the loops; kwargs: model_kwargs (SPG's mask y['mask']); encode: ICG's."""
    c, mask = case.extra, kwargs["y"]["mask"]
    steps = use_timesteps(c["spacing"])
    betas, tmap = ref.respace(ref.betas_for("cosine", STEPS), steps)
    kw = dict(spg=None)  # type: Dict[str, Any]
    if case.method != "spg":
        k = c.get("spg_kernel", 5)
        kw = methods.reference_methods(case, STEPS, mask, k, encode=encode)
    elif on:
        s = case.settings
        kw["spg"] = dict({k[4:]: s[k] for k in SPG_KEYS}, dim=-1, mask=mask)
    kw.update(method=c["loop"], pred=pred, model_kwargs=kwargs)
    torch.manual_seed(seed)
    with torch.no_grad():  # original_num_steps: SG's shift in original steps (clipped)
        return ref.sample(model, shape, betas, tmap, original_num_steps=STEPS, **kw)


def row(check: str, errs: Sequence[float], tol=0.0, n=None, agg=None) -> Row:
    """Row(check, n (default: one per error), agg(errors) (worst; none: NaN), tol)."""
    errs = [float(e) for e in errs]
    err = (agg or (lambda e: common.worst(*e)))(errs) if errs else float("nan")
    return Row(check, len(errs) if n is None else n, err, tol)


def reference_rows(cases, seed0: int, base, reference, floor, tol: float) -> List[Row]:
    """The float32 floor rows (base's SPG off vs reference(case, seed, False), per
    floor(case) -> (check, tol) or None: no reference), the adapter's vs reference."""
    errs, adapter = {}, []  # type: Dict[Tuple[str, float], List[float]], List[float]
    for i, c in enumerate(cases):
        if floor(c):
            got = base[c.name]
            off, on = reference(c, seed0 + i, False), reference(c, seed0 + i)
            errs.setdefault(floor(c), []).append(common.rel_err(got["off"][0], off))
            adapter.append(common.rel_err(got["adapter"][0], on))
    rows = [row(check, e, t) for (check, t), e in errs.items()]
    return rows + [row("adapter on unpatched vs reference", adapter, tol)]


def write_model_dirs(work: str, prefix: str, models: Dict[str, Dict[str, Any]]):
    """A folder WORK/PREFIXNAME with args.json per {name: args}; {name: model path}."""
    paths = {}
    for name, d in models.items():
        folder = os.path.join(work, prefix + name)
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "args.json"), "w") as f:
            json.dump(d, f)
        paths[name] = os.path.join(folder, "model000000000.pt")
    return paths


def old_args(defaults: argparse.Namespace) -> argparse.Namespace:
    """An old run's args: the parser's defaults without any spg_/icg_/sg_ setting."""
    new = ("spg_", "icg_", "sg_")
    return argparse.Namespace(
        **{k: v for k, v in vars(defaults).items() if not k.startswith(new)}
    )


def config_err(make) -> int:
    """Count: bad spg_* values of make(settings), learned variances, no ValueError."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import DiffusionConfig, SpacedDiffusion

    # learned variances are not supported with SPG on (neither upstream learns them)
    conf = dict(betas=gd.get_named_beta_schedule("cosine", 2), spg_scale=0.1)
    conf.update(model_var_type=gd.ModelVarType.LEARNED_RANGE)
    learned = lambda _: SpacedDiffusion([0, 1], DiffusionConfig(**conf))  # noqa: E731
    err = common.value_error_err(make, BAD_CONFIG)
    return err + common.value_error_err(learned, [(None, "spg_scale")])


def cli_rows(work, train, m, ddim, bad, names, name_parsers, mean_type=None):
    """SPG's CLI rows on the model at m: schedules (ddim: --use_ddim; mean_type), the
    spg_name of names' flags, bad flags, absent (WORK/train, old) args off, config_err.
    """
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    sched = 0
    for path, spacing in ((m, [STEPS]), (ddim, "ddim100")):
        args = common.parse("generate_args", path, [])
        d, mine = create_gaussian_diffusion(args), plain(spacing)
        sched += int(
            list(d.timestep_map) != list(mine.timestep_map)
            or (d.alphas_cumprod != mine.alphas_cumprod).any()
            or list(mine.timestep_map) != use_timesteps(spacing)
            or (mean_type is not None and d.model_mean_type.name != mean_type)
        )
    name_err = 0
    for flags, want in names:
        for parser in name_parsers:
            got = parser_util.spg_name(common.parse(parser, m, flags))
            if got != want:
                sys.stderr.write("spg_name(%s) = %r, want %r\n" % (flags, got, want))
            name_err += int(got != want)
    old = old_of(m)()
    absent = common.absent_err(os.path.join(work, train), old)
    check = "checks use create_gaussian_diffusion's schedules (1000 steps, ddim100)"
    rows = [Row(check, 2, sched, 0.0)]
    check, n = "output/log names carry the SPG settings", len(names) * len(name_parsers)
    rows.append(Row(check, n, name_err, 0.0))
    check = "bad SPG flags: parser error naming the flag"
    rows.append(Row(check, len(bad), common.bad_flags_err(bad, m), 0.0))
    rows.append(Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0))
    check = "bad spg_* config values: ValueError naming the field"
    return rows + [Row(check, 5, config_err(lambda s: plain([50], s)), 0.0)]


def compare_cli_rows(work, m, good, bad) -> List[Row]:
    """common.compare_cli_rows on the model at m (old_of(m); plain([50], kwargs))."""
    kwargs = lambda kw: plain([50], dict(methods.OFF, **kw))  # noqa: E731
    return common.compare_cli_rows(work, m, good, bad, old=old_of(m)(), make=kwargs)
