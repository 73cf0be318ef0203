"""CondMDI's harness file: its diffusion, loops, keyframe paths, CFG wrapper and CLI for the shared rows (``contract``).

Setting: CondMDI's ``SpacedDiffusion`` over its 1000-step cosine schedule (fixed small variance,
``gdconfig``), respaced to 50 steps, to ``ddim100`` (``--use_ddim``) or not at all, sampled with
CondMDI's ``p_sample_loop`` / ``ddim_sample_loop`` (also with ``cond_fn_with_grad``). MockDenoisers
in HumanML3D's layout ``[B, 263, 1, 196]``, batch of 3 with lengths 196, 120, 70 (``y['mask']``),
a text condition, called as CondMDI calls its UNet, ``model(x, t, y=..., obs_x0=..., obs_mask=...)``:
the text-to-motion model (``sample.synthesize``), x0 or eps; the keyframe-conditioned model
(``sample.conditional_synthesis``), which overwrites its input with ``obs_x0`` where ``obs_mask``
is set; the keyframe paths of ``p_mean_variance`` (``sample.edit``): imputation (``y['imputate']``),
reconstruction guidance, both, keyframes every 20 frames from CondMDI's ``get_keyframes_mask``.
With and without CondMDI's ``ClassifierFreeSampleModel`` (per-sample ``y['text_scale']``), and
``conf.fp16`` under a recording stand-in of ``torch.cuda.amp``. The float64 reference composes, at
every step, the clean prediction, ``reference.spg`` and then CondMDI's overwrite (``_guided_x0``),
so a match shows SPG ran before the overwrite. Stand-ins only for spacy, clip, einops, smplx (scipy,
matplotlib when missing), never called; ``np.float`` (CondMDI's quaternion module) shimmed here.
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

B, NFEATS, T, STEPS = 3, 263, 196, 1000
SHAPE = (B, NFEATS, 1, T)
LENGTHS = [196, 120, 70]
TEXTS = ["a person walks forward", "a person throws a ball", "a person jumps"]
CFG_SCALE = [2.5, 1.5, 4.0]  # per-sample y['text_scale'] (CondMDI: guidance_param)
# CondMDI's own keyframes (--edit_mode benchmark_sparse): every 20 frames, all features
KEYFRAMES = dict(edit_mode="benchmark_sparse", trans_length=20, n_keyframes=5)
KEYFRAMES.update(feature_mode="pos_rot_vel", get_joint_mask=True)
MOCK_SEED = {"t2m": 21, "keyframe": 22}
# Errors are max |a - b| / max(1, |b|) against the float64 reference. One float32
# p_mean_variance step (eps: times sqrt(abar), see _step_errs):
STEP_TOL = 2e-5
# ... with reconstruction guidance at weight 20: its gradient step (20 sqrt(abar) / 2 times a
# gradient through the model) multiplies the float32 rounding of the main call.
STEP_TOL_RECG = 5e-4
# CondMDI's float32 loops after all steps. Float32 rounding is amplified by CFG scales up to 4
# (main and weak call), by eps prediction (1 / sqrt(abar) up to 64 from t=990), by DDIM's
# deterministic steps and by reconstruction guidance; the float32 floor rows show the same drift
# with SPG off, the float64 rows that every case agrees to F64_TOL once float32 is out of the way.
LOOP_TOL = 1e-4  # x0, no CFG, ancestral
LOOP_TOL_AMPLIFIED = 3e-2
# d pred_xstart / dx with SPG == (1 + s) * without: max |a - b| / max |b|
GRAD_TOL = 1e-4
GMD = (0.1, 7, 0.0, 1.0)  # --spg_preset gmd, a first try without CFG
GMD_CFG = (0.25, 3, 0.0, 1.0)  # --spg_preset gmd-cfg, a first try with CFG
MDM_H = (0.3, 5, 0.0, 1.0)  # --spg_preset mdm-humanml3d
INTERVAL = (0.5, 5, 0.2, 0.6)


def _case(name: str, settings, method: str = "spg", **kw) -> methods.Case:
    """A case; extra from the name (kind, loop, spacing, cfg, eps, fp16, grad: cond_fn_with_grad) and kw (impute, recg, ref, spg_kernel)."""
    x = dict(name=name, kind="keyframe" if "keyframe" in name else "t2m", ref=True)
    x.update(loop="ddpm" if "ddpm" in name else "ddim", eps=" eps" in name)
    n = 1000 if "1000+" in name else 50
    x.update(spacing="ddim100" if "ddim100" in name else [n])
    x.update(cfg="+cfg" in name, fp16="fp16" in name, grad="with_grad" in name, **kw)
    # whether the main calls run with grad: the _with_grad loops (ddim_sample_loop always), recg
    x["main_grad"] = bool(x["grad"] or x.get("recg") or x["loop"] == "ddim")
    if method == "spg":
        return contract.spg(name, *settings, cfg=x["cfg"], grad=x["main_grad"], extra=x)
    return methods.Case(name, method, settings, x["cfg"], x["main_grad"], x)


CASES = [
    _case("t2m ddpm50", GMD),
    _case("t2m ddpm50+cfg", GMD_CFG),
    _case("t2m ddpm on ddim100", MDM_H),  # --use_ddim: scripts still call p_sample_loop
    _case("t2m ddim100+cfg interval", INTERVAL),
    _case("t2m ddpm50 with_grad", GMD),
    # eps: not from t=999 (abar ~ 1e-8, x0 from eps amplifies rounding 1e4 times); ddim100: t=990
    _case("t2m ddpm on ddim100 eps", GMD),
    # CondMDI's default, 1000 steps: no reference (minutes of float64 on a CPU; the 50-step and
    # ddim100 respacings of the same schedule and loop have one)
    _case("t2m ddpm1000+cfg", GMD_CFG, ref=False),
    _case("keyframe ddpm50+cfg", GMD_CFG),
    _case("keyframe ddim100 fp16", GMD),
    # conditional_synthesis with zero_keyframe_loss: the keyframe model, imputation to the end
    _case("keyframe ddpm50 imputation", GMD, impute=0),
    # (HOST_CASE: its loop reads t itself)
    _case("edit ddpm50 imputation", GMD, impute=0),
    # README: --imputate --stop_imputation_at 1 --reconstruction_guidance --reconstruction_weight
    # 20, with CFG. No reference: on the untrained mock, reconstruction guidance at CondMDI's
    # weight is an unstable feedback (SPG off, float32 and float64 differ by O(100) after 50
    # steps); at weight 1 without CFG it is stable.
    _case("edit ddpm50+cfg imputation+recg w20", GMD_CFG, impute=1, recg=20, ref=False),
    _case("edit ddpm50 imputation+recg w1", GMD, impute=1, recg=1.0),
    _case("edit ddpm50 recg w1 interval", INTERVAL, recg=1.0),
    _case("edit ddim100 imputation fp16", GMD, impute=0),
]
# the host-read check's second loop (the first: CASES[0], the contract's)
HOST_CASE = 10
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
# this process's float32 runs, (case, settings) -> (sample, log), and references,
# (case, seed, SPG on) -> x0
RUNS = {}  # type: Dict[Any, Any]
REFS = {}  # type: Dict[Any, torch.Tensor]


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """CondMDI at tree for the shared rows (stand-ins, np.float shim; args.json of two models in work)."""
    common.setup(np_float=True)
    optional = stubs.missing("scipy", "matplotlib")
    stubs.install("spacy", "clip", "einops", "smplx", *optional)
    paths = gdconfig.write_model_dirs(work, "condmdi-", MODELS)
    on = gdconfig.role_spg(role, _diffusion, enable_spg)
    good, bad = COMPARE_GOOD, COMPARE_BAD
    return contract.Upstream(
        name="condmdi",
        cases=CASES,
        compare=COMPARE,
        diffusion=_diffusion,
        sample=_sample,
        reference=_reference,
        groups=_groups,
        compare_tol=LOOP_TOL_AMPLIFIED,
        cli=lambda: _cli_rows(work, paths),
        compare_cli=lambda: gdconfig.compare_cli_rows(work, paths["model"], good, bad),
        extra=lambda role, saved: _extra(role, saved, on),
        seed=lambda i: 3000 + i,
        **contract.guided(tree, enable_spg, old=gdconfig.old_of(paths["ddim"])),
    )


child = contract.child(make)


def _groups(case):
    """float64 rows per loop; float32: x0 without CFG, ancestral, or amplified; none without a reference."""
    x = case.extra
    if not x["ref"]:
        return None
    if x["cfg"] or x["eps"] or x["loop"] == "ddim" or x.get("recg"):
        return gdconfig.LOOPS[x["loop"]], "CFG/eps/DDIM/recg", LOOP_TOL_AMPLIFIED
    return gdconfig.LOOPS[x["loop"]], "x0, no CFG, ancestral", LOOP_TOL


def _diffusion(case, settings):
    """CondMDI's SpacedDiffusion as create_gaussian_diffusion builds it, with these settings."""
    return gdconfig.diffusion(case.extra, settings, case.extra["eps"])


class _Mock(gdconfig.Mock):
    """CondMDI's UNet call on [B, 263, 1, T]; logs (timesteps, grad, in enabled autocast, float32)."""

    def __init__(self, kind: str, pred: str) -> None:
        super().__init__(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED[kind])
        self.keyframe_conditioned = kind == "keyframe"
        self.cond_mode = "text"  # what CondMDI's ClassifierFreeSampleModel accepts

    def forward(self, x, timesteps, y=None, obs_x0=None, obs_mask=None):
        if self.keyframe_conditioned:  # as MDM_UNET: obs_x0 on the keys, mask an input
            x = obs_x0 * obs_mask + x * (~obs_mask)
            x = x + 0.25 * obs_mask.to(x.dtype)
        return super().forward(x, timesteps, y)


def _model(x: Dict[str, Any], reference: bool = False):
    """(model, the logging mock): the mock or CondMDI's CFG wrapper (reference: CFG combined here)."""
    mock = _Mock(x["kind"], "eps" if x["eps"] else "x0")
    mock.eval()
    if not x["cfg"]:
        return mock, mock
    if reference:
        return gdconfig.cfg64(mock, "text_scale"), mock
    from model.cfg_sampler import ClassifierFreeSampleModel

    return ClassifierFreeSampleModel(mock), mock


def _kwargs(x: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as CondMDI's scripts build them (synthesize, conditional_synthesis, edit)."""
    from utils.editing_util import get_keyframes_mask

    y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
    y.update(text=list(TEXTS), diffusion_steps=STEPS)
    kw = {"y": y}
    if x["cfg"]:
        y["text_scale"] = torch.tensor(CFG_SCALE, dtype=torch.float32)
    if x["kind"] == "keyframe" or "impute" in x or x.get("recg"):
        # the observed motion [B, 263, 1, T]: smooth in time, fixed seed; keys bool, same shape
        g = torch.Generator()
        g.manual_seed(31)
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
    """One CondMDI loop of the case: (sample float32 [B, 263, 1, T], the mock's log); kept in RUNS."""
    x = case.extra
    model, mock = _model(x)
    kw = dict(clip_denoised=False, cond_fn_with_grad=x["grad"])
    out = gdconfig.run_loop(d, x, model, SHAPE, _kwargs(x), seed, **kw)
    state = getattr(d, "_spg_adapter", None)  # the settings the diffusion runs with
    keys = gdconfig.SPG_KEYS
    on = tuple(state[k[4:]] if state else getattr(d, k, None) for k in keys)
    if out.dtype == torch.float32:
        RUNS[case.name, on] = (out, mock.log)
    return out, mock.log


# ---------------------------------------------------------------- the float64 reference


def _reference(case, seed: int, on: bool = True) -> torch.Tensor:
    """reference.sample of the case, its method on (or SPG off), float64 (kept in REFS); the
    keyframe paths (imputation, recg) driven by _guided_x0."""
    x, key = case.extra, (case.name, seed, on)
    if key not in REFS:
        model, mock = _model(x, reference=True)
        pred, spg = "eps" if x["eps"] else "x0", on
        if case.method == "spg" and ("impute" in x or x.get("recg")):
            x0 = _guided_x0(x, common.settings_of(case.settings) if on else None)
            index = {t: k for k, t in enumerate(_schedule(x)[1])}
            model = lambda z, ts, **kw: x0(z, index[int(ts[0])], kw)  # noqa: E731
            pred, spg = "x0", False  # SPG inside x0
        args = mock.encode_text, SHAPE, _kwargs(x), pred, spg
        REFS[key] = gdconfig.reference(case, seed, model, *args)
    return REFS[key]


def _schedule(x: Dict[str, Any]):
    """(respaced betas float64 [N], timestep map, abar list [N]) from spg_motion.verify.reference."""
    steps = gdconfig.use_timesteps(x["spacing"])
    betas, tmap = ref.respace(ref.betas_for("cosine", STEPS), steps)
    return betas, tmap, [float(a) for a in np.cumprod(1.0 - np.asarray(betas))]


def _clean_fn(x: Dict[str, Any]):
    """clean(z, original timesteps [B], abar, kwargs) -> the model's x0 (from eps at abar), float64."""
    model, _ = _model(x, reference=True)

    def clean(z, ts, ab, kw):
        out = model(z, ts, **kw).double()
        return (z - math.sqrt(1.0 - ab) * out) / math.sqrt(ab) if x["eps"] else out

    return clean


def _guided_x0(x: Dict[str, Any], spg):
    """x0(x_t [B, 263, 1, T], spaced t, kwargs) float64: reference.spg (spg None: off) on the clean prediction, then CondMDI's overwrite."""
    _, tmap, abar = _schedule(x)
    n, clean = len(tmap), _clean_fn(x)
    scale, kernel, start, stop = spg or common.OFF

    def x0(x_t, t, kw):
        ts = torch.full((B,), tmap[t], dtype=torch.long)
        ab, y = abar[t], kw["y"]

        def weak(z):
            with torch.no_grad():
                return clean(z, ts, ab, kw)

        def guided(z):
            hat = clean(z, ts, ab, kw)
            if scale != 0 and ref.guided_step(n - 1 - t, n, start, stop):
                hat = ref.spg(weak, hat, ab, scale, kernel, -1, y["mask"])
            return hat

        # The overwrite, transcribed from CondMDI's p_mean_variance: reconstruction guidance
        # tilde = hat - (w_r sqrt(abar) / 2) grad_x sum(keys (target - hat)^2) (zero on keys),
        # then the keys (inpainting_mask and y['mask']) are the target (imputing) or hat.
        imputing = "impute" in x and t >= x["impute"]
        if "inpainting_mask" in y:
            keys = y["inpainting_mask"] & y["mask"]
            target = y["inpainted_motion"].double()
        if not x.get("recg"):
            hat = guided(x_t.double())
            return torch.where(keys, target, hat) if imputing else hat
        with torch.enable_grad():
            z = x_t.detach().double().requires_grad_(True)
            hat = guided(z)
            loss = torch.where(keys, (target - hat) ** 2, torch.zeros_like(hat))
            grad = torch.autograd.grad(loss.sum(), z)[0]
        grad = torch.where(keys, torch.zeros_like(grad), grad)
        tilde = hat.detach() - (x["recg"] * math.sqrt(ab) / 2.0) * grad
        return torch.where(keys, target if imputing else hat.detach(), tilde)

    return x0


def _step_errs(x: Dict[str, Any], spg, d) -> Dict[str, float]:
    """One p_mean_variance of d at 6 steps from random x_t [B, 263, 1, T] vs _guided_x0: err, keys, reverse (below)."""
    n, (_, tmap, abar) = d.num_timesteps, _schedule(x)
    x0, clean = _guided_x0(x, spg), _clean_fn(x)
    scale, kernel, start, stop = spg
    keys_err, reverse = [0.0], [float("inf")]

    def want(i, t, z, kw):
        # err: max rel. error of pred_xstart (eps: times sqrt(abar_t), x0's float32 condition)
        return x0(z, t, kw), math.sqrt(abar[t]) if x["eps"] else 1.0

    def also(k, i, t, z, kw, got, x0_t):
        if "impute" not in x or t < x["impute"]:
            return
        y = kw["y"]
        keys, target = y["inpainting_mask"] & y["mask"], y["inpainted_motion"]
        # keys: max |pred_xstart - target| on the keys of imputing steps (0: a hard constraint)
        keys_err[0] = max(keys_err[0], float((got - target).abs()[keys].max()))
        if scale != 0 and ref.guided_step(i, n, start, stop) and not x.get("recg"):
            # reverse: min rel. difference to the reverse order (SPG after the overwrite)
            ab, ts0 = abar[t], torch.full((B,), tmap[t], dtype=torch.long)
            torch.manual_seed(50 + k)
            with torch.no_grad():
                hat = torch.where(keys, target.double(), clean(z.double(), ts0, ab, kw))
                weak = lambda v: clean(v, ts0, ab, kw)  # noqa: E731
                rev = ref.spg(weak, hat, ab, scale, kernel, -1, y["mask"])
            reverse[0] = min(reverse[0], common.rel_err(rev, x0_t))

    fresh = lambda: (_model(x)[0], _kwargs(x))  # noqa: E731
    err = gdconfig.step_err(d, SHAPE, fresh, x["fp16"], want, also)
    return dict(err=err, keys=keys_err[0], reverse=reverse[0])


# ---------------------------------------------------------------- CondMDI's own rows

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


def _step_kind(x: Dict[str, Any]) -> str:
    """The step row of a case."""
    if x.get("recg") or "impute" in x:
        return "reconstruction guidance" if x.get("recg") else "imputation"
    if x["eps"]:
        return "eps text-to-motion, x sqrt(abar)"
    return "keyframe-conditioned" if x["kind"] == "keyframe" else "x0 text-to-motion"


def _extra(role: str, saved: Dict[str, Any], on) -> List[Row]:
    """This role's SPG (on(case)): steps, autocast, gradient, HOST_CASE's host reads; base saves them, patched makes rows."""
    mine = {}  # type: Dict[str, Any]
    for case in CASES:
        s = common.settings_of(case.settings)
        step = _step_errs(case.extra, s, on(case))
        mine[case.name] = dict(step=step, amp=[e[2] for e in RUNS[case.name, s][1]])
    c = CASES[0]
    fresh = lambda: (_model(c.extra)[0], _kwargs(c.extra))  # noqa: E731
    off, scale = _diffusion(c, None), c.settings["spg_scale"]
    mine["grad"] = gdconfig.grad_ratio_err(fresh, SHAPE, on(c), off, scale)
    c, seed = CASES[HOST_CASE], 3000 + HOST_CASE
    for key, d in (("reads", on(c)), ("reads_off", _diffusion(c, None))):
        mine[key] = common.host_reads(lambda: _sample(d, c, seed))
    if role == "base":
        saved["condmdi"] = mine
        return []
    return _own_rows(saved, mine)


def _own_rows(base: Dict[str, Any], mine: Dict[str, Any]) -> List[Row]:
    """CondMDI's own rows from both roles' measurements (base's in base['condmdi']) and RUNS."""
    theirs, v = base["condmdi"], {}  # type: Dict[str, Any], Dict[str, List[float]]
    add = lambda key, *errs: v.setdefault(key, []).extend(errs)  # noqa: E731
    for case in CASES:
        x, s, got = case.extra, common.settings_of(case.settings), base[case.name]
        a, b = mine[case.name], theirs[case.name]
        add(_step_kind(x), a["step"]["err"], b["step"]["err"])
        on, log = RUNS[case.name, s]
        k, d = 2 if x["cfg"] else 1, _diffusion(case, case.settings)
        want = common.expected_calls(d, s[2], s[3], k, True)
        for calls in (contract.steps_log(log), got["adapter"][1]):
            # with_grad loops: main calls with grad, weak ones without; else nothing has grad
            bad = sum(int(g) for _, g in calls)
            if x["main_grad"]:
                bad = common.no_grad_err(calls, want, k)
            add("no_grad", bad)
        if x["fp16"]:
            add("amp", *[int(not f) for f in a["amp"] + b["amp"]])
        if "impute" in x:
            add("keys", a["step"]["keys"], b["step"]["keys"])
            add("reverse", *[r for r in [a["step"]["reverse"]] if r != float("inf")])
        if x.get("impute") == 0:  # imputed up to the last step: the sample keeps them
            y = _kwargs(x)["y"]
            keys, target = y["inpainting_mask"] & y["mask"], y["inpainted_motion"]
            for out in (on, got["adapter"][0]):
                add("final", common.rel_err(out[keys], target[keys]))
    rows, inf = [], float("inf")
    for kind in sorted({_step_kind(c.extra) for c in CASES}):
        tol = STEP_TOL_RECG if kind == "reconstruction guidance" else STEP_TOL
        rows.append(row(OWN["step"] % kind, v[kind], tol, 6 * len(v[kind])))
    told = lambda e: float(not min(e, default=inf) > 100 * STEP_TOL)  # noqa: E731
    rows.append(row(OWN["keys"], v["keys"]))
    rows.append(row(OWN["reverse"], v.get("reverse", []), agg=told))
    rows.append(row(OWN["final"], v["final"], 1e-6))
    floor = lambda c: _groups(c) and (OWN["floor"] % _groups(c)[1], _groups(c)[2])
    args = CASES, 3000, base, _reference, floor, LOOP_TOL_AMPLIFIED
    rows += gdconfig.reference_rows(*args)
    reads = abs(mine["reads"] - theirs["reads_off"])
    reads += abs(theirs["reads"] - theirs["reads_off"])
    return rows + [
        row(OWN["no_grad"], v["no_grad"], agg=sum),
        row(OWN["grad"], [mine["grad"], theirs["grad"]], GRAD_TOL),
        row(OWN["amp"], v.get("amp", []), agg=sum),
        row(OWN["reads"], [reads], n=2),
    ]


# ---------------------------------------------------------------- CLI

PARSERS = G, C, O, E = ("generate_args", "cond_synt_args", "our_eval_args", "eval_args")
# args.json of a keyframe-conditioned CondMDI model and of a --use_ddim one (never loaded)
X0 = dict(predict_xstart=True, abs_3d=True)
KEYFRAME = dict(X0, keyframe_conditioned=True, arch="unet", dataset="humanml")
MODELS = dict(model=dict(KEYFRAME, noise_schedule="cosine", sigma_small=True))
MODELS.update(ddim=dict(X0, use_ddim=True))
WIDE = "--spg_scale 0.5 --spg_kernel 9 --spg_start 0.2 --spg_stop 0.6"
FLAGS = [  # (flags, settings) for each of PARSERS
    ("", common.OFF),
    ("--spg_preset gmd", GMD),
    ("--spg_preset gmd-cfg --guidance_param 2.5", GMD_CFG),
    ("--spg_preset mdm-humanml3d --spg_kernel 7", (0.3, 7, 0.0, 1.0)),
    ("--spg_preset gmd --spg_scale 0", (0.0, 7, 0.0, 1.0)),
    (WIDE, (0.5, 9, 0.2, 0.6)),
]
NAMES = [  # (flags, spg_name) for cond_synt_args and our_eval_args
    ("", ""),
    ("--spg_preset gmd", "_spg0.1_k7"),
    ("--spg_preset gmd-cfg --spg_stop 0.5", "_spg0.25_k3_from0.0_to0.5"),
    ("--spg_preset gmd --spg_scale 0", ""),
]
BAD = [
    (G, "--spg_kernel 4", "--spg_kernel"),
    (C, "--spg_stop -0.5", "--spg_stop"),
    (O, "--spg_start 0.8 --spg_stop 0.3", "--spg_start"),
    (C, "--spg_scale nan", "--spg_scale"),
    (O, "--spg_kernel 4.5", "--spg_kernel"),
    (G, "--spg_kernel 0", "--spg_kernel"),
    (C, "--spg_preset condmdi", "--spg_preset"),
    (E, "--spg_start 1.5", "--spg_start"),
]
COMPARE_GOOD = [
    (G, "--icg_scale 0.5", ICG),
    (C, "--sg_scale 0.3 --sg_shift 40", SG),
    (O, "--spg_preset gmd --spg_noise posterior", dict(spg_noise="posterior")),
    (E, "--icg_preset mdm-a2m", ICG),
]
COMPARE_BAD = [
    (G, "--spg_preset gmd --icg_scale 0.5", "--spg_scale and --icg_scale"),
    (O, "--icg_scale 0.5 --sg_scale 1 --sg_shift 2", "--icg_scale and --sg_scale"),
    (C, "--sg_scale 0.3", "--sg_shift"),
    (G, "--spg_noise pink", "--spg_noise"),
]
SIDE = "--spg_preset gmd --edit_mode benchmark_sparse --imputate --stop_imputation_at 1"
SIDE += " --reconstruction_guidance"


def _cli_rows(work: str, paths: Dict[str, str]) -> List[Row]:
    """Flags through CondMDI's parser_util into create_gaussian_diffusion, in SamplingOptions; then gdconfig's."""
    from utils import parser_util

    m = paths["model"]
    good = [(p, f, w) for p in PARSERS for f, w in FLAGS]
    # SPG flags live in SamplingOptions: the model's args.json (data/model/diffusion/training
    # options) never overwrites them, and CondMDI's own options still parse beside them.
    args = common.parse(C, m, SIDE)
    side = int(common.settings_of(args) != GMD) + int(not args.keyframe_conditioned)
    side += int(not (args.imputate and args.reconstruction_guidance))
    groups = ("Sampling", "Data", "Model", "Diffusion", "Training")
    fields = [dataclasses.fields(getattr(parser_util, g + "Options")) for g in groups]
    names = [{f.name for f in group} for group in fields]
    for name in gdconfig.SPG_KEYS + ("spg_preset",):
        side += int(name not in names[0]) + sum(int(name in f) for f in names[1:])
    check = "flags parse (%s) and reach the diffusion" % "/".join(PARSERS)
    rows = [Row(check, len(good), common.good_flags_err(good, m, STEPS), 0.0)]
    check = "flags in SamplingOptions (not overwritten from args.json), beside CondMDI's own"
    rows.append(Row(check, 28, side, 0.0))
    ddim = paths["ddim"]
    cli = (work, "condmdi-train", m, ddim, BAD, NAMES, (C, O), "START_X")
    return rows + gdconfig.cli_rows(*cli)
