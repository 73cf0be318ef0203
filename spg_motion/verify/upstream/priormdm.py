"""PriorMDM's harness file: plain, DoubleTake, ComMDM, control loops for ``contract``.

MockDenoiser (263 features, x0 as PriorMDM hard-codes), 50-step cosine ``args.json``
models through PriorMDM's parsers. Plain ``[4, 263, 1, 196]`` loops (lengths 196, 120,
61, 40, text; DDPM / DDIM, CFG, an interval, ``cond_fn_with_grad``, eps, 1000 -> 50
respaced): whole-loop reference. DoubleTake (``double_take_arb_len``, CFG 2.5; y as
``sample/double_take.py`` and the evaluation's loader build it), ComMDM
(``predict_two_person``, ``[3, 263, 1, 41]``, a mock reading ``y['other_motion']``;
text, and prefix unconditioned), fine-tuned control (PriorMDM's masks, CFG,
``ModelBlender``): every step vs ``reference.spg`` on its inputs (``_step_check``).
Stand-ins only for clip, smplx (scipy, einops): never called.
"""

import collections
import contextlib
import os
from typing import Any, Dict, List, Optional

import numpy as np
import torch

from spg_motion.verify import reference as ref
from spg_motion.verify.mocks import make_mask
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, methods, stubs

B, NFEATS, STEPS, T, MOCK_SEED = 4, 263, 50, 196, 13
SHAPE, LENGTHS = (B, NFEATS, 1, T), [196, 120, 61, 40]
TEXTS = ["a person " + w for w in ("walks forward", "jumps", "waves", "sits down")]
CFG_SCALE = [2.5, 1.5, 1.0, 4.0]  # per-sample y['scale'] in the plain CFG cases
# DoubleTake: handshake 10, blend 5 (minimum length 2*10 + 2*5 + 10 = 40); 2nd take: 20
DT_FLAGS = "--handshake_size 10 --blend_len 5 --skip_steps_double_take 20"
DT_H, DT_SKIP = 10, 20
DT_LENGTHS = [60, 50, 45, 55]  # sample/double_take.py: y['mask'] ones [B,1,1,196]
DT_EVAL_RAW = [70, 30, 55, 70]  # the loader's lengths (y['mask'] built from these) ...
DT_EVAL = [70, 40, 55, 70]  # ... clamped to DoubleTake's minimum 40 before sampling
# ComMDM: 40 frames after the canonical one; prefix lengths count the canonical frame
PAIR_B, PAIR_T, PAIR_LENGTHS, PAIR_PREFIX = 3, 40, [41, 33, 41], 11
PAIR_SHAPE = (PAIR_B, NFEATS, 1, PAIR_T + 1)
# Errors: max |a - b| / max(1, |b|). Whole loops vs the float64 reference (50 steps),
# float32: x0 without CFG; with CFG up to 4, eps at the first cosine step (x0 up to
# ~300) or 1000 steps respaced, rounding is amplified as for MDM (float64 rows: F64_TOL)
LOOP_TOL, LOOP_TOL_AMPLIFIED = 1e-4, 3e-2
# one step vs reference.spg on its own inputs: float64 run; float32 (a step's rounding,
# main and weak call, times 1 + 2 * 2.5 under CFG 2.5: <= 7e-6)
STEP_F64_TOL, STEP_TOL = 1e-9, 3e-5
PRESET, OWN = "--spg_preset mdm-humanml3d", "--spg_scale 0.4 --spg_kernel 3"
INTERVAL = "--spg_scale 0.5 --spg_kernel 7 --spg_start 0.2 --spg_stop 0.6"
SETTINGS = {PRESET: (0.3, 5), INTERVAL: (0.5, 7, 0.2, 0.6), OWN: (0.4, 3)}
# args.json of the models: plain; ComMDM text / prefix; two fine-tuned control
MODELS = dict(single={}, multi_text=dict(multi_train_mode="text"))
MODELS["multi_prefix"] = dict(multi_train_mode="prefix")
MODELS["control"] = dict(inpainting_mask="root_horizontal", filter_noise=True)
MODELS["control2"] = dict(inpainting_mask="right_foot", filter_noise=True)
# ComMDM's mode -> its script's parser and model (else generate_args, single)
PARSERS = dict(text=("generate_multi_args", "multi_text"))
PARSERS["prefix"] = ("edit_multi_args", "multi_prefix")


def _spg(name: str, kind: str, flags: str, cfg=False, grad=False, **x) -> contract.Case:
    """An SPG case; x: build ('eps', 'respaced'), eval, mode, mask, blend, filter."""
    extra = dict(kind=kind, flags=flags, **x)
    return contract.spg(name, *SETTINGS[flags], cfg=cfg, grad=grad, extra=extra)


CASES = [
    _spg("ddpm", "plain", PRESET),
    _spg("ddim", "plain", PRESET),
    _spg("ddpm+cfg", "plain", PRESET, cfg=True),
    _spg("ddpm interval", "plain", INTERVAL),
    _spg("ddim+cfg interval", "plain", INTERVAL, cfg=True),
    _spg("ddim with_grad", "plain", PRESET, grad=True),
    _spg("ddpm eps-pred", "plain", PRESET, build="eps"),
    _spg("ddim respaced", "plain", OWN, build="respaced"),
    _spg("doubletake", "doubletake", PRESET),
    _spg("doubletake eval", "doubletake", INTERVAL, eval=True),
    _spg("comMDM text", "pair", PRESET, mode="text"),
    _spg("comMDM prefix", "pair", OWN, mode="prefix"),
    _spg("control root", "control", PRESET, mask="root_horizontal"),
    _spg("control blend", "control", INTERVAL, mask="left_wrist,right_foot", blend=1),
    _spg("control no filter", "control", PRESET, mask="root_horizontal", filter=False),
]
MORE_HOST_READS = [8, 11, 12]  # DoubleTake, ComMDM prefix, control (besides CASES[0])
C, POSTERIOR = methods.Case, dict(spg_scale=0.3, spg_noise="posterior")
COMPARE = [
    C("icg ddpm", "icg", dict(icg_scale=0.5)),
    C("icg ddim+cfg", "icg", dict(icg_scale=1.0), cfg=True),
    C("sg ddpm (50 steps: dt 40 -> 2)", "sg", dict(sg_scale=0.3, sg_shift=40)),
    C("sg ddim with_grad", "sg", dict(sg_scale=0.3, sg_shift=20), grad=True),
    C("spg posterior ddpm+cfg", "spg_posterior", POSTERIOR, cfg=True),
]


def _x(case, key: str, default: Any = None) -> Any:
    """A field of the case's extra: kind ('plain'), loop (from the name), build, ..."""
    defaults = dict(kind="plain", loop="ddim" if "ddim" in case.name else "ddpm")
    return case.extra.get(key, defaults.get(key, default))


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """PriorMDM at tree for the shared rows (stubs; five models' args.json in work)."""
    common.setup(np_float=True)
    stubs.install("clip", "smplx", *stubs.missing("scipy", "einops"))
    from spg_motion.adapters.priormdm import enable_spg

    base = dict(diffusion_steps=STEPS, noise_schedule="cosine", sigma_small=True)
    base["batch_size"] = 64  # read by create_gaussian_diffusion
    models = {}
    for k, v in MODELS.items():
        folder = os.path.join(work, "%s-%s" % (k, role))
        models[k] = common.write_args_json(folder, "model000000000.pt", **base, **v)

    def steps(d):  # original timesteps in run order (DoubleTake: its second take again)
        run = list(d.timestep_map[::-1])
        again = run[DT_SKIP:] if getattr(d, "_double_take", False) else []
        return run + again, d.original_num_steps

    # two calls a step under CFG (DoubleTake and control always sample with it)
    calls = lambda case: 1 + int(case.cfg or _x(case, "kind") != "plain")  # noqa: E731
    guided = contract.guided(
        tree, enable_spg, old=lambda: common.old_args(models["single"])
    )
    up = contract.Upstream(
        name="priormdm",
        cases=CASES,
        compare=COMPARE,
        diffusion=lambda case, s: _diffusion(case, s, models),
        sample=lambda d, case, seed: _sample(d, case, seed, models["single"]),
        reference=_reference,
        groups=_groups,
        compare_tol=LOOP_TOL_AMPLIFIED,
        cli=lambda: _cli_rows(work, models),
        compare_cli=lambda: _compare_cli(work, models["single"]),
        extra=lambda role, saved: _extra(up, role, saved),
        seed=lambda i: 2000 + i,
        **dict(guided, calls_per_step=calls, steps=steps),
    )
    return up


child = contract.child(make)


def _groups(case):
    """float64 rows per plain loop; float32: x0 without CFG, or CFG/eps/respaced."""
    if _x(case, "kind") != "plain":
        return None, None, 0.0  # every step against reference.spg instead (extra rows)
    fn = "p_sample_loop" if _x(case, "loop") == "ddpm" else "ddim_sample_loop"
    if _x(case, "build") is None and not case.cfg:
        return fn, "x0, no CFG", LOOP_TOL
    return fn, "CFG/eps/respaced", LOOP_TOL_AMPLIFIED


def _diffusion(case, settings: Optional[Dict[str, Any]], models: Dict[str, str]):
    """The case's diffusion: flags through PriorMDM's parsers, or a SpacedDiffusion."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.inpainting_gaussian_diffusion import InpaintingGaussianDiffusion
    from diffusion.respace import SpacedDiffusion
    from utils.model_util import create_gaussian_diffusion

    kind, build = _x(case, "kind"), _x(case, "build")
    if build is not None:  # SPG's cases: eps, or 1000 steps respaced to 50
        n, spacing = (STEPS, [STEPS]) if build == "eps" else (1000, "ddim%d" % STEPS)
        d = common.spaced_x0(n, spacing, **(settings or {}))
        if build == "eps":  # (GaussianDiffusion.__init__ only stores it)
            d.model_mean_type = gd.ModelMeanType.EPSILON
        return d
    flags = [] if settings is None else _x(case, "flags") or methods.flags(settings)
    flags = flags.split() if isinstance(flags, str) else flags
    if kind == "control":
        flags = flags + ["--inpainting_mask", _x(case, "mask")]
        args = common.parse("edit_inpainting_args", models["control"], flags)[0]
        args.filter_noise = _x(case, "filter", True)  # False: as --no_filter_noise
        cls = InpaintingGaussianDiffusion if args.filter_noise else SpacedDiffusion
        return create_gaussian_diffusion(args, cls)
    parser, model = PARSERS.get(_x(case, "mode"), ("generate_args", "single"))
    d = create_gaussian_diffusion(common.parse(parser, models[model], flags))
    d._double_take = kind == "doubletake"  # read by steps() only
    return d


class PairMock(common.LoggingMock):
    """LoggingMock also reading y['other_motion'] [B,263,1,T] (ComMDM's condition)."""

    def forward(self, x, timesteps, y=None):
        out = super().forward(x, timesteps, y)
        other = y["other_motion"].to(device=x.device, dtype=out.dtype)
        return out + 0.3 * torch.tanh(other.flip(-1) - x)


def _model(case):
    """(model to sample with, its logging mocks): PriorMDM's wrappers as its scripts."""
    from model.cfg_sampler import ClassifierFreeSampleModel, UnconditionedModel
    from model.model_blending import ModelBlender

    kind = _x(case, "kind")
    pred = "eps" if _x(case, "build") == "eps" else "x0"
    cls = PairMock if kind == "pair" else common.LoggingMock
    mock = cls(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED).eval()
    if case.method != "spg":  # the comparison cases: the text mock
        mock.cond_mode = "text"
    # ComMDM: the prefix script and eval_multi sample unconditioned; text: no CFG
    if kind == "pair" and _x(case, "mode") == "prefix":
        return UnconditionedModel(mock), [mock]
    # blend: two fine-tuned models, as load_model wraps them (guidance 0)
    if _x(case, "blend"):
        mocks = [mock, cls(NFEATS, layout="bcft", seed=MOCK_SEED + 1).eval()]
        return ModelBlender([UnconditionedModel(m) for m in mocks], [0.5, 0.5]), mocks
    cfg = case.cfg or kind in ("doubletake", "control")
    return (ClassifierFreeSampleModel(mock) if cfg else mock), [mock]


def _gt(seed: int, shape=PAIR_SHAPE) -> torch.Tensor:
    """A fixed 'dataset' motion for inpainting (own generator, no global draw)."""
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed))


def _kwargs(case) -> Dict[str, Any]:
    """model_kwargs as PriorMDM's scripts build them (y: mask [B,1,1,T], lengths...)."""
    from data_loaders.humanml_utils import get_inpainting_mask

    kind, mode = _x(case, "kind"), _x(case, "mode")
    if kind == "doubletake" and _x(case, "eval"):  # the loader's mask, lengths clamped
        y = dict(mask=make_mask(DT_EVAL_RAW, max(DT_EVAL_RAW)), lengths=DT_EVAL)
    elif kind == "doubletake":  # sample/double_take.py: y['mask'] all ones
        y = dict(mask=torch.ones(B, 1, 1, 196), lengths=DT_LENGTHS)
    elif mode == "text":  # ComMDM's text script: a collate of zeros(40)
        y = dict(mask=make_mask([PAIR_T] * PAIR_B, PAIR_T), lengths=[PAIR_T] * PAIR_B)
    elif mode == "prefix":
        y = dict(mask=make_mask(PAIR_LENGTHS, PAIR_T + 1), lengths=PAIR_LENGTHS)
    else:  # plain, control
        y = dict(mask=make_mask(LENGTHS, T), lengths=LENGTHS)
    y["lengths"] = torch.tensor(y["lengths"])
    y["text"] = TEXTS[: len(y["lengths"])]
    if kind == "doubletake":
        y.update(tokens=[""], scale=torch.ones(B) * 2.5)
    if kind == "plain" and case.cfg:
        y["scale"] = torch.tensor(CFG_SCALE)
    if mode == "prefix":
        gt0, gt1 = _gt(101), _gt(102)
        y.update(other_motion=gt1, inpainted_motion_multi=[gt0, gt1])
        y["inpainting_mask"] = torch.ones(PAIR_SHAPE, dtype=torch.bool)
        y["inpainting_mask"][..., PAIR_PREFIX:] = False
        return {"y": y, "init": (gt0.clone(), gt1.clone())}
    if kind != "control":
        return {"y": y}
    y["inpainted_motion"] = gt = _gt(103, SHAPE)
    mask = get_inpainting_mask(_x(case, "mask"), SHAPE)
    y["inpainting_mask"] = torch.tensor(mask).float()
    if not _x(case, "blend"):
        y["scale"] = torch.ones(B) * 2.5
    return {"y": y, "init": gt.clone()}


def _sample(d, case, seed: int, model_path: str):
    """One PriorMDM sampling run of the case: (sample, the call log of its mocks)."""
    from utils.sampling_utils import double_take_arb_len

    model, mocks = _model(case)
    kw, kind = _kwargs(case), _x(case, "kind")
    loop_kw = dict(clip_denoised=False, model_kwargs=kw, progress=False)
    torch.manual_seed(seed)
    if kind == "doubletake":  # fresh args: double_take_arb_len sets args.guidance_param
        args = common.parse("generate_args", model_path, DT_FLAGS)
        n = int(max(kw["y"]["lengths"]))
        out = double_take_arb_len(args, d, model, kw, n, eval_mode=True)[0][0]
    elif kind == "plain":
        loop = d.p_sample_loop if _x(case, "loop") == "ddpm" else d.ddim_sample_loop
        out = loop(model, SHAPE, cond_fn_with_grad=case.grad, **loop_kw)
    else:
        pair = dict(predict_two_person=True) if kind == "pair" else {}
        loop_kw.update(model_kwargs={"y": kw["y"]}, init_image=kw.get("init"), **pair)
        out = d.p_sample_loop(model, PAIR_SHAPE if pair else SHAPE, **loop_kw)
        out = torch.stack(list(out)) if pair else out
    return out.detach().clone(), [e for m in mocks for e in m.log]


def _reference(case, seed: int) -> torch.Tensor:
    """reference.sample of a plain case with its method on (float64)."""
    build, mask = _x(case, "build"), make_mask(LENGTHS, T)
    betas, tmap = ref.betas_for("cosine", STEPS), None
    if build == "respaced":
        betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 20))
    model, mocks = _model(case)
    kw = dict(method=_x(case, "loop"), var="small", model_kwargs=_kwargs(case))
    kw["pred"] = "eps" if build == "eps" else "x0"
    if case.method == "spg":
        s = common.settings_of(case.settings)
        kw["spg"] = dict(scale=s[0], kernel=s[1], start=s[2], stop=s[3], mask=mask)
    else:
        encode = mocks[0].encode_text
        kw.update(methods.reference_methods(case, STEPS, mask, encode=encode))
    torch.manual_seed(seed)
    return ref.sample(model, SHAPE, betas, tmap, **kw)


# ---------------------------------------------------------------- every step


def _smoothed(case, x: torch.Tensor) -> torch.Tensor:
    """The frames SPG must smooth (from the case, not from y): bool, broadcast to x."""
    b, n, lengths = x.shape[0], x.shape[-1], LENGTHS
    if _x(case, "kind") == "pair":  # frame 0 the canonical pose; prefix: with it
        m = make_mask([n] * b if _x(case, "mode") == "text" else PAIR_LENGTHS, n)
        m[..., 0] = False
        return m
    if _x(case, "kind") == "doubletake":
        lengths = DT_EVAL if _x(case, "eval") else DT_LENGTHS
        if b == len(lengths) - 1:  # second take: each transition spans two intervals
            lengths = [p + q - 3 * DT_H for p, q in zip(lengths, lengths[1:])]
    return make_mask(lengths, n)


def _step_check(up: contract.Upstream, i: int, f64: bool) -> collections.Counter:
    """CASES[i] sampled (float64 run or not), each p_mean_variance call checked against
    reference.spg on its inputs (then PriorMDM's inpainting overwrite); counts: max
    error, calls, inpainted entries != the given motion, inpainting calls, first-take
    handshakes not shared and their steps.
    """
    case = CASES[i]
    d = up.diffusion(case, case.settings)
    inner, acc = d.p_mean_variance, collections.Counter(err=0.0, calls=0)
    scale, kernel, start, stop = common.settings_of(case.settings)
    abar = np.cumprod(1.0 - np.asarray(ref.betas_for("cosine", STEPS)))
    kind, lengths = _x(case, "kind"), DT_EVAL if _x(case, "eval") else DT_LENGTHS
    # samplers keeping inpainted features noise-free (the weak call keeps them too)
    keeps = _x(case, "mode") == "prefix"
    keeps = _x(case, "filter", True) if kind == "control" else keeps

    def pmv(model, x, t, *args, **kwargs):
        rng, y = torch.get_rng_state(), kwargs["model_kwargs"]["y"]
        out = inner(model, x, t, *args, **kwargs)
        after, ti, x64 = torch.get_rng_state(), int(t[0]), x.detach().to(torch.float64)
        has_mask = "inpainting_mask" in y
        inpaint = has_mask and "inpainted_motion" in y
        keep = y["inpainting_mask"].to(torch.float64) if keeps and has_mask else None

        def denoise(x_tilde: torch.Tensor) -> torch.Tensor:
            if keep is not None:  # the noise-free features as the main call saw them
                x_tilde = x_tilde * (1.0 - keep) + x64 * keep
            return model(x_tilde, t, y=y)  # no respacing here: the model sees t

        torch.set_rng_state(rng)  # the reference draws the SPG noise the patch drew
        with torch.no_grad():
            want = model(x64, t, y=y).to(torch.float64)
            if ref.guided_step(STEPS - 1 - ti, STEPS, start, stop):
                ab, mask = float(abar[ti]), _smoothed(case, x)
                want = ref.spg(denoise, want, ab, scale, kernel, -1, mask)
            if inpaint:  # as PriorMDM: its (soft) mask as float32, 1 - mask in float32
                m = torch.ones_like(y["inpainting_mask"], dtype=torch.float)
                m = m * y["inpainting_mask"]
                want = want * (1 - m) + y["inpainted_motion"].to(torch.float64) * m
        torch.set_rng_state(after)
        acc["err"] = max(acc["err"], common.rel_err(out["pred_xstart"], want))
        acc["calls"] += 1
        if inpaint:
            hard = (torch.ones_like(x) * y["inpainting_mask"]) == 1
            got = out["pred_xstart"][hard]
            acc["overwritten"] += int((got != y["inpainted_motion"][hard]).sum())
            acc["inpaints"] += 1
        if kind == "doubletake" and len(x) == len(lengths) and ti != STEPS - 1:
            for j in range(1, len(lengths)):  # the first take after its first step
                a = x[j - 1, :, :, lengths[j - 1] - DT_H : lengths[j - 1]]
                acc["unshared"] += int(not torch.equal(a, x[j, :, :, :DT_H]))
            acc["handshake steps"] += 1
        return out

    d.p_mean_variance = pmv
    with common.float64_sampling() if f64 else contextlib.nullcontext():
        up.sample(d, case, up.seed(i))
    return acc


def _extra(up: contract.Upstream, role: str, saved: Dict[str, Any]) -> List[Row]:
    """Base: host reads of MORE_HOST_READS; patched: those, and every non-plain step."""

    def reads(how: str) -> int:  # how: on (patched), off, adapter
        n = 0
        for i in MORE_HOST_READS:
            case = CASES[i]
            d = up.diffusion(case, case.settings if how == "on" else None)
            d = up.adapter(d, case) if how == "adapter" else d
            n += up.host_reads(lambda: up.sample(d, case, up.seed(i)))
        return n

    if role == "base":
        saved["more_host_reads"] = reads("off"), reads("adapter")
        return []
    e64, e32, n = [], [], collections.Counter()  # float64 runs, float32 runs; sums
    for i, case in enumerate(CASES):
        for f64 in (True, False) if _x(case, "kind") != "plain" else ():
            acc = _step_check(up, i, f64)
            (e64 if f64 else e32).append(acc["err"] if acc["calls"] else float("nan"))
            n.update(acc)
            n["inpainted cases"] += int(not f64 and acc["inpaints"] > 0)
    (off, ad), on, nan = saved["more_host_reads"], reads("on"), float("nan")
    over = float(n["overwritten"]) if n["inpaints"] else nan
    unshared = float(n["unshared"]) if n["handshake steps"] else nan
    step = "SPG on, every step (%s): DoubleTake/two-person/control prediction == "
    step += "reference.spg on the step's inputs"
    ow = "SPG on: inpainting overwrites after SPG (inpainted features == given motion)"
    hs = "SPG on: DoubleTake handshakes still shared by neighbouring intervals"
    hr = "SPG on, default interval: no extra host read (patch, adapter), "
    hr += "DoubleTake/two-person/control"
    return [
        Row(step % "float64 run", len(e64), common.worst(*e64), STEP_F64_TOL),
        Row(step % "float32", len(e32), common.worst(*e32), STEP_TOL),
        Row(ow, n["inpainted cases"], over, 0.0),
        Row(hs, 2, unshared, 0.0),
        Row(hr, 2 * len(MORE_HOST_READS), abs(on - off) + abs(ad - off), 0.0),
    ]


# ---------------------------------------------------------------- CLI

DT_EVAL_FLAGS = PRESET + " --num_unfoldings 2 --eval_on transition"
# parser | model(s) | SPG flags | settings of the args and of every diffusion of them
GOOD = """
generate_args | single | | 0 5 0 1
generate_args | single | --spg_preset mdm-humanml3d %s | 0.3 5 0 1
generate_args | single | --spg_preset mdm-kit --spg_kernel 3 | 0.1 3 0 1
generate_args | single | --spg_preset mdm-kit --spg_scale 0 | 0 7 0 1
generate_multi_args | multi_text | %s | 0.5 7 0.2 0.6
edit_multi_args | multi_prefix | --spg_preset mdm-humanml3d | 0.3 5 0 1
edit_inpainting_args | control,control2 | --spg_scale 0.4 --spg_kernel 3 | 0.4 3 0 1
edit_args | single | --spg_scale 0.2 | 0.2 5 0 1
edit_double_take_args | single | --spg_preset mdm-humanml3d | 0.3 5 0 1
evaluation_double_take_parser | single | | 0 5 0 1
evaluation_double_take_parser | single | %s | 0.3 5 0 1
evaluation_multi_parser | multi_prefix | --spg_scale 0.25 --spg_stop 0.5 | 0.25 5 0 0.5
evaluation_inpainting_parser | control | %s | 0.5 7 0.2 0.6
evaluation_parser | single | --spg_preset mdm-humanml3d | 0.3 5 0 1
""" % (DT_FLAGS, INTERVAL, DT_EVAL_FLAGS, INTERVAL)
# parser | model | flags | the flag the parser error names
BAD = """
generate_args | single | --spg_kernel 4 | --spg_kernel
generate_args | single | --spg_stop -0.5 | --spg_stop
generate_multi_args | single | --spg_scale nan | --spg_scale
edit_multi_args | single | --spg_kernel 0 | --spg_kernel
edit_inpainting_args | control | --spg_kernel 4.5 | --spg_kernel
edit_double_take_args | single | --spg_preset nope | --spg_preset
evaluation_double_take_parser | single | --spg_start 0.8 --spg_stop 0.3 | --spg_start
evaluation_multi_parser | single | --spg_start 1.5 | --spg_start
evaluation_inpainting_parser | control | --spg_scale inf | --spg_scale
"""
NAMES = [("", ""), (PRESET, "_spg0.3_k5"), (INTERVAL, "_spg0.5_k7_from0.2_to0.6")]


def _cli_rows(work: str, models: Dict[str, str]) -> List[Row]:
    """Flags through parser_util to create_gaussian_diffusion; bad; absent; names."""
    from diffusion.inpainting_gaussian_diffusion import InpaintingGaussianDiffusion
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    def table(text: str):  # (parser, (model paths, flags), last field, models)
        for line in text.strip().splitlines():
            p, m, f, last = [s.strip() for s in line.split("|")]
            paths = ",".join(models[k] for k in m.split(","))
            yield p, (paths, f), last, m.count(",") + 1

    def good(args, want) -> bool:  # the inpainting parsers: a list, one args per model
        cls = [InpaintingGaussianDiffusion] if isinstance(args, list) else []
        args = args if cls else [args]
        ok = len(args) == want[1]
        for a in args:
            d = create_gaussian_diffusion(a, *cls)
            ok = ok and common.settings_of(a) == common.settings_of(d) == want[0]
            ok = ok and d.num_timesteps == STEPS
        return ok

    parse = lambda p, model_flags: common.parse(p, *model_flags)  # noqa: E731
    cases = [(p, mf, (tuple(map(float, w.split())), n)) for p, mf, w, n in table(GOOD)]
    good_err = common.flags_err(cases, parse, good)
    bad_err = common.bad_flags_err([c[:3] for c in table(BAD)], parse)
    # old args.json and PriorMDM's training args: plain, control, ComMDM
    single, train = models["single"], os.path.join(work, "train")
    absent = common.absent_err(train + "1", common.old_args(single))
    for i, fn in ((2, "train_inpainting_args"), (3, "train_multi_args")):
        argv = ["train", "--save_dir", train + str(i)]
        with common.argv(argv + ["--pretrained_path", single] * (i == 3)):
            args = getattr(parser_util, fn)()
        absent += common.settings_of(create_gaussian_diffusion(args)) != common.OFF
    make = lambda kw: common.spaced_x0(STEPS, [STEPS], **kw)  # noqa: E731
    name_err = int(parser_util.spg_name(common.old_args(single)) != "")
    for flags, want in NAMES:
        args = common.parse("evaluation_double_take_parser", single, flags)
        name_err += int(parser_util.spg_name(args) != want)
    parsers = "flags parse (generate, two-person, inpainting, edit, evaluation parsers)"
    absent_check = "absent SPG args (train, train_inpainting, train_multi args, "
    absent_check += "old args.json): off"
    kw_check = "bad spg_* kwargs: ValueError naming the argument"
    return [
        Row(parsers + " and reach the diffusion", 14, good_err, 0.0),
        Row("bad SPG flags: parser error naming the flag", 9, bad_err, 0.0),
        Row(absent_check, 4, absent, 0.0),
        Row(kw_check, 4, common.value_error_err(make, common.BAD_KWARGS), 0.0),
        Row("output/log names carry the settings (spg_name)", 4, name_err, 0.0),
    ]


def _compare_cli(work: str, model: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through PriorMDM's parsers."""
    g, sg = "generate_args", dict(sg_scale=0.3, sg_shift=40)
    good = [
        (g, "--icg_scale 0.5", dict(icg_scale=0.5)),
        ("generate_multi_args", "--sg_scale 0.3 --sg_shift 40", sg),
        ("evaluation_double_take_parser", PRESET + " --spg_noise posterior", POSTERIOR),
        (g, "--sg_preset mdm-a2m", sg),
    ]
    bad = [
        (g, PRESET + " --icg_scale 0.5", "--spg_scale and --icg_scale"),
        (g, "--icg_scale 0.5 --sg_preset mdm-a2m", "--icg_scale and --sg_scale"),
        (g, "--sg_scale 0.3", "--sg_shift"),
        (g, "--spg_noise pink", "--spg_noise"),
    ]
    return common.compare_cli_rows(work, model, good, bad)  # 50 steps: STEPS
