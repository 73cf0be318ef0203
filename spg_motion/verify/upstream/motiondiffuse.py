"""MotionDiffuse's harness file: DDPMTrainer's diffusion, its loops and scripts (``contract``).

A tiny ``MotionTransformer`` (``TREE/text2motion`` first on ``sys.path``), weights random;
eps prediction, fixed small variances, DDPMTrainer's linear schedule (1000 steps, and 50);
4 texts, lengths 196, 120, 61, 40, ``[B, T, 263]``: ``DDPMTrainer.generate`` (``length``
``[B]`` as visualization.py passes it, ``[B, 1]`` as the evaluator) and ``ddim_sample_loop``.
Stand-ins: a tiny deterministic ``clip`` (``encode_text`` runs it); mmcv, cv2 (scipy,
matplotlib, PIL if missing), never called; in the CLI rows the data loaders, evaluator
networks and skeleton recovery, which stop the scripts once the diffusion has sampled.
"""

import argparse
import contextlib
import io
import os
import runpy
import sys
import types
from typing import Any, Callable, Dict, List, Optional, Tuple
from unittest import mock

import numpy as np
import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, methods, stubs

B, NFEATS, T, GD = 4, 263, 196, "models.gaussian_diffusion"
XF = ("xf_proj", "xf_out")  # MotionTransformer's text features (ICG: independent ones)
SHAPE, LENGTHS = (B, T, NFEATS), [196, 120, 61, 40]
TEXTS = ["a person walks forward", "a person jumps"]
TEXTS += ["a person waves with the left hand", "a person sits down"]
# the output layer (zero-initialised upstream) at a tenth: else samples ~1e6 in 50 steps
WEIGHT_SEED, OUT_SCALE, SEED = 13, 0.1, 2000
TINY = dict(latent_dim=16, ff_size=32, num_layers=2, num_heads=4, text_latent_dim=32)
TINY.update(text_ff_size=64, num_text_layers=1, text_num_heads=2)
# (scale, kernel, start, stop): the documented start (MDM HumanML3D's), an interval
START, INTERVAL = (0.3, 5, 0.0, 1.0), (0.5, 7, 0.2, 0.6)
# float32 rows: max |a - b| / max(1, max |ref|), on the sample's scale: an untrained eps
# makes x0 up to 158 times too large (first of 1000 linear steps), samples reach 1e4 to
# 1.5e6, and float32 rounding of that scale lands on every element (per element up to 0.2
# after 1000 steps). Measured up to 2.3e-6; the float64 rows: only float32 rounding left.
LOOP_TOL = 1e-5
# compare rows, float32, per element: eps prediction and SAG's noise (/ sqrt(1 - abar),
# 0.045 at the last of 50 steps) amplify rounding (1.0e-2, SG 8e-4): MDM's amplified tol.
COMPARE_F32_TOL = 3e-2


LOOP = dict(generate="p_sample_loop", ddim="ddim_sample_loop")
G50 = dict(loop="generate", steps=50, eff=True)  # DDPMTrainer.generate, 50 steps
D50 = dict(G50, loop="ddim")  # ddim_sample_loop
NO_EFF = dict(G50, eff=False, column=True)  # no_eff attention, length [B, 1]
CASES = [  # the first: host reads, padding, grad, only scale and kernel
    contract.spg("generate 50", *START, extra=G50),
    contract.spg("generate 1000", *START, extra=dict(G50, steps=1000)),
    contract.spg("generate 50 no_eff interval, length [B,1]", *INTERVAL, extra=NO_EFF),
    contract.spg("ddim 50", *START, extra=D50),
    contract.spg("ddim 50 interval", *INTERVAL, extra=D50),
]
C, ICG, SG = methods.Case, dict(icg_scale=0.5), dict(sg_scale=0.3, sg_shift=40)
POSTERIOR = dict(spg_scale=0.3, spg_noise="posterior")
COMPARE = [
    C("icg generate 50 (random xf_proj, xf_out)", "icg", ICG, extra=G50),
    C("icg ddim 50", "icg", dict(icg_scale=1.0), extra=D50),
    C("sg generate 50 (dt 40 -> 2)", "sg", SG, extra=G50),
    C("sg ddim 50 no_eff", "sg", dict(SG, sg_shift=20), extra=dict(D50, eff=False)),
    C("spg posterior generate 50", "spg_posterior", POSTERIOR, extra=G50),
]


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """MotionDiffuse at tree for the shared rows (text2motion first on sys.path)."""
    common.setup(np_float=True)  # utils/quaternion.py reads np.float
    code = os.path.join(tree, "text2motion")
    sys.path.insert(0, code)
    missing = stubs.missing("scipy", "matplotlib", "mpl_toolkits", "PIL")
    stubs.install("mmcv", "cv2", *missing)
    _install_clip()
    from spg_motion.adapters.motiondiffuse import enable_spg

    def vendored():
        from models import gaussian_diffusion as gd

        return common.vendored_row(code, __import__("spg_core"), gd)

    kw = dict(name="motiondiffuse", cases=CASES, compare=COMPARE, sample=_sample)
    kw.update(reference=_reference, compare_tol=COMPARE_F32_TOL)
    kw.update(vendored=vendored, compare_cli=_compare_cli, extra=_extra)
    kw.update(host_reads=_host_reads, f32_err=common.scaled_err, core_dir="text2motion")
    return contract.Upstream(
        diffusion=lambda case, s: _trainer(case.extra["steps"], s).diffusion,
        adapter=lambda d, case: enable_spg(d, *common.settings_of(case.settings)),
        calls_per_step=lambda case: 1,
        steps=lambda d: (list(range(d.num_timesteps))[::-1], d.num_timesteps),
        groups=lambda c: (LOOP[c.extra["loop"]], "on the sample's scale", LOOP_TOL),
        from_args=lambda overrides: _trainer(50, overrides).diffusion,  # CASES[0]'s
        cli=lambda: _cli_rows(code, work),
        seed=lambda i: SEED + i,
        float64=lambda: mock.patch.dict(_F64, on=True),
        **kw,
    )


child = contract.child(make)


def _install_clip() -> None:
    """sys.modules['clip']: a tiny CLIP (width 512, 77 tokens, ids < 128, end id the max)."""

    def load(name, device="cpu", jit=False):
        m = torch.nn.Module()
        with torch.random.fork_rng():
            torch.manual_seed(3)
            m.token_embedding = torch.nn.Embedding(128, 512)  # N(0, 1)
            m.positional_embedding = torch.nn.Parameter(torch.randn(77, 512) * 0.1)
        m.transformer, m.ln_final = torch.nn.Identity(), torch.nn.LayerNorm(512)
        m.dtype, m.initialize_parameters = torch.float32, lambda: None
        return m, None

    def tokenize(texts, context_length=77, truncate=False):
        ids = [[126] + [1 + ord(c) % 120 for c in s][:75] + [127] for s in texts]
        return torch.tensor([i + [0] * (context_length - len(i)) for i in ids])

    sys.modules["clip"] = types.SimpleNamespace(load=load, tokenize=tokenize)


# ---------------------------------------------------------------- network, loops

_READS = []  # type: List[Any]  # in _host_reads: [reads, reads in the network, marks]
_F64 = dict(on=False)  # float64(): _sample in common.float64_sampling, float64 network


def _model(eff: bool, f64: bool = False):
    """MotionTransformer at width 16, weights random, eval, logging its calls (f64: in
    float64, its float32 timestep embedding widened on the way in)."""
    from models.transformer import MotionTransformer

    m = MotionTransformer(NFEATS, num_frames=T, no_clip=False, no_eff=not eff, **TINY)
    g = torch.Generator()
    g.manual_seed(WEIGHT_SEED)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if not name.startswith("clip."):
                w = torch.randn(p.shape, generator=g, dtype=torch.float64)
                w = w / (p.shape[-1] if p.dim() > 1 else 16) ** 0.5
                p.copy_((w * (OUT_SCALE if name.startswith("out.") else 1.0)).float())
    m.eval().register_forward_pre_hook(_enter)
    m.register_forward_hook(_leave)
    if f64:
        m = m.double().requires_grad_(False)
        m.time_embed.register_forward_pre_hook(
            lambda _, i: tuple(x.double() for x in i)
        )
    m.calls = []
    return m


def _enter(module, inputs) -> None:
    """Forward pre-hook: mark the reads so far; log (timesteps[0], grad enabled) as ints
    (thousands of small logged tensors fragment the heap: ~0.8 MB a call)."""
    if _READS:
        _READS[2].append(_READS[0][0])
    module.calls.append((int(inputs[1].reshape(-1)[0]), torch.is_grad_enabled()))


def _leave(module, inputs, output) -> None:
    if _READS:
        _READS[1] += _READS[0][0] - _READS[2].pop()


def _host_reads(fn: Callable[[], Any]) -> int:
    """Host reads of fn() outside the network (generate_src_mask reads length per call)."""
    reads = [0]
    _READS[:] = [reads, 0, []]
    try:
        with common.count_host_reads(reads):
            fn()
        return reads[0] - _READS[1]
    finally:
        del _READS[:]


def _trainer(steps: int, settings: Optional[Dict[str, Any]] = None, model=None):
    """DDPMTrainer around model, its diffusion built from an opt as get_opt gives it."""
    from trainers import DDPMTrainer

    opt = argparse.Namespace(device=torch.device("cpu"), diffusion_steps=steps)
    vars(opt).update(dict(settings or {}, is_train=False))
    return DDPMTrainer(opt, torch.nn.Identity() if model is None else model)


def _kwargs(model, case, dtype=torch.float32) -> Dict[str, Any]:
    """model_kwargs as DDPMTrainer.generate_batch builds them: encode_text's, length."""
    with torch.no_grad():
        xf_proj, xf_out = model.encode_text(TEXTS, torch.device("cpu"))
    n = torch.tensor(LENGTHS)  # m_lens: [B] (visualization) or [B, 1] (the evaluator)
    n = n.view(-1, 1) if case.extra.get("column") else n
    return dict(xf_proj=xf_proj.to(dtype), xf_out=xf_out.to(dtype), length=n)


def _sample(d, case, seed: int):
    """The case's loop with diffusion d: (sample [B, T, 263], the network's call log)."""
    model, f64, loop = _model(case.extra["eff"]), _F64["on"], LOOP[case.extra["loop"]]
    kwargs = _kwargs(model, case, torch.float64 if f64 else torch.float32)
    if loop == "p_sample_loop" and not f64:  # generate, d the trainer's diffusion
        tr = _trainer(case.extra["steps"], None, model)
        tr.diffusion = d
        torch.manual_seed(seed)
        with contextlib.redirect_stderr(io.StringIO()):  # its tqdm bar
            out = tr.generate(TEXTS, kwargs["length"], NFEATS)
        return torch.stack(out), model.calls
    model = _model(case.extra["eff"], True) if f64 else model
    with common.float64_sampling(GD) if f64 else contextlib.nullcontext():
        torch.manual_seed(seed)
        out = getattr(d, loop)(model, SHAPE, clip_denoised=False, model_kwargs=kwargs)
    return out.detach().clone(), model.calls


def _reference(case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample of the case, its method on, float64 network."""
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask_btc

    model, mask = _model(case.extra["eff"]), make_mask_btc(LENGTHS, T)
    steps = case.extra["steps"]
    if case.method == "spg":
        s = common.settings_of(case.settings)
        spg = dict(scale=s[0], kernel=s[1], start=s[2], stop=s[3], dim=1, mask=mask)
        kw = dict(spg=spg)
    else:

        def indep(k):
            return dict(k, **{n: ref.random_embedding(k[n]) for n in XF})

        kw = methods.reference_methods(case, steps, mask, dim=1, independent=indep)
    kw.update(var="small", pred="eps", model_kwargs=_kwargs(model, case, torch.float64))
    kw["method"] = "ddim" if case.extra["loop"] == "ddim" else "ddpm"
    model = _model(case.extra["eff"], True)  # (draws: before the seed)
    torch.manual_seed(seed)
    with torch.no_grad():  # (else autograd chains all the steps' network calls)
        return ref.sample(model, SHAPE, ref.betas_for("linear", steps), **kw)


# ---------------------------------------------------------------- extra rows

FLOOR = (
    "SPG off: loops (float32) vs reference, on the sample's scale (the float32 floor)"
)
PAD = "mask from length: padding content of x_T leaves real frames bit-identical (patch, adapter)"
LEAK = "control: without the length mask, padding content changes real frames"
GRAD = "SPG on: weak call under no_grad, main call differentiable (patch, adapter)"


def _pad_and_grad(d) -> Tuple[float, List[Any]]:
    """max |a - b| over the real frames of two p_sample_loops (50 steps), from x_T and from
    x_T with other, large padding frames; the log of one p_mean_variance call with grad
    enabled (as a gradient-based guidance makes it), + whether x0 is differentiable."""
    from spg_motion.verify.mocks import make_mask_btc

    g, real = torch.Generator(), make_mask_btc(LENGTHS, T).expand(SHAPE)
    g.manual_seed(SEED)
    x, other = torch.randn(SHAPE, generator=g), 50.0 * torch.randn(SHAPE, generator=g)
    model, outs = _model(True), []
    kw = dict(clip_denoised=False, model_kwargs=_kwargs(model, CASES[0]))
    for x_T in (x, torch.where(real, x, other)):
        torch.manual_seed(SEED + 1)
        outs.append(d.p_sample_loop(model, SHAPE, x_T.clone(), **kw).double())
    torch.manual_seed(5)
    model.calls, x = [], torch.randn(SHAPE).requires_grad_(True)
    t = torch.full((B,), d.num_timesteps // 2, dtype=torch.long)
    with torch.enable_grad():
        x0 = d.p_mean_variance(model, x, t, **kw)["pred_xstart"]
    pad = float((outs[0] - outs[1]).abs()[real].max())
    return pad, model.calls + [(-1, x0.requires_grad)]


def _extra(role: str, saved: Dict[str, Any]) -> List[Row]:
    """The length mask against padding (and its control), the weak call's grad, the floor."""
    from spg_motion.adapters import guided_diffusion as shared
    from spg_motion.adapters.motiondiffuse import enable_spg

    s = common.settings_of(CASES[0].settings)
    if role == "base":  # the adapter; the same guidance without the mask (no mask_fn)
        d = enable_spg(_trainer(50).diffusion, *s)
        saved["pad_adapter"], saved["grad_adapter"] = _pad_and_grad(d)
        unmasked = shared.enable_spg(_trainer(50).diffusion, *s, dim=1)
        saved["pad_unmasked"] = _pad_and_grad(unmasked)[0]
        return []
    d = _trainer(50, CASES[0].settings).diffusion
    t = d.num_timesteps // 2
    want = [(t, True), (t, False), (-1, True)]
    pad, grad_log = _pad_and_grad(d)
    grad = int(grad_log != want) + int(saved["grad_adapter"] != want)
    floor = []  # SPG off against the reference with SPG off: 1000 steps, DDIM
    for i, c in enumerate(CASES):
        if c.extra["steps"] == 1000 or c.extra["loop"] == "ddim":
            off = c._replace(settings=dict(c.settings, spg_scale=0.0))
            ref_off = _reference(off, SEED + i)
            floor.append(common.scaled_err(saved[c.name]["off"][0], ref_off))
    return [
        Row(FLOOR, len(floor), max(floor), LOOP_TOL),
        Row(PAD, 2, pad + saved["pad_adapter"], 0.0),
        Row(LEAK, 1, float(not saved["pad_unmasked"] > 0), 0.0),
        Row(GRAD, 2, grad, 0.0),
    ]


# ---------------------------------------------------------------- the scripts' CLI

SCRIPTS = dict(vis="visualization.py", ev="evaluation.py")
STEPS = 25  # the opt.txt's (the linear schedule needs >= 20: beta_end = 20 / steps)
K3, K7 = (0.1, 3, 0.0, 1.0), (0.0, 7, 0.0, 1.0)
IV = "--spg_scale 0.5 --spg_kernel 7 --spg_start 0.2 --spg_stop 0.6"
STOP = "--spg_preset mdm-humanml3d --spg_stop 0.5"
CLI_GOOD = [  # (script, flags, settings, output name: the gif, or the evaluation log)
    ("vis", "", common.OFF, "test_sample.gif"),
    ("vis", "--spg_scale 0.3", START, "test_sample_spg0.3_k5.gif"),
    ("vis", "--spg_preset mdm-kit --spg_kernel 3", K3, "test_sample_spg0.1_k3.gif"),
    ("vis", "--spg_preset mdm-kit --spg_scale 0", K7, "test_sample.gif"),
    ("vis", IV, INTERVAL, "test_sample_spg0.5_k7_from0.2_to0.6.gif"),
    ("vis", "--spg_scale 0.3 --result_path mine.gif", START, "mine.gif"),
    ("ev", "", common.OFF, "./t2m_evaluation.log"),
    ("ev", "0 --spg_scale 0.3", START, "./t2m_evaluation_spg0.3_k5.log"),
    ("ev", STOP, (0.3, 5, 0.0, 0.5), "./t2m_evaluation_spg0.3_k5_from0.0_to0.5.log"),
]
# script and flags: a parser error naming the first flag (a misspelt one too)
CLI_BAD = ["vis --spg_kernel 4", "vis --spg_kernel 4.5", "vis --spg_scale nan"]
CLI_BAD += ["vis --spg_preset nope", "vis --spg_stop -0.5", "ev --spg_kernel 0"]
CLI_BAD += ["ev --spg_start 0.8 --spg_stop 0.3", "ev --spg_scale inf"]
CLI_BAD += ["ev --spg_sclae 0.3"]
_Stop = type("_Stop", (Exception,), {})  # ends a script run: args[0], its globals


def _write_opt(work: str) -> str:
    """A trained-model folder as MotionDiffuse saves it (opt.txt, meta/, model/), tiny."""
    from models.transformer import MotionTransformer

    ckpt = os.path.join(work, "cli", "checkpoints")
    save = os.path.join(ckpt, "t2m", "tiny")
    for sub in ("meta", "model"):
        os.makedirs(os.path.join(save, sub), exist_ok=True)
    opt = dict(name="tiny", dataset_name="t2m", checkpoints_dir=ckpt, unit_length=4)
    opt.update(num_layers=2, latent_dim=16, diffusion_steps=STEPS)
    opt.update(no_clip=False, no_eff=False)
    with open(os.path.join(save, "opt.txt"), "w") as f:
        f.write("------------ Options -------------\n")
        f.writelines("%s: %s\n" % kv for kv in sorted(opt.items()))
        f.write("-------------- End ----------------\n")
    for stat, value in (("mean", np.zeros), ("std", np.ones)):
        np.save(os.path.join(save, "meta", stat + ".npy"), value(NFEATS, np.float32))
    net = MotionTransformer(NFEATS, num_frames=T, num_layers=2, latent_dim=16)
    tar = dict(encoder=net.state_dict(), ep=0, total_it=0)  # what build_models loads
    torch.save(tar, os.path.join(save, "model", "latest.tar"))
    return os.path.join(save, "opt.txt")


def _run_script(path: str, argv: List[str]):
    """runpy the script with the stand-ins: (exit code or 'stopped', stderr, its globals
    at the stop, MotionTransformer calls)."""
    import datasets
    from models.transformer import MotionTransformer
    from utils import motion_process

    def stop(*a):  # called from the script's own functions
        raise _Stop(sys._getframe(1).f_globals)

    fakes = [  # recover_from_ric after generate (visualization.py); get_motion_loader in
        (motion_process, "recover_from_ric", stop),  # evaluation(), the diffusion built
        (datasets, "get_dataset_motion_loader", lambda *a: (None, None)),
        (datasets, "EvaluatorModelWrapper", lambda opt: None),
        (datasets, "get_motion_loader", stop),  # evaluation.py: set_device on CPU too
        (torch.cuda, "set_device", lambda device: None),
    ]
    err, calls, g = io.StringIO(), [0], {}
    with contextlib.ExitStack() as stack:
        for obj, name, value in fakes:
            stack.enter_context(mock.patch.object(obj, name, value))
        stack.enter_context(common.count_calls(MotionTransformer, ["forward"], calls))
        stack.enter_context(common.argv([path] + argv))
        stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
        stack.enter_context(contextlib.redirect_stderr(err))
        try:
            runpy.run_path(path, run_name="__main__")
            code = 0
        except SystemExit as e:
            code = e.code
        except _Stop as e:
            code, g = "stopped", e.args[0]
    return code, err.getvalue(), g, calls[0]


def _cli_rows(code: str, work: str) -> List[Row]:
    """The flags through tools/visualization.py and tools/evaluation.py into the diffusion,
    the output names, bad flags; absent settings off; bad kwargs."""
    from spg_motion.verify import reference as ref

    opt = _write_opt(work)
    vis = ["--opt_path", opt, "--text", "a person jumps", "--motion_length", "40"]

    def run(s: str, flags: str):
        path = os.path.join(code, "tools", SCRIPTS[s])
        return _run_script(path, (vis if s == "vis" else [opt]) + flags.split())

    flag_err = name_err = call_err = bad_err = 0
    for s, flags, want, name in CLI_GOOD:
        log = os.path.join(work, name)
        if s == "ev" and os.path.exists(log):
            os.remove(log)
        exit_code, err, g, calls = run(s, flags)
        d = getattr(g.get("trainer"), "diffusion", None)
        ok = exit_code == "stopped" and d is not None and d.num_timesteps == STEPS
        if not (ok and common.settings_of(d) == want):
            sys.stderr.write("%s %s: %r %s\n" % (s, flags, exit_code, err[-2000:]))
            flag_err += 1
        if s == "vis":
            got = getattr(g.get("args"), "result_path", None)
            on = [ref.guided_step(i, STEPS, *want[2:]) for i in range(STEPS)]
            call_err += int(calls != STEPS + (want[0] != 0) * sum(on))
        else:
            got = g.get("log_file") if os.path.isfile(log) else None
        if got != name:
            sys.stderr.write("%s %s: output %r, not %r\n" % (s, flags, got, name))
            name_err += 1
    for case in CLI_BAD:
        exit_code, err, _, _ = run(*case.split(" ", 1))
        if not (exit_code == 2 and case.split()[1] in err):
            sys.stderr.write("bad flags %s: %r, %r\n" % (case, exit_code, err))
            bad_err += 1
    n, n_vis = len(CLI_GOOD), sum(1 for g in CLI_GOOD if g[0] == "vis")
    bad_kw = common.value_error_err(lambda kw: _trainer(50, kw), common.BAD_KWARGS)
    check = "flags parse (visualization.py, evaluation.py) and reach DDPMTrainer's diffusion"
    names = "output names carry the SPG settings (gif, evaluation log)"
    calls = "visualization.py: 1 network call per step, 2 on guided steps"
    absent = "absent SPG settings (training options, old opt.txt): off"
    return [
        Row(check, n, flag_err, 0.0),
        Row(names, n, name_err, 0.0),
        Row(calls, n_vis, call_err, 0.0),
        Row("bad SPG flags: parser error naming the flag", len(CLI_BAD), bad_err, 0.0),
        Row(absent, 2, _absent(opt), 0.0),
        Row("bad spg_* kwargs: ValueError naming the argument", 4, bad_kw, 0.0),
    ]


def _absent(opt_path: str) -> int:
    """Training options (TrainCompOptions) and an old opt.txt (get_opt) whose SPG is on."""
    from options.train_options import TrainCompOptions
    from trainers import DDPMTrainer
    from utils.get_opt import get_opt

    p = TrainCompOptions()
    p.initialize()
    train = p.parser.parse_args(["--name", "x"])  # (BaseOptions.parse: mmcv's)
    train.is_train, train.device = True, torch.device("cpu")
    with contextlib.redirect_stdout(io.StringIO()):
        old = get_opt(opt_path, torch.device("cpu"))
    ds = [DDPMTrainer(o, torch.nn.Identity()).diffusion for o in (train, old)]
    return sum(int(common.settings_of(d) != common.OFF) for d in ds)


def _compare_cli() -> List[Row]:
    """--icg_* / --sg_* / --spg_noise of options/spg_options.py resolve (set_spg_options
    copies them to opt); bad ones, two methods at once: parser errors naming the flags.
    """
    from options import spg_options as so

    def parse(flags: str):  # (exit code: None if parsed, stderr, opt)
        p, err = argparse.ArgumentParser(), io.StringIO()
        so.add_spg_options(p)
        try:
            with contextlib.redirect_stderr(err):
                args = so.resolve_spg_options(p, p.parse_args(flags.split()))
            return None, "", so.set_spg_options(argparse.Namespace(), args)
        except SystemExit as e:
            return e.code, err.getvalue(), None

    good = [("--icg_scale 0.5", dict(ICG, sg_scale=0.0)), ("--sg_preset mdm-a2m", SG)]
    good += [("--spg_scale 0.3 --spg_noise posterior", dict(spg_noise="posterior"))]
    bad = [("--spg_scale 0.3 --icg_scale 0.5", "--spg_scale --icg_scale")]
    bad += [("--sg_scale 0.3", "--sg_shift"), ("--spg_noise pink", "--spg_noise")]
    failures = 0
    for flags, want in good:
        code, _, opt = parse(flags)
        bad_opt = code is not None or any(getattr(opt, k) != v for k, v in want.items())
        failures += int(bad_opt)
    for flags, names in bad:
        code, err, _ = parse(flags)
        failures += int(code != 2 or any(n not in err for n in names.split()))
    check = "compare: flags (options/spg_options.py) resolve; bad ones, two at once: "
    return [Row(check + "errors naming them", len(good) + len(bad), failures, 0.0)]
