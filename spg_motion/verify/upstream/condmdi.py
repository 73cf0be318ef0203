"""CondMDI child of the upstream harness: CondMDI's own sampling loops, keyframe paths, CFG and CLI.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``spg_motion.adapters.condmdi.enable_spg``) on, and saves the results into WORK. Role ``patched``
samples with the patched code, compares with ``base`` and with the float64
``spg_motion.verify.reference`` sampler, and drives the patched CLI (``utils/parser_util``,
``utils/model_util``).

Setting: CondMDI's ``SpacedDiffusion`` over its 1000-step cosine schedule (fixed small
variance), respaced to 50 steps, to ``ddim100`` (what ``--use_ddim`` gives) or not at all,
sampled with CondMDI's ``p_sample_loop`` / ``ddim_sample_loop`` (also with
``cond_fn_with_grad``). Models: MockDenoisers in HumanML3D's layout ``[B, 263, 1, 196]``,
batch of 3 with lengths 196, 120, 70 (``y['mask']``) and a text condition, called as CondMDI
calls its UNet, ``model(x, t, y=..., obs_x0=..., obs_mask=...)``:

- the text-to-motion model (``keyframe_conditioned`` off; ``sample.synthesize``), x0 or eps;
- the keyframe-conditioned model (``sample.conditional_synthesis``, ``eval_humanml_condmdi``),
  which overwrites its input with ``obs_x0`` where ``obs_mask`` is set, as CondMDI's UNet does;
- the keyframe paths of ``p_mean_variance`` (``sample.edit``): imputation of the
  prediction (``y['imputate']``, ``'conditional'``), reconstruction guidance
  (``y['reconstruction_guidance']``), both, with ``stop_imputation_at`` as CondMDI's README
  uses it; keyframes every 20 frames from CondMDI's own ``get_keyframes_mask``.

With and without CondMDI's ``ClassifierFreeSampleModel`` (``model/cfg_sampler.py``,
per-sample ``y['text_scale']``), and with ``conf.fp16`` under a recording stand-in of
``torch.cuda.amp``. The float64 reference composes, at every step, the model's clean
prediction, ``reference.spg`` and then CondMDI's overwrite (imputation / reconstruction
guidance), so a match shows SPG ran before the overwrite. Stand-ins only for spacy, clip,
einops, smplx (and scipy, matplotlib when not installed): imported by CondMDI's modules,
never called by the checks. ``np.float`` (removed in numpy 1.24, read by CondMDI's
quaternion module at import) is shimmed in this process only.
"""

import math
import os
import sys
from typing import Any, Callable, Dict, Iterator, List, Sequence, Tuple

import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, gdconfig, methods, stubs

B, NFEATS, T, STEPS = 3, 263, 196, 1000
SHAPE = (B, NFEATS, 1, T)
LENGTHS = [196, 120, 70]
TEXTS = ["a person walks forward", "a person throws a ball", "a person jumps"]
CFG_SCALE = [2.5, 1.5, 4.0]  # per-sample y['text_scale'] (CondMDI: guidance_param)
TRANSITION = 20  # keyframes every 20 frames (--edit_mode benchmark_sparse)
RECG_WEIGHT = 20.0  # --reconstruction_weight of CondMDI's README
MOCK_SEED = {"t2m": 21, "keyframe": 22}
# Errors are max |a - b| / max(1, |b|) against the float64 reference.
F64_TOL = 1e-9  # CondMDI's loop run in float64 (common.float64_sampling)
# One float32 p_mean_variance step (eps: times sqrt(abar), see _step_errs).
STEP_TOL = 2e-5
# ... with reconstruction guidance at weight 20: its gradient step (20 sqrt(abar) / 2 times
# a gradient through the model) multiplies the float32 rounding of the main call.
STEP_TOL_RECG = 5e-4
# CondMDI's float32 loops after all steps (50 to 1000). Float32 rounding is amplified by
# CFG scales up to 4 (main and weak call), by eps prediction (x0 from eps, 1 / sqrt(abar)
# up to 64 from t=990), by DDIM's deterministic steps and by reconstruction guidance; the
# float32 floor rows show the same drift with SPG off, and the float64 rows that every case
# agrees to F64_TOL once float32 is out of the way.
LOOP_TOL = 1e-4  # x0, no CFG, ancestral
LOOP_TOL_AMPLIFIED = 3e-2
# d pred_xstart / dx with SPG == (1 + s) * without: max |a - b| / max |b|.
GRAD_TOL = 1e-4
GMD = (0.1, 7, 0.0, 1.0)  # --spg_preset gmd, a first try without CFG
GMD_CFG = (0.25, 3, 0.0, 1.0)  # --spg_preset gmd-cfg, a first try with CFG
MDM_H = (0.3, 5, 0.0, 1.0)  # --spg_preset mdm-humanml3d
INTERVAL = (0.5, 5, 0.2, 0.6)

# Every case: model kind ('t2m' or 'keyframe'), loop (ddim_sample_loop always runs its
# _with_grad step), respacing, CFG, eps prediction, cond_fn_with_grad, keyframe path
# (impute: stop_imputation_at; recg: reconstruction guidance weight), conf.fp16, SPG
# settings (scale, kernel, start, stop), whether the float64 reference runs the loop.
CASES = [
    dict(name="t2m ddpm50", kind="t2m", loop="ddpm", spacing=[50], spg=GMD, ref=True),
    dict(
        name="t2m ddpm50+cfg",
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        spg=GMD_CFG,
        ref=True,
    ),
    # --use_ddim: CondMDI's scripts still call p_sample_loop, on the 'ddim100' respacing
    dict(
        name="t2m ddpm on ddim100",
        kind="t2m",
        loop="ddpm",
        spacing="ddim100",
        spg=MDM_H,
        ref=True,
    ),
    dict(
        name="t2m ddim100+cfg interval",
        kind="t2m",
        loop="ddim",
        spacing="ddim100",
        cfg=True,
        spg=INTERVAL,
        ref=True,
    ),
    dict(
        name="t2m ddpm50 with_grad",
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        grad=True,
        spg=GMD,
        ref=True,
    ),
    # eps: not from the first cosine step (t=999, abar ~ 1e-8, where x0 from eps amplifies
    # rounding 1e4 times); ddim100 starts at t=990
    dict(
        name="t2m ddpm on ddim100 eps",
        kind="t2m",
        loop="ddpm",
        spacing="ddim100",
        eps=True,
        spg=GMD,
        ref=True,
    ),
    # CondMDI's default: 1000 steps (no reference run: minutes of float64 on a CPU; the
    # 50-step and ddim100 respacings of the same schedule and loop have one)
    dict(
        name="t2m ddpm1000+cfg",
        kind="t2m",
        loop="ddpm",
        spacing=[STEPS],
        cfg=True,
        spg=GMD_CFG,
    ),
    dict(
        name="keyframe ddpm50+cfg",
        kind="keyframe",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        spg=GMD_CFG,
        ref=True,
    ),
    dict(
        name="keyframe ddim100 fp16",
        kind="keyframe",
        loop="ddim",
        spacing="ddim100",
        fp16=True,
        spg=GMD,
        ref=True,
    ),
    # conditional_synthesis with zero_keyframe_loss: the keyframe model and imputation to the end
    dict(
        name="keyframe ddpm50 imputation",
        kind="keyframe",
        loop="ddpm",
        spacing=[50],
        impute=0,
        spg=GMD,
        ref=True,
    ),
    dict(
        name="edit ddpm50 imputation",
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        impute=0,
        spg=GMD,
        ref=True,
    ),
    # README: --imputate --stop_imputation_at 1 --reconstruction_guidance --reconstruction_weight 20,
    # with CFG. No whole-loop reference: on the (untrained) mock, reconstruction guidance at
    # CondMDI's weights is an unstable feedback that amplifies any rounding (SPG off, float32
    # and float64 differ by O(100) after 50 steps); at weight 1 without CFG it is stable.
    dict(
        name="edit ddpm50+cfg imputation+recg w20",
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        impute=1,
        recg=RECG_WEIGHT,
        spg=GMD_CFG,
    ),
    dict(
        name="edit ddpm50 imputation+recg w1",
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        impute=1,
        recg=1.0,
        spg=GMD,
        ref=True,
    ),
    dict(
        name="edit ddpm50 recg w1 interval",
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        recg=1.0,
        spg=INTERVAL,
        ref=True,
    ),
    dict(
        name="edit ddim100 imputation fp16",
        kind="t2m",
        loop="ddim",
        spacing="ddim100",
        impute=0,
        fp16=True,
        spg=GMD,
        ref=True,
    ),
]


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """The rows of one role (base: saves its results, no rows)."""
    common.setup(np_float=True)  # CondMDI's quaternion module reads np.float at import
    stubs.install(
        "spacy", "clip", "einops", "smplx", *stubs.missing("scipy", "matplotlib")
    )
    return common.by_role(
        role,
        lambda: _base(work),
        lambda: _patched(tree, work),
        lambda: methods.rows(_upstream(work), tree),
    )


# ---------------------------------------------------------------- CondMDI plumbing


def _diffusion(case: Dict[str, Any], spg: gdconfig.Settings):
    """CondMDI's SpacedDiffusion as create_gaussian_diffusion builds it."""
    return gdconfig.diffusion(case, spg, bool(case.get("eps")))


class _Mock(common.LoggingMock):
    """CondMDI's UNet call signature; logs (timesteps, grad enabled, in enabled autocast) per call.

    keyframe_conditioned: the input is overwritten with obs_x0 where obs_mask is set and the
    mask is an input too, as MDM_UNET.forward does (it concatenates the mask as channels).
    """

    def __init__(self, kind: str, pred: str) -> None:
        super().__init__(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED[kind])
        self.keyframe_conditioned = kind == "keyframe"
        self.cond_mode = "text"  # what CondMDI's ClassifierFreeSampleModel accepts

    def record(self, x):
        return (gdconfig.in_autocast(),)

    def forward(self, x, timesteps, y=None, obs_x0=None, obs_mask=None):
        if self.keyframe_conditioned:
            x = obs_x0 * obs_mask + x * (~obs_mask)
            x = x + 0.25 * obs_mask.to(x.dtype)
        return super().forward(x, timesteps, y)


def _model(case: Dict[str, Any], reference: bool = False):
    """(model to sample with, the logging mock): the mock, or CondMDI's CFG wrapper around it.

    reference=True: the same function for spg_motion.verify.reference (float64 inputs), CFG combined here.
    """
    mock = _Mock(case["kind"], "eps" if case.get("eps") else "x0")
    mock.eval()
    if not case.get("cfg"):
        return mock, mock
    if reference:

        def cfg(x, ts, y=None, **kw):
            c, u = mock(x, ts, y, **kw), mock(x, ts, dict(y, uncond=True), **kw)
            return u + y["text_scale"].to(x.dtype).view(-1, 1, 1, 1) * (c - u)

        return cfg, mock
    from model.cfg_sampler import ClassifierFreeSampleModel

    return ClassifierFreeSampleModel(mock), mock


def _motion() -> torch.Tensor:
    """The observed ('ground truth') motion [B, 263, 1, T]: smooth in time, fixed seed."""
    g = torch.Generator()
    g.manual_seed(31)
    w = torch.randn(B, NFEATS, 1, 8, generator=g, dtype=torch.float32)
    f = torch.arange(T, dtype=torch.float32) / T
    k = torch.arange(1, 9, dtype=torch.float32)
    basis = torch.sin(math.pi * k[:, None] * f[None, :] + k[:, None])  # [8, T]
    return torch.einsum("bcfk,kt->bcft", w, basis) * 0.7


def _keyframes(motion: torch.Tensor) -> torch.Tensor:
    """CondMDI's own keyframe mask (every TRANSITION frames, all features), bool [B, 263, 1, T]."""
    from utils.editing_util import get_keyframes_mask

    mask, _ = get_keyframes_mask(
        data=motion,
        lengths=torch.tensor(LENGTHS),
        edit_mode="benchmark_sparse",
        trans_length=TRANSITION,
        feature_mode="pos_rot_vel",
        get_joint_mask=True,
        n_keyframes=5,
    )
    return mask


def _kwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as CondMDI's scripts build them (synthesize, conditional_synthesis, edit)."""
    from spg_motion.verify.mocks import make_mask

    y = {
        "mask": make_mask(LENGTHS, T),
        "lengths": torch.tensor(LENGTHS),
        "text": list(TEXTS),
        "diffusion_steps": STEPS,
    }
    kw = {"y": y}
    if case.get("cfg"):
        y["text_scale"] = torch.tensor(CFG_SCALE, dtype=torch.float32)
    if case["kind"] == "keyframe" or "impute" in case or case.get("recg"):
        motion = _motion()
        keys = _keyframes(motion)
        if case["kind"] == "keyframe":
            kw["obs_x0"], kw["obs_mask"] = motion, keys
        y["inpainted_motion"], y["inpainting_mask"] = motion, keys
    if "impute" in case:
        y["imputate"] = 1
        y["stop_imputation_at"] = case["impute"]
        y["replacement_distribution"] = "conditional"
    if case.get("recg"):
        y["reconstruction_guidance"] = True
        y["reconstruction_weight"] = case["recg"]
        y["gradient_schedule"] = None
        y["stop_recguidance_at"] = 0
    return kw


def _sample(diffusion, case: Dict[str, Any], seed: int):
    """One CondMDI sampling loop of the case: (sample float32 [B, 263, 1, T], per-call log)."""
    model, mock = _model(case)
    loop = (
        diffusion.p_sample_loop
        if case["loop"] == "ddpm"
        else diffusion.ddim_sample_loop
    )
    torch.manual_seed(seed)
    with gdconfig.recording_amp(bool(case.get("fp16"))):
        out = loop(
            model,
            SHAPE,
            clip_denoised=False,
            model_kwargs=_kwargs(case),
            progress=False,
            cond_fn_with_grad=bool(case.get("grad")),
        )
    return out.detach().clone(), mock.log


def _steps(log) -> List[Tuple[int, bool, bool]]:
    """A mock's call log as (original timestep, grad enabled, in enabled autocast)."""
    return [(int(ts.reshape(-1)[0]), g, a) for ts, g, a in log]


def _seed(i: int) -> int:
    return 3000 + i


def _grad_ratio_err(case: Dict[str, Any], diffusion_on, diffusion_off) -> float:
    """gdconfig.grad_ratio_err of the case's model."""
    fresh = lambda: (_model(case)[0], _kwargs(case))  # noqa: E731
    return gdconfig.grad_ratio_err(
        fresh, SHAPE, diffusion_on, diffusion_off, case["spg"][0]
    )


# ---------------------------------------------------------------- role base


def _base(work: str) -> List[Row]:
    """Unpatched CondMDI: SPG off, and the adapter with SPG on; saved to WORK/condmdi_base.pt."""
    from spg_motion.adapters.condmdi import enable_spg

    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(CASES):
        off, off_log = _sample(_diffusion(case, None), case, _seed(i))
        d = enable_spg(_diffusion(case, None), *case["spg"])
        on, on_log = _sample(d, case, _seed(i))
        step = _step_errs(case, enable_spg(_diffusion(case, None), *case["spg"]))
        saved[case["name"]] = dict(
            off=(off, _steps(off_log)), adapter=(on, _steps(on_log)), step=step
        )
    case = CASES[0]
    on = enable_spg(_diffusion(case, None), *case["spg"])
    saved["grad"] = _grad_ratio_err(case, on, _diffusion(case, None))
    saved["host_reads_off"] = saved["host_reads_adapter"] = 0
    for i, case in _host_cases():
        for key, d in (
            ("host_reads_off", _diffusion(case, None)),
            ("host_reads_adapter", enable_spg(_diffusion(case, None), *case["spg"])),
        ):
            saved[key] += common.host_reads(lambda: _sample(d, case, _seed(i)))
    common.save_base(work, "condmdi", saved)
    return []


def _host_cases() -> List[Tuple[int, Dict[str, Any]]]:
    """(index, case) of the host-read check: text-to-motion, and imputation (which reads t itself)."""
    names = ("t2m ddpm50", "edit ddpm50 imputation")
    return [(i, c) for i, c in enumerate(CASES) if c["name"] in names]


# ---------------------------------------------------------------- the float64 reference


def _schedule(case: Dict[str, Any]):
    """(respaced betas float64 [N], timestep map, abar float64 list [N]) from spg_motion.verify.reference."""
    from spg_motion.verify import reference as ref

    betas, tmap = ref.respace(
        ref.betas_for("cosine", STEPS), gdconfig.use_timesteps(case["spacing"])
    )
    abar, run = [], 1.0
    for b in betas:
        run = run * (1.0 - float(b))
        abar.append(run)
    return betas, tmap, abar


def _clean_fn(case: Dict[str, Any]) -> Callable[..., torch.Tensor]:
    """clean(x, orig_ts, ab, kwargs) -> the model's x0 (eps converted at abar ab), float64."""
    model, _ = _model(case, reference=True)

    def clean(x, ts, ab, kw):
        out = model(x, ts, **kw).double()
        if case.get("eps"):
            return (x - math.sqrt(1.0 - ab) * out) / math.sqrt(ab)
        return out

    return clean


def _guided_x0(case: Dict[str, Any]) -> Callable[..., torch.Tensor]:
    """x0(x, t_spaced, kwargs): SPG (reference.spg) on the clean prediction, then CondMDI's overwrite.

    The overwrite (transcribed from CondMDI's p_mean_variance, independent of its code):
    reconstruction guidance tilde = hat - (w_r sqrt(abar) / 2) * (grad_x of
    sum(keys * (target - hat)^2), zero on keys), then the keyframes (keys = inpainting_mask
    and y['mask']) are the target (imputing) or hat (not imputing); imputation alone puts the
    target on the keys. Draws the SPG noise from the global generator before the weak call.
    """
    from spg_motion.verify import reference as ref

    _, tmap, abar = _schedule(case)
    n = len(tmap)
    clean = _clean_fn(case)
    scale, kernel, start, stop = case["spg"]

    def x0(x, t, kw, spg=True):
        ts = torch.full((B,), tmap[t], dtype=torch.long)
        ab = abar[t]
        y = kw["y"]
        mask = y["mask"]

        def weak(z):
            with torch.no_grad():
                return clean(z, ts, ab, kw)

        def guided(z):
            hat = clean(z, ts, ab, kw)
            if spg and scale != 0 and ref.guided_step(n - 1 - t, n, start, stop):
                hat = ref.spg(weak, hat, ab, scale, kernel, -1, mask)
            return hat

        imputing = "impute" in case and t >= case["impute"]
        if case.get("recg"):
            keys = y["inpainting_mask"] & mask
            target = y["inpainted_motion"].double()
            with torch.enable_grad():
                z = x.detach().double().requires_grad_(True)
                hat = guided(z)
                loss = torch.where(keys, (target - hat) ** 2, torch.zeros_like(hat))
                grad = torch.autograd.grad(loss.sum(), z)[0]
            grad = torch.where(keys, torch.zeros_like(grad), grad)
            hat = hat.detach()
            tilde = hat - (case["recg"] * math.sqrt(ab) / 2.0) * grad
            return torch.where(keys, target if imputing else hat, tilde)
        hat = guided(x.double())
        if imputing:
            keys = y["inpainting_mask"] & mask
            return torch.where(keys, y["inpainted_motion"].double(), hat)
        return hat

    return x0


def _reference(case: Dict[str, Any], seed: int, spg: bool = True) -> torch.Tensor:
    """spg_motion.verify.reference.sample for the case (SPG on, or off), float64.

    Without a keyframe path: reference.sample's own SPG. With one: reference.sample (spg off)
    driven by _guided_x0, which does SPG and then the overwrite at the step's noise level.
    """
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    betas, tmap, _ = _schedule(case)
    kw = _kwargs(case)
    scale, kernel, start, stop = case["spg"]
    torch.manual_seed(seed)
    if "impute" in case or case.get("recg"):
        x0 = _guided_x0(case)
        index = {t: k for k, t in enumerate(tmap)}

        def model(x, ts, **kw):
            return x0(x, index[int(ts[0])], kw, spg)

        with torch.no_grad():
            return ref.sample(
                model, SHAPE, betas, tmap, method=case["loop"], model_kwargs=kw
            )
    model = _clean_model(case)
    g = dict(
        scale=scale,
        kernel=kernel,
        start=start,
        stop=stop,
        dim=-1,
        mask=make_mask(LENGTHS, T),
    )
    with torch.no_grad():
        return ref.sample(
            model,
            SHAPE,
            betas,
            tmap,
            method=case["loop"],
            var="small",
            pred="eps" if case.get("eps") else "x0",
            model_kwargs=kw,
            spg=g if spg else None,
        )


def _clean_model(case: Dict[str, Any]):
    """The case's model for reference.sample (its own output type; CFG combined here)."""
    model, _ = _model(case, reference=True)
    return model


def _step_errs(case: Dict[str, Any], diffusion) -> Dict[str, float]:
    """One p_mean_variance at 6 steps from random x_t against _guided_x0 (same noise).

    err: max rel. error of pred_xstart (for eps scaled by sqrt(abar_t), the float32 condition
    of x0 from eps); keys: max |pred_xstart - target| on the keyframes of imputing steps
    (0 = the hard constraint holds exactly); reverse: the smallest rel. difference between
    the reference and the reverse order (overwrite first, then SPG) on the imputing steps,
    so the check can tell the orders apart.
    """
    from spg_motion.verify import reference as ref

    n = diffusion.num_timesteps
    _, tmap, abar = _schedule(case)
    x0 = _guided_x0(case)
    scale, kernel, start, stop = case["spg"]
    err, keys_err, reverse = 0.0, 0.0, float("inf")
    for k, i in enumerate(sorted({0, 1, n // 3, n // 2, n - 2, n - 1})):
        t = n - 1 - i
        g = torch.Generator()
        g.manual_seed(100 + k)
        x = torch.randn(SHAPE, generator=g)
        ts = torch.full((B,), t, dtype=torch.long)
        model, _ = _model(case)
        kw = _kwargs(case)
        torch.manual_seed(50 + k)
        with torch.no_grad(), gdconfig.recording_amp(bool(case.get("fp16"))):
            got = diffusion.p_mean_variance(
                model, x, ts, clip_denoised=False, model_kwargs=kw
            )["pred_xstart"]
        torch.manual_seed(50 + k)
        want = x0(x, t, kw)
        a = math.sqrt(abar[t]) if case.get("eps") else 1.0
        err = max(err, common.rel_err(got, want) * a)
        if "impute" in case and t >= case["impute"]:
            y = kw["y"]
            keys = y["inpainting_mask"] & y["mask"]
            target = y["inpainted_motion"]
            keys_err = max(keys_err, float((got - target).abs()[keys].max()))
            if (
                scale != 0
                and ref.guided_step(i, n, start, stop)
                and not case.get("recg")
            ):
                # the reverse order: SPG on the imputed prediction, nothing overwritten after
                clean = _clean_fn(case)
                ab, ts0 = abar[t], torch.full((B,), tmap[t], dtype=torch.long)
                torch.manual_seed(50 + k)
                with torch.no_grad():
                    hat = torch.where(
                        keys, target.double(), clean(x.double(), ts0, ab, kw)
                    )
                    rev = ref.spg(
                        lambda z: clean(z, ts0, ab, kw),
                        hat,
                        ab,
                        scale,
                        kernel,
                        -1,
                        y["mask"],
                    )
                reverse = min(reverse, common.rel_err(rev, want))
    return dict(err=err, keys=keys_err, reverse=reverse)


# ---------------------------------------------------------------- role patched


def _expected_calls(case: Dict[str, Any], diffusion, spg_on: bool) -> Dict[int, int]:
    """Model calls per original timestep: 1 (2 with CFG) per step, twice that on guided steps."""
    _, _, start, stop = case["spg"]
    k = 2 if case.get("cfg") else 1
    return common.expected_calls(diffusion, start, stop, k, spg_on)


def _calls_err(log: List[Tuple[int, bool, bool]], want: Dict[int, int]) -> int:
    """sum over timesteps of |calls seen - calls wanted|."""
    return common.calls_err([ts for ts, _, _ in log], want)


def _with_grad(case: Dict[str, Any]) -> bool:
    """Whether the main calls run with grad: the _with_grad loops (ddim_sample_loop always), recg."""
    return bool(case.get("grad") or case.get("recg") or case["loop"] == "ddim")


def _amplified(case: Dict[str, Any]) -> bool:
    """Cases whose float32 rounding is amplified (CFG, eps, DDIM, reconstruction guidance)."""
    return bool(
        case.get("cfg") or case.get("eps") or case["loop"] == "ddim" or case.get("recg")
    )


def _patched(tree: str, work: str) -> List[Row]:
    """Compare the patched CondMDI with the unpatched run, the adapter and the reference; check the CLI."""
    import spg_core
    from diffusion import gaussian_diffusion as gd

    base = common.load_base(work, "condmdi")
    rows = [common.vendored_row(tree, spg_core, gd)]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = 0.0
    no_grad = amp_out = amp_calls = 0.0
    n_grad = 0
    f64 = {}  # type: Dict[str, List[Any]]
    f32 = {False: [0.0, []], True: [0.0, []]}  # type: Dict[bool, List[Any]]
    floor = {False: [0.0, []], True: [0.0, []]}  # type: Dict[bool, List[Any]]
    step = {}  # type: Dict[str, List[Any]]
    keys_err, final_keys, reverse = 0.0, 0.0, float("inf")
    n_keys = n_final = n_reverse = 0
    adapter_ref = 0.0
    for i, case in enumerate(CASES):
        got = base[case["name"]]
        d_off = _diffusion(case, None)
        off, off_log = _sample(d_off, case, _seed(i))
        off_log = _steps(off_log)
        off_diff = max(off_diff, common.bit_diff(off, got["off"][0]))
        off_calls += abs(len(off_log) - len(got["off"][1]))
        off_calls += _calls_err(off_log, _expected_calls(case, d_off, False))

        d_on = _diffusion(case, case["spg"])
        on, on_log = _sample(d_on, case, _seed(i))
        on_log = _steps(on_log)
        want = _expected_calls(case, d_on, True)
        on_calls += _calls_err(on_log, want)
        adapter_diff = max(adapter_diff, common.bit_diff(on, got["adapter"][0]))
        adapter_calls += abs(len(on_log) - len(got["adapter"][1]))
        adapter_calls += _calls_err(got["adapter"][1], want)
        k = 2 if case.get("cfg") else 1
        for log in (on_log, got["adapter"][1]):
            if _with_grad(case):
                no_grad += common.no_grad_err([(s, g) for s, g, _ in log], want, k)
                n_grad += 1
            else:  # under the loops' no_grad nothing has grad
                no_grad += sum(1 for _, g, _ in log if g)
            if case.get("fp16"):
                amp_out += sum(1 for _, _, a in log if not a)
                amp_calls += len(log)

        kind = _step_kind(case)
        s = _step_errs(case, d_on)
        acc = step.setdefault(kind, [0.0, 0])
        acc[0] = max(acc[0], s["err"], got["step"]["err"])
        acc[1] += 1
        if "impute" in case:
            keys_err = max(keys_err, s["keys"], got["step"]["keys"])
            n_keys += 1
            if s["reverse"] != float("inf"):
                reverse = min(reverse, s["reverse"])
                n_reverse += 1
            if (
                case["impute"] == 0
            ):  # imputed up to the last step: the sample keeps them
                y = _kwargs(case)["y"]
                keys = y["inpainting_mask"] & y["mask"]
                for sample in (on, got["adapter"][0]):
                    final_keys = max(
                        final_keys,
                        common.rel_err(sample[keys], y["inpainted_motion"][keys]),
                    )
                n_final += 1

        if case.get("ref"):
            ref = _reference(case, _seed(i))
            with common.float64_sampling():
                on64, _ = _sample(d_on, case, _seed(i))
            acc = f64.setdefault(case["loop"], [0.0, []])
            acc[0] = max(acc[0], common.rel_err(on64, ref))
            acc[1].append(case["name"])
            amp = _amplified(case)
            f32[amp][0] = max(f32[amp][0], common.rel_err(on, ref))
            f32[amp][1].append(case["name"])
            floor[amp][0] = max(
                floor[amp][0], common.rel_err(off, _reference(case, _seed(i), False))
            )
            floor[amp][1].append(case["name"])
            adapter_ref = max(adapter_ref, common.rel_err(got["adapter"][0], ref))

    n = len(CASES)
    rows += [
        Row("SPG off: patched loops bit-identical to unpatched", n, off_diff, 0.0),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    for kind in sorted(step):
        err, cases = step[kind]
        rows.append(
            Row(
                "SPG on: one p_mean_variance step, pred_xstart vs reference (%s; patch, adapter)"
                % kind,
                12 * cases,
                err,
                STEP_TOL_RECG if kind == "reconstruction guidance" else STEP_TOL,
            )
        )
    rows += [
        Row(
            "SPG on, imputation: keyframes of pred_xstart == observed motion exactly (patch, adapter)",
            2 * n_keys,
            keys_err,
            0.0,
        ),
        Row(
            "SPG on, imputation: the reverse order (SPG after the overwrite) is told apart (min rel. diff)",
            n_reverse,
            float(not reverse > 100 * STEP_TOL),
            0.0,
        ),
        Row(
            "SPG on, imputation to the end: keyframes of the sample == observed motion (patch, adapter)",
            2 * n_final,
            final_keys,
            1e-6,
        ),
    ]
    fns = {"ddpm": "p_sample_loop", "ddim": "ddim_sample_loop"}
    for loop in sorted(f64):
        err, names = f64[loop]
        rows.append(
            Row(
                "SPG on: %s (float64 run) vs reference (%s)"
                % (fns[loop], ", ".join(names)),
                len(names),
                err,
                F64_TOL,
            )
        )
    for amp, what, tol in (
        (False, "x0, no CFG, ancestral", LOOP_TOL),
        (True, "CFG/eps/DDIM/recg", LOOP_TOL_AMPLIFIED),
    ):
        for table, label in ((floor, "float32 floor: SPG off"), (f32, "SPG on")):
            err, names = table[amp]
            rows.append(
                Row(
                    "%s: loops (float32) vs reference, %s" % (label, what),
                    len(names),
                    err,
                    tol,
                )
            )
    rows += [
        Row("SPG on: +1 model call per guided step, 0 unguided", n, on_calls, 0.0),
        Row(
            "SPG on: main calls with grad only where CondMDI has it (with_grad loops, recg), weak calls never (patch, adapter)",
            2 * n,
            no_grad,
            0.0,
        ),
        _grad_row(base),
        Row(
            "SPG on, conf.fp16: every call (main, weak) inside autocast(enabled) (patch, adapter)",
            int(amp_calls),
            amp_out if amp_calls else float("nan"),
            0.0,
        ),
        Row("adapter on unpatched == patched (bit-identical)", n, adapter_diff, 0.0),
        Row("adapter on unpatched: same model calls as patched", n, adapter_calls, 0.0),
        Row(
            "adapter on unpatched vs reference",
            sum(1 for c in CASES if c.get("ref")),
            adapter_ref,
            LOOP_TOL_AMPLIFIED,
        ),
        _host_read_row(base),
    ]
    rows += _cli_rows(work)
    return rows


def _step_kind(case: Dict[str, Any]) -> str:
    """The row a case's step check goes to."""
    if case.get("recg"):
        return "reconstruction guidance"
    if "impute" in case:
        return "imputation"
    if case.get("eps"):
        return "eps text-to-motion, x sqrt(abar)"
    if case["kind"] == "keyframe":
        return "keyframe-conditioned"
    return "x0 text-to-motion"


def _grad_row(base: Dict[str, Any]) -> Row:
    """The weak term is detached: d pred_xstart / dx == (1 + s) * unguided, patch and adapter."""
    case = CASES[0]
    on, off = _diffusion(case, case["spg"]), _diffusion(case, None)
    err = max(_grad_ratio_err(case, on, off), base["grad"])
    return Row(
        "SPG on: weak term detached, d pred_xstart/dx = (1+s) x unguided (patch, adapter)",
        2,
        err,
        GRAD_TOL,
    )


def _host_read_row(base: Dict[str, Any]) -> Row:
    """Host reads of tensors in two loops (one imputing): patched, SPG on, default interval == unpatched."""
    reads = 0
    for i, case in _host_cases():
        d = _diffusion(case, case["spg"])
        reads += common.host_reads(lambda: _sample(d, case, _seed(i)))
    return common.host_read_row(reads, base)


# ---------------------------------------------------------------- CLI


PARSERS = ("generate_args", "cond_synt_args", "our_eval_args", "eval_args")


def _write_model_dirs(work: str) -> Dict[str, str]:
    """args.json of a keyframe-conditioned CondMDI model and of a --use_ddim one; the model paths."""
    models = {
        "model": dict(
            predict_xstart=True,
            abs_3d=True,
            keyframe_conditioned=True,
            arch="unet",
            dataset="humanml",
            noise_schedule="cosine",
            sigma_small=True,
        ),
        "ddim": dict(predict_xstart=True, abs_3d=True, use_ddim=True),
    }
    return gdconfig.write_model_dirs(work, "condmdi-", models)


def _cli_rows(work: str) -> List[Row]:
    """Flags through CondMDI's parser_util into create_gaussian_diffusion; names; bad values; absent = off."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    paths = _write_model_dirs(work)
    m = paths["model"]
    off = (0.0, 5, 0.0, 1.0)
    flags = [
        ([], off),
        (["--spg_preset", "gmd"], GMD),
        (["--spg_preset", "gmd-cfg", "--guidance_param", "2.5"], GMD_CFG),
        (["--spg_preset", "mdm-humanml3d", "--spg_kernel", "7"], (0.3, 7, 0.0, 1.0)),
        (["--spg_preset", "gmd", "--spg_scale", "0"], (0.0, 7, 0.0, 1.0)),
        (
            ["--spg_scale", "0.5", "--spg_kernel", "9"]
            + ["--spg_start", "0.2", "--spg_stop", "0.6"],
            (0.5, 9, 0.2, 0.6),
        ),
    ]
    good = [(p, f, w) for p in PARSERS for f, w in flags]
    good_err = common.good_flags_err(good, m, STEPS)

    # SPG flags live in SamplingOptions: the model's args.json (data/model/diffusion/training
    # options) never overwrites them, and the real CondMDI options still parse beside them.
    side_err = 0
    argv = ["--spg_preset", "gmd", "--edit_mode", "benchmark_sparse", "--imputate"]
    argv += ["--stop_imputation_at", "1", "--reconstruction_guidance"]
    args = common.parse("cond_synt_args", m, argv)
    side_err += int(common.settings_of(args) != GMD)
    side_err += int(not (args.imputate and args.reconstruction_guidance))
    side_err += int(not args.keyframe_conditioned)  # from args.json
    for name in ("spg_scale", "spg_kernel", "spg_start", "spg_stop", "spg_preset"):
        side_err += int(
            name not in {f.name for f in _fields(parser_util.SamplingOptions)}
        )
        for cls in (
            "DataOptions",
            "ModelOptions",
            "DiffusionOptions",
            "TrainingOptions",
        ):
            fields = {f.name for f in _fields(getattr(parser_util, cls))}
            side_err += int(name in fields)

    # The checks' schedules are create_gaussian_diffusion's (1000 steps; 'ddim100' with --use_ddim).
    sched_err = gdconfig.schedule_err(
        create_gaussian_diffusion,
        common.parse,
        dict(full=m, ddim=paths["ddim"]),
        lambda spacing: _diffusion(dict(spacing=spacing), None),
        mean_type="START_X",
    )

    # Output and log names carry the SPG settings (spg_name; the entry points append it).
    names = [
        ([], ""),
        (["--spg_preset", "gmd"], "_spg0.1_k7"),
        (["--spg_preset", "gmd-cfg", "--spg_stop", "0.5"], "_spg0.25_k3_from0.0_to0.5"),
        (["--spg_preset", "gmd", "--spg_scale", "0"], ""),
    ]
    name_err = 0
    for argv, want in names:
        for parser in ("cond_synt_args", "our_eval_args"):
            got = parser_util.spg_name(common.parse(parser, m, argv))
            if got != want:
                sys.stderr.write("spg_name(%s) = %r, want %r\n" % (argv, got, want))
            name_err += int(got != want)

    bad = [
        ("generate_args", ["--spg_kernel", "4"], "--spg_kernel"),
        ("cond_synt_args", ["--spg_stop", "-0.5"], "--spg_stop"),
        ("our_eval_args", ["--spg_start", "0.8", "--spg_stop", "0.3"], "--spg_start"),
        ("cond_synt_args", ["--spg_scale", "nan"], "--spg_scale"),
        ("our_eval_args", ["--spg_kernel", "4.5"], "--spg_kernel"),
        ("generate_args", ["--spg_kernel", "0"], "--spg_kernel"),
        ("cond_synt_args", ["--spg_preset", "condmdi"], "--spg_preset"),
        ("eval_args", ["--spg_start", "1.5"], "--spg_start"),
    ]
    bad_err = common.bad_flags_err(bad, m)

    # Absent settings: training args, an old args.json loaded as a namespace.
    old = gdconfig.old_args(common.parse("generate_args", m, []))
    absent = common.absent_err(os.path.join(work, "condmdi-train"), old)

    # Bad config values of the patched GaussianDiffusion name the field.
    kw_err = gdconfig.config_err(lambda spg: _diffusion(dict(spacing=[50]), spg))
    return [
        Row(
            "flags parse (%s) and reach the diffusion" % "/".join(PARSERS),
            len(good),
            good_err,
            0.0,
        ),
        Row(
            "flags in SamplingOptions (not overwritten from args.json), beside CondMDI's own",
            28,
            side_err,
            0.0,
        ),
        Row(
            "checks use create_gaussian_diffusion's schedules (1000 steps, ddim100)",
            2,
            sched_err,
            0.0,
        ),
        Row("output/log names carry the SPG settings", 2 * len(names), name_err, 0.0),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0),
        Row("bad spg_* config values: ValueError naming the field", 5, kw_err, 0.0),
    ]


def _fields(cls) -> Sequence[Any]:
    """dataclasses.fields of an options class."""
    import dataclasses

    return dataclasses.fields(cls)


# ---------------------------------------------------------------- role compare (ICG, SG, SAG's noise)


def _ccase(name, method, settings, **kw) -> methods.Case:
    """A compare case; extra: this harness's case keys (kind, loop, spacing, cfg, eps, fp16)."""
    extra = dict(name=name, **kw)
    return methods.Case(
        name,
        method,
        settings,
        cfg=bool(kw.get("cfg")),
        grad=_with_grad(extra),
        extra=extra,
    )


COMPARE = [
    _ccase(
        "icg t2m ddpm50",
        "icg",
        dict(icg_scale=0.5),
        kind="t2m",
        loop="ddpm",
        spacing=[50],
    ),
    _ccase(
        "icg t2m ddpm50+cfg",
        "icg",
        dict(icg_scale=0.5),
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        cfg=True,
    ),
    _ccase(
        "icg keyframe ddim100 fp16 (keyframes kept)",
        "icg",
        dict(icg_scale=0.5),
        kind="keyframe",
        loop="ddim",
        spacing="ddim100",
        fp16=True,
    ),
    _ccase(
        "sg t2m ddpm on ddim100 with_grad (dt 40 of 1000)",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        kind="t2m",
        loop="ddpm",
        spacing="ddim100",
        grad=True,
    ),
    _ccase(
        "sg keyframe ddpm50+cfg",
        "sg",
        dict(sg_scale=0.3, sg_shift=20),
        kind="keyframe",
        loop="ddpm",
        spacing=[50],
        cfg=True,
    ),
    _ccase(
        "spg posterior t2m ddpm50+cfg with_grad",
        "spg_posterior",
        dict(spg_scale=0.25, spg_noise="posterior"),
        kind="t2m",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        spg_kernel=3,
        grad=True,
    ),
]


def _csample(d, case: methods.Case, seed: int):
    """One CondMDI loop of a compare case: (sample, [(original timestep, grad enabled)])."""
    out, log = _sample(d, case.extra, seed)
    return out, [(t, g) for t, g, _ in _steps(log)]


def _creference(case: methods.Case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample with the case's method (float64)."""
    c = case.extra
    model, mock = _model(c, reference=True)
    pred = "eps" if c.get("eps") else "x0"
    kwargs = lambda: _kwargs(c)  # noqa: E731
    return gdconfig.reference_sample(
        case, seed, model, mock, SHAPE, kwargs, pred, LENGTHS, T
    )


def _upstream(work: str) -> methods.Upstream:
    """CondMDI for the shared compare rows (the cases whose loops run the model with grad check the weak call has none)."""
    base = common.load_base(work, "condmdi")
    plain = [c for c in CASES if "impute" not in c and not c.get("recg")]

    def off_runs():
        out = []
        for i, case in enumerate(CASES):
            if case in plain:
                got, log = _sample(_diffusion(case, None), case, _seed(i))
                out.append((case["name"], got, [(t, g) for t, g, _ in _steps(log)]))
        return out

    return methods.Upstream(
        name="condmdi",
        cases=COMPARE,
        diffusion=lambda case, settings: _diffusion(case.extra, settings),
        sample=_csample,
        reference=_creference,
        float64=common.float64_sampling,
        calls_per_step=lambda case: 2 if case.cfg else 1,
        steps=lambda d: (d.timestep_map[::-1], d.original_num_steps),
        f32_tol=LOOP_TOL_AMPLIFIED,
        off_runs=off_runs,
        base_off={
            c["name"]: (
                base[c["name"]]["off"][0],
                [(t, g) for t, g, _ in base[c["name"]]["off"][1]],
            )
            for c in plain
        },
        cli=lambda: _compare_cli(work),
    )


def _compare_cli(work: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through CondMDI's dataclass parsers."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    paths = _write_model_dirs(os.path.join(work, "compare"))
    m = paths["model"]
    good = [
        ("generate_args", ["--icg_scale", "0.5"], dict(icg_scale=0.5)),
        (
            "cond_synt_args",
            ["--sg_scale", "0.3", "--sg_shift", "40"],
            dict(sg_scale=0.3, sg_shift=40),
        ),
        (
            "our_eval_args",
            ["--spg_preset", "gmd", "--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
        ("eval_args", ["--icg_preset", "mdm-a2m"], dict(icg_scale=0.5)),
    ]
    bad = [
        (
            "generate_args",
            ["--spg_preset", "gmd", "--icg_scale", "0.5"],
            "--spg_scale and --icg_scale",
        ),
        (
            "our_eval_args",
            ["--icg_scale", "0.5", "--sg_scale", "1", "--sg_shift", "2"],
            "--icg_scale and --sg_scale",
        ),
        ("cond_synt_args", ["--sg_scale", "0.3"], "--sg_shift"),
        ("generate_args", ["--spg_noise", "pink"], "--spg_noise"),
    ]
    with common.argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        train = parser_util.train_args()

    def kwargs(kw):
        return _diffusion(dict(spacing=[50]), dict(methods.OFF, **kw))

    return methods.cli_rows(
        good,
        bad,
        lambda parser, flags: common.parse(parser, m, flags),
        create_gaussian_diffusion,
        [train, gdconfig.old_args(common.parse("generate_args", m, []))],
        kwargs,
    )
