"""MDM child of the upstream harness: MDM's own sampling loops, CFG wrapper and CLI, unpatched vs patched.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``spg_motion.adapters.guided_diffusion.enable_spg``) on, and saves the results into WORK. Role
``patched`` samples with the patched code, compares with ``base`` and with the float64
``spg_motion.verify.reference`` sampler, and drives the patched CLI (``utils/parser_util``).

Setting: MockDenoiser (x0 or eps, 263 features, ``[B, 263, 1, 196]``), batch of 4 with
lengths 196, 120, 61, 40 (``y['mask']``), text condition; MDM's 50-step cosine schedule built
by ``create_gaussian_diffusion`` from an ``args.json`` of a 50-step model (plus an
eps-prediction and a 1000-to-50 respaced ``SpacedDiffusion``); with and without MDM's
``ClassifierFreeSampleModel`` (``utils/sampler_util.py``), per-sample ``y['scale']``.
Stand-ins only for clip, smplx, joblib (and scipy when it is not installed): imported by
MDM's modules, never called by the checks.
"""

import os
from typing import Any, Dict, Iterator, List, Sequence, Tuple

import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods, stubs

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
# MDM's loop run in float64 (see common.float64_sampling): only float64 rounding is left.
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
    common.setup()
    stubs.install("clip", "smplx", "joblib", *stubs.missing("scipy"))
    model_path = _write_args_json(work, role)
    return common.by_role(
        role,
        lambda: _base(tree, work, model_path),
        lambda: _patched(tree, work, model_path),
        lambda: methods.rows(_upstream(work, model_path), tree),
    )


# ---------------------------------------------------------------- MDM plumbing


def _write_args_json(work: str, role: str) -> str:
    """args.json of a 50-step cosine MDM (MDM's own option defaults otherwise); the model path."""
    return common.write_args_json(
        os.path.join(work, "model-" + role),
        "model000000000.pt",
        diffusion_steps=STEPS,
        noise_schedule="cosine",
        sigma_small=True,
    )


def _parse(parser: str, model_path: str, flags: Sequence[str]):
    """MDM's own parser function (generate_args, evaluation_parser, ...) on these flags."""
    return common.parse(parser, model_path, flags)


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


def _model(case: Dict[str, Any]):
    """(model to sample with, the inner logging mock): the mock, or MDM's CFG wrapper around it."""
    from utils.sampler_util import ClassifierFreeSampleModel

    pred = "eps" if case["kind"] == "eps" else "x0"
    mock = common.LoggingMock(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED)
    mock.eval()
    model = ClassifierFreeSampleModel(mock) if case.get("cfg") else mock
    return model, mock


def _kwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as MDM's collate builds them: y with mask [B,1,1,T], lengths, text (+ CFG scale)."""
    from spg_motion.verify.mocks import make_mask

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


def _seed(i: int) -> int:
    return 1000 + i


# ---------------------------------------------------------------- role base


def _base(tree: str, work: str, model_path: str) -> List[Row]:
    """Unpatched MDM: SPG off, and the adapter with SPG on; saved to WORK/mdm_base.pt."""
    from spg_motion.adapters.guided_diffusion import enable_spg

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
        saved[key] = common.host_reads(lambda: _sample(d, case, _seed(0)))
    common.save_base(work, "mdm", saved)
    return []


# ---------------------------------------------------------------- role patched


def _reference(case: Dict[str, Any], seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample for the case with SPG on (float64)."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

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
    _, _, start, stop = SETTINGS[tuple(case["flags"])]
    k = 2 if case.get("cfg") else 1
    return common.expected_calls(diffusion, start, stop, k, spg_on)


def _calls_err(log: List[Tuple[int, bool]], want: Dict[int, int]) -> int:
    """sum over timesteps of |calls seen - calls wanted|."""
    return common.calls_err([ts for ts, _ in log], want)


def _patched(tree: str, work: str, model_path: str) -> List[Row]:
    """Compare the patched MDM with the unpatched run, the adapter and the reference; check the CLI."""
    import spg_core

    base = common.load_base(work, "mdm")
    rows = [common.vendored_row(tree, spg_core)]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = no_grad = 0.0
    f64 = {"ddpm": [0.0, []], "ddim": [0.0, []]}  # type: Dict[str, List[Any]]
    f32 = {True: [0.0, []], False: [0.0, []]}  # type: Dict[bool, List[Any]]
    for i, case in enumerate(CASES):
        got = base[case["name"]]
        d_off = _diffusion(case, model_path, [])
        off, off_log = _sample(d_off, case, _seed(i))
        off_log = _steps(off_log)
        off_diff = max(off_diff, common.bit_diff(off, got["off"][0]))
        off_calls += abs(len(off_log) - len(got["off"][1]))
        off_calls += _calls_err(off_log, _expected_calls(case, d_off, False))

        d_on = _diffusion(case, model_path, case["flags"])
        on, on_log = _sample(d_on, case, _seed(i))
        on_log = _steps(on_log)
        want = _expected_calls(case, d_on, True)
        on_calls += _calls_err(on_log, want)
        adapter_diff = max(adapter_diff, common.bit_diff(on, got["adapter"][0]))
        adapter_calls += abs(len(on_log) - len(got["adapter"][1]))
        if case.get("grad"):
            no_grad += common.no_grad_err(on_log, want)
            no_grad += common.no_grad_err(got["adapter"][1], want)
        with common.float64_sampling():
            on64, _ = _sample(d_on, case, _seed(i))

        ref = _reference(case, _seed(i))
        for acc, err in (
            (f64[case["loop"]], common.rel_err(on64, ref)),
            (f32[_plain(case)], common.rel_err(on, ref)),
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


def _host_read_row(base: Dict[str, Any], model_path: str) -> Row:
    """Host reads of tensors in one loop: patched with SPG on at the default interval == unpatched."""
    case = CASES[0]
    d = _diffusion(case, model_path, case["flags"])
    return common.host_read_row(
        common.host_reads(lambda: _sample(d, case, _seed(0))), base
    )


# ---------------------------------------------------------------- CLI


def _cli_rows(work: str, model_path: str) -> List[Row]:
    """Flags through MDM's parser_util into create_gaussian_diffusion; bad values; absent = off."""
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
    bad_good = common.good_flags_err(good, model_path, STEPS)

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
    bad_err = common.bad_flags_err(bad, model_path)

    # Absent settings: training args, an old args.json loaded as a namespace.
    absent = common.absent_err(os.path.join(work, "train"), common.old_args(model_path))

    # Bad keyword arguments of the patched GaussianDiffusion name the argument.
    kw_err = common.value_error_err(
        lambda kw: common.spaced_x0(STEPS, [STEPS], **kw),
        [
            (dict(spg_kernel=4), "spg_kernel"),
            (dict(spg_stop=1.5), "spg_stop"),
            (dict(spg_scale=float("inf")), "spg_scale"),
            (dict(spg_start=0.7, spg_stop=0.2), "spg_start"),
        ],
    )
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


# ---------------------------------------------------------------- role compare (ICG, SG, SAG's noise)

A2M_ACTIONS = [3, 0, 11, 7]
COMPARE = [
    methods.Case("icg text ddpm", "icg", dict(icg_scale=0.5), extra=dict(loop="ddpm")),
    methods.Case("icg text ddim+cfg", "icg", dict(icg_scale=1.0), cfg=True),
    methods.Case(
        "icg action ddpm", "icg", dict(icg_scale=0.5), extra=dict(cond="action")
    ),
    methods.Case(
        "icg action ddpm+cfg",
        "icg",
        dict(icg_scale=0.5),
        cfg=True,
        extra=dict(cond="action"),
    ),
    methods.Case(
        "sg ddpm (50 steps: dt 40 -> 2)", "sg", dict(sg_scale=0.3, sg_shift=40)
    ),
    methods.Case("sg ddim+cfg", "sg", dict(sg_scale=0.3, sg_shift=20), cfg=True),
    methods.Case("sg ddim with_grad", "sg", dict(sg_scale=0.3, sg_shift=40), grad=True),
    methods.Case(
        "sg ddim respaced 1000->50 (dt in original steps)",
        "sg",
        dict(sg_scale=0.5, sg_shift=40),
        extra=dict(kind="respaced"),
    ),
    methods.Case(
        "spg posterior noise ddpm",
        "spg_posterior",
        dict(spg_scale=0.3, spg_noise="posterior"),
    ),
    methods.Case(
        "spg posterior noise ddim+cfg",
        "spg_posterior",
        dict(spg_scale=0.3, spg_noise="posterior"),
        cfg=True,
    ),
]


def _legacy(case: methods.Case) -> Dict[str, Any]:
    """A compare case as this harness's case dicts (loop, kind, cfg, grad, cond)."""
    loop = case.extra.get("loop") or ("ddim" if ("ddim" in case.name) else "ddpm")
    return dict(
        name=case.name,
        loop=loop,
        kind=case.extra.get("kind", "args"),
        cfg=case.cfg,
        grad=case.grad,
        cond=case.extra.get("cond", "text"),
    )


def _cdiffusion(case: methods.Case, settings, model_path: str):
    """The case's diffusion in the compare tree: MDM's CLI (kind 'args') or its SpacedDiffusion with kwargs."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    c = _legacy(case)
    if c["kind"] == "args":
        flags = methods.flags(settings or {})  # SPG's kernel: the preset's 5
        return create_gaussian_diffusion(_parse("generate_args", model_path, flags))
    kw = {k: v for k, v in (settings or {}).items() if v is not None}
    return SpacedDiffusion(
        use_timesteps=space_timesteps(1000, "ddim%d" % STEPS),
        betas=gd.get_named_beta_schedule("cosine", 1000),
        model_mean_type=gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
        **kw,
    )


def _cmodel(case: Dict[str, Any]):
    """(model, inner mock) of a compare case: the mock told its condition (text or action), maybe in CFG."""
    from utils.sampler_util import ClassifierFreeSampleModel

    mock = common.LoggingMock(NFEATS, pred="x0", layout="bcft", seed=MOCK_SEED)
    mock.cond_mode = case["cond"]
    mock.eval()
    return (ClassifierFreeSampleModel(mock) if case["cfg"] else mock), mock


def _ckwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs of a compare case: MDM's text y, or A2M's y['action'] [B, 1] instead of text."""
    kw = _kwargs(case)
    if case["cond"] == "action":
        del kw["y"]["text"]
        kw["y"]["action"] = torch.tensor(A2M_ACTIONS)[:, None]
    return kw


def _csample(diffusion, case: methods.Case, seed: int):
    """One MDM loop of a compare case: (sample, [(original timestep, grad enabled)] per model call)."""
    c = _legacy(case)
    model, mock = _cmodel(c)
    loop = (
        diffusion.p_sample_loop if c["loop"] == "ddpm" else diffusion.ddim_sample_loop
    )
    torch.manual_seed(seed)
    out = loop(
        model,
        SHAPE,
        clip_denoised=False,
        model_kwargs=_ckwargs(c),
        progress=False,
        cond_fn_with_grad=c["grad"],
    )
    return out.detach().clone(), _steps(mock.log)


def _creference(case: methods.Case, seed: int) -> torch.Tensor:
    """verify.reference.sample with the case's method (float64)."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    c = _legacy(case)
    if c["kind"] == "respaced":
        betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 20))
        original = 1000
    else:
        betas, tmap, original = ref.betas_for("cosine", STEPS), None, STEPS
    model, mock = _cmodel(c)
    independent = None
    if c["cond"] == "action":

        def independent(kwargs):
            y = dict(kwargs["y"])
            y["action"] = torch.randint(mock.num_actions, tuple(y["action"].shape))
            return dict(kwargs, y=y)

    kw = methods.reference_methods(
        case,
        original,
        make_mask(LENGTHS, T),
        encode=mock.encode_text,
        independent=independent,
    )
    torch.manual_seed(seed)
    return ref.sample(
        model,
        SHAPE,
        betas,
        tmap,
        method=c["loop"],
        var="small",
        pred="x0",
        model_kwargs=_ckwargs(c),
        original_num_steps=original,
        **kw,
    )


def _upstream(work: str, model_path: str) -> methods.Upstream:
    """MDM for the shared compare rows."""
    base = common.load_base(work, "mdm")

    def off_runs():
        out = []
        for i, case in enumerate(CASES):
            got, log = _sample(_diffusion(case, model_path, []), case, _seed(i))
            out.append((case["name"], got, _steps(log)))
        return out

    return methods.Upstream(
        name="mdm",
        cases=COMPARE,
        diffusion=lambda case, settings: _cdiffusion(case, settings, model_path),
        sample=_csample,
        reference=_creference,
        float64=common.float64_sampling,
        calls_per_step=lambda case: 2 if case.cfg else 1,
        steps=lambda d: (d.timestep_map[::-1], d.original_num_steps),
        f32_tol=LOOP_TOL_AMPLIFIED,
        off_runs=off_runs,
        base_off={c["name"]: base[c["name"]]["off"] for c in CASES},
        cli=lambda: _compare_cli(work, model_path)
        + methods.reproduce_rows(
            "mdm", lambda parser, flags: common.parse(parser, model_path, flags)
        ),
    )


def _compare_cli(work: str, model_path: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through MDM's parsers (generate, evaluation, edit)."""
    from utils.model_util import create_gaussian_diffusion

    unconstrained = common.write_args_json(
        os.path.join(work, "model-unconstrained"),
        "model000000000.pt",
        diffusion_steps=STEPS,
        dataset="humanact12",
        unconstrained=True,
        cond_mask_prob=0.0,
    )
    good = [
        ("generate_args", ["--icg_scale", "0.5"], dict(icg_scale=0.5)),
        (
            "generate_args",
            ["--sg_scale", "0.3", "--sg_shift", "40"],
            dict(sg_scale=0.3, sg_shift=40),
        ),
        ("generate_args", ["--sg_preset", "mdm-a2m"], dict(sg_scale=0.3, sg_shift=40)),
        ("evaluation_parser", ["--icg_preset", "mdm-a2m"], dict(icg_scale=0.5)),
        (
            "evaluation_parser",
            ["--icg_preset", "mdm-a2m", "--icg_scale", "0.25"],
            dict(icg_scale=0.25),
        ),
        (
            "evaluation_parser",
            PRESET + ["--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
        (
            "edit_args",
            ["--sg_scale", "1", "--sg_shift", "20"],
            dict(sg_scale=1.0, sg_shift=20),
        ),
        ("generate_args", PRESET, {}),
    ]
    bad = [
        (
            "generate_args",
            PRESET + ["--icg_scale", "0.5"],
            "--spg_scale and --icg_scale",
        ),
        (
            "evaluation_parser",
            ["--icg_scale", "0.5", "--sg_preset", "mdm-a2m"],
            "--icg_scale and --sg_scale",
        ),
        ("generate_args", ["--sg_scale", "0.3"], "--sg_shift"),
        ("generate_args", ["--sg_scale", "0.3", "--sg_shift", "0"], "--sg_shift"),
        ("evaluation_parser", ["--icg_scale", "nan"], "--icg_scale"),
        ("generate_args", ["--spg_noise", "pink"], "--spg_noise"),
        ("generate_args", ["--icg_preset", "nope"], "--icg_preset"),
    ]

    def parse(parser, flags):
        if parser == "unconstrained":
            return common.parse("evaluation_parser", unconstrained, flags)
        return common.parse(parser, model_path, flags)

    bad.append(("unconstrained", ["--icg_scale", "0.5"], "--icg_scale"))
    good.append(
        (
            "unconstrained",
            ["--sg_scale", "0.3", "--sg_shift", "40"],
            dict(sg_scale=0.3, sg_shift=40),
        )
    )
    bad.append(
        (
            "unconstrained",
            ["--unconstrained_repetitions", "0"],
            "--unconstrained_repetitions",
        )
    )
    with common.argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        from utils import parser_util

        train = parser_util.train_args()
    return methods.cli_rows(
        good,
        bad,
        parse,
        create_gaussian_diffusion,
        [train, common.old_args(model_path)],
        lambda kw: common.spaced_x0(STEPS, [STEPS], **kw),
    ) + [_unconstrained_flags_row(parse)]


def _unconstrained_flags_row(parse) -> Row:
    """The unconstrained table's flags (eval/a2m/gru_eval.py) reach args, off by default."""
    cases = [
        (["--unconstrained_repetitions", "20", "--precision_recall"], (20, True)),
        (["--unconstrained_repetitions", "1"], (1, False)),
        ([], (1, False)),
    ]
    bad = 0
    for flags, want in cases:
        args = parse("unconstrained", flags)
        bad += int((args.unconstrained_repetitions, args.precision_recall) != want)
    return Row(
        "compare: unconstrained table flags (--unconstrained_repetitions, --precision_recall) reach args",
        len(cases),
        bad,
        0.0,
    )
