"""What the harnesses of the DiffusionConfig upstreams (GMD and CondMDI, its fork) share.

Both build ``SpacedDiffusion(use_timesteps, conf=DiffusionConfig(...))`` over the 1000-step cosine
schedule, run the model under ``torch.cuda.amp.autocast(enabled=conf.fp16)`` (a recording
stand-in here: CPU has none) and respace to ``[n]`` or ``'ddim100'``. Python 3.7 compatible; the
tree's modules are imported when called.
"""

import argparse
import contextlib
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

from spg_motion.verify.table import Row

STEPS = 1000
LOOPS = {"ddpm": "p_sample_loop", "ddim": "ddim_sample_loop"}
Settings = Union[None, Tuple[float, int, float, float], Dict[str, Any]]


def use_timesteps(spacing) -> List[int]:
    """The kept original steps of a respacing, computed here ([n]: evenly rounded; 'ddim100': stride 10)."""
    if spacing == "ddim100":
        return list(range(0, STEPS, STEPS // 100))
    n = spacing[0]
    if n == STEPS:
        return list(range(STEPS))
    stride = (STEPS - 1) / (n - 1)
    return [int(round(k * stride)) for k in range(n)]


def diffusion(case: Dict[str, Any], settings: Settings, eps: bool, **conf_extra: Any):
    """The tree's SpacedDiffusion as its create_gaussian_diffusion builds it (x0 or eps, fixed small).

    settings: None (all off), SPG's (scale, kernel, start, stop), or a dict of DiffusionConfig
    fields (SPG's: spg_scale, spg_kernel, spg_start, spg_stop; a compare case's:
    spg_motion.verify.upstream.methods.OFF's keys, SPG's kernel from case['spg_kernel'] when
    SPG is on).
    """
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import DiffusionConfig, SpacedDiffusion, space_timesteps

    conf = dict(
        betas=gd.get_named_beta_schedule("cosine", STEPS, 1.0),
        model_mean_type=gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
        clip_range=6.0,
        fp16=bool(case.get("fp16")),
        abs_3d=True,
        **conf_extra,
    )
    if isinstance(settings, dict):
        conf.update({k: v for k, v in settings.items() if k != "spg_scale" or v})
        if settings.get("spg_scale") and "spg_kernel" not in settings:
            conf["spg_kernel"] = case["spg_kernel"]
    elif settings is not None:
        s = settings
        conf.update(spg_scale=s[0], spg_kernel=s[1], spg_start=s[2], spg_stop=s[3])
    return SpacedDiffusion(
        use_timesteps=space_timesteps(STEPS, case["spacing"]),
        conf=DiffusionConfig(**conf),
    )


class Autocast:
    """Recording stand-in of torch.cuda.amp.autocast (CPU has none): tracks the active context."""

    stack = []  # type: List[bool]

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled

    def __enter__(self):
        Autocast.stack.append(bool(self.enabled))
        return self

    def __exit__(self, *exc):
        Autocast.stack.pop()
        return False


def in_autocast() -> bool:
    """Whether a call now is inside an enabled (stand-in) autocast."""
    return bool(Autocast.stack) and Autocast.stack[-1]


@contextlib.contextmanager
def recording_amp(on: bool):
    """Replace gaussian_diffusion's ``amp`` (torch.cuda.amp) by the recording stand-in inside the block."""
    from diffusion import gaussian_diffusion as gd

    if not on:
        yield
        return
    old = gd.amp
    gd.amp = argparse.Namespace(autocast=Autocast)
    try:
        yield
    finally:
        gd.amp = old


def grad_ratio_err(
    model_and_kwargs, shape, diffusion_on, diffusion_off, scale
) -> float:
    """One p_mean_variance at a mid step with grad: |d(w.pred_xstart)/dx (SPG) - (1+s) d(..)/dx (off)| / max.

    model_and_kwargs() -> (a fresh model, its model_kwargs); shape [B, C, 1, T].
    """
    import torch

    n = diffusion_off.num_timesteps
    g = torch.Generator()
    g.manual_seed(9)
    x0 = torch.randn(shape, generator=g)
    w = torch.randn(shape, generator=g)
    t = torch.full((shape[0],), n // 2, dtype=torch.long)
    grads = []
    for d in (diffusion_on, diffusion_off):
        model, kwargs = model_and_kwargs()
        x = x0.clone().requires_grad_()
        torch.manual_seed(3)
        with torch.enable_grad():
            out = d.p_mean_variance(
                model, x, t, clip_denoised=False, model_kwargs=kwargs
            )
            grads.append(torch.autograd.grad((w * out["pred_xstart"]).sum(), x)[0])
    want = (1 + scale) * grads[1]
    return float((grads[0] - want).abs().max() / want.abs().max())


def write_model_dirs(work: str, prefix: str, models: Dict[str, Dict[str, Any]]):
    """One folder WORK/PREFIXNAME with an args.json per {name: args}; {name: its model path} (never loaded)."""
    import json
    import os

    paths = {}
    for name, d in models.items():
        folder = os.path.join(work, prefix + name)
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "args.json"), "w") as f:
            json.dump(d, f)
        paths[name] = os.path.join(folder, "model000000000.pt")
    return paths


METHOD_PREFIXES = ("spg_", "icg_", "sg_")


def old_args(defaults: argparse.Namespace) -> argparse.Namespace:
    """An old run's args: the parser's defaults without any spg_/icg_/sg_ setting."""
    keep = {
        k: v for k, v in vars(defaults).items() if not k.startswith(METHOD_PREFIXES)
    }
    return argparse.Namespace(**keep)


def schedule_err(create, parse, paths, mine, mean_type: Optional[str] = None) -> int:
    """create_gaussian_diffusion's schedules (paths: {'full': 1000 steps, 'ddim': --use_ddim}) == the
    checks' (mine(spacing)) == use_timesteps; mean_type: the model_mean_type name they must have.
    """
    err = 0
    for key, spacing in (("full", [STEPS]), ("ddim", "ddim100")):
        d = create(parse("generate_args", paths[key], []))
        m = mine(spacing)
        err += int(
            list(d.timestep_map) != list(m.timestep_map)
            or (d.alphas_cumprod != m.alphas_cumprod).any()
            or list(m.timestep_map) != use_timesteps(spacing)
            or (mean_type is not None and d.model_mean_type.name != mean_type)
        )
    return err


def config_err(make) -> int:
    """Bad spg_* config values of the patched GaussianDiffusion (make(settings)) and learned variances
    with SPG on: how many did not raise a ValueError naming the field."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import DiffusionConfig, SpacedDiffusion

    from spg_motion.verify.upstream import common

    err = common.value_error_err(
        make,
        [
            ((0.1, 4, 0.0, 1.0), "spg_kernel"),
            ((0.1, 5, 0.0, 1.5), "spg_stop"),
            ((float("inf"), 5, 0.0, 1.0), "spg_scale"),
            ((0.1, 5, 0.7, 0.2), "spg_start"),
        ],
    )
    try:  # learned variances are not supported with SPG on (neither upstream learns them)
        SpacedDiffusion(
            [0, 1],
            DiffusionConfig(
                betas=gd.get_named_beta_schedule("cosine", 2),
                model_var_type=gd.ModelVarType.LEARNED_RANGE,
                spg_scale=0.1,
            ),
        )
        err += 1
    except ValueError as e:
        err += int("spg_scale" not in str(e))
    return err


def reference_sample(case, seed, model, mock, shape, kwargs_of, pred, lengths, frames):
    """spg_motion.verify.reference.sample (float64) of a compare case (methods.Case; its extra: the
    harness case with 'spacing', 'loop', 'spg_kernel') on the reference model, seeded as the loops
    are (kwargs_of() -> model_kwargs, called after the seed, as the loops call it)."""
    import torch

    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask
    from spg_motion.verify.upstream import methods

    c = case.extra
    betas, tmap = ref.respace(
        ref.betas_for("cosine", STEPS), use_timesteps(c["spacing"])
    )
    kw = methods.reference_methods(
        case,
        STEPS,
        make_mask(lengths, frames),
        c.get("spg_kernel", 5),
        encode=mock.encode_text,
    )
    torch.manual_seed(seed)
    with torch.no_grad():
        return ref.sample(
            model,
            shape,
            betas,
            tmap,
            method=c["loop"],
            var="small",
            pred=pred,
            model_kwargs=kwargs_of(),
            original_num_steps=STEPS,
            **kw,
        )


_SQRT_ABAR = []  # type: List[Any]


def sqrt_abar():
    """(sqrt(abar), sqrt(1 - abar)) float64 [1000] of the cosine schedule (spg_motion.verify.reference's betas)."""
    import torch

    from spg_motion.verify import reference as ref

    if not _SQRT_ABAR:
        abar = torch.from_numpy(ref.betas_for("cosine", STEPS)).neg().add(1).cumprod(0)
        _SQRT_ABAR.append((abar.sqrt(), (1 - abar).sqrt()))
    return _SQRT_ABAR[0]


def step_err(d, settings, spacing, shape, fresh, clean, eps, fp16, mask) -> float:
    """Max rel. error of d's pred_xstart [B,C,1,T] at 6 steps vs reference.spg (eps: x sqrt(abar))."""
    # settings: SPG's (scale, kernel, start, stop); fresh() -> (model, model_kwargs) for d;
    # clean(x float64, original timesteps [B], model_kwargs) -> the model's float64 output (x0,
    # or eps if eps); the same noise for SPG's draw in both. For an eps model the error is
    # scaled by sqrt(abar_t), the float32 condition of x0 from eps.
    import torch

    from spg_motion.verify import reference as ref
    from spg_motion.verify.upstream import common

    scale, kernel, start, stop = settings
    n, tmap = d.num_timesteps, use_timesteps(spacing)
    sqrt_a, sqrt_1ma = sqrt_abar()
    err = 0.0
    for k, i in enumerate(sorted({0, 1, n // 3, n // 2, n - 2, n - 1})):
        t = n - 1 - i
        g = torch.Generator()
        g.manual_seed(100 + k)
        x = torch.randn(shape, generator=g)
        model, kwargs = fresh()
        torch.manual_seed(50 + k)
        with torch.no_grad(), recording_amp(fp16):
            ts = torch.full((shape[0],), t, dtype=torch.long)
            out = d.p_mean_variance(
                model, x, ts, clip_denoised=False, model_kwargs=kwargs
            )
        a, b = float(sqrt_a[tmap[t]]), float(sqrt_1ma[tmap[t]])
        orig = torch.full((shape[0],), tmap[t], dtype=torch.long)

        def x0(z):
            out = clean(z, orig, kwargs)
            return (z - b * out) / a if eps else out

        torch.manual_seed(50 + k)
        with torch.no_grad():
            want = x0(x.double())
            if ref.guided_step(i, n, start, stop):
                want = ref.spg(x0, want, a * a, scale, kernel, -1, mask)
        err = max(err, common.rel_err(out["pred_xstart"], want) * (a if eps else 1.0))
    return err


def row(
    check: str,
    errs: Sequence[float],
    tol: float = 0.0,
    n: Optional[int] = None,
    agg: Callable[[List[float]], float] = max,
) -> Row:
    """Row(check, n (default: one per error), agg of the errors (NaN if none), tol)."""
    errs = [float(e) for e in errs]
    return Row(
        check, len(errs) if n is None else n, agg(errs) if errs else float("nan"), tol
    )


def cli_rows(work, train, m, ddim, bad, names, name_parsers, plain, mean_type=None):
    """The SPG CLI rows both share, on the model at m: schedules (schedule_err; ddim: a --use_ddim model), spg_name of
    (flags, name) in name_parsers, bad (parser, flags, flag), absent args (train args in WORK/train, m's old args) off,
    bad config values (config_err); plain(spacing, settings=None) -> the checks' x0 SpacedDiffusion.
    """
    import os
    import sys

    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    from spg_motion.verify.upstream import common

    paths = dict(full=m, ddim=ddim)
    sched = schedule_err(
        create_gaussian_diffusion, common.parse, paths, plain, mean_type
    )
    name_err = 0
    for flags, want in names:
        for parser in name_parsers:
            got = parser_util.spg_name(common.parse(parser, m, flags))
            if got != want:
                sys.stderr.write("spg_name(%s) = %r, want %r\n" % (flags, got, want))
            name_err += int(got != want)
    old = old_args(common.parse("generate_args", m, []))
    absent = common.absent_err(os.path.join(work, train), old)
    config = config_err(lambda s: plain([50], s))
    n_names = len(names) * len(name_parsers)
    return [
        Row(
            "checks use create_gaussian_diffusion's schedules (1000 steps, ddim100)",
            2,
            sched,
            0.0,
        ),
        Row("output/log names carry the SPG settings", n_names, name_err, 0.0),
        Row(
            "bad SPG flags: parser error naming the flag",
            len(bad),
            common.bad_flags_err(bad, m),
            0.0,
        ),
        Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0),
        Row("bad spg_* config values: ValueError naming the field", 5, config, 0.0),
    ]


def compare_cli_rows(work, m, good, bad, plain) -> List[Row]:
    """methods.cli_rows through the tree's parsers on the model at m: absent = train args and m's old args,
    bad kwargs through plain([50], settings) (plain as for cli_rows)."""
    import os

    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    from spg_motion.verify.upstream import common, methods

    with common.argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        train = parser_util.train_args()
    old = old_args(common.parse("generate_args", m, []))
    return methods.cli_rows(
        good,
        bad,
        lambda parser, flags: common.parse(parser, m, flags),
        create_gaussian_diffusion,
        [train, old],
        lambda kw: plain([50], dict(methods.OFF, **kw)),
    )


@contextlib.contextmanager
def script(name: str, work: str, argv: Sequence[str], model: Callable[[Any], Any]):
    """The tree's script module NAME run in work with argv (quiet), its model model(args), loading nothing."""
    # create_model_and_diffusion(args, data) -> (model(args), create_gaussian_diffusion(args))
    import importlib
    import io
    import os

    from utils.model_util import create_gaussian_diffusion

    from spg_motion.verify.upstream import common

    module = importlib.import_module(name)
    saved, cwd = (
        module.create_model_and_diffusion,
        module.load_saved_model,
    ), os.getcwd()
    module.create_model_and_diffusion = lambda args, data: (
        model(args),
        create_gaussian_diffusion(args),
    )
    module.load_saved_model = lambda model, model_path, use_avg=True: model
    os.chdir(work)
    try:
        with common.argv([name] + list(argv)):
            with contextlib.redirect_stdout(io.StringIO()):
                yield module
    finally:
        os.chdir(cwd)
        module.create_model_and_diffusion, module.load_saved_model = saved


def flags_err(
    cases: Sequence[Tuple[str, str, str, Tuple[Any, ...], str]],
) -> List[bool]:
    """Per (parser, model path, flags, SPG settings, mean type): the flags miss args or the diffusion."""
    # args: (spg_scale, spg_kernel); create_gaussian_diffusion(args): settings, mean type, 1000 steps
    import sys

    from utils.model_util import create_gaussian_diffusion

    from spg_motion.verify.upstream import common

    bad = []
    for parser, path, flags, want, mean in cases:
        try:
            args = common.parse(parser, path, flags)
            d = create_gaussian_diffusion(args)
            ok = common.settings_of(d) == want and d.num_timesteps == STEPS
            ok = ok and (args.spg_scale, args.spg_kernel) == tuple(want[:2])
            ok = ok and d.model_mean_type.name == mean
        except BaseException as e:  # SystemExit too
            sys.stderr.write("%s %s: %r\n" % (parser, flags, e))
            ok = False
        if not ok:
            sys.stderr.write("flags %s %s did not give %s\n" % (parser, flags, want))
        bad.append(not ok)
    return bad


def amp_mock(base):
    """base (a logging mock class) logging (timesteps, grad, inside an enabled autocast, float32 input)."""
    import torch

    class AmpMock(base):
        def record(self, x):
            return (in_autocast(), x.dtype == torch.float32)

    return AmpMock
