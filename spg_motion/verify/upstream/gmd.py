"""GMD child of the upstream harness: GMD's own sampling loops, CFG wrapper and CLI, unpatched vs patched.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``spg_motion.adapters.gmd.enable_spg``) on, and saves the results into WORK. Role ``patched`` samples
with the patched code, compares with ``base`` and with the float64 ``spg_motion.verify.reference``
sampler, and drives the patched CLI (``utils/parser_util``, ``utils/model_util``).

Setting: GMD's ``SpacedDiffusion`` over its 1000-step cosine schedule (fixed small variance),
sampled with GMD's ``p_sample_loop`` / ``ddim_sample_loop``, which force
``cond_fn_with_grad=True`` (the denoiser runs with grad enabled). Models: a MockDenoiser
x0 motion model ``[B, 263, 1, 196]`` and an eps trajectory model ``[B, 4, 1, 196]`` (also as
a two-head model returning a tuple), batch of 2 with lengths 120 and 196 (``y['mask']``),
an action condition, with and without GMD's ``ClassifierFreeSampleModel``
(``model/cfg_sampler.py``, per-sample ``y['scale']``), with and without a ``cond_fn`` that
differentiates ``pred_xstart`` (key-location guidance), with ``clip_denoised`` as GMD's
scripts set it, and with ``conf.fp16`` under a recording stand-in of ``torch.cuda.amp``.
Entry points: ``sample/generate.py`` sampling a trajectory model on its own (``--spg_*``), and
two-stage generation, whose ``load_traj_model`` (``sample/generate.py``,
``eval/eval_humanml_condition.py``, run as is, with a mock model in place of the checkpoint)
loads the trajectory model (``--spg_traj_*``) beside the motion model (``--spg_*``).
Stand-ins only for spacy, clip, einops, smplx (and scipy, matplotlib, seaborn, PIL when
they are not installed): imported by GMD's modules, never called by the checks. ``np.float``
(removed in numpy 1.24, used by GMD's quaternion module at import) is shimmed in this
process only.
"""

import argparse
import contextlib
import io
import json
import os
import sys
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, gdconfig, methods, stubs

B, T, STEPS = 2, 196, 1000
LENGTHS = [120, 196]
ACTIONS = [3, 17]
TEXTS = ["a person walks in a circle", "a person jumps forward"]
CFG_SCALE = [
    2.5,
    1.5,
]  # per-sample y['scale'], as GMD's scripts set it (guidance_param)
CHANNELS = {"motion": 263, "traj": 4, "twohead": 4}
MOCK_SEED = {"motion": 11, "traj": 12, "twohead": 12}
# A float32 GMD loop vs the float64 reference: max |a - b| / max(1, |b|). DDIM's 100
# deterministic steps amplify float32 rounding (see the "float32 floor" rows, SPG off).
LOOP_TOL = 2e-3
# One float32 p_mean_variance step vs the float64 reference.spg: max |a - b| / max(1, |b|).
STEP_TOL = 2e-5
# d pred_xstart / dx with SPG == (1 + s) * without: max |a - b| / max |b|.
GRAD_TOL = 1e-4
GMD = (0.1, 7, 0.0, 1.0)  # --spg_preset gmd
GMD_CFG = (0.25, 3, 0.0, 1.0)  # --spg_preset gmd-cfg
TRAJ = (0.2, 5, 0.0, 1.0)
INTERVAL = (0.5, 5, 0.2, 0.6)

# Every case: model kind, loop, respacing (GMD: 1000 steps ancestral, 'ddim100' with --use_ddim),
# CFG wrapper, cond_fn, clip_denoised, fp16 (autocast; half: the output in float16, as an fp16
# network under autocast gives it), SPG settings (scale, kernel, start, stop), and
# whether the float64 reference runs the whole loop (not with a cond_fn, which it does not
# model, nor for 1000 steps; GMD's clamp to +-clip_range never bites on the mocks' x0).
CASES = [
    dict(
        name="motion ddpm50+cfg",
        kind="motion",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        spg=GMD_CFG,
        ref=True,
    ),
    dict(
        name="motion ddim100",
        kind="motion",
        loop="ddim",
        spacing="ddim100",
        spg=GMD,
        ref=True,
    ),
    dict(
        name="motion ddim100+cfg interval",
        kind="motion",
        loop="ddim",
        spacing="ddim100",
        cfg=True,
        spg=INTERVAL,
        ref=True,
    ),
    dict(
        name="motion ddpm50+cfg cond_fn",
        kind="motion",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        cond=True,
        spg=GMD_CFG,
    ),
    dict(
        name="traj ddpm1000+cfg clip",
        kind="traj",
        loop="ddpm",
        spacing=[STEPS],
        cfg=True,
        clip=True,
        spg=TRAJ,
    ),
    dict(
        name="traj ddpm50+cfg",
        kind="traj",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        spg=TRAJ,
        ref=True,
    ),
    dict(
        name="traj ddim100 interval",
        kind="traj",
        loop="ddim",
        spacing="ddim100",
        spg=INTERVAL,
        ref=True,
    ),
    dict(
        name="traj ddim100+cfg cond_fn clip",
        kind="traj",
        loop="ddim",
        spacing="ddim100",
        cfg=True,
        cond=True,
        clip=True,
        spg=TRAJ,
    ),
    dict(
        name="two-head ddim100",
        kind="twohead",
        loop="ddim",
        spacing="ddim100",
        spg=TRAJ,
        ref=True,
    ),
    dict(
        name="motion ddim100 fp16 output",
        kind="motion",
        loop="ddim",
        spacing="ddim100",
        fp16=True,
        half=True,
        spg=GMD,
    ),
    dict(
        name="traj ddim100+cfg fp16",
        kind="traj",
        loop="ddim",
        spacing="ddim100",
        cfg=True,
        fp16=True,
        clip=True,
        spg=TRAJ,
        ref=True,
    ),
]


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """The rows of one role (base: saves its results, no rows)."""
    common.setup(np_float=True)  # GMD's quaternion module reads np.float at import
    # (matplotlib, seaborn, PIL: imported by sample/generate.py and eval/eval_humanml_condition.py)
    optional = stubs.missing("scipy", "matplotlib", "mpl_toolkits", "seaborn", "PIL")
    stubs.install("spacy", "clip", "einops", "smplx", *optional)
    return common.by_role(
        role,
        lambda: _base(work),
        lambda: _patched(tree, work),
        lambda: methods.rows(_upstream(work), tree),
    )


# ---------------------------------------------------------------- GMD plumbing


def _diffusion(case: Dict[str, Any], spg: gdconfig.Settings):
    """GMD's SpacedDiffusion as create_gaussian_diffusion builds it (eps for trajectory models)."""
    eps = case["kind"] != "motion"
    return gdconfig.diffusion(case, spg, eps, traj_only=eps)


_ATTRS = ("cond_mask_prob", "rot2xyz", "translation", "njoints", "nfeats", "data_rep")
_ATTRS += ("cond_mode", "encode_text")  # what GMD's ClassifierFreeSampleModel, ICG read


class _Wrapper(torch.nn.Module):
    """A model around an inner one, exposing the attributes GMD's CFG wrapper reads."""

    def __init__(self, inner) -> None:
        super().__init__()
        self.inner = inner
        for name in _ATTRS:
            setattr(self, name, getattr(inner, name))


class _EpsFromX0(_Wrapper):
    """An eps model whose implied x0 is the inner x0 model's: (x - sqrt(abar) x0) / sqrt(1 - abar) at ts.

    abar from this file's own float64 table of the 1000-step cosine schedule, indexed by the
    original timestep the model sees, in x's dtype (float32 upstream, float64 in the reference).
    """

    def forward(self, x, timesteps, y=None):
        x0 = self.inner(x, timesteps, y)
        a, b = (v.to(x.device)[timesteps.long()] for v in _sqrt_abar())
        shape = (-1,) + (1,) * (x.dim() - 1)
        return (x - a.to(x.dtype).view(shape) * x0) / b.to(x.dtype).view(shape)


class _TwoHead(_Wrapper):
    """GMD's two-head models return (eps, x0); p_mean_variance keeps the first head."""

    def forward(self, x, timesteps, y=None):
        out = self.inner(x, timesteps, y)
        return out, 0.5 * out


class _HalfOut(_Wrapper):
    """An fp16 network under autocast: the output in float16 (the sample stays float32)."""

    def forward(self, x, timesteps, y=None):
        return self.inner(x, timesteps, y).half()


_SQRT_ABAR = []  # type: List[Tuple[torch.Tensor, torch.Tensor]]


def _sqrt_abar() -> Tuple[torch.Tensor, torch.Tensor]:
    """(sqrt(abar), sqrt(1 - abar)) float64 [1000] of the cosine schedule (spg_motion.verify.reference's betas)."""
    if not _SQRT_ABAR:
        from spg_motion.verify import reference as ref

        abar = torch.from_numpy(ref.betas_for("cosine", STEPS)).neg().add(1).cumprod(0)
        _SQRT_ABAR.append((abar.sqrt(), (1 - abar).sqrt()))
    return _SQRT_ABAR[0]


class _LoggingMock(common.LoggingMock):
    """Logs (timesteps, grad enabled, inside an enabled autocast, float32 input) per call, no host read."""

    def record(self, x):
        return (gdconfig.in_autocast(), x.dtype == torch.float32)


def _model(case: Dict[str, Any], reference: bool = False):
    """(model, the inner logging mock): an x0 mock; for traj/two-head as eps, two-head; GMD's CFG wrapper.

    reference=True: the same function for spg_motion.verify.reference (float64 inputs), CFG combined here.
    """
    kind = case["kind"]
    mock = _LoggingMock(CHANNELS[kind], pred="x0", layout="bcft", seed=MOCK_SEED[kind])
    if case.get("text"):
        mock.cond_mode = "text"
    mock.eval()
    model = mock if kind == "motion" else _EpsFromX0(mock)
    if reference:
        if not case.get("cfg"):
            return model, mock

        def cfg(x, ts, y=None):
            c, u = model(x, ts, y), model(x, ts, dict(y, uncond=True))
            return u + y["scale"].to(x.dtype).view(-1, 1, 1, 1) * (c - u)

        return cfg, mock
    if kind == "twohead":
        model = _TwoHead(model)
    if case.get("half"):
        model = _HalfOut(model)
    if case.get("cfg"):
        from model.cfg_sampler import ClassifierFreeSampleModel

        model = ClassifierFreeSampleModel(model)
    return model, mock


def _kwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as GMD's collate builds them: y with mask [B,1,1,T], lengths, action or text (+ CFG scale)."""
    from spg_motion.verify.mocks import make_mask

    y = {"mask": make_mask(LENGTHS, T), "lengths": torch.tensor(LENGTHS)}
    if case.get("text"):  # GMD's models are text-conditioned (the compare cases)
        y["text"] = list(TEXTS)
    else:
        y["action"] = torch.tensor(ACTIONS)
    if case.get("cfg"):
        y["scale"] = torch.tensor(CFG_SCALE)
    return {"y": y}


def _shape(case: Dict[str, Any]) -> Tuple[int, int, int, int]:
    return (B, CHANNELS[case["kind"]], 1, T)


class _CondFn:
    """GMD-style cond_fn (key-location guidance): -grad_x of a masked loss on pred_xstart."""

    def __init__(self, case: Dict[str, Any]) -> None:
        g = torch.Generator()
        g.manual_seed(5)
        self.target = torch.randn(_shape(case), generator=g) * 0.5
        self.scale = 0.05

    def __call__(self, x, t, p_mean_var, y=None, **kwargs):
        with torch.enable_grad():
            loss = ((p_mean_var["pred_xstart"] - self.target) ** 2 * y["mask"]).sum()
            return -self.scale * torch.autograd.grad(loss, x)[0]


def _sample(diffusion, case: Dict[str, Any], seed: int, model=None):
    """One GMD sampling loop of the case: (sample float32 [B, C, 1, T], per-call log).

    model: sample this model instead of the case's own mock (the log is then None).
    """
    mock = None
    if model is None:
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
            _shape(case),
            clip_denoised=bool(case.get("clip")),
            model_kwargs=_kwargs(case),
            progress=False,
            cond_fn=_CondFn(case) if case.get("cond") else None,
        )
    return out.detach().clone(), None if mock is None else mock.log


def _steps(log) -> List[Tuple[int, bool, bool, bool]]:
    """A mock's call log as (original timestep, grad enabled, in enabled autocast, float32 input)."""
    return [(int(ts.reshape(-1)[0]), g, a, f) for ts, g, a, f in log]


def _seed(i: int) -> int:
    return 2000 + i


def _grad_ratio_err(case: Dict[str, Any], diffusion_on, diffusion_off) -> float:
    """gdconfig.grad_ratio_err of the case's model."""
    fresh = lambda: (_model(case)[0], _kwargs(case))  # noqa: E731
    return gdconfig.grad_ratio_err(
        fresh, _shape(case), diffusion_on, diffusion_off, case["spg"][0]
    )


# ---------------------------------------------------------------- role base


def _base(work: str) -> List[Row]:
    """Unpatched GMD: SPG off, and the adapter with SPG on; saved to WORK/gmd_base.pt."""
    from spg_motion.adapters.gmd import enable_spg

    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(CASES):
        off, off_log = _sample(_diffusion(case, None), case, _seed(i))
        d = enable_spg(_diffusion(case, None), *case["spg"])
        on, on_log = _sample(d, case, _seed(i))
        step = 0.0  # (fp16 rounding of the output is no float32 step error)
        if not case.get("half"):
            step = _step_err(case, enable_spg(_diffusion(case, None), *case["spg"]))
        saved[case["name"]] = dict(
            off=(off, _steps(off_log)), adapter=(on, _steps(on_log)), step=step
        )
    saved["grad"] = {}
    for case in _grad_cases():
        on = enable_spg(_diffusion(case, None), *case["spg"])
        saved["grad"][case["name"]] = _grad_ratio_err(case, on, _diffusion(case, None))
    case = CASES[0]
    for key, d in (
        ("host_reads_off", _diffusion(case, None)),
        ("host_reads_adapter", enable_spg(_diffusion(case, None), *case["spg"])),
    ):
        saved[key] = common.host_reads(lambda: _sample(d, case, _seed(0)))
    saved["entry"] = _base_entry(work)
    common.save_base(work, "gmd", saved)
    return []


def _grad_cases() -> List[Dict[str, Any]]:
    """The cases of the gradient check: the x0 motion model, the eps trajectory model."""
    return [c for c in CASES if c["name"] in ("motion ddim100", "traj ddpm50+cfg")]


# ---------------------------------------------------------------- role patched


def _reference(case: Dict[str, Any], seed: int, spg: bool = True) -> torch.Tensor:
    """spg_motion.verify.reference.sample for the case, SPG on (or off), float64; two-head = its first head."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    scale, kernel, start, stop = case["spg"]
    betas, tmap = ref.respace(
        ref.betas_for("cosine", STEPS), gdconfig.use_timesteps(case["spacing"])
    )
    model, _ = _model(case, reference=True)
    torch.manual_seed(seed)
    with torch.no_grad():
        return ref.sample(
            model,
            _shape(case),
            betas,
            tmap,
            method=case["loop"],
            var="small",
            pred="x0" if case["kind"] == "motion" else "eps",
            model_kwargs=_kwargs(case),
            spg=(
                dict(
                    scale=scale,
                    kernel=kernel,
                    start=start,
                    stop=stop,
                    dim=-1,
                    mask=make_mask(LENGTHS, T),
                )
                if spg
                else None
            ),
        )


def _step_err(case: Dict[str, Any], diffusion) -> float:
    """One p_mean_variance at 6 steps from random x_t: pred_xstart vs reference.spg (same noise), max rel. error.

    For an eps model the error is scaled by sqrt(abar_t), the float32 condition of x0 from eps.
    """
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    scale, kernel, start, stop = case["spg"]
    n = diffusion.num_timesteps
    tmap = gdconfig.use_timesteps(case["spacing"])
    sqrt_a, sqrt_1ma = _sqrt_abar()
    eps = case["kind"] != "motion"
    err = 0.0
    for k, i in enumerate(sorted({0, 1, n // 3, n // 2, n - 2, n - 1})):
        t = n - 1 - i
        g = torch.Generator()
        g.manual_seed(100 + k)
        x = torch.randn(_shape(case), generator=g)
        ts = torch.full((B,), t, dtype=torch.long)
        model, _ = _model(case)
        torch.manual_seed(50 + k)
        with torch.no_grad(), gdconfig.recording_amp(bool(case.get("fp16"))):
            got = diffusion.p_mean_variance(
                model, x, ts, clip_denoised=False, model_kwargs=_kwargs(case)
            )["pred_xstart"]
        model64, _ = _model(case, reference=True)
        orig = torch.full((B,), tmap[t], dtype=torch.long)
        a, b = float(sqrt_a[tmap[t]]), float(sqrt_1ma[tmap[t]])

        def clean(z):
            out = model64(z, orig, _kwargs(case)["y"])
            return (z - b * out) / a if eps else out

        x64 = x.double()
        torch.manual_seed(50 + k)
        with torch.no_grad():
            want = clean(x64)
            if ref.guided_step(i, n, start, stop):
                want = ref.spg(
                    clean, want, a * a, scale, kernel, -1, make_mask(LENGTHS, T)
                )
        # eps: x0 = (x_t - sqrt(1 - abar) eps) / sqrt(abar) in float32 has error ~ ulp / sqrt(abar)
        err = max(err, common.rel_err(got, want) * (a if eps else 1.0))
    return err


def _expected_calls(case: Dict[str, Any], diffusion, spg_on: bool) -> Dict[int, int]:
    """Model calls per original timestep: 1 (2 with CFG) per step, twice that on guided steps."""
    _, _, start, stop = case["spg"]
    k = 2 if case.get("cfg") else 1
    return common.expected_calls(diffusion, start, stop, k, spg_on)


def _calls_err(log: List[Tuple[int, bool, bool, bool]], want: Dict[int, int]) -> int:
    """sum over timesteps of |calls seen - calls wanted|."""
    return common.calls_err([ts for ts, _, _, _ in log], want)


def _no_grad_err(
    log: List[Tuple[int, bool, bool, bool]], want: Dict[int, int], cfg: bool
) -> int:
    """GMD's loops run the model with grad: per step the main call(s) have grad, the weak call(s) none."""
    return common.no_grad_err([(ts, g) for ts, g, _, _ in log], want, 2 if cfg else 1)


def _kind(case: Dict[str, Any]) -> str:
    """'motion' (x0) or 'traj' (eps: trajectory and two-head)."""
    return "motion" if case["kind"] == "motion" else "traj"


def _patched(tree: str, work: str) -> List[Row]:
    """Compare the patched GMD with the unpatched run, the adapter and the reference; check the CLI."""
    import spg_core

    base = common.load_base(work, "gmd")
    rows = [common.vendored_row(tree, spg_core)]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = 0.0
    no_grad = amp_out = amp_calls = half_out = half_calls = 0.0
    ref_err = {}  # type: Dict[Tuple[str, str], float]
    floor = {}  # type: Dict[Tuple[str, str], float]
    step_err = {}  # type: Dict[str, float]
    ref_cases = {}  # type: Dict[Tuple[str, str], List[str]]
    adapter_ref = 0.0
    n_ref = 0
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
        no_grad += _no_grad_err(on_log, want, bool(case.get("cfg")))
        no_grad += _no_grad_err(got["adapter"][1], want, bool(case.get("cfg")))
        if case.get("fp16"):
            for log in (on_log, got["adapter"][1]):
                amp_out += sum(1 for _, _, a, _ in log if not a)
                amp_calls += len(log)
        if case.get("half"):
            for log in (on_log, got["adapter"][1]):
                half_out += sum(1 for _, _, _, f in log if not f)
                half_calls += len(log)

        kind = _kind(case)
        step = got["step"] if case.get("half") else _step_err(case, d_on)
        step = max(step, got["step"])
        step_err[kind] = max(step_err.get(kind, 0.0), step)
        if case.get("ref"):
            ref = _reference(case, _seed(i))
            key = (kind, case["loop"])
            ref_err[key] = max(ref_err.get(key, 0.0), common.rel_err(on, ref))
            floor[key] = max(
                floor.get(key, 0.0),
                common.rel_err(off, _reference(case, _seed(i), False)),
            )
            ref_cases.setdefault(key, []).append(case["name"])
            adapter_ref = max(adapter_ref, common.rel_err(got["adapter"][0], ref))
            n_ref += 1

    n = len(CASES)
    rows += [
        Row("SPG off: patched loops bit-identical to unpatched", n, off_diff, 0.0),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    for kind in sorted(step_err):
        rows.append(
            Row(
                "SPG on: one p_mean_variance step, pred_xstart vs reference.spg (%s; patch, adapter)"
                % (
                    "x0 motion"
                    if kind == "motion"
                    else "eps traj/two-head, x sqrt(abar)"
                ),
                12 * sum(1 for c in CASES if _kind(c) == kind and not c.get("half")),
                step_err[kind],
                STEP_TOL,
            )
        )
    fns = {"ddpm": "p_sample_loop", "ddim": "ddim_sample_loop"}
    for key in sorted(floor):
        rows.append(
            Row(
                "float32 floor: SPG off, %s %s vs reference" % (key[0], fns[key[1]]),
                len(ref_cases[key]),
                floor[key],
                LOOP_TOL,
            )
        )
    for key in sorted(ref_err):
        rows.append(
            Row(
                "SPG on: patched %s %s vs reference (%s)"
                % (key[0], fns[key[1]], ", ".join(ref_cases[key])),
                len(ref_cases[key]),
                ref_err[key],
                LOOP_TOL,
            )
        )
    rows += [
        Row("SPG on: +1 model call per guided step, 0 unguided", n, on_calls, 0.0),
        Row(
            "SPG on: grad-enabled loops: main call with grad, weak call without (patch, adapter)",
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
        Row(
            "SPG on, fp16 x0 output: weak call input in the sample's dtype (patch, adapter)",
            int(half_calls),
            half_out if half_calls else float("nan"),
            0.0,
        ),
        Row("adapter on unpatched == patched (bit-identical)", n, adapter_diff, 0.0),
        Row("adapter on unpatched: same model calls as patched", n, adapter_calls, 0.0),
        Row("adapter on unpatched vs reference", n_ref, adapter_ref, LOOP_TOL),
        _host_read_row(base),
    ]
    rows += _cli_rows(work)
    rows += _entry_rows(work, base["entry"])
    return rows


def _grad_row(base: Dict[str, Any]) -> Row:
    """The weak term is detached: d pred_xstart / dx == (1 + s) * unguided, x0 and eps models, patch and adapter."""
    err = 0.0
    cases = _grad_cases()
    for case in cases:
        on, off = _diffusion(case, case["spg"]), _diffusion(case, None)
        err = max(err, _grad_ratio_err(case, on, off), base["grad"][case["name"]])
    return Row(
        "SPG on: weak term detached, d pred_xstart/dx = (1+s) x unguided (x0, eps; patch, adapter)",
        2 * len(cases),
        err,
        GRAD_TOL,
    )


def _host_read_row(base: Dict[str, Any]) -> Row:
    """Host reads of tensors in one loop: patched with SPG on at the default interval == unpatched."""
    case = CASES[0]
    reads = common.host_reads(
        lambda: _sample(_diffusion(case, case["spg"]), case, _seed(0))
    )
    return common.host_read_row(reads, base)


# ---------------------------------------------------------------- CLI


def _write_model_dirs(work: str) -> Dict[str, str]:
    """args.json of a motion model (x0), a trajectory model (eps, traj_only) and a --use_ddim one; model paths."""
    models = {
        "motion": dict(predict_xstart=True, abs_3d=True),
        "traj": dict(predict_xstart=False, abs_3d=True, traj_only=True),
        "ddim": dict(predict_xstart=True, abs_3d=True, use_ddim=True),
    }
    return gdconfig.write_model_dirs(work, "gmd-model-", models)


def _parse(parser: str, argv_model: str, flags: Sequence[str], model_path=None):
    """GMD's own parser function (generate_args, eval_args) on these flags (quiet)."""
    return common.parse(parser, argv_model, flags, model_path=model_path)


def _cli_rows(work: str) -> List[Row]:
    """Flags through GMD's parser_util into create_gaussian_diffusion; schedules; names; bad values; absent = off."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    paths = _write_model_dirs(work)
    m = paths["motion"]
    off = (0.0, 5, 0.0, 1.0)
    two = ["--spg_preset", "gmd", "--spg_traj_scale", "0.2", "--spg_traj_kernel", "3"]
    good = [
        ("generate_args", "motion", [], off, off[:2]),
        ("generate_args", "motion", ["--spg_preset", "gmd"], GMD, GMD[:2]),
        (
            "generate_args",
            "motion",
            ["--spg_preset", "gmd-cfg", "--guidance_param", "2.5"],
            GMD_CFG,
            GMD_CFG[:2],
        ),
        (
            "eval_args",
            "motion",
            ["--spg_preset", "gmd-cfg", "--spg_kernel", "5"],
            (0.25, 5, 0.0, 1.0),
            (0.25, 5),
        ),
        (
            "eval_args",
            "motion",
            ["--spg_preset", "gmd", "--spg_scale", "0"],
            (0.0, 7, 0.0, 1.0),
            (0.0, 7),
        ),
        (
            "generate_args",
            "motion",
            ["--spg_scale", "0.5", "--spg_kernel", "9"]
            + ["--spg_start", "0.2", "--spg_stop", "0.6"],
            (0.5, 9, 0.2, 0.6),
            (0.5, 9),
        ),
        # a trajectory model (traj_only in its args.json) sampled on its own takes --spg_*;
        # --spg_traj_* are for the one that two-stage sampling loads (see _entry_rows)
        ("generate_args", "traj", two, GMD, GMD[:2]),
        ("eval_args", "traj", ["--spg_preset", "gmd-cfg"], GMD_CFG, GMD_CFG[:2]),
        ("generate_args", "traj", ["--spg_scale", "0.1"], (0.1, 5, 0.0, 1.0), (0.1, 5)),
        ("eval_args", "traj", ["--spg_traj_scale", "0.2"], off, off[:2]),
    ]
    bad_good = 0
    for parser, model, flags, want_d, want_args in good:
        try:
            args = _parse(parser, paths[model], flags)
            d = create_gaussian_diffusion(args)
            ok = (
                common.settings_of(d) == want_d
                and (args.spg_scale, args.spg_kernel) == want_args
                and d.model_mean_type.name
                == ("EPSILON" if model == "traj" else "START_X")
                and d.num_timesteps == STEPS
            )
        except BaseException as e:  # SystemExit too
            sys.stderr.write("%s %s %s: %r\n" % (parser, model, flags, e))
            ok = False
        if not ok:
            sys.stderr.write("flags %s %s did not give %s\n" % (parser, flags, want_d))
        bad_good += int(not ok)

    # The checks' schedules are create_gaussian_diffusion's (1000 steps; 'ddim100' with --use_ddim).
    sched_err = gdconfig.schedule_err(
        create_gaussian_diffusion,
        _parse,
        dict(full=m, ddim=paths["ddim"]),
        lambda spacing: _diffusion(dict(kind="motion", spacing=spacing), None),
    )

    # Output and log names carry the SPG settings (spg_name, used by generate and both evals).
    names = [
        ([], ""),
        (["--spg_preset", "gmd"], "_spg0.1_k7"),
        (
            two + ["--gen_two_stages", "--spg_stop", "0.5"],
            "_spg0.1_k7_spgtraj0.2_k3_from0.0_to0.5",
        ),
        (
            ["--spg_traj_scale", "0.2"],
            "",
        ),  # one-stage: the trajectory setting is unused
    ]
    name_err = 0
    for flags, want in names:
        got = parser_util.spg_name(_parse("eval_args", m, flags))
        if got != want:
            sys.stderr.write("spg_name(%s) = %r, want %r\n" % (flags, got, want))
        name_err += int(got != want)

    bad = [
        ("generate_args", ["--spg_kernel", "4"], "--spg_kernel"),
        ("generate_args", ["--spg_stop", "-0.5"], "--spg_stop"),
        ("eval_args", ["--spg_start", "0.8", "--spg_stop", "0.3"], "--spg_start"),
        ("generate_args", ["--spg_scale", "nan"], "--spg_scale"),
        ("eval_args", ["--spg_kernel", "4.5"], "--spg_kernel"),
        ("generate_args", ["--spg_preset", "mdm-kit"], "--spg_preset"),
        ("generate_args", ["--spg_traj_kernel", "4"], "--spg_traj_kernel"),
        ("eval_args", ["--spg_traj_scale", "inf"], "--spg_traj_scale"),
    ]
    bad_err = common.bad_flags_err(bad, m)

    # Absent settings: training args, an old args.json loaded as a namespace.
    old = gdconfig.old_args(_parse("generate_args", m, []))
    absent = common.absent_err(os.path.join(work, "gmd-train"), old)

    # Bad config values of the patched GaussianDiffusion name the field.
    kw_err = gdconfig.config_err(
        lambda spg: _diffusion(dict(kind="motion", spacing=[50]), spg)
    )
    return [
        Row(
            "flags parse (generate_args/eval_args) and --spg_* reach the --model_path model's "
            "diffusion (motion x0; traj eps, not with --spg_traj_*)",
            len(good),
            bad_good,
            0.0,
        ),
        Row(
            "checks use create_gaussian_diffusion's schedules (1000 steps, ddim100)",
            2,
            sched_err,
            0.0,
        ),
        Row("output/log names carry the SPG settings", len(names), name_err, 0.0),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0),
        Row("bad spg_* config values: ValueError naming the field", 5, kw_err, 0.0),
    ]


# ---------------------------------------------------------------- entry points: direct, two stages

# load_traj_model (sample/generate.py, eval/eval_humanml_condition.py) loads the trajectory
# model of two-stage generation from this path, relative to the working directory.
TRAJ_MODEL = os.path.join(
    "save", "traj_unet_adazero_swxs_eps_abs_fp16_clipwd_224", "model000062500.pt"
)
# args.json of the entry checks' models: 'ddim100'; cond_mask_prob stays GMD's default 0.1, so
# with --guidance_param 2.5 (the default) GMD's scripts wrap both in ClassifierFreeSampleModel.
ENTRY_MODELS = {
    "traj": dict(predict_xstart=False, abs_3d=True, traj_only=True, use_ddim=True),
    "motion": dict(predict_xstart=True, abs_3d=True, use_ddim=True),
}
# The SPG args of the patched parser without SPG flags.
SPG_ARGS = dict(
    spg_preset=None,
    spg_scale=0.0,
    spg_kernel=5,
    spg_start=0.0,
    spg_stop=1.0,
    spg_traj_scale=0.0,
    spg_traj_kernel=5,
)
_TRAJ_ALONE = ["--spg_traj_scale", "0.2", "--spg_traj_kernel", "3"]
# (scenario, flags, what the patched parser makes of them beyond SPG_ARGS). The base role
# hands the same values to the adapter (enable_from_args) on the unpatched parser's args.
# Direct: sample/generate.py --model_path of the eps trajectory model (traj_only in its
# args.json). Two stages: --model_path of the motion model; load_traj_model adds the other.
DIRECT = [
    ("--spg_scale 0.1", ["--spg_scale", "0.1"], dict(spg_scale=0.1)),
    (
        "--spg_traj_scale 0.2 alone",
        _TRAJ_ALONE,
        dict(spg_traj_scale=0.2, spg_traj_kernel=3),
    ),
]
TWO_STAGE = [
    (
        "--spg_scale 0.1 alone",
        ["--spg_scale", "0.1", "--spg_kernel", "7"],
        dict(spg_scale=0.1, spg_kernel=7),
    ),
    (
        "--spg_traj_scale 0.2 alone",
        _TRAJ_ALONE,
        dict(spg_traj_scale=0.2, spg_traj_kernel=3),
    ),
    (
        "both, interval",
        ["--spg_preset", "gmd", "--spg_start", "0.1", "--gen_two_stages"] + _TRAJ_ALONE,
        dict(
            spg_preset="gmd",
            spg_scale=0.1,
            spg_kernel=7,
            spg_start=0.1,
            spg_traj_scale=0.2,
            spg_traj_kernel=3,
        ),
    ),
]
MODES = {"direct": DIRECT, "two": TWO_STAGE}
# The diffusions of a run: 'direct' (the --model_path trajectory model's), 'motion' (the
# --model_path motion model's) and 'traj' (load_traj_model's), each with its own seed.
STAGES = {"direct": ("direct",), "two": ("motion", "traj")}
ENTRY_SEED = {"direct": 3000, "motion": 3001, "traj": 3002}


def _write_entry_models(work: str) -> Dict[str, str]:
    """args.json of ENTRY_MODELS in work (the trajectory model at TRAJ_MODEL); their model paths."""
    paths = {
        "traj": os.path.join(work, TRAJ_MODEL),
        "motion": os.path.join(work, "gmd-entry-motion", "model000000000.pt"),
    }
    for name, d in ENTRY_MODELS.items():
        folder = os.path.dirname(paths[name])
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "args.json"), "w") as f:
            json.dump(d, f)
    return paths


@contextlib.contextmanager
def _entry(script: str, work: str, model_path: str, flags: Sequence[str]):
    """GMD's script module (sample.generate, eval.eval_humanml_condition) as run in work with these flags.

    Inside the block: cwd work, argv --model_path model_path + flags, stdout quiet; the
    script's create_model_and_diffusion gives a mock (eps trajectory model if args.traj_only,
    else x0 motion model; the script wraps it in CFG) and the tree's
    create_gaussian_diffusion(args); its load_saved_model loads nothing.
    """
    import importlib
    from utils.model_util import create_gaussian_diffusion

    module = importlib.import_module(script)

    def create_model_and_diffusion(args, data):
        model, _ = _model(dict(kind="traj" if args.traj_only else "motion"))
        return model, create_gaussian_diffusion(args)

    def load_saved_model(model, model_path, use_avg=True):
        return model

    saved = module.create_model_and_diffusion, module.load_saved_model
    cwd = os.getcwd()
    module.create_model_and_diffusion = create_model_and_diffusion
    module.load_saved_model = load_saved_model
    os.chdir(work)
    try:
        with common.argv([script, "--model_path", model_path] + list(flags)):
            with contextlib.redirect_stdout(io.StringIO()):
                yield module
    finally:
        os.chdir(cwd)
        module.create_model_and_diffusion, module.load_saved_model = saved


def _stages(module, mode: str, args) -> Dict[str, Tuple[Any, Any]]:
    """{stage: (diffusion, model to sample or None = the case's own)} of one run of the script module.

    The --model_path model's diffusion is create_gaussian_diffusion(args), as main() gets it
    from create_model_and_diffusion; two stages add the script's own load_traj_model(data).
    """
    from utils.model_util import create_gaussian_diffusion

    d = create_gaussian_diffusion(args)
    if mode == "direct":
        return {"direct": (d, None)}
    if module.__name__ == "eval.eval_humanml_condition":
        module.args = args  # its load_traj_model sets the script's global args
    traj_model, traj_d = module.load_traj_model(None)
    return {"motion": (d, None), "traj": (traj_d, traj_model)}


def _stage_case(stage: str, spg: Tuple[float, int, float, float]) -> Dict[str, Any]:
    """The case of one stage's loop: ddim100 with CFG; x0 motion or eps trajectory model."""
    return dict(
        name=stage,
        kind="motion" if stage == "motion" else "traj",
        loop="ddim",
        spacing="ddim100",
        cfg=True,
        spg=spg,
    )


def _want(stage: str, extra: Dict[str, Any]) -> Tuple[float, int, float, float]:
    """The settings a stage must get: spg_* for the --model_path model, spg_traj_* for load_traj_model's."""
    a = dict(SPG_ARGS, **extra)
    p = "spg_traj_" if stage == "traj" else "spg_"
    return (a[p + "scale"], a[p + "kernel"], a["spg_start"], a["spg_stop"])


def _adapter_settings(diffusion) -> Optional[Tuple[float, int, float, float]]:
    """(scale, kernel, start, stop) the adapter installed on diffusion, or None."""
    s = getattr(diffusion, "_spg_adapter", None)
    return None if s is None else (s["scale"], s["kernel"], s["start"], s["stop"])


def _base_entry(work: str) -> Dict[Any, Any]:
    """Unpatched sample/generate.py runs: SPG off, and the adapter from the scenarios' args, per stage."""
    from spg_motion.adapters.gmd import enable_from_args

    paths = _write_entry_models(work)
    saved = {}  # type: Dict[Any, Any]
    for mode, scenarios in MODES.items():
        path = paths["traj" if mode == "direct" else "motion"]
        for name, _, extra in [(None, None, {})] + list(scenarios):
            with _entry("sample.generate", work, path, []) as gen:
                args = gen.generate_args()
                stages = _stages(gen, mode, args)
            spg_args = argparse.Namespace(**dict(vars(args), **dict(SPG_ARGS, **extra)))
            for stage, (d, model) in stages.items():
                case = _stage_case(stage, _want(stage, extra))
                if name is not None:
                    enable_from_args(d, spg_args, two_stage_traj=stage == "traj")
                out, _ = _sample(d, case, ENTRY_SEED[stage], model)
                saved[(mode, name, stage)] = dict(out=out, state=_adapter_settings(d))
    return saved


def _entry_rows(work: str, base: Dict[Any, Any]) -> List[Row]:
    """Direct and two-stage runs of the patched scripts vs SPG off, the adapter and the reference."""
    paths = _write_entry_models(work)
    keys = ("settings", "n_settings", "ref", "n_ref", "same", "n_loops")
    keys += ("flat", "n_flat", "off", "n_off")
    err = {m: dict.fromkeys(keys, 0.0) for m in MODES}
    for mode, scenarios in MODES.items():
        path = paths["traj" if mode == "direct" else "motion"]
        scripts = [("sample.generate", "generate_args")]
        if mode == "two":
            scripts.append(("eval.eval_humanml_condition", "eval_args"))
        for name, flags, extra in scenarios:
            e = err[mode]
            for script, parser in scripts:
                with _entry(script, work, path, flags) as module:
                    args = getattr(module, parser)()
                    stages = _stages(module, mode, args)
                # the parser gives the SPG args that the base role gave the adapter
                spg_args = dict(SPG_ARGS, **extra).items()
                e["settings"] += int(any(getattr(args, k) != v for k, v in spg_args))
                e["n_settings"] += 1
                for stage, (d, model) in stages.items():
                    want = _want(stage, extra)
                    mean = "START_X" if stage == "motion" else "EPSILON"
                    e["settings"] += int(common.settings_of(d) != want)
                    e["settings"] += int(d.model_mean_type.name != mean)
                    e["n_settings"] += 1
                    if script != "sample.generate":
                        continue  # eval_humanml_condition: the same diffusions, settings only
                    got = base[(mode, name, stage)]
                    e["settings"] += int(got["state"] != (want if want[0] else None))
                    e["n_settings"] += 1
                    case = _stage_case(stage, want)
                    on, _ = _sample(d, case, ENTRY_SEED[stage], model)
                    off = base[(mode, None, stage)]["out"]
                    e["same"] = max(e["same"], common.bit_diff(on, got["out"]))
                    e["n_loops"] += 1
                    outs = (on, got["out"])
                    if want[0] == 0:  # not guided: exactly SPG off
                        e["off"] = max(
                            [e["off"]] + [common.bit_diff(o, off) for o in outs]
                        )
                        e["n_off"] += 2
                        continue
                    ref = _reference(case, ENTRY_SEED[stage])
                    e["ref"] = max([e["ref"]] + [common.rel_err(o, ref) for o in outs])
                    e["n_ref"] += 2
                    # guided: farther from SPG off than the loop tolerance
                    e["flat"] += sum(
                        int(common.rel_err(o, off) <= LOOP_TOL) for o in outs
                    )
                    e["n_flat"] += 2
    d, t = err["direct"], err["two"]
    tr = "direct sampling of an eps trajectory model"
    two = "two stages (load_traj_model)"
    return [
        Row(
            "%s (traj_only in its args.json): its diffusion gets --spg_*, not "
            "--spg_traj_* (patch, adapter)" % tr,
            int(d["n_settings"]),
            d["settings"],
            0.0,
        ),
        Row(
            "%s, --spg_scale 0.1: loop vs reference (patch, adapter)" % tr,
            int(d["n_ref"]),
            d["ref"] if d["n_ref"] else float("nan"),
            LOOP_TOL,
        ),
        Row(
            "%s, --spg_scale 0.1: loops within %g of SPG off (patch, adapter)"
            % (tr, LOOP_TOL),
            int(d["n_flat"]),
            d["flat"] if d["n_flat"] else float("nan"),
            0.0,
        ),
        Row(
            "%s, --spg_traj_scale alone: loop bit-identical to SPG off (patch, adapter)"
            % tr,
            int(d["n_off"]),
            d["off"] if d["n_off"] else float("nan"),
            0.0,
        ),
        Row(
            "%s of generate, eval_humanml_condition: trajectory diffusion gets "
            "--spg_traj_*, motion --spg_* (patch, adapter)" % two,
            int(t["n_settings"]),
            t["settings"],
            0.0,
        ),
        Row(
            "%s: guided loops vs reference (motion with --spg_scale, trajectory with "
            "--spg_traj_scale; patch, adapter)" % two,
            int(t["n_ref"]),
            t["ref"] if t["n_ref"] else float("nan"),
            LOOP_TOL,
        ),
        Row(
            "%s: guided loops within %g of SPG off (patch, adapter)" % (two, LOOP_TOL),
            int(t["n_flat"]),
            t["flat"] if t["n_flat"] else float("nan"),
            0.0,
        ),
        Row(
            "%s: unguided stage bit-identical to SPG off (trajectory with --spg_scale "
            "alone, motion with --spg_traj_scale alone; patch, adapter)" % two,
            int(t["n_off"]),
            t["off"] if t["n_off"] else float("nan"),
            0.0,
        ),
        Row(
            "direct and two stages: adapter (enable_from_args) on unpatched == patched "
            "(bit-identical)",
            int(d["n_loops"] + t["n_loops"]),
            max(d["same"], t["same"]),
            0.0,
        ),
    ]


# ---------------------------------------------------------------- role compare (ICG, SG, SAG's noise)


def _ccase(name, method, settings, **kw) -> methods.Case:
    """A compare case; extra: this harness's case keys (kind, loop, spacing, cfg, fp16, ...)."""
    extra = dict(name=name, text=True, **kw)
    return methods.Case(
        name, method, settings, cfg=bool(kw.get("cfg")), grad=True, extra=extra
    )


COMPARE = [
    _ccase(
        "icg motion ddim100",
        "icg",
        dict(icg_scale=0.5),
        kind="motion",
        loop="ddim",
        spacing="ddim100",
    ),
    _ccase(
        "icg motion ddpm50+cfg",
        "icg",
        dict(icg_scale=1.0),
        kind="motion",
        loop="ddpm",
        spacing=[50],
        cfg=True,
    ),
    _ccase(
        "icg traj eps ddim100+cfg fp16",
        "icg",
        dict(icg_scale=0.5),
        kind="traj",
        loop="ddim",
        spacing="ddim100",
        cfg=True,
        fp16=True,
    ),
    _ccase(
        "sg motion ddim100 (dt 40 of 1000)",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        kind="motion",
        loop="ddim",
        spacing="ddim100",
    ),
    _ccase(
        "sg traj eps ddpm50+cfg",
        "sg",
        dict(sg_scale=0.3, sg_shift=20),
        kind="traj",
        loop="ddpm",
        spacing=[50],
        cfg=True,
    ),
    _ccase(
        "sg two-head ddim100",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        kind="twohead",
        loop="ddim",
        spacing="ddim100",
    ),
    _ccase(
        "spg posterior motion ddim100",
        "spg_posterior",
        dict(spg_scale=0.1, spg_noise="posterior"),
        kind="motion",
        loop="ddim",
        spacing="ddim100",
        spg_kernel=7,
    ),
    _ccase(
        "spg posterior traj eps ddpm50+cfg",
        "spg_posterior",
        dict(spg_scale=0.25, spg_noise="posterior"),
        kind="traj",
        loop="ddpm",
        spacing=[50],
        cfg=True,
        spg_kernel=3,
    ),
]


def _creference(case: methods.Case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample with the case's method (float64); two-head = its first head."""
    c = case.extra
    model, mock = _model(c, reference=True)
    pred = "x0" if c["kind"] == "motion" else "eps"
    kwargs = lambda: _kwargs(c)  # noqa: E731
    return gdconfig.reference_sample(
        case, seed, model, mock, _shape(c), kwargs, pred, LENGTHS, T
    )


def _upstream(work: str) -> methods.Upstream:
    """GMD for the shared compare rows (its loops force grad: every case checks the weak call's)."""
    base = common.load_base(work, "gmd")
    autocast = []  # calls of the fp16 cases outside an enabled autocast

    def sample(d, case, seed):
        out, log = _sample(d, case.extra, seed)
        steps = _steps(log)
        if case.extra.get("fp16"):
            autocast.append(sum(int(not a) for _, _, a, _ in steps))
        return out, [(t, g) for t, g, _, _ in steps]

    def off_runs():
        out = []
        for i, case in enumerate(CASES):
            got, log = _sample(_diffusion(case, None), case, _seed(i))
            out.append((case["name"], got, [(t, g) for t, g, _, _ in _steps(log)]))
        return out

    def extra():
        return [
            Row(
                "compare: weak call inside the model call's autocast (fp16)",
                len(autocast),
                sum(autocast),
                0.0,
            )
        ]

    return methods.Upstream(
        name="gmd",
        cases=COMPARE,
        diffusion=lambda case, settings: _diffusion(case.extra, settings),
        sample=sample,
        reference=_creference,
        float64=common.float64_sampling,
        calls_per_step=lambda case: 2 if case.cfg else 1,
        steps=lambda d: (d.timestep_map[::-1], d.original_num_steps),
        f32_tol=LOOP_TOL,
        off_runs=off_runs,
        base_off={
            c["name"]: tuple(
                [
                    base[c["name"]]["off"][0],
                    [(t, g) for t, g, _, _ in base[c["name"]]["off"][1]],
                ]
            )
            for c in CASES
        },
        cli=lambda: _compare_cli(work) + extra() + _reproduce(work),
    )


def _compare_cli(work: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through GMD's dataclass parsers (generate, eval)."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    paths = _write_model_dirs(os.path.join(work, "compare"))
    m = paths["motion"]
    good = [
        ("generate_args", ["--icg_scale", "0.5"], dict(icg_scale=0.5)),
        (
            "eval_args",
            ["--sg_scale", "0.3", "--sg_shift", "40"],
            dict(sg_scale=0.3, sg_shift=40),
        ),
        (
            "eval_args",
            ["--sg_preset", "mdm-a2m", "--sg_shift", "20"],
            dict(sg_scale=0.3, sg_shift=20),
        ),
        (
            "generate_args",
            ["--spg_preset", "gmd", "--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
        (
            "generate_args",
            ["--icg_scale", "0.5", "--spg_traj_scale", "0.2"],
            dict(icg_scale=0.5),
        ),
    ]
    bad = [
        (
            "generate_args",
            ["--spg_preset", "gmd", "--icg_scale", "0.5"],
            "--spg_scale and --icg_scale",
        ),
        (
            "eval_args",
            ["--icg_scale", "0.5", "--sg_scale", "1", "--sg_shift", "2"],
            "--icg_scale and --sg_scale",
        ),
        ("eval_args", ["--sg_scale", "0.3"], "--sg_shift"),
        ("generate_args", ["--icg_scale", "inf"], "--icg_scale"),
        ("generate_args", ["--spg_noise", "pink"], "--spg_noise"),
    ]
    with common.argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        train = parser_util.train_args()

    def kwargs(kw):
        case = dict(kind="motion", spacing=[50])
        return _diffusion(case, dict(methods.OFF, **kw))

    return methods.cli_rows(
        good,
        bad,
        lambda parser, flags: _parse(parser, m, flags),
        create_gaussian_diffusion,
        [train, gdconfig.old_args(_parse("generate_args", m, []))],
        kwargs,
    )


def _reproduce(work: str) -> List[Row]:
    """spg_motion.reproduce's GMD rows through GMD's own parser."""
    m = _write_model_dirs(os.path.join(work, "reproduce"))["motion"]
    return methods.reproduce_rows("gmd", lambda parser, flags: _parse(parser, m, flags))
