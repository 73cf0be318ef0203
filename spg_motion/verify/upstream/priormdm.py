"""PriorMDM child of the upstream harness: PriorMDM's own loops (plain, DoubleTake, ComMDM, fine-tuned control), wrappers and CLI.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``spg_motion.adapters.priormdm.enable_spg``) on, and saves the results into WORK. Role ``patched``
samples with the patched code, compares with ``base``, with the float64 ``spg_motion.verify.reference``
sampler (plain loops) or, where the loop has no reference counterpart, with ``reference.spg``
on every step's own inputs, and drives the patched CLI (``utils/parser_util``).

Setting (MockDenoiser, 263 features, x0 prediction as PriorMDM's ``create_gaussian_diffusion``
hard-codes, 50-step cosine schedule built from an ``args.json`` by PriorMDM's parsers):

- plain: ``[4, 263, 1, 196]``, lengths 196, 120, 61, 40 (``y['mask']``), text; DDPM / DDIM, with
  and without PriorMDM's ``ClassifierFreeSampleModel`` (``model/cfg_sampler.py``), the interval
  0.2-0.6, ``cond_fn_with_grad``; plus an eps-prediction and a 1000 -> 50 respaced
  ``SpacedDiffusion`` built directly. These match the full-loop reference.
- DoubleTake: PriorMDM's own ``utils.sampling_utils.double_take_arb_len`` (first take with the
  handshakes blended into x_{t-1} after every step, second take inpainting the transitions with
  the soft blend mask, 20 skipped steps), CFG 2.5, 4 intervals; once as ``sample/double_take.py``
  builds y (``y['mask']`` all ones over 196 frames) and once as the evaluation's loader does
  (lengths clamped to DoubleTake's minimum after ``y['mask']`` was made: stale, same length).
- ComMDM (``p_sample_loop(predict_two_person=True)``, ``p_sample_multi``): a mock that also
  reads ``y['other_motion']``; ``[3, 263, 1, 1 + 40]`` (frame 0 the canonical pose); text
  prompts as ``sample/two_person_text2motion.py`` builds y (``y['mask']`` one frame short), and
  prefix completion as ``sample/two_person_prefix_completion.py`` does (``multi_train_mode``
  'prefix', ``inpainted_motion_multi``, a bool prefix mask, ``UnconditionedModel``).
- fine-tuned control: ``InpaintingGaussianDiffusion`` (and ``SpacedDiffusion`` for
  ``--no_filter_noise``) from ``edit_inpainting_args``, masks from PriorMDM's
  ``get_inpainting_mask`` (root_horizontal; left_wrist,right_foot), CFG, and PriorMDM's
  ``ModelBlender`` of two models.

Stand-ins only for clip and smplx (and scipy, einops when they are not installed): imported by
PriorMDM's modules, never called by the checks.
"""

import contextlib
import io
import os
import sys
from typing import Any, Dict, Iterator, List, Sequence, Tuple

import numpy as np
import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods, stubs

NFEATS, STEPS, T = 263, 50, 196
LENGTHS = [196, 120, 61, 40]
TEXTS = [
    "a person walks forward",
    "a person jumps",
    "a person waves",
    "a person sits down",
]
CFG_SCALE = [2.5, 1.5, 1.0, 4.0]  # per-sample y['scale'] in the plain CFG cases
MOCK_SEED = 13
# DoubleTake: 4 intervals, handshake 10, blend 5 (minimum length 2*10 + 2*5 + 10 = 40), the
# second take skips 20 of the 50 steps.
DT_FLAGS = [
    "--handshake_size",
    "10",
    "--blend_len",
    "5",
    "--skip_steps_double_take",
    "20",
]
DT_H, DT_SKIP = 10, 20
DT_LENGTHS = [
    60,
    50,
    45,
    55,
]  # sample/double_take.py: lengths given, y['mask'] ones [B,1,1,196]
DT_EVAL_RAW = [70, 30, 55, 70]  # the loader's lengths (y['mask'] built from these) ...
DT_EVAL = [70, 40, 55, 70]  # ... clamped to DoubleTake's minimum 40 before sampling
# ComMDM: 40 motion frames after the canonical frame; prefix lengths count the canonical frame.
PAIR_B, PAIR_T = 3, 40
PAIR_LENGTHS = [41, 33, 41]
PAIR_PREFIX = 11  # canonical frame + 10 prefix frames given (inpainting_mask True)
# Errors are max |a - b| / max(1, |b|). Full loops against the float64 reference after 50 steps:
F64_TOL = 1e-9  # PriorMDM's loop run in float64 (common.float64_sampling)
LOOP_TOL = 1e-4  # float32, x0, no CFG
# float32 with CFG scales up to 4 (main and weak call), eps prediction at the first cosine step
# (x0 up to ~300) or 1000-step betas respaced to 50: float32 rounding amplified, as for MDM;
# the float64 rows show these agree to F64_TOL without float32.
LOOP_TOL_AMPLIFIED = 3e-2
# One step against reference.spg on that step's own inputs (no accumulation over steps):
STEP_F64_TOL = 1e-9
# float32: one step's rounding, main and weak call, times 1 + 2 * 2.5 under CFG 2.5 (measured
# up to 7e-6 on torch 2.x)
STEP_TOL = 3e-5
PRESET = ["--spg_preset", "mdm-humanml3d"]  # scale 0.3, kernel 5
INTERVAL = ["--spg_scale", "0.5", "--spg_kernel", "7"]
INTERVAL += ["--spg_start", "0.2", "--spg_stop", "0.6"]
OWN = ["--spg_scale", "0.4", "--spg_kernel", "3"]
SETTINGS = {
    tuple(PRESET): (0.3, 5, 0.0, 1.0),
    tuple(INTERVAL): (0.5, 7, 0.2, 0.6),
    tuple(OWN): (0.4, 3, 0.0, 1.0),
}

# kind: plain / doubletake / pair / control; diffusion: how it is built (parser name or 'eps' /
# 'respaced' = SpacedDiffusion directly); model: mock wrapping; flags: the SPG flags of the case.
CASES = [
    dict(name="ddpm", kind="plain", loop="ddpm", flags=PRESET),
    dict(name="ddim", kind="plain", loop="ddim", flags=PRESET),
    dict(name="ddpm+cfg", kind="plain", loop="ddpm", cfg=True, flags=PRESET),
    dict(name="ddpm interval", kind="plain", loop="ddpm", flags=INTERVAL),
    dict(name="ddim+cfg interval", kind="plain", loop="ddim", cfg=True, flags=INTERVAL),
    dict(name="ddim with_grad", kind="plain", loop="ddim", grad=True, flags=PRESET),
    dict(name="ddpm eps-pred", kind="plain", loop="ddpm", build="eps", flags=PRESET),
    dict(name="ddim respaced", kind="plain", loop="ddim", build="respaced", flags=OWN),
    dict(name="doubletake", kind="doubletake", flags=PRESET),
    dict(name="doubletake eval", kind="doubletake", eval=True, flags=INTERVAL),
    dict(name="comMDM text", kind="pair", mode="text", flags=PRESET),
    dict(name="comMDM prefix", kind="pair", mode="prefix", flags=OWN),
    dict(name="control root", kind="control", mask="root_horizontal", flags=PRESET),
    dict(
        name="control blend",
        kind="control",
        mask="left_wrist,right_foot",
        blend=True,
        flags=INTERVAL,
    ),
    dict(
        name="control no filter",
        kind="control",
        mask="root_horizontal",
        filter=False,
        flags=PRESET,
    ),
]
HOST_READ_CASES = ["ddpm", "doubletake", "comMDM prefix", "control root"]


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """The rows of one role: base saves its samples into work and has no rows; patched compares."""
    common.setup()
    stubs.install("clip", "smplx", *stubs.missing("scipy", "einops"))
    models = _write_models(work, role)
    return common.by_role(
        role,
        lambda: _base(work, models),
        lambda: _patched(tree, work, models),
        lambda: methods.rows(_upstream(work, models), tree),
    )


# ---------------------------------------------------------------- PriorMDM plumbing


def _write_models(work: str, role: str) -> Dict[str, str]:
    """args.json of 50-step cosine models (plain, ComMDM text / prefix, two control models); model paths."""
    # what PriorMDM's training saves (all its args; batch_size is read by create_gaussian_diffusion)
    base = dict(
        diffusion_steps=STEPS, noise_schedule="cosine", sigma_small=True, batch_size=64
    )
    kinds = {
        "single": {},
        "multi_text": dict(multi_train_mode="text"),
        "multi_prefix": dict(multi_train_mode="prefix"),
        "control": dict(inpainting_mask="root_horizontal", filter_noise=True),
        "control2": dict(inpainting_mask="right_foot", filter_noise=True),
    }
    out = {}
    for kind, extra in kinds.items():
        kw = dict(base, **extra)
        out[kind] = common.write_args_json(
            os.path.join(work, "%s-%s" % (kind, role)), "model000000000.pt", **kw
        )
    return out


def _parse(parser: str, model_path: str, flags: Sequence[str]):
    """PriorMDM's own parser function on --model_path model_path + flags (args, or a list for inpainting)."""
    return common.parse(parser, model_path, flags)


def _settings(case: Dict[str, Any]) -> Tuple[Any, ...]:
    return SETTINGS[tuple(case["flags"])]


def _diffusion(case: Dict[str, Any], models: Dict[str, str], flags: Sequence[str]):
    """(diffusion, args) of the case; flags go through PriorMDM's CLI, or become spg_* kwargs."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.inpainting_gaussian_diffusion import InpaintingGaussianDiffusion
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    kind, build = case["kind"], case.get("build")
    if build in ("eps", "respaced"):
        kw = {}
        if flags:
            s = SETTINGS[tuple(flags)]
            kw = dict(spg_scale=s[0], spg_kernel=s[1], spg_start=s[2], spg_stop=s[3])
        eps = build == "eps"
        n, spacing = (STEPS, [STEPS]) if eps else (1000, "ddim%d" % STEPS)
        d = SpacedDiffusion(
            use_timesteps=space_timesteps(n, spacing),
            betas=gd.get_named_beta_schedule("cosine", n),
            model_mean_type=(
                gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X
            ),
            model_var_type=gd.ModelVarType.FIXED_SMALL,
            loss_type=gd.LossType.MSE,
            rescale_timesteps=False,
            **kw,
        )
        return d, None
    if kind == "plain":
        args = _parse("generate_args", models["single"], flags)
        return create_gaussian_diffusion(args), args
    if kind == "doubletake":
        args = _parse("generate_args", models["single"], list(flags) + DT_FLAGS)
        return create_gaussian_diffusion(args), args
    if kind == "pair":
        if case["mode"] == "text":
            args = _parse("generate_multi_args", models["multi_text"], flags)
        else:
            args = _parse("edit_multi_args", models["multi_prefix"], flags)
        return create_gaussian_diffusion(args), args
    args_list = _parse(
        "edit_inpainting_args",
        models["control"],
        list(flags) + ["--inpainting_mask", case["mask"]],
    )
    args = args_list[0]
    if not case.get("filter", True):
        args.filter_noise = False  # as --no_filter_noise
    cls = InpaintingGaussianDiffusion if args.filter_noise else SpacedDiffusion
    return create_gaussian_diffusion(args, cls), args


class PairMock(common.LoggingMock):
    """LoggingMock that also reads the other person's motion, y['other_motion'] (ComMDM's condition)."""

    def forward(self, x, timesteps, y=None):
        out = super().forward(x, timesteps, y)
        other = y["other_motion"].to(device=x.device, dtype=out.dtype)
        return out + 0.3 * torch.tanh(other.flip(-1) - x)


def _mock(seed: int, pred: str = "x0", pair: bool = False):
    cls = PairMock if pair else common.LoggingMock
    m = cls(NFEATS, pred=pred, layout="bcft", seed=seed)
    m.eval()
    return m


def _model(case: Dict[str, Any]) -> Tuple[Any, List[Any]]:
    """(model to sample with, its logging mocks), wrapped with PriorMDM's own wrappers as its scripts do."""
    from model.cfg_sampler import ClassifierFreeSampleModel, UnconditionedModel
    from model.model_blending import ModelBlender

    kind = case["kind"]
    if kind == "pair":
        mock = _mock(MOCK_SEED, pair=True)
        if (
            case["mode"] == "prefix"
        ):  # the prefix script and eval_multi sample unconditioned
            return UnconditionedModel(mock), [mock]
        return mock, [mock]  # the text script hard-codes guidance_param 1
    if kind == "control":
        if case.get(
            "blend"
        ):  # two fine-tuned models, each as load_model wraps it (guidance 0)
            mocks = [_mock(MOCK_SEED), _mock(MOCK_SEED + 1)]
            model = ModelBlender([UnconditionedModel(m) for m in mocks], [0.5, 0.5])
            return model, mocks
        mock = _mock(MOCK_SEED)
        return ClassifierFreeSampleModel(mock), [mock]
    pred = "eps" if case.get("build") == "eps" else "x0"
    mock = _mock(MOCK_SEED, pred)
    if kind == "doubletake" or case.get("cfg"):
        return ClassifierFreeSampleModel(mock), [mock]
    return mock, [mock]


def _gt(shape: Sequence[int], seed: int) -> torch.Tensor:
    """A deterministic 'dataset' motion for inpainting (own generator, no global draw)."""
    g = torch.Generator()
    g.manual_seed(seed)
    return torch.randn(tuple(shape), generator=g)


def _kwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as PriorMDM's scripts build them for the case."""
    from data_loaders.humanml_utils import get_inpainting_mask
    from spg_motion.verify.mocks import make_mask

    kind = case["kind"]
    if kind == "plain":
        y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
        y["text"] = list(TEXTS)
        if case.get("cfg"):
            y["scale"] = torch.tensor(CFG_SCALE)
        return {"y": y}
    if kind == "doubletake":
        if case.get(
            "eval"
        ):  # CompMDMUnfoldingGeneratedDataset: loader mask, lengths clamped
            y = dict(mask=make_mask(DT_EVAL_RAW, max(DT_EVAL_RAW)))
            y["lengths"] = torch.tensor(DT_EVAL)
        else:  # sample/double_take.py with a text/csv file
            y = dict(mask=torch.ones((len(DT_LENGTHS), 1, 1, 196)))
            y["lengths"] = torch.tensor(DT_LENGTHS)
        n = len(y["lengths"])
        y.update(text=list(TEXTS[:n]), tokens=[""], scale=torch.ones(n) * 2.5)
        return {"y": y}
    if kind == "pair":
        if (
            case["mode"] == "text"
        ):  # collate of zeros(n_frames): mask and lengths of 40 frames
            y = dict(mask=make_mask([PAIR_T] * PAIR_B, PAIR_T))
            y["lengths"] = torch.tensor([PAIR_T] * PAIR_B)
            y["text"] = list(TEXTS[:PAIR_B])
            return {"y": y}
        shape = (PAIR_B, NFEATS, 1, PAIR_T + 1)
        gt0, gt1 = _gt(shape, 101), _gt(shape, 102)
        y = dict(mask=make_mask(PAIR_LENGTHS, PAIR_T + 1))
        y["lengths"] = torch.tensor(PAIR_LENGTHS)
        y.update(text=list(TEXTS[:PAIR_B]), other_motion=gt1)
        y["inpainted_motion_multi"] = [gt0, gt1]
        inpainting = torch.ones(shape, dtype=torch.bool)
        inpainting[..., PAIR_PREFIX:] = False
        y["inpainting_mask"] = inpainting
        return {"y": y, "init": (gt0.clone(), gt1.clone())}
    shape = (len(LENGTHS), NFEATS, 1, T)
    gt = _gt(shape, 103)
    y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
    y.update(text=list(TEXTS), inpainted_motion=gt)
    y["inpainting_mask"] = torch.tensor(
        get_inpainting_mask(case["mask"], shape)
    ).float()
    if not case.get("blend"):
        y["scale"] = torch.ones(len(LENGTHS)) * 2.5
    return {"y": y, "init": gt.clone()}


def _sample(diffusion, args, case: Dict[str, Any], seed: int):
    """One PriorMDM sampling run of the case: (sample float tensor, per-call log of all mocks)."""
    from utils.sampling_utils import double_take_arb_len

    model, mocks = _model(case)
    kw = _kwargs(case)
    kind = case["kind"]
    torch.manual_seed(seed)
    if kind == "doubletake":
        n_frames = int(max(kw["y"]["lengths"]))
        samples, _ = double_take_arb_len(
            args, diffusion, model, kw, n_frames, eval_mode=True
        )
        out = samples[0]
    elif kind == "pair":
        out = diffusion.p_sample_loop(
            model,
            (PAIR_B, NFEATS, 1, PAIR_T + 1),
            clip_denoised=False,
            model_kwargs={"y": kw["y"]},
            progress=False,
            predict_two_person=True,
            init_image=kw.get("init"),
        )
        out = torch.stack(list(out))
    elif kind == "control":
        out = diffusion.p_sample_loop(
            model,
            (len(LENGTHS), NFEATS, 1, T),
            clip_denoised=False,
            model_kwargs={"y": kw["y"]},
            progress=False,
            init_image=kw["init"],
        )
    else:
        loop = (
            diffusion.p_sample_loop
            if case["loop"] == "ddpm"
            else diffusion.ddim_sample_loop
        )
        out = loop(
            model,
            (len(LENGTHS), NFEATS, 1, T),
            clip_denoised=False,
            model_kwargs=kw,
            progress=False,
            cond_fn_with_grad=bool(case.get("grad")),
        )
    log = [entry for m in mocks for entry in m.log]
    return out.detach().clone(), log


def _steps(log) -> List[Tuple[int, bool]]:
    """A call log as (original timestep, grad enabled) pairs (reads the timesteps)."""
    return [(int(e[0].reshape(-1)[0]), e[1]) for e in log]


def _seed(i: int) -> int:
    return 2000 + i


def _per_call(case: Dict[str, Any]) -> int:
    """Mock calls per model call: 2 with CFG or two blended models, 1 otherwise."""
    if case["kind"] == "doubletake" or case.get("cfg"):
        return 2
    if case["kind"] == "control":
        return 2  # CFG, or two blended unconditioned models
    return 1


def _phases(case: Dict[str, Any]) -> List[Tuple[int, int]]:
    """(first step index, model calls per step) of every sampling loop the case runs."""
    k = _per_call(case)
    if case["kind"] == "doubletake":
        return [(0, k), (DT_SKIP, k)]  # first take, second take (skipped steps)
    if case["kind"] == "pair":
        return [(0, 2 * k)]  # one p_mean_variance per person
    return [(0, k)]


def _expected_calls(case: Dict[str, Any], diffusion, spg_on: bool) -> Dict[int, int]:
    """Mock calls per original timestep: per step, twice that on guided steps."""
    from spg_motion.verify import reference as ref

    _, _, start, stop = _settings(case)
    n = diffusion.num_timesteps
    tmap = list(getattr(diffusion, "timestep_map", range(n)))
    want = {}  # type: Dict[int, int]
    for first, k in _phases(case):
        for i in range(first, n):
            guided = spg_on and ref.guided_step(i, n, start, stop)
            ts = int(tmap[n - 1 - i])
            want[ts] = want.get(ts, 0) + k * (1 + int(guided))
    return want


# ---------------------------------------------------------------- role base


def _base(work: str, models: Dict[str, str]) -> List[Row]:
    """Unpatched PriorMDM: SPG off, and the adapter with SPG on; saved to WORK/priormdm_base.pt."""
    from spg_motion.adapters.priormdm import enable_spg

    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(CASES):
        d, args = _diffusion(case, models, [])
        off, off_log = _sample(d, args, case, _seed(i))
        d, args = _diffusion(case, models, [])
        enable_spg(d, *_settings(case))
        on, on_log = _sample(d, args, case, _seed(i))
        saved[case["name"]] = dict(
            off=(off, _steps(off_log)), adapter=(on, _steps(on_log))
        )
    reads_off = reads_adapter = 0
    for name in HOST_READ_CASES:
        i, case = _case(name)
        d, args = _diffusion(case, models, [])
        reads_off += common.host_reads(lambda: _sample(d, args, case, _seed(i)))
        d, args = _diffusion(case, models, [])
        enable_spg(d, *_settings(case))
        reads_adapter += common.host_reads(lambda: _sample(d, args, case, _seed(i)))
    saved["host_reads_off"], saved["host_reads_adapter"] = reads_off, reads_adapter
    common.save_base(work, "priormdm", saved)
    return []


def _case(name: str) -> Tuple[int, Dict[str, Any]]:
    for i, case in enumerate(CASES):
        if case["name"] == name:
            return i, case
    raise KeyError(name)


# ---------------------------------------------------------------- references


def _reference(case: Dict[str, Any], seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample for a plain case with SPG on (float64)."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    scale, kernel, start, stop = _settings(case)
    if case.get("build") == "respaced":
        betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 20))
    else:
        betas, tmap = ref.betas_for("cosine", STEPS), None
    model, _ = _model(case)
    torch.manual_seed(seed)
    return ref.sample(
        model,
        (len(LENGTHS), NFEATS, 1, T),
        betas,
        tmap,
        method=case["loop"],
        var="small",
        pred="eps" if case.get("build") == "eps" else "x0",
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


def _expected_mask(case: Dict[str, Any], x: torch.Tensor) -> torch.Tensor:
    """The frames SPG must smooth over, from what the case is (not read from y): bool, broadcastable to x."""
    from spg_motion.verify.mocks import make_mask

    B, n = x.shape[0], x.shape[-1]
    kind = case["kind"]
    if kind == "pair":  # frame 0 is the canonical pose; prefix: real lengths (with it)
        lengths = [n] * B if case["mode"] == "text" else PAIR_LENGTHS
        m = make_mask(lengths, n)
        m[..., 0] = False
        return m
    if kind == "doubletake":
        lengths = DT_EVAL if case.get("eval") else DT_LENGTHS
        if B == len(lengths) - 1:  # second take: each transition spans two intervals
            lengths = [a + b - 3 * DT_H for a, b in zip(lengths, lengths[1:])]
        return make_mask(lengths, n)
    return make_mask(LENGTHS, n)


class _StepCheck:
    """Wraps diffusion.p_mean_variance: every call's prediction vs reference.spg on that call's inputs."""

    def __init__(self, case: Dict[str, Any], diffusion, keeps: bool) -> None:
        from spg_motion.verify import reference as ref

        self.case, self.d, self.keeps = case, diffusion, keeps
        self.err = 0.0
        self.calls = 0
        self.overwrite_bad = 0  # inpainted entries not equal to the inpainted motion
        self.overwrite_n = 0
        self.handshake_bad = 0  # first-take handshake frames not shared by neighbours
        self.handshake_n = 0
        betas = ref.betas_for("cosine", STEPS)
        self.abar = np.cumprod(1.0 - np.asarray(betas, dtype=np.float64))
        self.inner = diffusion.p_mean_variance

    def __enter__(self):
        self.d.p_mean_variance = self._pmv
        return self

    def __exit__(self, *exc):
        del self.d.p_mean_variance
        return False

    def _pmv(self, model, x, t, *args, **kwargs):
        rng = torch.get_rng_state()
        out = self.inner(model, x, t, *args, **kwargs)
        after = torch.get_rng_state()
        y = kwargs["model_kwargs"]["y"]
        torch.set_rng_state(rng)  # the reference draws the SPG noise the patch drew
        want = self._reference(model, x, t, y)
        torch.set_rng_state(after)
        self.err = max(self.err, common.rel_err(out["pred_xstart"], want))
        self.calls += 1
        if "inpainting_mask" in y and "inpainted_motion" in y:
            hard = (torch.ones_like(x) * y["inpainting_mask"]) == 1
            got = out["pred_xstart"][hard]
            self.overwrite_bad += int((got != y["inpainted_motion"][hard]).sum())
            self.overwrite_n += 1
        self._handshakes(x, t)
        return out

    def _handshakes(self, x: torch.Tensor, t: torch.Tensor) -> None:
        """DoubleTake's first take: after the first step, x has each handshake shared by the neighbours."""
        if self.case["kind"] != "doubletake":
            return
        lengths = DT_EVAL if self.case.get("eval") else DT_LENGTHS
        if x.shape[0] != len(lengths) or int(t[0]) == STEPS - 1:
            return
        for i in range(1, len(lengths)):
            a = x[i - 1, :, :, lengths[i - 1] - DT_H : lengths[i - 1]]
            self.handshake_bad += int(not torch.equal(a, x[i, :, :, :DT_H]))
        self.handshake_n += 1

    def _reference(self, model, x, t, y) -> torch.Tensor:
        """reference.spg of this call (float64), then the inpainting overwrite as PriorMDM does it."""
        from spg_motion.verify import reference as ref

        scale, kernel, start, stop = _settings(self.case)
        ti = int(t[0])
        i = STEPS - 1 - ti
        x64 = x.detach().to(torch.float64)
        ts = t.clone()  # no respacing in these cases: the model sees t
        keep = None
        if self.keeps and "inpainting_mask" in y:
            keep = y["inpainting_mask"].to(torch.float64)

        def denoise(x_tilde: torch.Tensor) -> torch.Tensor:
            if (
                keep is not None
            ):  # the noise-free control features as the main call saw them
                x_tilde = x_tilde * (1.0 - keep) + x64 * keep
            return model(x_tilde, ts, y=y)

        with torch.no_grad():
            x0 = model(x64, ts, y=y).to(torch.float64)
            if ref.guided_step(i, STEPS, start, stop):
                mask = _expected_mask(self.case, x)
                x0 = ref.spg(denoise, x0, float(self.abar[ti]), scale, kernel, -1, mask)
            if "inpainting_mask" in y and "inpainted_motion" in y:
                # as PriorMDM computes it: its (soft) mask as float32, 1 - mask in float32
                m = torch.ones_like(y["inpainting_mask"], dtype=torch.float)
                m = m * y["inpainting_mask"]
                x0 = x0 * (1 - m) + y["inpainted_motion"].to(torch.float64) * m
        return x0


def _keeps(case: Dict[str, Any]) -> bool:
    """Whether the case's sampler keeps inpainted features noise-free (the weak call keeps them too)."""
    if case["kind"] == "control":
        return case.get("filter", True)
    return case["kind"] == "pair" and case["mode"] == "prefix"


# ---------------------------------------------------------------- role patched


def _patched(tree: str, work: str, models: Dict[str, str]) -> List[Row]:
    """Compare the patched PriorMDM with the unpatched run, the adapter and the references; check the CLI."""
    import spg_core
    from diffusion import gaussian_diffusion

    base = common.load_base(work, "priormdm")
    rows = [common.vendored_row(tree, spg_core, gaussian_diffusion)]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = no_grad = 0.0
    loop64 = {"ddpm": [0.0, 0], "ddim": [0.0, 0]}  # type: Dict[str, List[Any]]
    loop32 = {True: [0.0, 0], False: [0.0, 0]}  # type: Dict[bool, List[Any]]
    step64 = [0.0, 0]  # type: List[Any]
    step32 = [0.0, 0]  # type: List[Any]
    overwrite = [0, 0, 0]  # mismatches, checked calls, cases
    handshake = [0, 0]  # mismatches, checked steps
    for i, case in enumerate(CASES):
        got = base[case["name"]]
        d_off, args = _diffusion(case, models, [])
        off, off_log = _sample(d_off, args, case, _seed(i))
        off_log = _steps(off_log)
        off_diff = max(off_diff, common.bit_diff(off, got["off"][0]))
        off_calls += abs(len(off_log) - len(got["off"][1]))
        off_calls += common.calls_err(
            [ts for ts, _ in off_log], _expected_calls(case, d_off, False)
        )

        d_on, args = _diffusion(case, models, case["flags"])
        on, on_log = _sample(d_on, args, case, _seed(i))
        on_log = _steps(on_log)
        want = _expected_calls(case, d_on, True)
        on_calls += common.calls_err([ts for ts, _ in on_log], want)
        adapter_diff = max(adapter_diff, common.bit_diff(on, got["adapter"][0]))
        adapter_calls += abs(len(on_log) - len(got["adapter"][1]))
        if case.get("grad"):
            no_grad += common.no_grad_err(on_log, want)
            no_grad += common.no_grad_err(got["adapter"][1], want)

        if case["kind"] == "plain":
            with common.float64_sampling():
                on64, _ = _sample(d_on, args, case, _seed(i))
            ref = _reference(case, _seed(i))
            for acc, err in (
                (loop64[case["loop"]], common.rel_err(on64, ref)),
                (loop32[_plain(case)], common.rel_err(on, ref)),
            ):
                acc[0], acc[1] = max(acc[0], err), acc[1] + 1
            continue
        # no reference loop: every step against reference.spg on its own inputs
        for acc, f64 in ((step64, True), (step32, False)):
            d, args = _diffusion(case, models, case["flags"])
            with _StepCheck(case, d, _keeps(case)) as check:
                if f64:
                    with common.float64_sampling():
                        _sample(d, args, case, _seed(i))
                else:
                    _sample(d, args, case, _seed(i))
            acc[0], acc[1] = max(acc[0], check.err), acc[1] + 1
            if check.calls == 0:
                acc[0] = float("nan")
            overwrite[0] += check.overwrite_bad
            overwrite[1] += check.overwrite_n
            handshake[0] += check.handshake_bad
            handshake[1] += check.handshake_n
        overwrite[2] += int(check.overwrite_n > 0)

    n = len(CASES)
    rows += [
        Row("SPG off: patched loops bit-identical to unpatched", n, off_diff, 0.0),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    for loop, fn in (("ddpm", "p_sample_loop"), ("ddim", "ddim_sample_loop")):
        err, count = loop64[loop]
        rows.append(
            Row("SPG on: %s (float64 run) vs reference" % fn, count, err, F64_TOL)
        )
    for plain, what, tol in (
        (True, "x0, no CFG", LOOP_TOL),
        (False, "CFG/eps/respaced", LOOP_TOL_AMPLIFIED),
    ):
        err, count = loop32[plain]
        rows.append(
            Row("SPG on: loops (float32) vs reference, %s" % what, count, err, tol)
        )
    rows += [
        Row(
            "SPG on, every step (float64 run): DoubleTake/two-person/control prediction"
            " == reference.spg on the step's inputs",
            step64[1],
            step64[0],
            STEP_F64_TOL,
        ),
        Row(
            "SPG on, every step (float32): DoubleTake/two-person/control prediction"
            " == reference.spg on the step's inputs",
            step32[1],
            step32[0],
            STEP_TOL,
        ),
        Row(
            "SPG on: inpainting overwrites after SPG (inpainted features == given motion)",
            overwrite[2],
            float(overwrite[0] if overwrite[1] else float("nan")),
            0.0,
        ),
        Row(
            "SPG on: DoubleTake handshakes still shared by neighbouring intervals",
            2,
            float(handshake[0] if handshake[1] else float("nan")),
            0.0,
        ),
        Row("SPG on: +1 model call per guided step, 0 unguided", n, on_calls, 0.0),
        Row("SPG on: weak call under no_grad (with_grad loop)", 2, no_grad, 0.0),
        Row("adapter on unpatched == patched (bit-identical)", n, adapter_diff, 0.0),
        Row("adapter on unpatched: same model calls as patched", n, adapter_calls, 0.0),
        _host_read_row(base, models),
    ]
    rows += _cli_rows(work, models)
    return rows


def _plain(case: Dict[str, Any]) -> bool:
    """x0 prediction, no CFG, no respacing: the cases whose float32 rounding is not amplified."""
    return case.get("build") is None and not case.get("cfg")


def _host_read_row(base: Dict[str, Any], models: Dict[str, str]) -> Row:
    """Host reads of tensors (plain, DoubleTake, two-person, control): patched SPG on == unpatched."""
    reads = 0
    for name in HOST_READ_CASES:
        i, case = _case(name)
        d, args = _diffusion(case, models, case["flags"])
        reads += common.host_reads(lambda: _sample(d, args, case, _seed(i)))
    row = common.host_read_row(reads, base)
    return Row(row.check, len(HOST_READ_CASES) * 2, row.err, row.tol)


# ---------------------------------------------------------------- CLI


def _good_flags_err(good, models: Dict[str, str]) -> int:
    """(parser, model, flags, settings) cases whose args (every model's) or diffusion differ."""
    from diffusion.inpainting_gaussian_diffusion import InpaintingGaussianDiffusion
    from utils.model_util import create_gaussian_diffusion

    bad = 0
    for parser, model, flags, want in good:
        try:
            got = _parse(parser, model, flags)
            args_list = got if isinstance(got, list) else [got]
            cls = InpaintingGaussianDiffusion if isinstance(got, list) else None
            ok = len(args_list) == model.count(",") + 1
            for args in args_list:
                d = (
                    create_gaussian_diffusion(args, cls)
                    if cls
                    else create_gaussian_diffusion(args)
                )
                ok = ok and common.settings_of(args) == want
                ok = ok and common.settings_of(d) == want and d.num_timesteps == STEPS
        except BaseException as e:  # SystemExit too
            sys.stderr.write("%s %s: %r\n" % (parser, flags, e))
            ok = False
        if not ok:
            sys.stderr.write("flags %s %s did not give %s\n" % (parser, flags, want))
        bad += int(not ok)
    return bad


def _names_err(models: Dict[str, str]) -> int:
    """spg_name: '' with SPG off, the settings otherwise (output and log names)."""
    from utils.parser_util import spg_name

    cases = [
        ([], ""),
        (PRESET, "_spg0.3_k5"),
        (INTERVAL, "_spg0.5_k7_from0.2_to0.6"),
    ]
    bad = 0
    for flags, want in cases:
        args = _parse("evaluation_double_take_parser", models["single"], flags)
        bad += int(spg_name(args) != want)
    return bad + int(spg_name(common.old_args(models["single"])) != "")


def _absent_err(work: str, models: Dict[str, str]) -> int:
    """Diffusions of PriorMDM's training args (plain, ComMDM, control) and of an old args.json: not off."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    bad = 0
    runs = [
        ("train_args", ["--save_dir", os.path.join(work, "train")]),
        ("train_inpainting_args", ["--save_dir", os.path.join(work, "train2")]),
        (
            "train_multi_args",
            [
                "--save_dir",
                os.path.join(work, "train3"),
                "--pretrained_path",
                models["single"],
            ],
        ),
    ]
    for fn, argv in runs:
        with common.argv(["train"] + argv):
            with contextlib.redirect_stdout(io.StringIO()):
                args = getattr(parser_util, fn)()
        bad += int(common.settings_of(create_gaussian_diffusion(args)) != common.OFF)
    old = common.old_args(models["single"])
    bad += int(common.settings_of(create_gaussian_diffusion(old)) != common.OFF)
    return bad


def _cli_rows(work: str, models: Dict[str, str]) -> List[Row]:
    """Flags through PriorMDM's parser_util into create_gaussian_diffusion; bad values; absent = off."""
    single, ctrl = models["single"], models["control"]
    two = ctrl + "," + models["control2"]
    good = [
        ("generate_args", single, [], (0.0, 5, 0.0, 1.0)),
        ("generate_args", single, PRESET + DT_FLAGS, (0.3, 5, 0.0, 1.0)),
        (
            "generate_args",
            single,
            ["--spg_preset", "mdm-kit", "--spg_kernel", "3"],
            (0.1, 3, 0.0, 1.0),
        ),
        (
            "generate_args",
            single,
            ["--spg_preset", "mdm-kit", "--spg_scale", "0"],
            (0.0, 7, 0.0, 1.0),
        ),
        ("generate_multi_args", models["multi_text"], INTERVAL, (0.5, 7, 0.2, 0.6)),
        ("edit_multi_args", models["multi_prefix"], PRESET, (0.3, 5, 0.0, 1.0)),
        ("edit_inpainting_args", two, OWN, (0.4, 3, 0.0, 1.0)),
        ("edit_args", single, ["--spg_scale", "0.2"], (0.2, 5, 0.0, 1.0)),
        ("edit_double_take_args", single, PRESET, (0.3, 5, 0.0, 1.0)),
        ("evaluation_double_take_parser", single, [], (0.0, 5, 0.0, 1.0)),
        (
            "evaluation_double_take_parser",
            single,
            PRESET + ["--num_unfoldings", "2", "--eval_on", "transition"],
            (0.3, 5, 0.0, 1.0),
        ),
        (
            "evaluation_multi_parser",
            models["multi_prefix"],
            ["--spg_scale", "0.25", "--spg_stop", "0.5"],
            (0.25, 5, 0.0, 0.5),
        ),
        ("evaluation_inpainting_parser", ctrl, INTERVAL, (0.5, 7, 0.2, 0.6)),
        ("evaluation_parser", single, PRESET, (0.3, 5, 0.0, 1.0)),
    ]
    bad_good = _good_flags_err(good, models)

    bad = [
        ("generate_args", single, ["--spg_kernel", "4"], "--spg_kernel"),
        ("generate_args", single, ["--spg_stop", "-0.5"], "--spg_stop"),
        ("generate_multi_args", single, ["--spg_scale", "nan"], "--spg_scale"),
        ("edit_multi_args", single, ["--spg_kernel", "0"], "--spg_kernel"),
        ("edit_inpainting_args", ctrl, ["--spg_kernel", "4.5"], "--spg_kernel"),
        ("edit_double_take_args", single, ["--spg_preset", "nope"], "--spg_preset"),
        (
            "evaluation_double_take_parser",
            single,
            ["--spg_start", "0.8", "--spg_stop", "0.3"],
            "--spg_start",
        ),
        ("evaluation_multi_parser", single, ["--spg_start", "1.5"], "--spg_start"),
        ("evaluation_inpainting_parser", ctrl, ["--spg_scale", "inf"], "--spg_scale"),
    ]
    bad_err = 0
    for parser, model, flags, name in bad:
        bad_err += common.bad_flags_err([(parser, flags, name)], model)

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
            "flags parse (generate, two-person, inpainting, edit, evaluation parsers)"
            " and reach the diffusion",
            len(good),
            bad_good,
            0.0,
        ),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        Row(
            "absent SPG args (train, train_inpainting, train_multi args, old args.json): off",
            4,
            _absent_err(work, models),
            0.0,
        ),
        Row("bad spg_* kwargs: ValueError naming the argument", 4, kw_err, 0.0),
        Row(
            "output/log names carry the settings (spg_name)", 4, _names_err(models), 0.0
        ),
    ]


# ---------------------------------------------------------------- role compare (ICG, SG, SAG's noise)


def _ccase(name, method, settings, **kw) -> methods.Case:
    """A compare case on PriorMDM's plain loops; extra: this harness's case keys."""
    extra = dict(name=name, kind="plain", **kw)
    return methods.Case(
        name,
        method,
        settings,
        cfg=bool(kw.get("cfg")),
        grad=bool(kw.get("grad")),
        extra=extra,
    )


COMPARE = [
    _ccase("icg ddpm", "icg", dict(icg_scale=0.5), loop="ddpm"),
    _ccase("icg ddim+cfg", "icg", dict(icg_scale=1.0), loop="ddim", cfg=True),
    _ccase(
        "sg ddpm (50 steps: dt 40 -> 2)",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        loop="ddpm",
    ),
    _ccase(
        "sg ddim with_grad",
        "sg",
        dict(sg_scale=0.3, sg_shift=20),
        loop="ddim",
        grad=True,
    ),
    _ccase(
        "spg posterior ddpm+cfg",
        "spg_posterior",
        dict(spg_scale=0.3, spg_noise="posterior"),
        loop="ddpm",
        cfg=True,
    ),
]


def _cmodel(c: Dict[str, Any]):
    """(model, mock) of a compare case: the text mock (cond_mode 'text', as PriorMDM's), maybe in CFG."""
    from model.cfg_sampler import ClassifierFreeSampleModel

    mock = _mock(MOCK_SEED)
    mock.cond_mode = "text"
    return (ClassifierFreeSampleModel(mock) if c.get("cfg") else mock), mock


def _csample(d, case: methods.Case, seed: int):
    """One plain PriorMDM loop of a compare case: (sample, [(original timestep, grad enabled)])."""
    c = case.extra
    model, mock = _cmodel(c)
    loop = d.p_sample_loop if c["loop"] == "ddpm" else d.ddim_sample_loop
    torch.manual_seed(seed)
    out = loop(
        model,
        (len(LENGTHS), NFEATS, 1, T),
        clip_denoised=False,
        model_kwargs=_kwargs(c),
        progress=False,
        cond_fn_with_grad=bool(c.get("grad")),
    )
    return out.detach().clone(), _steps(mock.log)


def _creference(case: methods.Case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample with the case's method (float64)."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask

    c = case.extra
    model, mock = _cmodel(c)
    kw = methods.reference_methods(
        case, STEPS, make_mask(LENGTHS, T), encode=mock.encode_text
    )
    torch.manual_seed(seed)
    return ref.sample(
        model,
        (len(LENGTHS), NFEATS, 1, T),
        ref.betas_for("cosine", STEPS),
        None,
        method=c["loop"],
        var="small",
        pred="x0",
        model_kwargs=_kwargs(c),
        **kw,
    )


def _upstream(work: str, models: Dict[str, str]) -> methods.Upstream:
    """PriorMDM for the shared compare rows (its plain loops; every case of role base for the off rows)."""
    base = common.load_base(work, "priormdm")

    def off_runs():
        out = []
        for i, case in enumerate(CASES):
            d, args = _diffusion(case, models, [])
            got, log = _sample(d, args, case, _seed(i))
            out.append((case["name"], got, _steps(log)))
        return out

    def diffusion(case, settings):
        return _diffusion(case.extra, models, methods.flags(settings or {}))[0]

    return methods.Upstream(
        name="priormdm",
        cases=COMPARE,
        diffusion=diffusion,
        sample=_csample,
        reference=_creference,
        float64=common.float64_sampling,
        calls_per_step=lambda case: 2 if case.cfg else 1,
        steps=lambda d: (d.timestep_map[::-1], d.original_num_steps),
        f32_tol=LOOP_TOL_AMPLIFIED,
        off_runs=off_runs,
        base_off={c["name"]: base[c["name"]]["off"] for c in CASES},
        cli=lambda: _compare_cli(work, models),
    )


def _compare_cli(work: str, models: Dict[str, str]) -> List[Row]:
    """ICG / SG / SAG's-noise flags through PriorMDM's parsers."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    m = models["single"]
    good = [
        ("generate_args", ["--icg_scale", "0.5"], dict(icg_scale=0.5)),
        (
            "generate_multi_args",
            ["--sg_scale", "0.3", "--sg_shift", "40"],
            dict(sg_scale=0.3, sg_shift=40),
        ),
        (
            "evaluation_double_take_parser",
            PRESET + ["--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
        ("generate_args", ["--sg_preset", "mdm-a2m"], dict(sg_scale=0.3, sg_shift=40)),
    ]
    bad = [
        (
            "generate_args",
            PRESET + ["--icg_scale", "0.5"],
            "--spg_scale and --icg_scale",
        ),
        (
            "generate_args",
            ["--icg_scale", "0.5", "--sg_preset", "mdm-a2m"],
            "--icg_scale and --sg_scale",
        ),
        ("generate_args", ["--sg_scale", "0.3"], "--sg_shift"),
        ("generate_args", ["--spg_noise", "pink"], "--spg_noise"),
    ]
    with common.argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        train = parser_util.train_args()
    make = lambda args: create_gaussian_diffusion(args)  # noqa: E731
    return methods.cli_rows(
        good,
        bad,
        lambda parser, flags: _parse(parser, m, flags),
        make,
        [train, common.old_args(m)],
        lambda kw: common.spaced_x0(STEPS, [STEPS], **kw),
    )
