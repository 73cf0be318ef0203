"""MDM's harness file: its diffusion, loops, CFG wrapper and CLI for the shared rows (``contract``).

MockDenoiser (x0 or eps, ``[B, 263, 1, 196]``, lengths 196, 120, 61, 40 in ``y['mask']``), text
(A2M's ``y['action']`` in two comparison cases); the 50-step cosine schedule of an ``args.json``
through MDM's parser and ``create_gaussian_diffusion``, an eps and a 1000-to-50 respaced one;
with and without MDM's CFG wrapper (per-sample ``y['scale']``). Stand-ins: clip, smplx, joblib.
"""

import os
from typing import Any, Dict, List, Optional

import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, methods, stubs

B, NFEATS, T, STEPS = 4, 263, 196, 50
SHAPE = (B, NFEATS, 1, T)
LENGTHS = [196, 120, 61, 40]
TEXTS = ["a person " + w for w in ("walks forward", "jumps", "waves", "sits down")]
A2M_ACTIONS = [3, 0, 11, 7]
CFG_SCALE = [2.5, 1.5, 1.0, 4.0]  # per-sample y['scale'], as MDM's samplers set it
MOCK_SEED = 7
# Errors are max |a - b| / max(1, |b|) against the float64 reference after all 50 steps.
LOOP_TOL = 1e-4  # MDM's float32 loop, x0 prediction, no CFG
# ... where rounding is amplified: CFG scales up to 4 (main and weak call), eps (|x0| up to
# ~300 at the first cosine step), 1000 steps respaced (the float64 rows: F64_TOL).
LOOP_TOL_AMPLIFIED = 3e-2
PRESET = ["--spg_preset", "mdm-humanml3d"]  # scale 0.3, kernel 5
INTERVAL = ["--spg_scale", "0.5", "--spg_kernel", "7"]
INTERVAL += ["--spg_start", "0.2", "--spg_stop", "0.6"]
SETTINGS = {tuple(PRESET): (0.3, 5, 0.0, 1.0), tuple(INTERVAL): (0.5, 7, 0.2, 0.6)}


def _spg(name: str, loop: str, flags: List[str], kind: str = "args", **kw):
    """An SPG case; kind 'args' = MDM's generate_args on flags + create_gaussian_diffusion."""
    extra = dict(loop=loop, kind=kind, flags=flags)
    return contract.spg(name, *SETTINGS[tuple(flags)], extra=extra, **kw)


CASES = [
    _spg("ddpm", "ddpm", PRESET),
    _spg("ddim", "ddim", PRESET),
    _spg("ddpm+cfg", "ddpm", PRESET, cfg=True),
    _spg("ddim+cfg", "ddim", PRESET, cfg=True),
    _spg("ddpm interval", "ddpm", INTERVAL),
    _spg("ddim+cfg interval", "ddim", INTERVAL, cfg=True),
    # (p_sample_loop with cond_fn_with_grad=True raises TypeError at the pin: const_noise)
    _spg("ddim with_grad", "ddim", PRESET, grad=True),
    _spg("ddpm eps-pred", "ddpm", PRESET, kind="eps"),
    _spg("ddim respaced 1000->50", "ddim", PRESET, kind="respaced"),
]
C, ICG, ACTION = methods.Case, dict(icg_scale=0.5), dict(cond="action")
SAG, SG = dict(spg_scale=0.3, spg_noise="posterior"), dict(sg_scale=0.3, sg_shift=40)
SG5, RESPACED = dict(SG, sg_scale=0.5), dict(kind="respaced")
COMPARE = [
    C("icg text ddpm", "icg", ICG),
    C("icg text ddim+cfg", "icg", dict(icg_scale=1.0), cfg=True),
    C("icg action ddpm", "icg", ICG, extra=ACTION),
    C("icg action ddpm+cfg", "icg", ICG, cfg=True, extra=ACTION),
    C("sg ddpm (50 steps: dt 40 -> 2)", "sg", SG),
    C("sg ddim+cfg", "sg", dict(sg_scale=0.3, sg_shift=20), cfg=True),
    C("sg ddim with_grad", "sg", SG, grad=True),
    C("sg ddim respaced 1000->50 (dt in original steps)", "sg", SG5, extra=RESPACED),
    C("spg posterior noise ddpm", "spg_posterior", SAG),
    C("spg posterior noise ddim+cfg", "spg_posterior", SAG, cfg=True),
]


def _x(case, key: str, default: Any = None) -> Any:
    """A field of the case's extra: loop (default from the name), kind ('args'), cond ('text')."""
    defaults = dict(loop="ddim" if "ddim" in case.name else "ddpm", kind="args")
    return case.extra.get(key, defaults.get(key, default))


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """MDM at tree for the shared rows (stubs installed, an args.json of a 50-step model in work)."""
    common.setup()
    stubs.install("clip", "smplx", "joblib", *stubs.missing("scipy"))
    from spg_motion.adapters.guided_diffusion import enable_spg

    args = dict(diffusion_steps=STEPS, noise_schedule="cosine", sigma_small=True)
    folder = os.path.join(work, "model-" + role)
    model_path = common.write_args_json(folder, "model000000000.pt", **args)
    return contract.Upstream(
        name="mdm",
        cases=CASES,
        compare=COMPARE,
        diffusion=lambda case, s: _diffusion(case, s, model_path),
        sample=_sample,
        reference=_reference,
        groups=_groups,
        compare_tol=LOOP_TOL_AMPLIFIED,
        cli=lambda: _cli_rows(work, model_path),
        compare_cli=lambda: _compare_cli(work, model_path)
        + methods.reproduce_rows("mdm", lambda p, f: common.parse(p, model_path, f)),
        **contract.guided(tree, enable_spg, old=lambda: common.old_args(model_path)),
    )


child = contract.child(make)


def _groups(case):
    """float64 rows per loop; float32: x0 without CFG, or CFG/eps/respaced (amplified rounding)."""
    fn = "p_sample_loop" if _x(case, "loop") == "ddpm" else "ddim_sample_loop"
    if _x(case, "kind") == "args" and not case.cfg:
        return fn, "x0, no CFG", LOOP_TOL
    return fn, "CFG/eps/respaced", LOOP_TOL_AMPLIFIED


def _diffusion(case, settings: Optional[Dict[str, Any]], model_path: str):
    """The case's diffusion: kind 'args' through MDM's CLI, 'eps' / 'respaced' a SpacedDiffusion."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    if _x(case, "kind") == "args":
        # SPG's cases: their flags; the comparison methods': theirs (SPG's kernel 5)
        flags = []
        if settings is not None:
            flags = _x(case, "flags") or methods.flags(settings)
        return create_gaussian_diffusion(
            common.parse("generate_args", model_path, flags)
        )
    kw = {k: v for k, v in (settings or {}).items() if v is not None}
    eps = _x(case, "kind") == "eps"
    n, spacing = (STEPS, [STEPS]) if eps else (1000, "ddim%d" % STEPS)
    return SpacedDiffusion(
        use_timesteps=space_timesteps(n, spacing),
        betas=gd.get_named_beta_schedule("cosine", n),
        model_mean_type=gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
        **kw,
    )


def _model(case):
    """(model to sample with, the inner logging mock): the mock, or MDM's CFG wrapper around it."""
    from utils.sampler_util import ClassifierFreeSampleModel

    pred = "eps" if _x(case, "kind") == "eps" else "x0"
    mock = common.LoggingMock(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED)
    if case.method != "spg":  # SPG's cases: the mock's own cond_mode, as before
        mock.cond_mode = _x(case, "cond", "text")
    mock.eval()
    return (ClassifierFreeSampleModel(mock) if case.cfg else mock), mock


def _kwargs(case) -> Dict[str, Any]:
    """model_kwargs as MDM's collate builds them: y with mask [B,1,1,T], lengths, text or action [B,1] (+ CFG scale)."""
    from spg_motion.verify.mocks import make_mask

    y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
    if _x(case, "cond", "text") == "action":
        y["action"] = torch.tensor(A2M_ACTIONS)[:, None]
    else:
        y["text"] = list(TEXTS)
    if case.cfg:
        y["scale"] = torch.tensor(CFG_SCALE)
    return {"y": y}


def _sample(diffusion, case, seed: int):
    """One MDM sampling loop of the case: (sample float32 [B,263,1,T], the mock's log)."""
    model, mock = _model(case)
    ddpm = _x(case, "loop") == "ddpm"
    loop = diffusion.p_sample_loop if ddpm else diffusion.ddim_sample_loop
    torch.manual_seed(seed)
    kw = dict(clip_denoised=False, model_kwargs=_kwargs(case), progress=False)
    out = loop(model, SHAPE, cond_fn_with_grad=case.grad, **kw)
    return out.detach().clone(), mock.log


def _reference(case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample of the case with its method on (float64)."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    original = 1000 if _x(case, "kind") == "respaced" else STEPS
    betas, tmap = ref.betas_for("cosine", original), None
    if original == 1000:
        betas, tmap = ref.respace(betas, range(0, 1000, 20))
    model, mock = _model(case)
    mask = make_mask(LENGTHS, T)
    if case.method == "spg":
        s = common.settings_of(case.settings)
        spg = dict(zip(("scale", "kernel", "start", "stop"), s), dim=-1, mask=mask)
        kw = dict(spg=spg)
    else:  # A2M's independent condition: a random action

        def random_action(kwargs):
            y = dict(kwargs["y"])
            y["action"] = torch.randint(mock.num_actions, tuple(y["action"].shape))
            return dict(kwargs, y=y)

        indep = random_action if _x(case, "cond") == "action" else None
        kw = methods.reference_methods(
            case, original, mask, encode=mock.encode_text, independent=indep
        )
    kw.update(method=_x(case, "loop"), var="small", model_kwargs=_kwargs(case))
    kw["pred"] = "eps" if _x(case, "kind") == "eps" else "x0"
    torch.manual_seed(seed)
    return ref.sample(model, SHAPE, betas, tmap, original_num_steps=original, **kw)


# ---------------------------------------------------------------- CLI


def _cli_rows(work: str, model_path: str) -> List[Row]:
    """Flags through MDM's parser_util into create_gaussian_diffusion; bad values; absent = off."""
    g, e, ed = "generate_args", "evaluation_parser", "edit_args"
    good = [
        (g, "", (0.0, 5, 0.0, 1.0)),
        (g, "--spg_preset mdm-humanml3d", (0.3, 5, 0.0, 1.0)),
        (g, "--spg_preset mdm-kit --spg_kernel 3", (0.1, 3, 0.0, 1.0)),
        (g, "--spg_preset mdm-kit --spg_scale 0", (0.0, 7, 0.0, 1.0)),
        (g, " ".join(INTERVAL), (0.5, 7, 0.2, 0.6)),
        (e, "", (0.0, 5, 0.0, 1.0)),
        (e, "--spg_preset mdm-humanml3d --guidance_param 2.5", (0.3, 5, 0.0, 1.0)),
        (e, "--spg_scale 0.25 --spg_stop 0.5", (0.25, 5, 0.0, 0.5)),
        (ed, "--spg_preset mdm-a2m", (0.2, 3, 0.0, 1.0)),
    ]
    bad = [
        (g, "--spg_kernel 4", "--spg_kernel"),
        (g, "--spg_stop -0.5", "--spg_stop"),
        (e, "--spg_start 0.8 --spg_stop 0.3", "--spg_start"),
        (g, "--spg_scale nan", "--spg_scale"),
        (e, "--spg_kernel 0", "--spg_kernel"),
        (e, "--spg_kernel 4.5", "--spg_kernel"),
        (g, "--spg_preset nope", "--spg_preset"),
        (ed, "--spg_start 1.5", "--spg_start"),
    ]
    absent = common.absent_err(os.path.join(work, "train"), common.old_args(model_path))
    check = "absent SPG args (train args, old args.json): off"
    make = lambda kw: common.spaced_x0(STEPS, [STEPS], **kw)  # noqa: E731
    absent = Row(check, 2, absent, 0.0)
    check = "flags parse (generate/evaluation/edit) and reach the diffusion"
    return common.spg_cli_rows(check, good, bad, model_path, STEPS, absent, make)


def _compare_cli(work: str, model_path: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through MDM's parsers (generate, evaluation, edit, unconstrained A2M)."""
    a2m = dict(dataset="humanact12", unconstrained=True, cond_mask_prob=0.0)
    folder = os.path.join(work, "model-unconstrained")
    unconstrained = common.write_args_json(
        folder, "model000000000.pt", diffusion_steps=STEPS, **a2m
    )
    g, e, ed, u = "generate_args", "evaluation_parser", "edit_args", "unconstrained"
    sg, pre = "--sg_scale 0.3 --sg_shift 40", "--spg_preset mdm-humanml3d"
    good = [
        (g, "--icg_scale 0.5", dict(icg_scale=0.5)),
        (g, sg, dict(sg_scale=0.3, sg_shift=40)),
        (g, "--sg_preset mdm-a2m", dict(sg_scale=0.3, sg_shift=40)),
        (e, "--icg_preset mdm-a2m", dict(icg_scale=0.5)),
        (e, "--icg_preset mdm-a2m --icg_scale 0.25", dict(icg_scale=0.25)),
        (e, pre + " --spg_noise posterior", dict(spg_noise="posterior")),
        (ed, "--sg_scale 1 --sg_shift 20", dict(sg_scale=1.0, sg_shift=20)),
        (g, pre, {}),
        (u, sg, dict(sg_scale=0.3, sg_shift=40)),
    ]
    bad = [
        (g, pre + " --icg_scale 0.5", "--spg_scale and --icg_scale"),
        (e, "--icg_scale 0.5 --sg_preset mdm-a2m", "--icg_scale and --sg_scale"),
        (g, "--sg_scale 0.3", "--sg_shift"),
        (g, "--sg_scale 0.3 --sg_shift 0", "--sg_shift"),
        (e, "--icg_scale nan", "--icg_scale"),
        (g, "--spg_noise pink", "--spg_noise"),
        (g, "--icg_preset nope", "--icg_preset"),
        (u, "--icg_scale 0.5", "--icg_scale"),
        (u, "--unconstrained_repetitions 0", "--unconstrained_repetitions"),
    ]

    def parse(parser, flags):
        if parser == "unconstrained":
            return common.parse("evaluation_parser", unconstrained, flags)
        return common.parse(parser, model_path, flags)

    rows = common.compare_cli_rows(work, model_path, good, bad, parse_flags=parse)
    # The unconstrained table's flags (eval/a2m/gru_eval.py) reach args, off by default.
    unc = [
        ("--unconstrained_repetitions 20 --precision_recall", (20, True)),
        ("--unconstrained_repetitions 1", (1, False)),
        ("", (1, False)),
    ]
    err = 0
    for flags, want in unc:
        args = parse("unconstrained", flags.split())
        err += int((args.unconstrained_repetitions, args.precision_recall) != want)
    check = "compare: unconstrained table flags (--unconstrained_repetitions, --precision_recall) reach args"
    return rows + [Row(check, len(unc), err, 0.0)]
