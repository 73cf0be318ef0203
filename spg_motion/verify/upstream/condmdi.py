"""CondMDI (GMD's UNet fork; diffusion, loops: ``gdconfig``); details: docs/condmdi.md.

Special: the UNet call with ``obs_x0``, ``obs_mask``; the keyframe paths of
``p_mean_variance`` (imputation, reconstruction guidance) overwrite SPG's prediction
(``_guided_x0``); CFG with per-sample ``y['text_scale']``; ``conf.fp16``.
"""

import dataclasses
import math
from typing import Any, Dict, List

import numpy as np
import torch

from spg_motion.adapters.condmdi import enable_spg
from spg_motion.verify import reference as ref
from spg_motion.verify.mocks import make_mask
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, gdconfig, methods, stubs
from spg_motion.verify.upstream.gdconfig import row

B, NFEATS, T, STEPS, SEED = 3, 263, 196, 1000, 3000
SHAPE = (B, NFEATS, 1, T)
LENGTHS = [196, 120, 70]
TEXTS = ["a person walks forward", "a person throws a ball", "a person jumps"]
CFG_SCALE = [2.5, 1.5, 4.0]  # per-sample y['text_scale'] (CondMDI: guidance_param)
# CondMDI's own keyframes (--edit_mode benchmark_sparse): every 20 frames, all features
KEYFRAMES = dict(edit_mode="benchmark_sparse", trans_length=20, n_keyframes=5)
KEYFRAMES.update(feature_mode="pos_rot_vel", get_joint_mask=True)
MOCK_SEED = {"t2m": 21, "keyframe": 22}
# Errors: max |a - b| / max(1, |b|) vs float64. One float32 step (eps: x sqrt(abar));
# recg at weight 20: its gradient step (20 sqrt(abar) / 2 x d/dx) amplifies rounding.
STEP_TOL, STEP_TOL_RECG = 2e-5, 5e-4
# Loops: CFG (scales up to 4), eps (1 / sqrt(abar) up to 64), DDIM and recg amplify the
# float32 rounding (the floor rows: the same drift with SPG off; float64 rows: F64_TOL).
LOOP_TOL, LOOP_TOL_AMPLIFIED = 1e-4, 3e-2  # x0 without CFG, ancestral; the others
GRAD_TOL = 1e-4  # d pred_xstart/dx with SPG == (1+s) * without: max |a-b| / max |b|
GMD = (0.1, 7, 0.0, 1.0)  # --spg_preset gmd, a first try without CFG
GMD_CFG = (0.25, 3, 0.0, 1.0)  # --spg_preset gmd-cfg, a first try with CFG
MDM_H = (0.3, 5, 0.0, 1.0)  # --spg_preset mdm-humanml3d
INTERVAL = (0.5, 5, 0.2, 0.6)


def _case(name: str, settings, method: str = "spg", **kw) -> methods.Case:
    """A case; extra from the name (kind, loop, spacing, cfg, eps, fp16, grad), kw."""
    n = 1000 if "1000+" in name else 50
    x = dict(name=name, kind="keyframe" if "keyframe" in name else "t2m", ref=True)
    x.update(loop="ddpm" if "ddpm" in name else "ddim", eps=" eps" in name)
    x.update(spacing="ddim100" if "ddim100" in name else [n], cfg="+cfg" in name)
    x.update(fp16="fp16" in name, grad="with_grad" in name, **kw)  # cond_fn_with_grad
    # main calls with grad: the _with_grad loops, recg, ddim_sample_loop always
    x["main_grad"] = bool(x["grad"] or x.get("recg") or x["loop"] == "ddim")
    step = "keyframe-conditioned" if x["kind"] == "keyframe" else "x0 text-to-motion"
    step = "eps text-to-motion, x sqrt(abar)" if x["eps"] else step
    step = "imputation" if "impute" in x else step
    x["step"] = "reconstruction guidance" if x.get("recg") else step  # its step row
    if method == "spg":
        return contract.spg(name, *settings, cfg=x["cfg"], grad=x["main_grad"], extra=x)
    return methods.Case(name, method, settings, x["cfg"], x["main_grad"], x)


CASES = [
    _case("t2m ddpm50", GMD),
    _case("t2m ddpm50+cfg", GMD_CFG),
    _case("t2m ddpm on ddim100", MDM_H),  # --use_ddim: scripts still call p_sample_loop
    _case("t2m ddim100+cfg interval", INTERVAL),
    _case("t2m ddpm50 with_grad", GMD),
    # eps: from t=990 (at t=999 abar ~ 1e-8: x0 from eps amplifies rounding 1e4 times)
    _case("t2m ddpm on ddim100 eps", GMD),
    _case("t2m ddpm1000+cfg", GMD_CFG, ref=False),  # default; no ref: minutes in f64
    _case("keyframe ddpm50+cfg", GMD_CFG),
    _case("keyframe ddim100 fp16", GMD),
    _case("keyframe ddpm50 imputation", GMD, impute=0),  # conditional_synthesis
    _case("edit ddpm50 imputation", GMD, impute=0),  # HOST_CASE: its loop reads t
    # README's edit. No reference: on the untrained mock, recg at weight 20 is unstable
    # (SPG off: float32 and float64 differ by O(100)); at weight 1 it is stable.
    _case("edit ddpm50+cfg imputation+recg w20", GMD_CFG, impute=1, recg=20, ref=False),
    _case("edit ddpm50 imputation+recg w1", GMD, impute=1, recg=1.0),
    _case("edit ddpm50 recg w1 interval", INTERVAL, recg=1.0),
    _case("edit ddim100 imputation fp16", GMD, impute=0),
]
HOST_CASE = 10  # the host-read check's second loop (the contract's: CASES[0])
ICG, SG = dict(icg_scale=0.5), dict(sg_scale=0.3, sg_shift=40)
P, POST = "spg_posterior", dict(spg_scale=0.25, spg_noise="posterior")
COMPARE = [
    _case("icg t2m ddpm50", ICG, "icg"),
    _case("icg t2m ddpm50+cfg", ICG, "icg"),
    _case("icg keyframe ddim100 fp16 (keyframes kept)", ICG, "icg"),
    _case("sg t2m ddpm on ddim100 with_grad (dt 40 of 1000)", SG, "sg"),
    _case("sg keyframe ddpm50+cfg", dict(SG, sg_shift=20), "sg"),
    _case("spg posterior t2m ddpm50+cfg with_grad", POST, P, spg_kernel=3),
]
RUNS = {}  # type: Dict[Any, Any]  # float32: (case, settings) -> (sample, log)
REFS = {}  # type: Dict[Any, torch.Tensor]  # (case, seed, SPG on) -> x0


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """CondMDI at tree (stand-ins, np.float shim; args.json of two models in work)."""
    common.setup(np_float=True)
    optional = stubs.missing("scipy", "matplotlib")
    stubs.install("spacy", "clip", "einops", "smplx", *optional)
    paths = gdconfig.write_model_dirs(work, "condmdi-", MODELS)
    on, m = gdconfig.role_spg(role, _diffusion, enable_spg), paths["model"]
    up = dict(cases=CASES, compare=COMPARE, diffusion=_diffusion, sample=_sample)
    up.update(reference=_reference, groups=_groups, compare_tol=LOOP_TOL_AMPLIFIED)
    up.update(cli=lambda: _cli_rows(work, paths), seed=lambda i: SEED + i)
    up.update(compare_cli=lambda: gdconfig.compare_cli_rows(work, m, CGOOD, CBAD))
    up.update(extra=lambda role, saved: _extra(role, saved, on, upstream))
    guided = contract.guided(tree, enable_spg, old=gdconfig.old_of(paths["ddim"]))
    upstream = contract.Upstream(name="condmdi", **up, **guided)
    return upstream


child = contract.child(make)


def _groups(case):
    """float64 rows per loop; float32: x0 without CFG, ancestral, or amplified."""
    x = case.extra
    if not x["ref"]:
        return None
    if x["cfg"] or x["eps"] or x["loop"] == "ddim" or x.get("recg"):
        return gdconfig.LOOPS[x["loop"]], "CFG/eps/DDIM/recg", LOOP_TOL_AMPLIFIED
    return gdconfig.LOOPS[x["loop"]], "x0, no CFG, ancestral", LOOP_TOL


def _diffusion(case, settings):
    """CondMDI's SpacedDiffusion as create_gaussian_diffusion builds it."""
    return gdconfig.diffusion(case.extra, settings, case.extra["eps"])


class _Mock(gdconfig.Mock):
    """CondMDI's UNet call on [B, 263, 1, T]; logs (t, grad, autocast, float32)."""

    def __init__(self, kind: str, pred: str) -> None:
        super().__init__(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED[kind])
        self.keyframe_conditioned = kind == "keyframe"
        self.cond_mode = "text"  # what CondMDI's ClassifierFreeSampleModel accepts

    def forward(self, x, timesteps, y=None, obs_x0=None, obs_mask=None):
        if self.keyframe_conditioned:  # as MDM_UNET: obs_x0 on the keys, mask an input
            x = obs_x0 * obs_mask + x * (~obs_mask) + 0.25 * obs_mask.to(x.dtype)
        return super().forward(x, timesteps, y)


def _model(x: Dict[str, Any], reference: bool = False):
    """(model, logging mock): the mock or CondMDI's CFG wrapper (reference: CFG64)."""
    mock = _Mock(x["kind"], "eps" if x["eps"] else "x0").eval()
    if reference or not x["cfg"]:
        return gdconfig.cfg64(mock, "text_scale") if x["cfg"] else mock, mock
    from model.cfg_sampler import ClassifierFreeSampleModel

    return ClassifierFreeSampleModel(mock), mock


def _kwargs(x: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as CondMDI's scripts build them (synthesis, keyframes, edit)."""
    from utils.editing_util import get_keyframes_mask

    y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
    y.update(text=list(TEXTS), diffusion_steps=STEPS)
    kw = {"y": y}
    if x["cfg"]:
        y["text_scale"] = torch.tensor(CFG_SCALE, dtype=torch.float32)
    if x["kind"] == "keyframe" or "impute" in x or x.get("recg"):
        # the observed motion [B, 263, 1, T]: smooth in time, fixed seed; keys: bool
        g = torch.Generator().manual_seed(31)
        w = torch.randn(B, NFEATS, 1, 8, generator=g, dtype=torch.float32)
        k = torch.arange(1, 9, dtype=torch.float32)[:, None]
        f = torch.arange(T, dtype=torch.float32)[None, :] / T
        motion = torch.einsum("bcfk,kt->bcft", w, torch.sin(math.pi * k * f + k)) * 0.7
        keys, _ = get_keyframes_mask(motion, torch.tensor(LENGTHS), **KEYFRAMES)
        if x["kind"] == "keyframe":
            kw["obs_x0"], kw["obs_mask"] = motion, keys
        y["inpainted_motion"], y["inpainting_mask"] = motion, keys
    if "impute" in x:
        y.update(imputate=1, stop_imputation_at=x["impute"])
        y["replacement_distribution"] = "conditional"
    if x.get("recg"):
        y.update(reconstruction_guidance=True, reconstruction_weight=x["recg"])
        y.update(gradient_schedule=None, stop_recguidance_at=0)
    return kw


def _sample(d, case, seed: int):
    """One CondMDI loop: (sample [B, 263, 1, T], the mock's log); float32 in RUNS."""
    x, (model, mock) = case.extra, _model(case.extra)
    kw = dict(clip_denoised=False, cond_fn_with_grad=x["grad"])
    out = gdconfig.run_loop(d, x, model, SHAPE, _kwargs(x), seed, **kw)
    s = getattr(d, "_spg_adapter", None)  # the settings d runs with: adapter's, patch's
    on = tuple(s[k[4:]] if s else getattr(d, k, None) for k in gdconfig.SPG_KEYS)
    if out.dtype == torch.float32:
        RUNS[case.name, on] = (out, mock.log)
    return out, mock.log


def _reference(case, seed: int, on: bool = True) -> torch.Tensor:
    """reference.sample of the case (its method on, or SPG off), float64, in REFS."""
    x, key = case.extra, (case.name, seed, on)
    if key not in REFS:
        model, mock = _model(x, reference=True)
        pred, spg = "eps" if x["eps"] else "x0", on
        if case.method == "spg" and ("impute" in x or x.get("recg")):  # keyframe paths
            x0, tmap, _ = _guided_x0(x, on and common.settings_of(case.settings))
            index = {t: k for k, t in enumerate(tmap)}
            model = lambda z, ts, **kw: x0(z, index[int(ts[0])], kw)  # noqa: E731
            pred, spg = "x0", False  # SPG inside x0
        args = mock.encode_text, SHAPE, _kwargs(x), pred, spg
        REFS[key] = gdconfig.reference(case, seed, model, *args)
    return REFS[key]


def _guided_x0(x: Dict[str, Any], spg):
    """(x0(x_t [B, 263, 1, T], spaced t, kwargs, reverse) float64, tmap, abar [N])."""
    steps = gdconfig.use_timesteps(x["spacing"])
    betas, tmap = ref.respace(ref.betas_for("cosine", STEPS), steps)
    abar = [float(a) for a in np.cumprod(1.0 - np.asarray(betas))]
    n, (model, _) = len(tmap), _model(x, reference=True)
    scale, kernel, start, stop = spg or common.OFF  # spg falsy: off

    def clean(z, ts, ab, kw):  # the model's x0 (from eps at abar), float64
        out = model(z, ts, **kw).double()
        return (z - math.sqrt(1.0 - ab) * out) / math.sqrt(ab) if x["eps"] else out

    def x0(x_t, t, kw, reverse=False):
        ts = torch.full((B,), tmap[t], dtype=torch.long)
        ab, y = abar[t], kw["y"]
        weak = torch.no_grad()(lambda z: clean(z, ts, ab, kw))

        def guided(hat):
            if scale != 0 and ref.guided_step(n - 1 - t, n, start, stop):
                hat = ref.spg(weak, hat, ab, scale, kernel, -1, y["mask"])
            return hat

        # SPG, then CondMDI's overwrite (its p_mean_variance; reverse: the other way):
        # recg hat - (w_r sqrt(abar) / 2) grad_x sum(keys (target - hat)^2) off the keys
        # (inpainting_mask & y['mask']), on them target (imputing) or hat.
        imputing = "impute" in x and t >= x["impute"]
        if "inpainting_mask" in y:
            keys = y["inpainting_mask"] & y["mask"]
            target = y["inpainted_motion"].double()
        if reverse:
            return guided(torch.where(keys, target, clean(x_t.double(), ts, ab, kw)))
        if not x.get("recg"):
            hat = guided(clean(x_t.double(), ts, ab, kw))
            return torch.where(keys, target, hat) if imputing else hat
        with torch.enable_grad():
            z = x_t.detach().double().requires_grad_(True)
            hat = guided(clean(z, ts, ab, kw))
            loss = torch.where(keys, (target - hat) ** 2, torch.zeros_like(hat))
            grad = torch.autograd.grad(loss.sum(), z)[0]
        grad = torch.where(keys, torch.zeros_like(grad), grad)
        tilde = hat.detach() - (x["recg"] * math.sqrt(ab) / 2.0) * grad
        return torch.where(keys, target if imputing else hat.detach(), tilde)

    return x0, tmap, abar


def _step_errs(x: Dict[str, Any], spg, d, add, reverse: bool) -> None:
    """add(row, err): d's p_mean_variance at 6 steps from random x_t vs _guided_x0."""
    n, (x0, _, abar), (scale, _, start, stop) = d.num_timesteps, _guided_x0(x, spg), spg
    m = dict(keys=0.0, reverse=float("inf"))  # inf: no reverse step
    reverse = reverse and scale != 0 and not x.get("recg")  # (recg: no reverse order)

    def want(i, t, z, kw):  # err: rel. error of pred_xstart (eps: x sqrt(abar), x0's)
        return x0(z, t, kw), math.sqrt(abar[t]) if x["eps"] else 1.0

    def also(k, i, t, z, kw, got, x0_t):
        if "impute" not in x or t < x["impute"]:
            return
        y = kw["y"]
        keys, target = y["inpainting_mask"] & y["mask"], y["inpainted_motion"]
        # keys: max |pred_xstart - target| on keys of imputing steps (a hard constraint)
        m["keys"] = common.worst(m["keys"], float((got - target).abs()[keys].max()))
        if reverse and ref.guided_step(i, n, start, stop):
            torch.manual_seed(50 + k)  # SPG's draw of the step
            with torch.no_grad():
                rev = common.rel_err(x0(z, t, kw, reverse=True), x0_t)
            m["reverse"] = -common.worst(-m["reverse"], -rev)  # min, NaN kept

    fresh = lambda: (_model(x)[0], _kwargs(x))  # noqa: E731
    add(x["step"], gdconfig.step_err(d, SHAPE, fresh, x["fp16"], want, also))
    if "impute" in x:
        add("keys", m["keys"])
        add("reverse", *[r for r in [m["reverse"]] if r != float("inf")])


OWN = {  # the checks of CondMDI's own rows (patch, adapter: both roles' SPG)
    "step": "SPG on: one p_mean_variance step, pred_xstart vs reference (%s; patch, adapter)",
    "keys": "SPG on, imputation: keyframes of pred_xstart == observed motion exactly (patch, adapter)",
    "reverse": "SPG on, imputation: the reverse order (SPG after the overwrite) is told apart (min rel. diff)",
    "final": "SPG on, imputation to the end: keyframes of the sample == observed motion (patch, adapter)",
    "floor": "float32 floor: SPG off: loops (float32) vs reference, %s",
    "no_grad": "SPG on: main calls with grad only where CondMDI has it (with_grad loops, recg), weak calls never (patch, adapter)",
    "grad": "SPG on: weak term detached, d pred_xstart/dx = (1+s) x unguided (patch, adapter)",
    "amp": "SPG on, conf.fp16: every call (main, weak) inside autocast(enabled) (patch, adapter)",
    "reads": "SPG on, default interval, imputation loop: no extra host read (patch, adapter)",
}


def _extra(role: str, saved: Dict[str, Any], on, up: contract.Upstream) -> List[Row]:
    """This role's SPG (on(case)) measured alike; base saves it, patched makes rows."""
    mine = {}  # type: Dict[str, List[float]]
    add = lambda key, *errs: mine.setdefault(key, []).extend(errs)  # noqa: E731
    for case in CASES:
        x, s, d = case.extra, common.settings_of(case.settings), on(case)
        _step_errs(x, s, d, add, reverse=role == "patched")  # reverse: the patch's
        out, log = RUNS[case.name, s]
        k, calls = 2 if x["cfg"] else 1, contract.steps_log(log)
        bad = common.no_grad_err(calls, contract.want_calls(up, case, d, True), k)
        # main_grad: main calls with grad, weak ones without; else nothing has grad
        add("no_grad", bad if x["main_grad"] else sum(int(g) for _, g in calls))
        if x["fp16"]:
            add("amp", *[int(not e[2]) for e in log])
        if x.get("impute") == 0:  # imputed up to the last step: the sample keeps them
            y = _kwargs(x)["y"]
            keys, target = y["inpainting_mask"] & y["mask"], y["inpainted_motion"]
            add("final", common.rel_err(out[keys], target[keys]))
    c = CASES[0]
    fresh = lambda: (_model(c.extra)[0], _kwargs(c.extra))  # noqa: E731
    off, scale = _diffusion(c, None), c.settings["spg_scale"]
    add("grad", gdconfig.grad_ratio_err(fresh, SHAPE, on(c), off, scale))
    c, seed = CASES[HOST_CASE], SEED + HOST_CASE
    for d in (on(c),) + ((_diffusion(c, None),) if role == "base" else ()):  # on, off
        add("reads", common.host_reads(lambda: _sample(d, c, seed)))
    if role == "base":
        saved["condmdi"] = mine
        return []
    theirs = saved["condmdi"]  # reverse: the patch's only
    v = {k: e + theirs.get(k, []) for k, e in mine.items()}
    rows = []
    for kind in sorted({c.extra["step"] for c in CASES}):
        tol = STEP_TOL_RECG if kind == "reconstruction guidance" else STEP_TOL
        rows.append(row(OWN["step"] % kind, v[kind], tol, 6 * len(v[kind])))
    told = lambda e: float(not all(r > 100 * STEP_TOL for r in e))  # noqa: E731
    own = [("keys", 0.0, None), ("reverse", 0.0, told), ("final", 1e-6, None)]
    own += [("no_grad", 0.0, sum), ("grad", GRAD_TOL, None), ("amp", 0.0, sum)]
    own = [row(OWN[key], v.get(key, []), tol, agg=agg) for key, tol, agg in own]
    floor = lambda c: _groups(c) and (OWN["floor"] % _groups(c)[1], _groups(c)[2])
    args = CASES, SEED, saved, _reference, floor, LOOP_TOL_AMPLIFIED
    f32 = gdconfig.reference_rows(*args)
    (on_reads,), (their_on, off) = mine["reads"], theirs["reads"]
    reads = row(OWN["reads"], [abs(on_reads - off) + abs(their_on - off)], n=2)
    return rows + own[:3] + f32 + own[3:] + [reads]


# ---------------------------------------------------------------- CLI

PARSERS = G, C, O, E = ("generate_args", "cond_synt_args", "our_eval_args", "eval_args")
# args.json of a keyframe-conditioned model and of a --use_ddim one (never loaded)
X0 = dict(predict_xstart=True, abs_3d=True)
KEYFRAME = dict(X0, keyframe_conditioned=True, arch="unet", dataset="humanml")
MODELS = dict(model=dict(KEYFRAME, noise_schedule="cosine", sigma_small=True))
MODELS.update(ddim=dict(X0, use_ddim=True))
WIDE = "--spg_scale 0.5 --spg_kernel 9 --spg_start 0.2 --spg_stop 0.6"
FLAGS = [("", common.OFF), ("--spg_preset gmd", GMD)]  # (flags, settings): all PARSERS
FLAGS += [("--spg_preset gmd-cfg --guidance_param 2.5", GMD_CFG)]
FLAGS += [("--spg_preset mdm-humanml3d --spg_kernel 7", (0.3, 7, 0.0, 1.0))]
FLAGS += [("--spg_preset gmd --spg_scale 0", (0.0, 7, 0.0, 1.0))]
FLAGS += [(WIDE, (0.5, 9, 0.2, 0.6))]
NAMES = [("", ""), ("--spg_preset gmd", "_spg0.1_k7")]  # (flags, spg_name): C and O
NAMES += [("--spg_preset gmd-cfg --spg_stop 0.5", "_spg0.25_k3_from0.0_to0.5")]
NAMES += [("--spg_preset gmd --spg_scale 0", "")]
BAD = [(G, "--spg_kernel 4"), (C, "--spg_stop -0.5")]
BAD += [(O, "--spg_start 0.8 --spg_stop 0.3"), (C, "--spg_scale nan")]
BAD += [(O, "--spg_kernel 4.5"), (G, "--spg_kernel 0"), (C, "--spg_preset condmdi")]
BAD += [(E, "--spg_start 1.5")]
BAD = [(p, f, f.split()[0]) for p, f in BAD]  # the parser error names the first flag
CGOOD = [(G, "--icg_scale 0.5", ICG), (C, "--sg_scale 0.3 --sg_shift 40", SG)]
CGOOD += [(O, "--spg_preset gmd --spg_noise posterior", dict(spg_noise="posterior"))]
CGOOD += [(E, "--icg_preset mdm-a2m", ICG)]  # CGOOD, CBAD: the comparison flags
CBAD = [(G, "--spg_preset gmd --icg_scale 0.5", "--spg_scale and --icg_scale")]
CBAD += [(O, "--icg_scale 0.5 --sg_scale 1 --sg_shift 2", "--icg_scale and --sg_scale")]
CBAD += [(C, "--sg_scale 0.3", "--sg_shift"), (G, "--spg_noise pink", "--spg_noise")]
SIDE = "--spg_preset gmd --edit_mode benchmark_sparse --imputate --stop_imputation_at 1"
SIDE += " --reconstruction_guidance"


def _cli_rows(work: str, paths: Dict[str, str]) -> List[Row]:
    """Flags through parser_util into create_gaussian_diffusion, gdconfig's rows."""
    from utils import parser_util

    m, good = paths["model"], [(p, f, w) for p in PARSERS for f, w in FLAGS]
    # SPG flags live in SamplingOptions, in none of the groups the model's args.json
    # overwrites (data, model, diffusion, training); CondMDI's own flags parse beside.
    args = common.parse(C, m, SIDE)
    side = int(common.settings_of(args) != GMD) + int(not args.keyframe_conditioned)
    side += int(not (args.imputate and args.reconstruction_guidance))
    for name in gdconfig.SPG_KEYS + ("spg_preset",):
        for g in ("Sampling", "Data", "Model", "Diffusion", "Training"):
            fields = dataclasses.fields(getattr(parser_util, g + "Options"))
            side += int((name in {f.name for f in fields}) != (g == "Sampling"))
    check = "flags parse (%s) and reach the diffusion" % "/".join(PARSERS)
    rows = [Row(check, len(good), common.good_flags_err(good, m, STEPS), 0.0)]
    check = "flags in SamplingOptions (not overwritten from args.json), beside CondMDI's own"
    rows.append(Row(check, 28, side, 0.0))
    cli = (work, "condmdi-train", m, paths["ddim"], BAD, NAMES, (C, O), "START_X")
    return rows + gdconfig.cli_rows(*cli)
