"""PriorMDM: plain loops vs the reference; DoubleTake, ComMDM and control step by step.

A MockDenoiser (x0), 50-step args.json models, PriorMDM's parsers. Stubs: clip, smplx.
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
SHAPE, LENGTHS, CFG_SCALE = (B, NFEATS, 1, T), [196, 120, 61, 40], [2.5, 1.5, 1.0, 4.0]
TEXTS = ["a person " + w for w in ("walks forward", "jumps", "waves", "sits down")]
# DoubleTake: handshake 10, blend 5 (minimum length 2*10 + 2*5 + 10 = 40); 2nd take: 20
DT_FLAGS = "--handshake_size 10 --blend_len 5 --skip_steps_double_take 20"
DT_H, DT_SKIP, DT_LENGTHS = 10, 20, [60, 50, 45, 55]  # double_take.py: y['mask'] ones
# the evaluation loader's lengths (y['mask'] built from these), clamped to 40 to sample
DT_EVAL_RAW, DT_EVAL = [70, 30, 55, 70], [70, 40, 55, 70]
# ComMDM: 40 frames after the canonical one; prefix lengths count the canonical frame
PAIR_B, PAIR_T, PAIR_LENGTHS, PAIR_PREFIX = 3, 40, [41, 33, 41], 11
PAIR_SHAPE = (PAIR_B, NFEATS, 1, PAIR_T + 1)
# max |a - b| / max(1, |b|). Loops (float32 vs float64, 50 steps): x0 without CFG; CFG
# up to 4, eps (x0 up to ~300 at step 1), 1000 -> 50 amplify rounding as for MDM. A step
# vs reference.spg: float64 run; float32 (rounding times 1 + 2 * 2.5 at CFG 2.5: 7e-6)
LOOP_TOL, LOOP_TOL_AMPLIFIED, STEP_F64_TOL, STEP_TOL = 1e-4, 3e-2, 1e-9, 3e-5
PRESET, OWN = "--spg_preset mdm-humanml3d", "--spg_scale 0.4 --spg_kernel 3"
INTERVAL = "--spg_scale 0.5 --spg_kernel 7 --spg_start 0.2 --spg_stop 0.6"
SETTINGS = {PRESET: (0.3, 5), INTERVAL: (0.5, 7, 0.2, 0.6), OWN: (0.4, 3)}
# args.json of the models: plain; ComMDM text / prefix (multi_MODE); fine-tuned control
MODELS = {"multi_" + m: dict(multi_train_mode=m) for m in ("text", "prefix")}
MODELS["control"] = dict(inpainting_mask="root_horizontal", filter_noise=True)
MODELS.update(single={}, control2=dict(inpainting_mask="right_foot", filter_noise=True))


def _spg(name: str, kind: str, flags: str, cfg=False, grad=False, **x) -> contract.Case:
    """An SPG case (x: build, eval, mode, parser, mask, blend, filter) + its groups."""
    fn = "ddim_sample_loop" if "ddim" in name else "p_sample_loop"
    amp = ("CFG/eps/respaced", LOOP_TOL_AMPLIFIED)  # CFG up to 4, eps, respaced
    group = (fn,) + (amp if cfg or "build" in x else ("x0, no CFG", LOOP_TOL))
    x.update(kind=kind, flags=flags.split(), groups=group if kind == "plain" else None)
    return contract.spg(name, *SETTINGS[flags], cfg=cfg, grad=grad, extra=x)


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
    _spg("comMDM text", "pair", PRESET, mode="text", parser="generate_multi_args"),
    _spg("comMDM prefix", "pair", OWN, mode="prefix", parser="edit_multi_args"),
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
G, SG = "generate_args", dict(sg_scale=0.3, sg_shift=40)
C_GOOD = [  # (parser, comparison flags, settings) (on the plain model: 50 steps)
    (G, "--icg_scale 0.5", dict(icg_scale=0.5)),
    ("generate_multi_args", "--sg_scale 0.3 --sg_shift 40", SG),
    ("evaluation_double_take_parser", PRESET + " --spg_noise posterior", POSTERIOR),
    (G, "--sg_preset mdm-a2m", SG),
]
C_BAD = [  # (parser, flags, the flags the parser error names)
    (G, PRESET + " --icg_scale 0.5", "--spg_scale and --icg_scale"),
    (G, "--icg_scale 0.5 --sg_preset mdm-a2m", "--icg_scale and --sg_scale"),
    (G, "--sg_scale 0.3", "--sg_shift"),
    (G, "--spg_noise pink", "--spg_noise"),
]


def _x(case, key: str, default: Any = None) -> Any:
    """A field of the case's extra: kind ('plain'), loop (from the name), build, ..."""
    defaults = dict(kind="plain", loop="ddim" if "ddim" in case.name else "ddpm")
    return case.extra.get(key, defaults.get(key, default))


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """PriorMDM at tree for the rows (args.json models in work); 2 calls a step: CFG, blend."""
    common.setup(np_float=True)
    stubs.install("clip", "smplx", *stubs.missing("scipy", "einops"))
    from spg_motion.adapters.priormdm import enable_spg

    base = dict(diffusion_steps=STEPS, noise_schedule="cosine", sigma_small=True)
    models, base["batch_size"] = {}, 64  # batch_size: read by create_gaussian_diffusion
    for k, v in MODELS.items():
        folder = os.path.join(work, "%s-%s" % (k, role))
        models[k] = common.write_args_json(folder, "model000000000.pt", **base, **v)

    def steps(d):  # original timesteps in run order (DoubleTake: its second take again)
        run, again = list(d.timestep_map[::-1]), getattr(d, "_double_take", False)
        return run + run[DT_SKIP:] * again, d.original_num_steps

    single = models["single"]
    up = contract.guided(tree, enable_spg, old=lambda: common.old_args(single))
    # (DoubleTake, control: always CFG, or the blend's two models)
    up.update(calls_per_step=lambda c: 1 + int(c.cfg or _x(c, "kind") != "plain"))
    up.update(name="priormdm", cases=CASES, compare=COMPARE, steps=steps)
    up.update(groups=lambda c: c.extra["groups"], compare_tol=LOOP_TOL_AMPLIFIED)
    up.update(diffusion=lambda *a: _diffusion(*a, models))
    up.update(sample=lambda *a: _run(*a, models), cli=lambda: _cli_rows(work, models))
    up.update(reference=lambda *a: _run(None, *a, models), seed=lambda i: 2000 + i)
    up.update(compare_cli=lambda: common.compare_cli_rows(work, single, C_GOOD, C_BAD))
    up.update(extra=lambda role, saved: _extra(contract.Upstream(**up), role, saved))
    return contract.Upstream(**up)


child = contract.child(make)


def _diffusion(case, settings: Optional[Dict[str, Any]], models: Dict[str, str]):
    """The case's diffusion: flags through PriorMDM's parsers, or a SpacedDiffusion."""
    from diffusion.inpainting_gaussian_diffusion import InpaintingGaussianDiffusion
    from diffusion.respace import SpacedDiffusion
    from utils.model_util import create_gaussian_diffusion as create

    kind, build = _x(case, "kind"), _x(case, "build")
    if build is not None:  # SPG's cases: eps, or 1000 steps respaced to 50
        n, spacing = (STEPS, [STEPS]) if build == "eps" else (1000, "ddim%d" % STEPS)
        d = common.spaced_x0(n, spacing, **(settings or {}))
        if build == "eps":  # (GaussianDiffusion.__init__ only stores it)
            d.model_mean_type = type(d.model_mean_type).EPSILON
        return d
    flags = [] if settings is None else _x(case, "flags") or methods.flags(settings)
    if kind == "control":
        flags = flags + ["--inpainting_mask", _x(case, "mask")]
        args = common.parse("edit_inpainting_args", models["control"], flags)[0]
        args.filter_noise = _x(case, "filter", True)  # False: as --no_filter_noise
        cls = InpaintingGaussianDiffusion if args.filter_noise else SpacedDiffusion
        return create(args, cls)
    model = models["multi_" + _x(case, "mode") if kind == "pair" else "single"]
    d = create(common.parse(_x(case, "parser", "generate_args"), model, flags))
    d._double_take = kind == "doubletake"  # read by steps() only
    return d


class PairMock(common.LoggingMock):
    """LoggingMock also reading y['other_motion'] [B,263,1,T] (ComMDM's condition)."""

    def forward(self, x, timesteps, y=None):  # (the mock's output has x's dtype)
        other = y["other_motion"].to(device=x.device, dtype=x.dtype)
        return super().forward(x, timesteps, y) + 0.3 * torch.tanh(other.flip(-1) - x)


def _run(d, case, seed: int, models: Dict[str, str]):
    """The case as PriorMDM runs it: (sample, log); d None: the float64 reference."""
    from data_loaders.humanml_utils import get_inpainting_mask
    from model.cfg_sampler import ClassifierFreeSampleModel, UnconditionedModel
    from model.model_blending import ModelBlender
    from utils.sampling_utils import double_take_arb_len

    def gt(k: int, shape=PAIR_SHAPE):  # a fixed 'dataset' motion (no global draw)
        return torch.randn(shape, generator=torch.Generator().manual_seed(k))

    kind, mode, init = _x(case, "kind"), _x(case, "mode"), None
    pred = "eps" if _x(case, "build") == "eps" else "x0"
    cls = PairMock if kind == "pair" else common.LoggingMock
    mocks = [cls(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED).eval()]
    if case.method != "spg":  # the comparison cases: the text mock
        mocks[0].cond_mode = "text"
    model = mocks[0]  # ComMDM text: no CFG
    if mode == "prefix":  # ComMDM's prefix script, eval_multi: unconditioned
        model = UnconditionedModel(model)
    elif _x(case, "blend"):  # two fine-tuned models as load_model wraps them (no CFG)
        mocks.append(cls(NFEATS, layout="bcft", seed=MOCK_SEED + 1).eval())
        model = ModelBlender([UnconditionedModel(m) for m in mocks], [0.5, 0.5])
    elif case.cfg or kind in ("doubletake", "control"):
        model = ClassifierFreeSampleModel(model)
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
    y.update(lengths=torch.tensor(y["lengths"]), text=TEXTS[: len(y["lengths"])])
    if kind == "doubletake":
        y.update(tokens=[""], scale=torch.ones(B) * 2.5)
    if kind == "plain" and case.cfg:
        y["scale"] = torch.tensor(CFG_SCALE)
    if mode == "prefix":
        gt0, gt1 = gt(101), gt(102)
        y.update(other_motion=gt1, inpainted_motion_multi=[gt0, gt1])
        y["inpainting_mask"] = torch.ones(PAIR_SHAPE, dtype=torch.bool)
        y["inpainting_mask"][..., PAIR_PREFIX:] = False
        init = gt0.clone(), gt1.clone()
    if kind == "control":
        y["inpainted_motion"], mask = gt(103, SHAPE), _x(case, "mask")
        y["inpainting_mask"] = torch.tensor(get_inpainting_mask(mask, SHAPE)).float()
        if not _x(case, "blend"):
            y["scale"] = torch.ones(B) * 2.5
        init = y["inpainted_motion"].clone()
    kw = dict(clip_denoised=False, model_kwargs={"y": y}, progress=False)
    kw.update(init_image=init, cond_fn_with_grad=case.grad)  # (None, False: defaults)
    torch.manual_seed(seed)  # (no draws below before the loop's)
    if d is None:  # reference.sample of a plain case with its method on
        betas, tmap, mask = ref.betas_for("cosine", STEPS), None, make_mask(LENGTHS, T)
        if _x(case, "build") == "respaced":
            betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 20))
        kw = dict(method=_x(case, "loop"), var="small", pred=pred)
        if case.method == "spg":
            kw["spg"] = dict({k[4:]: v for k, v in case.settings.items()}, mask=mask)
        else:
            encode = mocks[0].encode_text
            kw.update(methods.reference_methods(case, STEPS, mask, encode=encode))
        return ref.sample(model, SHAPE, betas, tmap, model_kwargs={"y": y}, **kw)
    if kind == "doubletake":  # fresh args: double_take_arb_len sets args.guidance_param
        args = common.parse("generate_args", models["single"], DT_FLAGS)
        n = int(max(y["lengths"]))
        out = double_take_arb_len(args, d, model, {"y": y}, n, eval_mode=True)[0][0]
    else:  # plain, ComMDM (two persons, a tuple), control (from init)
        loop = d.p_sample_loop if _x(case, "loop") == "ddpm" else d.ddim_sample_loop
        pair = dict(predict_two_person=True) if kind == "pair" else {}
        out = loop(model, PAIR_SHAPE if pair else SHAPE, **kw, **pair)
        out = torch.stack(list(out)) if pair else out
    return out.detach().clone(), [e for m in mocks for e in m.log]


def _step_check(up: contract.Upstream, i: int, f64: bool) -> collections.Counter:
    """CASES[i]'s p_mean_variance calls vs reference.spg on their inputs (counts)."""
    case, d = CASES[i], up.diffusion(CASES[i], CASES[i].settings)
    inner, acc = d.p_mean_variance, collections.Counter(err=0.0, calls=0)
    scale, kernel, start, stop = common.settings_of(case.settings)
    abar = np.cumprod(1.0 - np.asarray(ref.betas_for("cosine", STEPS)))
    kind, mode = _x(case, "kind"), _x(case, "mode")
    # the frames SPG smooths, from the case (not from y); ComMDM: not frame 0, the pose
    dt = {"doubletake": DT_EVAL if _x(case, "eval") else DT_LENGTHS}.get(kind, LENGTHS)
    lengths = dict(text=[PAIR_T + 1] * PAIR_B, prefix=PAIR_LENGTHS).get(mode, dt)
    second = [p + q - 3 * DT_H for p, q in zip(dt, dt[1:])]  # DoubleTake's second take
    # samplers keeping inpainted features noise-free (the weak call keeps them too)
    keeps = _x(case, "filter", True) if kind == "control" else mode == "prefix"

    def pmv(model, x, t, *args, **kwargs):
        rng, y = torch.get_rng_state(), kwargs["model_kwargs"]["y"]
        out = inner(model, x, t, *args, **kwargs)
        after, ti, x64 = torch.get_rng_state(), int(t[0]), x.detach().to(torch.float64)
        im = y.get("inpainting_mask")
        inpaint = im is not None and "inpainted_motion" in y
        w = im.to(torch.float64) if keeps and im is not None else None  # as main call's
        denoise = lambda z: model(z if w is None else z * (1.0 - w) + x64 * w, t, y=y)
        torch.set_rng_state(rng)  # the reference draws the SPG noise the patch drew
        with torch.no_grad():
            want = model(x64, t, y=y).to(torch.float64)
            if ref.guided_step(STEPS - 1 - ti, STEPS, start, stop):
                n, ls = x.shape[-1], lengths if len(x) == len(lengths) else second
                mask = make_mask(ls, n) & (torch.arange(n) >= int(kind == "pair"))
                want = ref.spg(denoise, want, float(abar[ti]), scale, kernel, -1, mask)
            if inpaint:  # as PriorMDM: its (soft) mask as float32, 1 - mask in float32
                m = torch.ones_like(im, dtype=torch.float) * im
                want = want * (1 - m) + y["inpainted_motion"].to(torch.float64) * m
        torch.set_rng_state(after)
        acc["err"] = common.worst(acc["err"], common.rel_err(out["pred_xstart"], want))
        acc.update(calls=1, inpaints=int(inpaint))
        if inpaint:  # the prediction's hard-masked entries: the given motion
            hard, got = (torch.ones_like(x) * im) == 1, out["pred_xstart"]
            acc["overwritten"] += int((got[hard] != y["inpainted_motion"][hard]).sum())
        if kind == "doubletake" and len(x) == len(dt) and ti != STEPS - 1:
            for j, n in enumerate(dt[:-1]):  # the first take after its first step
                a, b = x[j, ..., n - DT_H : n], x[j + 1, ..., :DT_H]
                acc["unshared"] += int(not torch.equal(a, b))
            acc["handshake steps"] += 1
        return out

    d.p_mean_variance = pmv
    with common.float64_sampling() if f64 else contextlib.nullcontext():
        up.sample(d, case, up.seed(i))
    return acc


def _extra(up: contract.Upstream, role: str, saved: Dict[str, Any]) -> List[Row]:
    """Base: host reads of MORE_HOST_READS; patched: those, and every non-plain step."""

    def reads(how: str, n: int = 0) -> int:  # how: on (patched), off, adapter
        for i in MORE_HOST_READS:
            d = up.diffusion(CASES[i], CASES[i].settings if how == "on" else None)
            d = up.adapter(d, CASES[i]) if how == "adapter" else d
            n += up.host_reads(lambda: up.sample(d, CASES[i], up.seed(i)))
        return n

    if role == "base":
        saved["more_host_reads"] = reads("off"), reads("adapter")
        return []
    errs, n = ([], []), collections.Counter()  # errs[f64]: float32, float64 runs; sums
    for i, case in enumerate(CASES):
        for f64 in (True, False) if _x(case, "kind") != "plain" else ():
            acc = _step_check(up, i, f64)
            errs[f64].append(acc["err"] if acc["calls"] else float("nan"))
            n.update(acc)
            n["inpainted cases"] += int(not f64 and acc["inpaints"] > 0)
    (off, ad), on, nan = saved["more_host_reads"], reads("on"), float("nan")
    over = float(n["overwritten"]) if n["inpaints"] else nan
    s64 = "SPG on, every step (float64 run): DoubleTake/two-person/control prediction == reference.spg on the step's inputs"
    s32 = "SPG on, every step (float32): DoubleTake/two-person/control prediction == reference.spg on the step's inputs"
    ow = "SPG on: inpainting overwrites after SPG (inpainted features == given motion)"
    hs = "SPG on: DoubleTake handshakes still shared by neighbouring intervals"
    hr = "SPG on, default interval: no extra host read (patch, adapter), DoubleTake/two-person/control"
    return [
        Row(s64, len(errs[1]), common.worst(*errs[1]), STEP_F64_TOL),
        Row(s32, len(errs[0]), common.worst(*errs[0]), STEP_TOL),
        Row(ow, n["inpainted cases"], over, 0.0),
        Row(hs, 2, float(n["unshared"]) if n["handshake steps"] else nan, 0.0),
        Row(hr, 2 * len(MORE_HOST_READS), abs(on - off) + abs(ad - off), 0.0),
    ]


DT_EVAL_FLAGS = PRESET + " --num_unfoldings 2 --eval_on transition"
# parser | model(s) | SPG flags | good: args' and diffusions' settings; bad: the flag
CLI = """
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
generate_args | single | --spg_kernel 4 | --spg_kernel
generate_args | single | --spg_stop -0.5 | --spg_stop
generate_multi_args | single | --spg_scale nan | --spg_scale
edit_multi_args | single | --spg_kernel 0 | --spg_kernel
edit_inpainting_args | control | --spg_kernel 4.5 | --spg_kernel
edit_double_take_args | single | --spg_preset nope | --spg_preset
evaluation_double_take_parser | single | --spg_start 0.8 --spg_stop 0.3 | --spg_start
evaluation_multi_parser | single | --spg_start 1.5 | --spg_start
evaluation_inpainting_parser | control | --spg_scale inf | --spg_scale
""" % (DT_FLAGS, INTERVAL, DT_EVAL_FLAGS, INTERVAL)
NAMES = [("", ""), (PRESET, "_spg0.3_k5"), (INTERVAL, "_spg0.5_k7_from0.2_to0.6")]


def _cli_rows(work: str, models: Dict[str, str]) -> List[Row]:
    """Flags through parser_util to create_gaussian_diffusion; bad; absent; names."""
    from diffusion.inpainting_gaussian_diffusion import InpaintingGaussianDiffusion
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion as create

    s, single, good, bad = common.settings_of, models["single"], [], []
    for line in CLI.strip().splitlines():  # good: want (settings, models); bad: flag
        p, m, f, last = [c.strip() for c in line.split("|")]
        paths, n = ",".join(models[k] for k in m.split(",")), m.count(",") + 1
        want = last if last[0] == "-" else (tuple(map(float, last.split())), n)
        (bad if last[0] == "-" else good).append((p, (paths, f), want))

    def ok(args, want) -> bool:  # the inpainting parsers: a list, one args per model
        cls = [InpaintingGaussianDiffusion] if isinstance(args, list) else []
        ds = [(a, create(a, *cls)) for a in (args if cls else [args])]
        same = [s(a) == s(d) == want[0] and d.num_timesteps == STEPS for a, d in ds]
        return len(ds) == want[1] and all(same)

    parse = lambda p, model_flags: common.parse(p, *model_flags)  # noqa: E731
    bad_err = common.bad_flags_err(bad, parse)
    # old args.json, PriorMDM's train args: plain, control, ComMDM (from its base model)
    absent = common.absent_err(os.path.join(work, "train"), common.old_args(single))
    for fn, more in (("inpainting", []), ("multi", ["--pretrained_path", single])):
        with common.argv(["train", "--save_dir", os.path.join(work, fn)] + more):
            args = getattr(parser_util, "train_%s_args" % fn)()
        absent += s(create(args)) != common.OFF
    names = [("evaluation_double_take_parser", (single, f), w) for f, w in NAMES]
    name_err = common.flags_err(names, parse, lambda a, w: parser_util.spg_name(a) == w)
    name_err += int(parser_util.spg_name(common.old_args(single)) != "")
    make = lambda kw: common.spaced_x0(STEPS, [STEPS], **kw)  # noqa: E731
    kw_check = "bad spg_* kwargs: ValueError naming the argument"
    parsers = "flags parse (generate, two-person, inpainting, edit, evaluation parsers) and reach the diffusion"
    absent_check = "absent SPG args (train, train_inpainting, train_multi args, old args.json): off"
    return [
        Row(parsers, 14, common.flags_err(good, parse, ok), 0.0),
        Row("bad SPG flags: parser error naming the flag", 9, bad_err, 0.0),
        Row(absent_check, 4, absent, 0.0),
        Row(kw_check, 4, common.value_error_err(make, common.BAD_KWARGS), 0.0),
        Row("output/log names carry the settings (spg_name)", 4, name_err, 0.0),
    ]
