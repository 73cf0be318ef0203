"""MDM child of the upstream harness: MDM's own sampling loops, CFG wrapper and CLI, unpatched vs patched.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``adapters.guided_diffusion.enable_spg``) on, and saves the results into WORK. Role
``patched`` samples with the patched code, compares with ``base`` and with the float64
``verify.reference`` sampler, and drives the patched CLI (``utils/parser_util``).

Setting: MockDenoiser (x0 or eps, 263 features, ``[B, 263, 1, 196]``), batch of 4 with
lengths 196, 120, 61, 40 (``y['mask']``), text condition; MDM's 50-step cosine schedule built
by ``create_gaussian_diffusion`` from an ``args.json`` of a 50-step model (plus an
eps-prediction and a 1000-to-50 respaced ``SpacedDiffusion``); with and without MDM's
``ClassifierFreeSampleModel`` (``utils/sampler_util.py``), per-sample ``y['scale']``.
Stand-ins only for clip, smplx, joblib (and scipy when it is not installed): imported by
MDM's modules, never called by the checks.
"""

import contextlib
import io
import json
import os
import sys
from typing import Any, Dict, Iterator, List, Sequence, Tuple

import torch

from verify.table import Row
from verify.upstream import stubs

B, NFEATS, T, STEPS = 4, 263, 196, 50
SHAPE = (B, NFEATS, 1, T)
LENGTHS = [196, 120, 61, 40]
TEXTS = [
    "a person walks forward",
    "a person jumps",
    "a person waves",
    "a person sits down",
]
CFG_SCALE = [2.5, 1.5, 1.0, 4.0]  # per-sample y['scale'], as MDM's samplers set it
MOCK_SEED = 7
# Errors are max |a - b| / max(1, |b|) against the float64 reference after all 50 steps.
# MDM's loop run in float64 (see _float64): only float64 rounding is left.
F64_TOL = 1e-9
LOOP_TOL = 1e-4  # MDM's float32 loop, x0 prediction, no CFG
# MDM's float32 loop where float32 rounding is amplified: per-sample CFG scales up to 4 (both
# the main and the weak call), eps prediction (x0 = (x - sqrt(1 - abar) eps) / sqrt(abar) at
# the first cosine step, |x0| up to ~300), 1000-step betas respaced to 50. The float64 rows
# show that these cases agree to F64_TOL once float32 is out of the way.
LOOP_TOL_AMPLIFIED = 3e-2
PRESET = ["--spg_preset", "mdm-humanml3d"]  # scale 0.3, kernel 5
INTERVAL = ["--spg_scale", "0.5", "--spg_kernel", "7"]
INTERVAL += ["--spg_start", "0.2", "--spg_stop", "0.6"]

# Every case: sampler loop, diffusion kind, CFG wrapper, cond_fn_with_grad, SPG flags and the
# settings they mean (scale, kernel, start, stop). kind 'args' = MDM's generate_args +
# create_gaussian_diffusion; 'eps' / 'respaced' = MDM's SpacedDiffusion built directly.
CASES = [
    dict(name="ddpm", loop="ddpm", kind="args", cfg=False, flags=PRESET),
    dict(name="ddim", loop="ddim", kind="args", cfg=False, flags=PRESET),
    dict(name="ddpm+cfg", loop="ddpm", kind="args", cfg=True, flags=PRESET),
    dict(name="ddim+cfg", loop="ddim", kind="args", cfg=True, flags=PRESET),
    dict(name="ddpm interval", loop="ddpm", kind="args", cfg=False, flags=INTERVAL),
    dict(name="ddim+cfg interval", loop="ddim", kind="args", cfg=True, flags=INTERVAL),
    # (p_sample_loop with cond_fn_with_grad=True raises TypeError at the pin: const_noise)
    dict(name="ddim with_grad", loop="ddim", kind="args", grad=True, flags=PRESET),
    dict(name="ddpm eps-pred", loop="ddpm", kind="eps", flags=PRESET),
    dict(name="ddim respaced 1000->50", loop="ddim", kind="respaced", flags=PRESET),
]
SETTINGS = {
    tuple(PRESET): (0.3, 5, 0.0, 1.0),
    tuple(INTERVAL): (0.5, 7, 0.2, 0.6),
}


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """The rows of one role: base saves its samples into work and has no rows; patched compares."""
    torch.set_num_threads(1)  # same arithmetic in both processes
    stubs.install("clip", "smplx", "joblib", *stubs.missing("scipy"))
    model_path = _write_args_json(work, role)
    if role == "base":
        return iter(_base(tree, work, model_path))
    if role == "patched":
        return iter(_patched(tree, work, model_path))
    raise ValueError("role must be 'base' or 'patched', got %r" % role)


# ---------------------------------------------------------------- MDM plumbing


def _write_args_json(work: str, role: str) -> str:
    """args.json of a 50-step cosine MDM (MDM's own option defaults otherwise); the model path."""
    from argparse import ArgumentParser

    from utils import parser_util

    p = ArgumentParser()
    parser_util.add_data_options(p)
    parser_util.add_model_options(p)
    parser_util.add_diffusion_options(p)
    d = vars(p.parse_args([]))
    d.update(diffusion_steps=STEPS, noise_schedule="cosine", sigma_small=True)
    folder = os.path.join(work, "model-" + role)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "args.json"), "w") as f:
        json.dump(d, f, indent=1)
    return os.path.join(folder, "model000000000.pt")  # never loaded


@contextlib.contextmanager
def _argv(argv: Sequence[str]):
    """sys.argv = argv inside the block."""
    old = sys.argv
    sys.argv = list(argv)
    try:
        yield
    finally:
        sys.argv = old


def _parse(parser: str, model_path: str, flags: Sequence[str]):
    """MDM's own parser function (generate_args, evaluation_parser, ...) on these flags."""
    from utils import parser_util

    with _argv([parser, "--model_path", model_path] + list(flags)):
        with contextlib.redirect_stdout(io.StringIO()):
            return getattr(parser_util, parser)()


def _diffusion(case: Dict[str, Any], model_path: str, flags: Sequence[str]):
    """The case's diffusion; flags go through MDM's CLI (kind 'args') or become spg_* kwargs."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    if case["kind"] == "args":
        return create_gaussian_diffusion(_parse("generate_args", model_path, flags))
    kw = {}
    if flags:
        s = SETTINGS[tuple(flags)]
        kw = dict(spg_scale=s[0], spg_kernel=s[1], spg_start=s[2], spg_stop=s[3])
    n, spacing = (STEPS, [STEPS]) if case["kind"] == "eps" else (1000, "ddim%d" % STEPS)
    eps = case["kind"] == "eps"
    return SpacedDiffusion(
        use_timesteps=space_timesteps(n, spacing),
        betas=gd.get_named_beta_schedule("cosine", n),
        model_mean_type=gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
        **kw,
    )


def _mock_class():
    """MockDenoiser that logs (timesteps, grad enabled) per call, without reading tensors on the host."""
    from verify.mocks import MockDenoiser

    class LoggingMock(MockDenoiser):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.log = []  # type: List[Tuple[torch.Tensor, bool]]

        def forward(self, x, timesteps, y=None):
            self.log.append((timesteps.detach().clone(), torch.is_grad_enabled()))
            return super().forward(x, timesteps, y)

    return LoggingMock


def _model(case: Dict[str, Any]):
    """(model to sample with, the inner logging mock): the mock, or MDM's CFG wrapper around it."""
    from utils.sampler_util import ClassifierFreeSampleModel

    pred = "eps" if case["kind"] == "eps" else "x0"
    mock = _mock_class()(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED)
    mock.eval()
    model = ClassifierFreeSampleModel(mock) if case.get("cfg") else mock
    return model, mock


def _kwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as MDM's collate builds them: y with mask [B,1,1,T], lengths, text (+ CFG scale)."""
    from verify.mocks import make_mask

    y = {
        "mask": make_mask(LENGTHS, T),
        "lengths": torch.tensor(LENGTHS),
        "text": list(TEXTS),
    }
    if case.get("cfg"):
        y["scale"] = torch.tensor(CFG_SCALE)
    return {"y": y}


def _sample(diffusion, case: Dict[str, Any], seed: int):
    """One MDM sampling loop of the case: (sample float32 [B,263,1,T], per-call log)."""
    model, mock = _model(case)
    loop = (
        diffusion.p_sample_loop
        if case["loop"] == "ddpm"
        else diffusion.ddim_sample_loop
    )
    torch.manual_seed(seed)
    out = loop(
        model,
        SHAPE,
        clip_denoised=False,
        model_kwargs=_kwargs(case),
        progress=False,
        cond_fn_with_grad=bool(case.get("grad")),
    )
    return out.detach().clone(), mock.log


def _steps(log: List[Tuple[torch.Tensor, bool]]) -> List[Tuple[int, bool]]:
    """A mock's call log as (original timestep, grad enabled) pairs (reads the timesteps)."""
    return [(int(ts.reshape(-1)[0]), g) for ts, g in log]


@contextlib.contextmanager
def _count_host_reads(counter: List[int]):
    """Count Python-level reads of tensor values (item, int, float, bool, index, tolist) inside the block."""
    names = ["item", "tolist", "__int__", "__float__", "__bool__", "__index__"]
    saved = {}
    for name in names:
        orig = getattr(torch.Tensor, name, None)
        if orig is None:
            continue
        saved[name] = (orig, name in torch.Tensor.__dict__)

        def wrap(self, *a, _orig=orig, **k):
            counter[0] += 1
            return _orig(self, *a, **k)

        setattr(torch.Tensor, name, wrap)
    try:
        yield counter
    finally:
        for name, (orig, own) in saved.items():
            if own:
                setattr(torch.Tensor, name, orig)
            else:
                delattr(torch.Tensor, name)


def _seed(i: int) -> int:
    return 1000 + i


# ---------------------------------------------------------------- role base


def _base(tree: str, work: str, model_path: str) -> List[Row]:
    """Unpatched MDM: SPG off, and the adapter with SPG on; saved to WORK/mdm_base.pt."""
    from adapters.guided_diffusion import enable_spg

    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(CASES):
        d = _diffusion(case, model_path, [])
        off, off_log = _sample(d, case, _seed(i))
        d = enable_spg(
            _diffusion(case, model_path, []), *SETTINGS[tuple(case["flags"])]
        )
        on, on_log = _sample(d, case, _seed(i))
        saved[case["name"]] = dict(
            off=(off, _steps(off_log)), adapter=(on, _steps(on_log))
        )
    case = CASES[0]
    for key, d in (
        ("host_reads_off", _diffusion(case, model_path, [])),
        (
            "host_reads_adapter",
            enable_spg(
                _diffusion(case, model_path, []), *SETTINGS[tuple(case["flags"])]
            ),
        ),
    ):
        reads = [0]
        with _count_host_reads(reads):
            _sample(d, case, _seed(0))
        saved[key] = reads[0]
    torch.save(saved, os.path.join(work, "mdm_base.pt"))
    return []


# ---------------------------------------------------------------- role patched


def _err(a: torch.Tensor, want: torch.Tensor) -> float:
    """max |a - want| / max(1, |want|) (NaN if the shapes differ)."""
    if tuple(a.shape) != tuple(want.shape):
        return float("nan")
    a, want = a.double(), want.double()
    return float(((a - want).abs() / want.abs().clamp(min=1.0)).max())


def _diff(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| exactly (0 iff bit-identical; NaN if shapes differ or a NaN appears)."""
    if tuple(a.shape) != tuple(b.shape) or a.dtype != b.dtype:
        return float("nan")
    return float((a.double() - b.double()).abs().max())


def _reference(case: Dict[str, Any], seed: int) -> torch.Tensor:
    """verify.reference.sample for the case with SPG on (float64)."""
    from verify import reference as ref
    from verify.mocks import make_mask

    scale, kernel, start, stop = SETTINGS[tuple(case["flags"])]
    if case["kind"] == "respaced":
        betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 20))
    else:
        betas, tmap = ref.betas_for("cosine", STEPS), None
    model, _ = _model(case)
    torch.manual_seed(seed)
    return ref.sample(
        model,
        SHAPE,
        betas,
        tmap,
        method=case["loop"],
        var="small",
        pred="eps" if case["kind"] == "eps" else "x0",
        model_kwargs=_kwargs(case),
        spg=dict(
            scale=scale,
            kernel=kernel,
            start=start,
            stop=stop,
            dim=-1,
            mask=make_mask(LENGTHS, T),
        ),
    )


def _expected_calls(case: Dict[str, Any], diffusion, spg_on: bool) -> Dict[int, int]:
    """Model calls per original timestep: 1 (2 with CFG) per step, twice that on guided steps."""
    from verify import reference as ref

    _, _, start, stop = SETTINGS[tuple(case["flags"])]
    n = diffusion.num_timesteps
    tmap = getattr(diffusion, "timestep_map", list(range(n)))
    k = 2 if case.get("cfg") else 1
    return {
        int(tmap[n - 1 - i]): k
        * (1 + int(spg_on and ref.guided_step(i, n, start, stop)))
        for i in range(n)
    }


def _calls_err(log: List[Tuple[int, bool]], want: Dict[int, int]) -> int:
    """sum over timesteps of |calls seen - calls wanted|."""
    seen = {}  # type: Dict[int, int]
    for ts, _ in log:
        seen[ts] = seen.get(ts, 0) + 1
    return sum(abs(seen.get(t, 0) - want.get(t, 0)) for t in set(seen) | set(want))


def _no_grad_err(log: List[Tuple[int, bool]], want: Dict[int, int]) -> int:
    """With cond_fn_with_grad: per guided step the main call has grad, the weak call none; violations."""
    bad = 0
    by_t = {}  # type: Dict[int, List[bool]]
    for ts, g in log:
        by_t.setdefault(ts, []).append(g)
    for t, grads in by_t.items():
        expect = [True] + [False] * (want.get(t, 1) - 1)
        bad += int(grads != expect)
    return bad


def _patched(tree: str, work: str, model_path: str) -> List[Row]:
    """Compare the patched MDM with the unpatched run, the adapter and the reference; check the CLI."""
    import spg_core

    base = torch.load(os.path.join(work, "mdm_base.pt"))
    rows = [_vendored_row(tree, spg_core)]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = no_grad = 0.0
    f64 = {"ddpm": [0.0, []], "ddim": [0.0, []]}  # type: Dict[str, List[Any]]
    f32 = {True: [0.0, []], False: [0.0, []]}  # type: Dict[bool, List[Any]]
    for i, case in enumerate(CASES):
        got = base[case["name"]]
        d_off = _diffusion(case, model_path, [])
        off, off_log = _sample(d_off, case, _seed(i))
        off_log = _steps(off_log)
        off_diff = max(off_diff, _diff(off, got["off"][0]))
        off_calls += abs(len(off_log) - len(got["off"][1]))
        off_calls += _calls_err(off_log, _expected_calls(case, d_off, False))

        d_on = _diffusion(case, model_path, case["flags"])
        on, on_log = _sample(d_on, case, _seed(i))
        on_log = _steps(on_log)
        want = _expected_calls(case, d_on, True)
        on_calls += _calls_err(on_log, want)
        adapter_diff = max(adapter_diff, _diff(on, got["adapter"][0]))
        adapter_calls += abs(len(on_log) - len(got["adapter"][1]))
        if case.get("grad"):
            no_grad += _no_grad_err(on_log, want)
            no_grad += _no_grad_err(got["adapter"][1], want)
        with _float64():
            on64, _ = _sample(d_on, case, _seed(i))

        ref = _reference(case, _seed(i))
        for acc, err in (
            (f64[case["loop"]], _err(on64, ref)),
            (f32[_plain(case)], _err(on, ref)),
        ):
            acc[0] = max(acc[0], err)
            acc[1].append(case["name"])

    n = len(CASES)
    rows += [
        Row("SPG off: patched loops bit-identical to unpatched", n, off_diff, 0.0),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    for loop, fn in (("ddpm", "p_sample_loop"), ("ddim", "ddim_sample_loop")):
        err, names = f64[loop]
        rows.append(
            Row(
                "SPG on: %s (float64 run) vs reference" % fn,
                len(names),
                err,
                F64_TOL,
            )
        )
    for plain, what, tol in (
        (True, "x0, no CFG", LOOP_TOL),
        (False, "CFG/eps/respaced", LOOP_TOL_AMPLIFIED),
    ):
        err, names = f32[plain]
        rows.append(
            Row(
                "SPG on: loops (float32) vs reference, %s" % what,
                len(names),
                err,
                tol,
            )
        )
    rows += [
        Row("SPG on: +1 model call per guided step, 0 unguided", n, on_calls, 0.0),
        Row("SPG on: weak call under no_grad (with_grad loop)", 2, no_grad, 0.0),
        Row("adapter on unpatched == patched (bit-identical)", n, adapter_diff, 0.0),
        Row("adapter on unpatched: same model calls as patched", n, adapter_calls, 0.0),
        _host_read_row(base, model_path),
    ]
    rows += _cli_rows(work, model_path)
    return rows


def _plain(case: Dict[str, Any]) -> bool:
    """x0 prediction, no CFG, no respacing: the cases whose float32 rounding is not amplified."""
    return case["kind"] == "args" and not case.get("cfg")


@contextlib.contextmanager
def _float64():
    """Run MDM's sampling in float64 with the same random numbers (float32 draws, widened).

    MDM pins float32 in two places only: ``_extract_into_tensor`` casts its coefficients with
    ``.float()``, and ``torch.randn``/``randn_like`` draw in the sample's dtype. Inside the block
    the first keeps float64 (the same function without the cast), the draws are made in
    float32 and widened (what the reference does), and the default dtype is float64 (x_T).
    Draws with an explicit generator (the mock's weights) are left alone.
    """
    from diffusion import gaussian_diffusion as gd

    extract, randn, randn_like = gd._extract_into_tensor, torch.randn, torch.randn_like
    dtype = torch.get_default_dtype()

    def extract64(arr, timesteps, broadcast_shape):
        res = torch.from_numpy(arr).to(device=timesteps.device)[timesteps]
        while len(res.shape) < len(broadcast_shape):
            res = res[..., None]
        return res.expand(broadcast_shape)

    def randn32(*size, **kw):
        if kw.get("generator") is not None:
            return randn(*size, **kw)
        want = kw.pop("dtype", None) or torch.get_default_dtype()
        return randn(*size, dtype=torch.float32, **kw).to(want)

    def randn_like32(x, **kw):
        return randn(x.shape, dtype=torch.float32, device=x.device).to(x.dtype)

    gd._extract_into_tensor, torch.randn, torch.randn_like = (
        extract64,
        randn32,
        randn_like32,
    )
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        gd._extract_into_tensor, torch.randn, torch.randn_like = (
            extract,
            randn,
            randn_like,
        )
        torch.set_default_dtype(dtype)


def _vendored_row(tree: str, spg_core) -> Row:
    """The patched tree's spg_core.py is the project's, and the one the patched code imports."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    with open(os.path.join(tree, "spg_core.py"), "rb") as f:
        a = f.read()
    with open(os.path.join(root, "spg_core.py"), "rb") as f:
        b = f.read()
    used = os.path.realpath(spg_core.__file__) == os.path.realpath(
        os.path.join(tree, "spg_core.py")
    )
    return Row(
        "patched tree imports its spg_core.py == project's",
        1,
        float(a != b or not used),
        0.0,
    )


def _host_read_row(base: Dict[str, Any], model_path: str) -> Row:
    """Host reads of tensors in one loop: patched with SPG on at the default interval == unpatched."""
    reads = [0]
    case = CASES[0]
    d = _diffusion(case, model_path, case["flags"])
    with _count_host_reads(reads):
        _sample(d, case, _seed(0))
    err = abs(reads[0] - base["host_reads_off"])
    err += abs(base["host_reads_adapter"] - base["host_reads_off"])
    return Row(
        "SPG on, default interval: no extra host read (patch, adapter)", 2, err, 0.0
    )


# ---------------------------------------------------------------- CLI


def _settings_of(obj) -> Tuple[Any, ...]:
    return (obj.spg_scale, obj.spg_kernel, obj.spg_start, obj.spg_stop)


def _cli_rows(work: str, model_path: str) -> List[Row]:
    """Flags through MDM's parser_util into create_gaussian_diffusion; bad values; absent = off."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    good = [
        ("generate_args", [], (0.0, 5, 0.0, 1.0)),
        ("generate_args", PRESET, (0.3, 5, 0.0, 1.0)),
        (
            "generate_args",
            ["--spg_preset", "mdm-kit", "--spg_kernel", "3"],
            (0.1, 3, 0.0, 1.0),
        ),
        (
            "generate_args",
            ["--spg_preset", "mdm-kit", "--spg_scale", "0"],
            (0.0, 7, 0.0, 1.0),
        ),
        ("generate_args", INTERVAL, (0.5, 7, 0.2, 0.6)),
        ("evaluation_parser", [], (0.0, 5, 0.0, 1.0)),
        ("evaluation_parser", PRESET + ["--guidance_param", "2.5"], (0.3, 5, 0.0, 1.0)),
        (
            "evaluation_parser",
            ["--spg_scale", "0.25", "--spg_stop", "0.5"],
            (0.25, 5, 0.0, 0.5),
        ),
        ("edit_args", ["--spg_preset", "mdm-a2m"], (0.2, 3, 0.0, 1.0)),
    ]
    bad_good = 0
    for parser, flags, want in good:
        try:
            args = _parse(parser, model_path, flags)
            d = create_gaussian_diffusion(args)
            ok = (
                _settings_of(args) == want
                and _settings_of(d) == want
                and d.num_timesteps == STEPS
            )
        except BaseException as e:  # SystemExit too
            sys.stderr.write("%s %s: %r\n" % (parser, flags, e))
            ok = False
        if not ok:
            sys.stderr.write("flags %s %s did not give %s\n" % (parser, flags, want))
        bad_good += int(not ok)

    bad = [
        ("generate_args", ["--spg_kernel", "4"], "--spg_kernel"),
        ("generate_args", ["--spg_stop", "-0.5"], "--spg_stop"),
        (
            "evaluation_parser",
            ["--spg_start", "0.8", "--spg_stop", "0.3"],
            "--spg_start",
        ),
        ("generate_args", ["--spg_scale", "nan"], "--spg_scale"),
        ("evaluation_parser", ["--spg_kernel", "0"], "--spg_kernel"),
        ("evaluation_parser", ["--spg_kernel", "4.5"], "--spg_kernel"),
        ("generate_args", ["--spg_preset", "nope"], "--spg_preset"),
        ("edit_args", ["--spg_start", "1.5"], "--spg_start"),
    ]
    bad_err = 0
    for parser, flags, name in bad:
        err = io.StringIO()
        code = None
        try:
            with contextlib.redirect_stderr(err):
                _parse(parser, model_path, flags)
        except SystemExit as e:
            code = e.code
        ok = code == 2 and name in err.getvalue()
        if not ok:
            sys.stderr.write(
                "bad flags %s %s: exit %r, %r\n" % (parser, flags, code, err.getvalue())
            )
        bad_err += int(not ok)

    # Absent settings: training args, an old args.json loaded as a namespace.
    absent = 0
    with _argv(["train", "--save_dir", os.path.join(work, "train")]):
        train = parser_util.train_args()
    with open(os.path.join(os.path.dirname(model_path), "args.json")) as f:
        old = argparse_namespace(json.load(f))
    for args in (train, old):
        absent += int(
            _settings_of(create_gaussian_diffusion(args)) != (0.0, 5, 0.0, 1.0)
        )

    # Bad keyword arguments of the patched GaussianDiffusion name the argument.
    kw_err = 0
    for kw, name in (
        (dict(spg_kernel=4), "spg_kernel"),
        (dict(spg_stop=1.5), "spg_stop"),
        (dict(spg_scale=float("inf")), "spg_scale"),
        (dict(spg_start=0.7, spg_stop=0.2), "spg_start"),
    ):
        try:
            _diffusion_kw(kw)
            kw_err += 1
        except ValueError as e:
            kw_err += int(name not in str(e))
    return [
        Row(
            "flags parse (generate/evaluation/edit) and reach the diffusion",
            len(good),
            bad_good,
            0.0,
        ),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0),
        Row("bad spg_* kwargs: ValueError naming the argument", 4, kw_err, 0.0),
    ]


def argparse_namespace(d: Dict[str, Any]):
    """An argparse.Namespace of a dict (an old args.json)."""
    import argparse

    return argparse.Namespace(**d)


def _diffusion_kw(kw: Dict[str, Any]):
    """MDM's SpacedDiffusion (50-step cosine, x0) with extra keyword arguments."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps

    return SpacedDiffusion(
        use_timesteps=space_timesteps(STEPS, [STEPS]),
        betas=gd.get_named_beta_schedule("cosine", STEPS),
        model_mean_type=gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        **kw,
    )
