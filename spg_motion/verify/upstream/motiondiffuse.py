"""MotionDiffuse child of the upstream harness: its own sampler, trainer, transformer and scripts, unpatched vs patched.

MotionDiffuse's code lives in ``TREE/text2motion`` and imports its packages (``models``,
``trainers``, ``utils``, ...) from there, so the child puts that folder first on ``sys.path``;
the patch's ``text2motion/spg_core.py`` is found there too.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``spg_motion.adapters.motiondiffuse.enable_spg``) on, and saves the results into WORK. Role ``patched``
samples with the patched code, compares with ``base`` and with the float64
``spg_motion.verify.reference`` sampler, and runs the patched ``tools/visualization.py`` and
``tools/evaluation.py``.

Setting: MotionDiffuse's own ``MotionTransformer`` shrunk to width 16 (2 layers, 4 heads, a
1-layer text encoder of width 32), every weight random (the zero-initialised output layers
too, so the prediction is not zero), in eval mode; epsilon prediction, fixed small variances,
the linear schedule that ``DDPMTrainer`` builds (1000 steps, and 50). A batch of 4 texts with
real lengths 196, 120, 61, 40, ``[B, T, 263]`` with T = 196: ``DDPMTrainer.generate`` (what
the scripts call: ``encode_text``, then ``p_sample_loop`` with ``xf_proj``, ``xf_out`` and
``length``; ``length`` ``[B]`` as ``visualization.py`` passes it and ``[B, 1]`` as the
evaluator does), and ``ddim_sample_loop`` with the same model kwargs. Both attention kinds:
the default linear attention and ``no_eff``.

Stand-ins: ``clip`` is a tiny deterministic text model of CLIP's interface (``load``,
``tokenize``, token and positional embeddings, ``ln_final``), which ``MotionTransformer``
constructs and ``encode_text`` runs; mmcv and cv2 (imported, never called here), and scipy,
matplotlib and PIL when they are not installed (imported by the scripts' modules, never
called). For the scripts: the dataset loaders and the evaluator networks of
``tools/evaluation.py`` (they need HumanML3D and the evaluator checkpoints), and the
skeleton recovery after generation in ``tools/visualization.py``, stop the script once the
diffusion is built (and, for generation, has sampled). ``np.float`` is restored in this
process (``utils/quaternion.py`` reads it).
"""

import argparse
import contextlib
import copy
import io
import os
import runpy
import sys
import types
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods, stubs

B, NFEATS, T = 4, 263, 196
LENGTHS = [196, 120, 61, 40]
TEXTS = [
    "a person walks forward",
    "a person jumps",
    "a person waves with the left hand",
    "a person sits down",
]
WEIGHT_SEED = 13
# The output layer's random weights at a tenth of the others' scale: an untrained network's
# epsilon is unrelated to the noise, and at full scale the samples grow to ~1e6 in 50 steps.
OUT_SCALE = 0.1
MAX_CALLS = 8192  # network calls logged per network (a guided 1000-step run makes 2000)
TINY = dict(
    latent_dim=16,
    ff_size=32,
    num_layers=2,
    num_heads=4,
    text_latent_dim=32,
    text_ff_size=64,
    num_text_layers=1,
    text_num_heads=2,
)
# (scale, kernel, start, stop): the documented starting point (the paper's MDM HumanML3D
# values, see docs/motiondiffuse.md) and an interval setting.
START = (0.3, 5, 0.0, 1.0)
INTERVAL = (0.5, 7, 0.2, 0.6)
# Errors are max |a - b| / max(1, |b|) against the float64 reference after the whole loop.
# MotionDiffuse's loops run in float64 (common.float64_sampling, the network in float64):
# only float64 rounding is left.
F64_TOL = 1e-9
# MotionDiffuse as it runs, in float32, measured on the sample's scale:
# max |a - b| / max(1, max |ref|). An untrained network's epsilon is unrelated to the noise, so
# x0 = (x_t - sqrt(1 - abar) eps) / sqrt(abar) is up to 1/sqrt(abar) (158 at the first of 1000
# linear steps) times too large and the samples reach 1e4-1.5e6, SPG's extra push included;
# the float32 rounding of that scale then lands on every element, so max |a - b| / max(1, |b|)
# per element says little (up to 0.2 after 1000 steps). Measured up to 2.3e-6; the float64
# rows show that nothing but float32 rounding is left.
LOOP_TOL = 1e-5
# The compare rows' float32 loops against the float64 reference, element by element: eps
# prediction and SAG's noise (it divides by sqrt(1 - abar), 0.045 at the last of 50 linear
# steps) amplify float32 rounding (torch 1.7.1: 1.0e-2 with SAG's noise, 8e-4 with SG); the
# float64 runs of the same loops check the methods to 1e-9. The amplified tolerance of MDM's.
COMPARE_F32_TOL = 3e-2

# loop: 'generate' (DDPMTrainer.generate -> p_sample_loop) or 'ddim' (ddim_sample_loop);
# eff: MotionDiffuse's default linear attention (no_eff=False); column: length [B, 1].
CASES = [
    dict(name="generate 1000", loop="generate", steps=1000, eff=True, spg=START),
    dict(name="generate 50", loop="generate", steps=50, eff=True, spg=START),
    dict(
        name="generate 50 no_eff interval, length [B,1]",
        loop="generate",
        steps=50,
        eff=False,
        column=True,
        spg=INTERVAL,
    ),
    dict(name="ddim 50", loop="ddim", steps=50, eff=True, spg=START),
    dict(name="ddim 50 interval", loop="ddim", steps=50, eff=True, spg=INTERVAL),
]
PAD_CASE = CASES[1]  # host reads and padding


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """The rows of one role: base saves its samples into work and has no rows; patched compares."""
    common.setup(np_float=True)  # utils/quaternion.py reads np.float
    sys.path.insert(0, os.path.join(tree, "text2motion"))
    stubs.install(
        "mmcv", "cv2", *stubs.missing("scipy", "matplotlib", "mpl_toolkits", "PIL")
    )
    _install_clip()
    return common.by_role(
        role,
        lambda: _base(work),
        lambda: _patched(tree, work),
        lambda: methods.rows(_upstream(work), tree, "text2motion"),
    )


# ---------------------------------------------------------------- the clip stand-in


class _ModEmbedding(torch.nn.Module):
    """Token embedding of the clip stand-in: a fixed table indexed by token id mod its size."""

    def __init__(self, n: int, width: int, g: torch.Generator) -> None:
        super().__init__()
        table = torch.randn(n, width, generator=g, dtype=torch.float64) * 0.5
        self.weight = torch.nn.Parameter(table.float())

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.weight[tokens % self.weight.shape[0]]


class _TinyClip(torch.nn.Module):
    """What MotionTransformer.encode_text reads of a CLIP model (width 512, 77 tokens), deterministic."""

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator()
        g.manual_seed(3)
        self.token_embedding = _ModEmbedding(128, 512, g)
        pos = torch.randn(77, 512, generator=g, dtype=torch.float64) * 0.1
        self.positional_embedding = torch.nn.Parameter(pos.float())
        self.transformer = torch.nn.Identity()
        self.ln_final = torch.nn.LayerNorm(512)
        self.dtype = torch.float32

    def initialize_parameters(self) -> None:
        pass


def _install_clip() -> None:
    """sys.modules['clip']: load() gives a _TinyClip, tokenize() CLIP-like ids (end token = the largest)."""
    clip = types.ModuleType("clip")

    def load(name, device="cpu", jit=False):
        return _TinyClip(), None

    def tokenize(texts, context_length=77, truncate=False):
        rows = []
        for s in [texts] if isinstance(texts, str) else texts:
            ids = [49406] + [1 + ord(c) % 1000 for c in s][: context_length - 2]
            ids.append(49407)
            rows.append(ids + [0] * (context_length - len(ids)))
        return torch.tensor(rows, dtype=torch.long)

    clip.load, clip.tokenize = load, tokenize
    sys.modules["clip"] = clip


# ---------------------------------------------------------------- MotionDiffuse plumbing


def _model(eff: bool):
    """MotionDiffuse's MotionTransformer at width 16, every weight random (float32, eval mode)."""
    from models.transformer import MotionTransformer

    m = MotionTransformer(NFEATS, num_frames=T, no_clip=False, no_eff=not eff, **TINY)
    g = torch.Generator()
    g.manual_seed(WEIGHT_SEED)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.startswith("clip."):
                continue
            fan_in = p.shape[-1] if p.dim() > 1 else 16
            w = torch.randn(p.shape, generator=g, dtype=torch.float64) / fan_in**0.5
            if name.startswith("out."):  # MotionDiffuse zero-initialises it; here small
                w = w * OUT_SCALE
            p.copy_(w.float())
    m.eval()
    _reset_log(m)
    m.register_forward_pre_hook(_log_call)
    return m


def _reset_log(m) -> None:
    """Empty the network's call log: timesteps[0] per call in a preallocated tensor, grad flags.

    The log keeps no tensor per call: thousands of small long-lived tensors between the
    network's large temporaries fragment the heap (the process grew by ~0.8 MB a call).
    """
    m.call_ts = torch.full((MAX_CALLS,), -1, dtype=torch.long)
    m.call_grad = []


def _log_call(module, inputs) -> None:
    """Forward pre-hook: log (timesteps[0], grad enabled) without reading a tensor on the host."""
    n = len(module.call_grad)
    module.call_ts[n] = inputs[1].detach().reshape(-1)[0]
    module.call_grad.append(torch.is_grad_enabled())


def _model64(model):
    """A float64 copy of the network (its float32 timestep embedding widened on the way in)."""
    m = copy.deepcopy(model).double().requires_grad_(False)
    _reset_log(m)
    m.time_embed.register_forward_pre_hook(
        lambda mod, inputs: tuple(i.double() for i in inputs)
    )
    return m


def _opt(case: Dict[str, Any], spg: Optional[Tuple[Any, ...]]) -> argparse.Namespace:
    """The opt namespace DDPMTrainer reads (as get_opt gives it), with spg_* settings if spg."""
    opt = argparse.Namespace(
        device=torch.device("cpu"), diffusion_steps=case["steps"], is_train=False
    )
    if spg is not None:
        for key, v in zip(("spg_scale", "spg_kernel", "spg_start", "spg_stop"), spg):
            setattr(opt, key, v)
    return opt


def _trainer(case: Dict[str, Any], spg: Optional[Tuple[Any, ...]] = None):
    """MotionDiffuse's DDPMTrainer around a fresh tiny network (its diffusion: 'trainer.diffusion')."""
    from trainers import DDPMTrainer

    return DDPMTrainer(_opt(case, spg), _model(case["eff"]))


def _lengths(case: Dict[str, Any]) -> torch.Tensor:
    """m_lens as the scripts pass them: [B] (visualization) or [B, 1] (the evaluator's torch.stack)."""
    n = torch.tensor(LENGTHS, dtype=torch.long)
    return n.view(-1, 1) if case.get("column") else n


def _kwargs(model, case: Dict[str, Any], dtype=torch.float32) -> Dict[str, Any]:
    """model_kwargs as DDPMTrainer.generate_batch builds them: encode_text output and length."""
    with torch.no_grad():
        xf_proj, xf_out = model.encode_text(TEXTS, torch.device("cpu"))
    return dict(
        xf_proj=xf_proj.to(dtype), xf_out=xf_out.to(dtype), length=_lengths(case)
    )


def _sample(trainer, case: Dict[str, Any], seed: int) -> torch.Tensor:
    """One sampling run of the case with the trainer's diffusion: [B, T, 263]."""
    torch.manual_seed(seed)
    if case["loop"] == "generate":
        with contextlib.redirect_stderr(io.StringIO()):  # its tqdm bar
            out = trainer.generate(TEXTS, _lengths(case), NFEATS)
        return torch.stack(out).detach().clone()
    model = trainer.encoder
    kwargs = _kwargs(model, case)
    torch.manual_seed(seed)
    out = trainer.diffusion.ddim_sample_loop(
        model, (B, T, NFEATS), clip_denoised=False, model_kwargs=kwargs
    )
    return out.detach().clone()


def _steps(model) -> List[Tuple[int, bool]]:
    """The network's call log as (timestep, grad enabled) pairs (reads the timesteps)."""
    ts = model.call_ts[: len(model.call_grad)].tolist()
    return list(zip(ts, model.call_grad))


def _seed(i: int) -> int:
    return 2000 + i


def _reads_outside_model(fn: Callable[[], Any], model) -> int:
    """Host reads of tensor values fn() makes outside the network's forward calls.

    MotionTransformer.generate_src_mask reads ``length`` on the host in every call (the weak
    call's too); these belong to the model, not to the sampler or SPG.
    """
    reads, inside, marks = [0], [0], []

    def enter(module, inputs):
        marks.append(reads[0])

    def leave(module, inputs, output):
        inside[0] += reads[0] - marks.pop()

    h1 = model.register_forward_pre_hook(enter)
    h2 = model.register_forward_hook(leave)
    try:
        with common.count_host_reads(reads):
            fn()
    finally:
        h1.remove()
        h2.remove()
    return reads[0] - inside[0]


def _padded_x_T(seed: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """x_T [B, T, 263] and a copy whose padding frames (j >= length) hold other, large values."""
    from spg_motion.verify.mocks import make_mask_btc

    g = torch.Generator()
    g.manual_seed(seed)
    x = torch.randn(B, T, NFEATS, generator=g)
    other = 50.0 * torch.randn(B, T, NFEATS, generator=g)
    real = make_mask_btc(LENGTHS, T).expand(B, T, NFEATS)
    return x, torch.where(real, x, other)


def _pad_runs(diffusion, model, seed: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """p_sample_loop (50 steps) from the two x_T of _padded_x_T, the same noise afterwards."""
    kwargs = _kwargs(model, PAD_CASE)
    outs = []
    for x_T in _padded_x_T(seed):
        torch.manual_seed(seed + 1)
        outs.append(
            diffusion.p_sample_loop(
                model,
                (B, T, NFEATS),
                noise=x_T.clone(),
                clip_denoised=False,
                model_kwargs=kwargs,
            ).detach()
        )
    return outs[0], outs[1]


def _scaled_err(a: torch.Tensor, want: torch.Tensor) -> float:
    """max |a - want| / max(1, max |want|): the error on the sample's scale (NaN if shapes differ)."""
    if tuple(a.shape) != tuple(want.shape):
        return float("nan")
    d = (a.double() - want.double()).abs().max()
    return float(d / want.double().abs().max().clamp(min=1.0))


def _real_frames_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| over the real frames (j < length) only."""
    from spg_motion.verify.mocks import make_mask_btc

    real = make_mask_btc(LENGTHS, T).expand(B, T, NFEATS)
    return float((a.double() - b.double()).abs()[real].max())


def _grad_log(diffusion, model) -> List[Tuple[int, bool]]:
    """One p_mean_variance call with grad enabled (as a gradient-based guidance would make it)."""
    kwargs = _kwargs(model, PAD_CASE)
    _reset_log(model)
    torch.manual_seed(5)
    x = torch.randn(B, T, NFEATS).requires_grad_(True)
    t = torch.full((B,), diffusion.num_timesteps // 2, dtype=torch.long)
    with torch.enable_grad():
        out = diffusion.p_mean_variance(
            model, x, t, clip_denoised=False, model_kwargs=kwargs
        )
    log = _steps(model)
    return log + [(-1, bool(out["pred_xstart"].requires_grad))]


# ---------------------------------------------------------------- role base


def _base(work: str) -> List[Row]:
    """Unpatched MotionDiffuse: SPG off, and the adapter with SPG on; saved to WORK/motiondiffuse_base.pt."""
    from spg_motion.adapters.motiondiffuse import enable_spg
    from spg_motion.adapters.guided_diffusion import enable_spg as enable_shared

    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(CASES):
        tr = _trainer(case)
        off = _sample(tr, case, _seed(i))
        off_log = _steps(tr.encoder)
        tr = _trainer(case)
        enable_spg(tr.diffusion, *case["spg"])
        on = _sample(tr, case, _seed(i))
        saved[case["name"]] = dict(off=(off, off_log), adapter=(on, _steps(tr.encoder)))

    i = CASES.index(PAD_CASE)
    tr = _trainer(PAD_CASE)
    saved["host_reads_off"] = _reads_outside_model(
        lambda: _sample(tr, PAD_CASE, _seed(i)), tr.encoder
    )
    tr = _trainer(PAD_CASE)
    enable_spg(tr.diffusion, *PAD_CASE["spg"])
    saved["host_reads_adapter"] = _reads_outside_model(
        lambda: _sample(tr, PAD_CASE, _seed(i)), tr.encoder
    )
    saved["pad_adapter"] = _pad_runs(tr.diffusion, tr.encoder, _seed(i))
    saved["grad_adapter"] = _grad_log(tr.diffusion, tr.encoder)
    # control: the same guidance without the length mask lets padding into real frames
    tr = _trainer(PAD_CASE)
    enable_shared(tr.diffusion, *PAD_CASE["spg"], dim=1)  # no mask: no y, no mask_fn
    saved["pad_unmasked"] = _pad_runs(tr.diffusion, tr.encoder, _seed(i))
    common.save_base(work, "motiondiffuse", saved)
    return []


# ---------------------------------------------------------------- role patched


def _reference(case: Dict[str, Any], model64, kwargs64, seed: int, spg_on: bool = True):
    """spg_motion.verify.reference.sample for the case (float64; SPG on, or off), with the float64 network."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask_btc

    scale, kernel, start, stop = case["spg"] if spg_on else (0.0, 5, 0.0, 1.0)
    torch.manual_seed(seed)
    with torch.no_grad():  # (else autograd chains all the steps' network calls)
        return ref.sample(
            model64,
            (B, T, NFEATS),
            ref.betas_for("linear", case["steps"]),
            method="ddpm" if case["loop"] == "generate" else "ddim",
            var="small",
            pred="eps",
            model_kwargs=kwargs64,
            spg=dict(
                scale=scale,
                kernel=kernel,
                start=start,
                stop=stop,
                dim=1,
                mask=make_mask_btc(LENGTHS, T),
            ),
        )


def _float64_run(trainer, model64, kwargs64, case: Dict[str, Any], seed: int):
    """The trainer's diffusion loop of the case in float64 (same random numbers), float64 network."""
    d = trainer.diffusion
    loop = d.p_sample_loop if case["loop"] == "generate" else d.ddim_sample_loop
    with common.float64_sampling("models.gaussian_diffusion"):
        torch.manual_seed(seed)
        return loop(
            model64, (B, T, NFEATS), clip_denoised=False, model_kwargs=kwargs64
        ).detach()


def _patched(tree: str, work: str) -> List[Row]:
    """Compare the patched MotionDiffuse with the unpatched run, the adapter and the reference; run the scripts."""
    import spg_core
    from models import gaussian_diffusion

    base = common.load_base(work, "motiondiffuse")
    rows = [
        common.vendored_row(
            os.path.join(tree, "text2motion"), spg_core, gaussian_diffusion
        )
    ]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = 0.0
    f64 = {"generate": [0.0, 0], "ddim": [0.0, 0]}  # type: Dict[str, List[Any]]
    f32, floor = [0.0, 0], [0.0, 0]
    for i, case in enumerate(CASES):
        got = base[case["name"]]
        tr = _trainer(case)
        off = _sample(tr, case, _seed(i))
        off_log = _steps(tr.encoder)
        off_diff = max(off_diff, common.bit_diff(off, got["off"][0]))
        off_calls += abs(len(off_log) - len(got["off"][1]))
        off_calls += common.calls_err(
            [ts for ts, _ in off_log],
            common.expected_calls(tr.diffusion, 0.0, 1.0, 1, False),
        )

        tr = _trainer(case, case["spg"])
        on = _sample(tr, case, _seed(i))
        on_log = _steps(tr.encoder)
        _, _, start, stop = case["spg"]
        want = common.expected_calls(tr.diffusion, start, stop, 1, True)
        on_calls += common.calls_err([ts for ts, _ in on_log], want)
        adapter_diff = max(adapter_diff, common.bit_diff(on, got["adapter"][0]))
        adapter_calls += abs(len(on_log) - len(got["adapter"][1]))
        adapter_calls += int(on_log != got["adapter"][1])

        # the float64 network gets encode_text's output widened (its clip path is float32)
        model64 = _model64(tr.encoder)
        kwargs64 = _kwargs(tr.encoder, case, torch.float64)
        ref = _reference(case, model64, kwargs64, _seed(i))
        on64 = _float64_run(tr, model64, kwargs64, case, _seed(i))
        acc = f64[case["loop"]]
        acc[0], acc[1] = max(acc[0], common.rel_err(on64, ref)), acc[1] + 1
        f32[0], f32[1] = max(f32[0], _scaled_err(on, ref)), f32[1] + 1
        if case["steps"] == 1000 or case["loop"] == "ddim":
            ref_off = _reference(case, model64, kwargs64, _seed(i), spg_on=False)
            floor[0] = max(floor[0], _scaled_err(off, ref_off))
            floor[1] += 1

    n = len(CASES)
    rows += [
        Row(
            "SPG off: patched generate/p_sample_loop/ddim_sample_loop bit-identical to unpatched",
            n,
            off_diff,
            0.0,
        ),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    for loop, fn in (("generate", "p_sample_loop"), ("ddim", "ddim_sample_loop")):
        rows.append(
            Row(
                "SPG on: %s (float64 run) vs reference" % fn,
                f64[loop][1],
                f64[loop][0],
                F64_TOL,
            )
        )
    rows += [
        Row(
            "SPG on: loops as they run (float32) vs reference, on the sample's scale",
            f32[1],
            f32[0],
            LOOP_TOL,
        ),
        Row(
            "SPG off: loops (float32) vs reference, on the sample's scale (the float32 floor)",
            floor[1],
            floor[0],
            LOOP_TOL,
        ),
        Row("SPG on: +1 model call per guided step, 0 unguided", n, on_calls, 0.0),
        Row("adapter on unpatched == patched (bit-identical)", n, adapter_diff, 0.0),
        Row("adapter on unpatched: same model calls as patched", n, adapter_calls, 0.0),
    ]
    rows += _pad_and_grad_rows(base)
    rows += _cli_rows(tree, work)
    return rows


def _pad_and_grad_rows(base: Dict[str, Any]) -> List[Row]:
    """Host reads, the length mask (padding content never reaches real frames), the weak call's grad."""
    i = CASES.index(PAD_CASE)
    tr = _trainer(PAD_CASE, PAD_CASE["spg"])
    reads = _reads_outside_model(lambda: _sample(tr, PAD_CASE, _seed(i)), tr.encoder)
    a, b = _pad_runs(tr.diffusion, tr.encoder, _seed(i))
    pad_err = _real_frames_diff(a, b) + _real_frames_diff(*base["pad_adapter"])
    leak = _real_frames_diff(*base["pad_unmasked"])
    t = tr.diffusion.num_timesteps // 2
    want = [(t, True), (t, False), (-1, True)]
    grad_err = int(_grad_log(tr.diffusion, tr.encoder) != want)
    grad_err += int(base["grad_adapter"] != want)
    return [
        common.host_read_row(reads, base)._replace(
            check="SPG on, default interval: no extra host read outside the network (patch, adapter)"
        ),
        Row(
            "mask from length: padding content of x_T leaves real frames bit-identical (patch, adapter)",
            2,
            pad_err,
            0.0,
        ),
        Row(
            "control: without the length mask, padding content changes real frames",
            1,
            float(not leak > 0),
            0.0,
        ),
        Row(
            "SPG on: weak call under no_grad, main call differentiable (patch, adapter)",
            2,
            grad_err,
            0.0,
        ),
    ]


# ---------------------------------------------------------------- the scripts


class _Stop(Exception):
    """Raised by a stand-in to end a script run once what the check needs has happened."""


def _script_globals(tb, path: str) -> Dict[str, Any]:
    """The globals of the script at path in a traceback of its runpy run ({} if it has no frame)."""
    while tb is not None:
        if os.path.realpath(tb.tb_frame.f_code.co_filename) == os.path.realpath(path):
            return tb.tb_frame.f_globals
        tb = tb.tb_next
    return {}


def _run_script(path: str, argv: Sequence[str]) -> Tuple[Any, str, Dict[str, Any]]:
    """runpy the script with argv: (exit code or 'stopped', stderr, the script's globals at the stop)."""
    err = io.StringIO()
    with common.argv([path] + list(argv)), contextlib.redirect_stdout(io.StringIO()):
        with contextlib.redirect_stderr(err):
            try:
                runpy.run_path(path, run_name="__main__")
                return 0, err.getvalue(), {}
            except SystemExit as e:
                return e.code, err.getvalue(), {}
            except _Stop as e:
                return "stopped", err.getvalue(), _script_globals(e.__traceback__, path)


def _write_opt(work: str, steps: int) -> str:
    """A trained-model folder as MotionDiffuse saves it (opt.txt, meta/, model/latest.tar), tiny; its opt.txt."""
    from models.transformer import MotionTransformer

    root = os.path.join(work, "cli")
    save = os.path.join(root, "checkpoints", "t2m", "tiny")
    for sub in ("meta", "model"):
        os.makedirs(os.path.join(save, sub), exist_ok=True)
    opt = dict(
        name="tiny",
        dataset_name="t2m",
        checkpoints_dir=os.path.join(root, "checkpoints"),
        unit_length=4,
        num_layers=2,
        latent_dim=16,
        diffusion_steps=steps,
        no_clip=False,
        no_eff=False,
    )
    path = os.path.join(save, "opt.txt")
    with open(path, "w") as f:
        f.write("------------ Options -------------\n")
        for k, v in sorted(opt.items()):
            f.write("%s: %s\n" % (k, v))
        f.write("-------------- End ----------------\n")
    np.save(os.path.join(save, "meta", "mean.npy"), np.zeros(NFEATS, np.float32))
    np.save(os.path.join(save, "meta", "std.npy"), np.ones(NFEATS, np.float32))
    # the network tools/visualization.py's build_models makes from this opt.txt
    net = MotionTransformer(NFEATS, num_frames=T, num_layers=2, latent_dim=16)
    torch.save(
        dict(encoder=net.state_dict(), ep=0, total_it=0),
        os.path.join(save, "model", "latest.tar"),
    )
    return path


@contextlib.contextmanager
def _script_stand_ins(record: Dict[str, Any]):
    """What the scripts need beyond MotionDiffuse's code, as stand-ins that end the run (see module doc)."""
    import datasets
    from models.transformer import MotionTransformer
    from utils import motion_process

    def recover_from_ric(
        data, joints_num
    ):  # after trainer.generate in visualization.py
        raise _Stop("generated")

    def get_dataset_motion_loader(opt_path, batch_size, device):
        return None, None

    class EvaluatorModelWrapper:
        def __init__(self, opt):
            pass

    def get_motion_loader(opt, batch_size, trainer, *args):  # inside evaluation()
        raise _Stop("diffusion built")

    saved = [
        (motion_process, "recover_from_ric", recover_from_ric),
        (datasets, "get_dataset_motion_loader", get_dataset_motion_loader),
        (datasets, "EvaluatorModelWrapper", EvaluatorModelWrapper),
        (datasets, "get_motion_loader", get_motion_loader),
        (
            torch.cuda,
            "set_device",
            lambda device: None,
        ),  # evaluation.py calls it on CPU too
    ]
    old = [(obj, name, getattr(obj, name)) for obj, name, _ in saved]
    for obj, name, value in saved:
        setattr(obj, name, value)
    calls = [0]
    try:
        with common.count_calls(MotionTransformer, ["forward"], calls):
            record["calls"] = calls
            yield record
    finally:
        for obj, name, value in old:
            setattr(obj, name, value)


def _cli_rows(tree: str, work: str) -> List[Row]:
    """The flags through tools/visualization.py and tools/evaluation.py into the diffusion; names; bad flags; absent = off."""
    steps = 25  # the linear schedule needs >= 20 steps (beta_end = 20 / steps)
    opt_path = _write_opt(work, steps)
    tools = os.path.join(tree, "text2motion", "tools")
    vis, ev = os.path.join(tools, "visualization.py"), os.path.join(
        tools, "evaluation.py"
    )
    vis_args = [
        "--opt_path",
        opt_path,
        "--text",
        "a person jumps",
        "--motion_length",
        "40",
    ]
    good = [
        (vis, [], (0.0, 5, 0.0, 1.0), "test_sample.gif"),
        (vis, ["--spg_scale", "0.3"], (0.3, 5, 0.0, 1.0), "test_sample_spg0.3_k5.gif"),
        (
            vis,
            ["--spg_preset", "mdm-kit", "--spg_kernel", "3"],
            (0.1, 3, 0.0, 1.0),
            "test_sample_spg0.1_k3.gif",
        ),
        (
            vis,
            ["--spg_preset", "mdm-kit", "--spg_scale", "0"],
            (0.0, 7, 0.0, 1.0),
            "test_sample.gif",
        ),
        (
            vis,
            [
                "--spg_scale",
                "0.5",
                "--spg_kernel",
                "7",
                "--spg_start",
                "0.2",
                "--spg_stop",
                "0.6",
            ],
            (0.5, 7, 0.2, 0.6),
            "test_sample_spg0.5_k7_from0.2_to0.6.gif",
        ),
        (
            vis,
            ["--spg_scale", "0.3", "--result_path", "mine.gif"],
            (0.3, 5, 0.0, 1.0),
            "mine.gif",
        ),
        (ev, [], (0.0, 5, 0.0, 1.0), "./t2m_evaluation.log"),
        (
            ev,
            ["0", "--spg_scale", "0.3"],
            (0.3, 5, 0.0, 1.0),
            "./t2m_evaluation_spg0.3_k5.log",
        ),
        (
            ev,
            ["--spg_preset", "mdm-humanml3d", "--spg_stop", "0.5"],
            (0.3, 5, 0.0, 0.5),
            "./t2m_evaluation_spg0.3_k5_from0.0_to0.5.log",
        ),
    ]
    from spg_motion.verify import reference as ref

    flag_err = name_err = call_err = 0
    for script, flags, want, name in good:
        argv = (vis_args if script == vis else [opt_path]) + list(flags)
        record = {}  # type: Dict[str, Any]
        log = os.path.join(work, name)
        if script == ev and os.path.exists(log):
            os.remove(log)
        with _script_stand_ins(record):
            code, err, g = _run_script(script, argv)
        trainer = g.get("trainer")
        d = getattr(trainer, "diffusion", None)
        ok = code == "stopped" and d is not None and d.num_timesteps == steps
        ok = ok and common.settings_of(d) == want
        if not ok:
            sys.stderr.write("%s %s: %r %s\n" % (script, flags, code, err[-2000:]))
        flag_err += int(not ok)
        if script == vis:
            got_name = getattr(g.get("args"), "result_path", None)
            scale, _, start, stop = want
            n_calls = sum(
                1 + int(scale != 0 and ref.guided_step(i, steps, start, stop))
                for i in range(steps)
            )
            call_err += int(record["calls"][0] != n_calls)
        else:
            got_name = g.get("log_file") if os.path.isfile(log) else None
        if got_name != name:
            sys.stderr.write(
                "%s %s: output name %r, not %r\n" % (script, flags, got_name, name)
            )
        name_err += int(got_name != name)

    bad = [
        (vis, ["--spg_kernel", "4"], "--spg_kernel"),
        (vis, ["--spg_kernel", "4.5"], "--spg_kernel"),
        (vis, ["--spg_scale", "nan"], "--spg_scale"),
        (vis, ["--spg_preset", "nope"], "--spg_preset"),
        (vis, ["--spg_stop", "-0.5"], "--spg_stop"),
        (ev, ["--spg_kernel", "0"], "--spg_kernel"),
        (ev, ["--spg_start", "0.8", "--spg_stop", "0.3"], "--spg_start"),
        (ev, ["--spg_scale", "inf"], "--spg_scale"),
        (ev, ["--spg_sclae", "0.3"], "--spg_sclae"),  # a misspelt flag is an error too
    ]
    bad_err = 0
    for script, flags, flag in bad:
        argv = (vis_args if script == vis else [opt_path]) + list(flags)
        record = {}
        with _script_stand_ins(record):
            code, err, _ = _run_script(script, argv)
        ok = code == 2 and flag in err
        if not ok:
            sys.stderr.write(
                "bad flags %s %s: exit %r, %r\n" % (script, flags, code, err)
            )
        bad_err += int(not ok)

    return [
        Row(
            "flags parse (visualization.py, evaluation.py) and reach DDPMTrainer's diffusion",
            len(good),
            flag_err,
            0.0,
        ),
        Row(
            "output names carry the SPG settings (gif, evaluation log)",
            len(good),
            name_err,
            0.0,
        ),
        Row(
            "visualization.py: 1 network call per step, 2 on guided steps",
            sum(1 for g in good if g[0] == vis),
            call_err,
            0.0,
        ),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        _absent_row(opt_path),
        _kwargs_row(),
    ]


def _absent_row(opt_path: str) -> Row:
    """Training options (TrainCompOptions' parser) and an old opt.txt (get_opt): SPG off."""
    from options.train_options import TrainCompOptions
    from trainers import DDPMTrainer
    from utils.get_opt import get_opt

    p = TrainCompOptions()
    p.initialize()
    train = p.parser.parse_args(
        ["--name", "x"]
    )  # (BaseOptions.parse needs mmcv's dist info)
    train.is_train, train.device = True, torch.device("cpu")
    with contextlib.redirect_stdout(io.StringIO()):
        old = get_opt(opt_path, torch.device("cpu"))
    err = 0
    for opt in (train, old):
        d = DDPMTrainer(opt, _model(True)).diffusion
        err += int(common.settings_of(d) != common.OFF)
    return Row("absent SPG settings (training options, old opt.txt): off", 2, err, 0.0)


def _kwargs_row() -> Row:
    """GaussianDiffusion(spg_kernel=4, ...) and friends: ValueError naming the argument."""
    from models import gaussian_diffusion as gd

    def make(kw):
        return gd.GaussianDiffusion(
            betas=gd.get_named_beta_schedule("linear", 10),
            model_mean_type=gd.ModelMeanType.EPSILON,
            model_var_type=gd.ModelVarType.FIXED_SMALL,
            loss_type=gd.LossType.MSE,
            **kw,
        )

    err = common.value_error_err(
        make,
        [
            (dict(spg_kernel=4), "spg_kernel"),
            (dict(spg_stop=1.5), "spg_stop"),
            (dict(spg_scale=float("inf")), "spg_scale"),
            (dict(spg_start=0.7, spg_stop=0.2), "spg_start"),
        ],
    )
    return Row("bad spg_* kwargs: ValueError naming the argument", 4, err, 0.0)


# ---------------------------------------------------------------- role compare (ICG, SG, SAG's noise)


def _ccase(name, method, settings, **kw) -> methods.Case:
    extra = dict(dict(name=name, eff=True), **kw)
    return methods.Case(name, method, settings, extra=extra)


COMPARE = [
    _ccase(
        "icg generate 50 (random xf_proj, xf_out)",
        "icg",
        dict(icg_scale=0.5),
        loop="generate",
        steps=50,
    ),
    _ccase("icg ddim 50", "icg", dict(icg_scale=1.0), loop="ddim", steps=50),
    _ccase(
        "sg generate 50 (dt 40 -> 2)",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        loop="generate",
        steps=50,
    ),
    _ccase(
        "sg ddim 50 no_eff",
        "sg",
        dict(sg_scale=0.3, sg_shift=20),
        loop="ddim",
        steps=50,
        eff=False,
    ),
    _ccase(
        "spg posterior generate 50",
        "spg_posterior",
        dict(spg_scale=0.3, spg_noise="posterior"),
        loop="generate",
        steps=50,
    ),
]
_F64 = [False]  # inside _float64(): sample with the float64 network and kwargs


@contextlib.contextmanager
def _float64():
    _F64[0] = True
    try:
        with common.float64_sampling("models.gaussian_diffusion"):
            yield
    finally:
        _F64[0] = False


def _ctrainer(case: methods.Case, settings):
    """DDPMTrainer of the compare tree, the settings in its opt (SPG's kernel 5)."""
    from trainers import DDPMTrainer

    opt = _opt(case.extra, None)
    for k, v in (settings or {}).items():
        setattr(opt, k, v)
    if getattr(opt, "spg_scale", 0):
        opt.spg_kernel = 5
    return DDPMTrainer(opt, _model(case.extra["eff"]))


def _csample(trainer, case: methods.Case, seed: int):
    """A compare case's loop (float32, or float64 inside _float64): (sample, [(timestep, grad)])."""
    c = case.extra
    model = trainer.encoder
    if _F64[0]:
        model64 = _model64(model)
        out = _float64_run(trainer, model64, _kwargs(model, c, torch.float64), c, seed)
        return out, _steps(model64)
    _reset_log(model)
    return _sample(trainer, c, seed), _steps(model)


def _creference(case: methods.Case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample with the case's method, the float64 network."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask_btc

    c = case.extra
    model = _trainer(c).encoder  # as the loops build it (DDPMTrainer)
    model64 = _model64(model)
    kwargs64 = _kwargs(model, c, torch.float64)  # the clip path is float32: widened

    def independent(kw):  # MotionTransformer's text features, xf_proj then xf_out
        return dict(
            kw, **{k: ref.random_embedding(kw[k]) for k in ("xf_proj", "xf_out")}
        )

    kw = methods.reference_methods(
        case, c["steps"], make_mask_btc(LENGTHS, T), dim=1, independent=independent
    )
    torch.manual_seed(seed)
    with torch.no_grad():
        return ref.sample(
            model64,
            (B, T, NFEATS),
            ref.betas_for("linear", c["steps"]),
            method="ddpm" if c["loop"] == "generate" else "ddim",
            var="small",
            pred="eps",
            model_kwargs=kwargs64,
            **kw,
        )


def _upstream(work: str) -> methods.Upstream:
    """MotionDiffuse for the shared compare rows."""
    base = common.load_base(work, "motiondiffuse")

    def off_runs():
        out = []
        for i, case in enumerate(CASES):
            tr = _trainer(case)
            got = _sample(tr, case, _seed(i))
            out.append((case["name"], got, _steps(tr.encoder)))
        return out

    def steps(trainer):
        n = trainer.diffusion.num_timesteps
        return list(range(n))[::-1], n

    return methods.Upstream(
        name="motiondiffuse",
        cases=COMPARE,
        diffusion=_ctrainer,
        sample=_csample,
        reference=_creference,
        float64=_float64,
        calls_per_step=lambda case: 1,
        steps=steps,
        f32_tol=COMPARE_F32_TOL,
        off_runs=off_runs,
        base_off={c["name"]: base[c["name"]]["off"] for c in CASES},
        cli=lambda: _compare_cli_row(),
    )


def _compare_cli_row() -> List[Row]:
    """--icg_* / --sg_* / --spg_noise of options/spg_options.py: good values resolve, bad ones and
    two methods at once are parser errors naming the flags; set_spg_options copies them to opt.
    """
    import argparse as ap

    from options import spg_options as so

    def parse(flags):
        p = ap.ArgumentParser()
        so.add_spg_options(p)
        args = p.parse_args(flags)
        return so.resolve_spg_options(p, args)

    failures = 0
    good = (
        (["--icg_scale", "0.5"], dict(icg_scale=0.5, sg_scale=0.0)),
        (["--sg_preset", "mdm-a2m"], dict(sg_scale=0.3, sg_shift=40)),
        (
            ["--spg_scale", "0.3", "--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
    )
    for flags, want in good:
        try:
            args = parse(flags)
            opt = so.set_spg_options(ap.Namespace(), args)
            failures += int(any(getattr(opt, k) != v for k, v in want.items()))
        except SystemExit:
            failures += 1
    bad = (
        (["--spg_scale", "0.3", "--icg_scale", "0.5"], ("--spg_scale", "--icg_scale")),
        (["--sg_scale", "0.3"], ("--sg_shift",)),
        (["--spg_noise", "pink"], ("--spg_noise",)),
    )
    for flags, names in bad:
        err, code = io.StringIO(), None
        try:
            with contextlib.redirect_stderr(err):
                parse(flags)
        except SystemExit as e:
            code = e.code
        failures += int(code != 2 or not all(n in err.getvalue() for n in names))
    return [
        Row(
            "compare: flags (options/spg_options.py) resolve; bad ones, two at once: errors naming them",
            len(good) + len(bad),
            failures,
            0.0,
        )
    ]
