"""MotionDiffuse's harness file: DDPMTrainer's diffusion, loops, scripts (``contract``).

A tiny random ``MotionTransformer``, eps, linear schedule, ``[B, T, 263]`` masked by ``length``.
Stand-ins: a tiny clip, mmcv, cv2; loaders, evaluator, skeleton recovery stop the scripts.
"""

import argparse
import contextlib
import functools
import io
import os
import runpy
import sys
import types
from typing import Any, Dict, List, Optional, Tuple
from unittest import mock

import numpy as np
import torch

from spg_motion.verify import reference as ref
from spg_motion.verify.mocks import make_mask_btc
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
# float32 rows: max |a - b| / max(1, max |ref|), on the sample's scale (an untrained eps
# gives samples of 1e4 to 1.5e6, whose rounding lands on every element); measured 2.3e-6
LOOP_TOL = 1e-5
# compare rows, float32, per element: eps and SAG's noise amplify rounding (1e-2): MDM's
COMPARE_F32_TOL = 3e-2
_F64 = dict(on=False)  # float64(): _sample in common.float64_sampling, float64 network
LOOP = dict(generate="p_sample_loop", ddim="ddim_sample_loop")
G50 = dict(loop="generate", steps=50, eff=True, method="ddpm")  # DDPMTrainer.generate
D50 = dict(G50, loop="ddim", method="ddim")  # ddim_sample_loop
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
    from models.transformer import MotionTransformer

    from spg_motion.adapters.motiondiffuse import enable_spg

    kw = dict(name="motiondiffuse", cases=CASES, compare=COMPARE, sample=_sample)
    kw.update(reference=_reference, compare_tol=COMPARE_F32_TOL, extra=_extra)
    reads = functools.partial(
        common.host_reads, outside=MotionTransformer
    )  # not its own
    kw.update(host_reads=reads, f32_err=common.scaled_err, core_dir="text2motion")
    kw.update(cli=lambda: _cli_rows(code, work), compare_cli=_compare_cli)
    # guided-diffusion's adapter and vendored row; no timestep_map, one call a step
    kw.update(contract.guided(code, enable_spg, GD), calls_per_step=lambda case: 1)
    kw.update(steps=lambda d: (list(range(d.num_timesteps))[::-1], d.num_timesteps))
    kw.update(float64=lambda: mock.patch.dict(_F64, on=True), seed=lambda i: SEED + i)
    return contract.Upstream(
        diffusion=lambda case, s: _trainer(case.extra["steps"], s).diffusion,
        groups=lambda c: (LOOP[c.extra["loop"]], "on the sample's scale", LOOP_TOL),
        from_args=lambda overrides: _trainer(50, overrides).diffusion,  # CASES[0]'s
        **kw,
    )


child = contract.child(make)


def _install_clip() -> None:
    """sys.modules['clip']: a tiny CLIP (width 512, 77 tokens, ids < 128, end: max)."""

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


def _model(eff: bool) -> torch.nn.Module:
    """MotionTransformer at width 16, weights random, eval, logging calls in .calls."""
    from models.transformer import MotionTransformer

    def log(module, inputs):  # ints: many small logged tensors fragment the heap
        module.calls.append((int(inputs[1].reshape(-1)[0]), torch.is_grad_enabled()))

    m = MotionTransformer(NFEATS, num_frames=T, no_clip=False, no_eff=not eff, **TINY)
    g = torch.Generator().manual_seed(WEIGHT_SEED)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if not name.startswith("clip."):
                w = torch.randn(p.shape, generator=g, dtype=torch.float64)
                w = w / (p.shape[-1] if p.dim() > 1 else 16) ** 0.5
                p.copy_((w * (OUT_SCALE if name.startswith("out.") else 1.0)).float())
    m.calls = []
    m.eval().register_forward_pre_hook(log)
    return m


def _net(case, f64: bool = False):
    """(_model, model_kwargs as DDPMTrainer.generate_batch makes them); f64: float64."""
    model = _model(case.extra["eff"])
    with torch.no_grad():
        xf_proj, xf_out = model.encode_text(TEXTS, torch.device("cpu"))
    n = torch.tensor(LENGTHS)  # m_lens: [B] (visualization) or [B, 1] (the evaluator)
    n = n.view(-1, 1) if case.extra.get("column") else n
    dtype = torch.float64 if f64 else torch.float32
    kwargs = dict(xf_proj=xf_proj.to(dtype), xf_out=xf_out.to(dtype), length=n)
    if f64:  # its float32 timestep embedding widened on the way in
        model = _model(case.extra["eff"]).double().requires_grad_(False)
        model.time_embed.register_forward_pre_hook(lambda _, i: (i[0].double(),))
    return model, kwargs


def _trainer(steps: int, settings: Optional[Dict[str, Any]] = None, model=None):
    """DDPMTrainer around model, its diffusion built from an opt as get_opt gives it."""
    from trainers import DDPMTrainer

    opt = argparse.Namespace(device=torch.device("cpu"), diffusion_steps=steps)
    vars(opt).update(dict(settings or {}, is_train=False))
    return DDPMTrainer(opt, torch.nn.Identity() if model is None else model)


def _sample(d, case, seed: int):
    """The case's loop with diffusion d: (sample [B, T, 263], the network's calls)."""
    f64, loop = _F64["on"], LOOP[case.extra["loop"]]
    model, kwargs = _net(case, f64)
    if loop == "p_sample_loop" and not f64:  # generate, d the trainer's diffusion
        tr = _trainer(case.extra["steps"], None, model)
        tr.diffusion = d
        torch.manual_seed(seed)
        with contextlib.redirect_stderr(io.StringIO()):  # its tqdm bar
            out = tr.generate(TEXTS, kwargs["length"], NFEATS)
        return torch.stack(out), model.calls
    with common.float64_sampling(GD) if f64 else contextlib.nullcontext():
        torch.manual_seed(seed)
        out = getattr(d, loop)(model, SHAPE, clip_denoised=False, model_kwargs=kwargs)
    return out.detach().clone(), model.calls


def _reference(case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample of the case, its method on (float64)."""
    mask, steps = make_mask_btc(LENGTHS, T), case.extra["steps"]
    if case.method == "spg":
        s = common.settings_of(case.settings)
        spg = dict(zip(("scale", "kernel", "start", "stop"), s), dim=1, mask=mask)
        kw = dict(spg=spg)
    else:  # ICG's independent condition: random xf_proj and xf_out
        indep = lambda k: dict(k, **{n: ref.random_embedding(k[n]) for n in XF})  # noqa
        kw = methods.reference_methods(case, steps, mask, dim=1, independent=indep)
    model, kw["model_kwargs"] = _net(case, True)  # (its draws: before the seed)
    kw.update(var="small", pred="eps", method=case.extra["method"])  # reference's loop
    torch.manual_seed(seed)
    with torch.no_grad():  # (else autograd chains all the steps' network calls)
        return ref.sample(model, SHAPE, ref.betas_for("linear", steps), **kw)


def _pad_and_grad(d) -> Tuple[float, List[Any]]:
    """(max |a - b| on real frames, x_T with/without big padding; a grad step's log)."""
    g, real = torch.Generator().manual_seed(SEED), make_mask_btc(LENGTHS, T)
    real = real.expand(SHAPE)
    x, other = torch.randn(SHAPE, generator=g), 50.0 * torch.randn(SHAPE, generator=g)
    model, kwargs = _net(CASES[0])
    kw, outs = dict(clip_denoised=False, model_kwargs=kwargs), []
    for x_T in (x, torch.where(real, x, other)):
        torch.manual_seed(SEED + 1)
        outs.append(d.p_sample_loop(model, SHAPE, x_T.clone(), **kw).double())
    torch.manual_seed(5)  # grad enabled, as a gradient-based guidance makes it
    model.calls, x = [], torch.randn(SHAPE).requires_grad_(True)
    t = torch.full((B,), d.num_timesteps // 2, dtype=torch.long)
    with torch.enable_grad():
        x0 = d.p_mean_variance(model, x, t, **kw)["pred_xstart"]
    pad = float((outs[0] - outs[1]).abs()[real].max())
    return pad, model.calls + [(-1, x0.requires_grad)]


def _extra(role: str, saved: Dict[str, Any]) -> List[Row]:
    """The length mask against padding (+ control), the weak call's grad, the floor."""
    from spg_motion.adapters import guided_diffusion as shared
    from spg_motion.adapters.motiondiffuse import enable_spg

    s = common.settings_of(CASES[0].settings)
    if role == "base":  # the adapter; the same guidance without the mask (no mask_fn)
        d = enable_spg(_trainer(50).diffusion, *s)
        saved["pad_adapter"], saved["grad_adapter"] = _pad_and_grad(d)
        unmasked = shared.enable_spg(_trainer(50).diffusion, *s, dim=1)
        saved["pad_unmasked"] = _pad_and_grad(unmasked)[0]
        return []
    pad, grad_log = _pad_and_grad(_trainer(50, CASES[0].settings).diffusion)
    want = [(25, True), (25, False), (-1, True)]  # t = 25 of 50: main, weak call; x0
    grad = int(grad_log != want) + int(saved["grad_adapter"] != want)
    floor = []  # SPG off against the reference with SPG off: 1000 steps, DDIM
    for i, c in enumerate(CASES):
        if c.extra["steps"] == 1000 or c.extra["loop"] == "ddim":
            off = c._replace(settings=dict(c.settings, spg_scale=0.0))
            ref_off = _reference(off, SEED + i)
            floor.append(common.scaled_err(saved[c.name]["off"][0], ref_off))
    f32 = "SPG off: loops (float32) vs reference, on the sample's scale"
    mask = "mask from length: padding content of x_T leaves real frames bit-identical"
    leak = "control: without the length mask, padding content changes real frames"
    grad_check = "SPG on: weak call under no_grad, main call differentiable"
    return [
        Row(f32 + " (the float32 floor)", len(floor), common.worst(*floor), LOOP_TOL),
        Row(mask + " (patch, adapter)", 2, pad + saved["pad_adapter"], 0.0),
        Row(leak, 1, float(not saved["pad_unmasked"] > 0), 0.0),
        Row(grad_check + " (patch, adapter)", 2, grad, 0.0),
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
    """A tiny trained-model folder as MotionDiffuse saves it (opt.txt, meta, model)."""
    from models.transformer import MotionTransformer

    ckpt = os.path.join(work, "cli", "checkpoints")
    save = os.path.join(ckpt, "t2m", "tiny")
    for sub in ("meta", "model"):
        os.makedirs(os.path.join(save, sub), exist_ok=True)
    opt = dict(name="tiny", dataset_name="t2m", checkpoints_dir=ckpt, unit_length=4)
    opt.update(num_layers=2, latent_dim=16, diffusion_steps=STEPS, no_clip=False)
    lines = ["%s: %s\n" % kv for kv in sorted(dict(opt, no_eff=False).items())]
    with open(os.path.join(save, "opt.txt"), "w") as f:
        f.writelines(["------------ Options -------------\n"] + lines)
        f.write("-------------- End ----------------\n")
    for stat, value in (("mean", np.zeros), ("std", np.ones)):
        np.save(os.path.join(save, "meta", stat + ".npy"), value(NFEATS, np.float32))
    net = MotionTransformer(NFEATS, num_frames=T, num_layers=2, latent_dim=16)
    tar = dict(encoder=net.state_dict(), ep=0, total_it=0)  # what build_models loads
    torch.save(tar, os.path.join(save, "model", "latest.tar"))
    return os.path.join(save, "opt.txt")


def _run_script(code: str, opt: str, script: str, flags: str):
    """tools/SCRIPT up to the stop: ((steps, settings), output name, network calls)."""
    import datasets
    from models.transformer import MotionTransformer
    from utils import motion_process

    def stop(*a):  # called from the script's own functions
        raise _Stop(sys._getframe(1).f_globals)

    path = os.path.join(code, "tools", SCRIPTS[script])
    vis = ["--opt_path", opt, "--text", "a person jumps", "--motion_length", "40"]
    argv = [path] + (vis if script == "vis" else [opt]) + flags.split()
    err, calls, no_loader = io.StringIO(), [0], lambda *a: (None, None)
    fakes = [  # recover_from_ric after generate (visualization.py), get_motion_loader
        mock.patch.object(motion_process, "recover_from_ric", stop),  # in evaluation()
        mock.patch.object(datasets, "get_motion_loader", stop),  # (the diffusion built)
        mock.patch.object(datasets, "get_dataset_motion_loader", no_loader),
        mock.patch.object(datasets, "EvaluatorModelWrapper", lambda opt: None),
        mock.patch.object(torch.cuda, "set_device", lambda device: None),  # on CPU too
        common.count_calls(MotionTransformer, ["forward"], calls),
        common.argv(argv),
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(err),  # (the tqdm bars too)
    ]
    try:
        with contextlib.ExitStack() as stack:
            for fake in fakes:
                stack.enter_context(fake)
            runpy.run_path(path, run_name="__main__")
        g = {}  # type: Dict[str, Any]  # ran to its end, no stop: KeyError below
    except _Stop as e:
        g = e.args[0]
    except SystemExit:  # a parser error: its message on stderr
        sys.stderr.write(err.getvalue()[-2000:])
        raise
    d, log = g["trainer"].diffusion, g.get("log_file")
    out = g["args"].result_path if script == "vis" else log
    written = script == "vis" or os.path.isfile(log)  # the evaluation log (cwd: work)
    return (d.num_timesteps, common.settings_of(d)), out if written else None, calls[0]


def _cli_rows(code: str, work: str) -> List[Row]:
    """The flags through visualization.py and evaluation.py; absent settings; errors."""
    from options.train_options import TrainCompOptions
    from trainers import DDPMTrainer
    from utils.get_opt import get_opt

    opt = _write_opt(work)
    run = functools.lru_cache(None)(functools.partial(_run_script, code, opt))

    def want(settings, name):  # as _run_script's; calls: 1 a step, 2 on a guided one
        on = sum(ref.guided_step(i, STEPS, *settings[2:]) for i in range(STEPS))
        return (STEPS, settings), name, STEPS + (settings[0] != 0) * on

    def err(i: int, cases) -> int:  # the cases whose run's [i] is not want's
        return common.flags_err(cases, run, lambda got, w: got[i] == w[i])

    good = [(s, flags, want(*w)) for s, flags, *w in CLI_GOOD]
    vis = [c for c in good if c[0] == "vis"]
    bad = [(c.split()[0], c.split(" ", 1)[1], c.split()[1]) for c in CLI_BAD]
    p = TrainCompOptions()  # absent: training options, an old opt.txt (get_opt)
    p.initialize()
    train = p.parser.parse_args(["--name", "x"])  # (BaseOptions.parse: mmcv's)
    train.is_train, train.device = True, torch.device("cpu")
    with contextlib.redirect_stdout(io.StringIO()):
        old = get_opt(opt, torch.device("cpu"))
    ds = [DDPMTrainer(o, torch.nn.Identity()).diffusion for o in (train, old)]
    absent = sum(int(common.settings_of(d) != common.OFF) for d in ds)
    bad_err = common.bad_flags_err(bad, run)
    bad_kw = common.value_error_err(lambda kw: _trainer(50, kw), common.BAD_KWARGS)
    check = "flags parse (visualization.py, evaluation.py) and reach "
    check += "DDPMTrainer's diffusion"
    names = "output names carry the SPG settings (gif, evaluation log)"
    calls = "visualization.py: 1 network call per step, 2 on guided steps"
    return [
        Row(check, len(good), err(0, good), 0.0),
        Row(names, len(good), err(1, good), 0.0),
        Row(calls, len(vis), err(2, vis), 0.0),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        Row("absent SPG settings (training options, old opt.txt): off", 2, absent, 0.0),
        Row("bad spg_* kwargs: ValueError naming the argument", 4, bad_kw, 0.0),
    ]


def _compare_cli() -> List[Row]:
    """options/spg_options.py's --icg_*, --sg_*, --spg_noise: reach opt; errors."""
    from options import spg_options as so

    def parse(_, flags: str):  # the opt that set_spg_options fills
        p = argparse.ArgumentParser()
        so.add_spg_options(p)
        args = so.resolve_spg_options(p, p.parse_args(flags.split()))
        return so.set_spg_options(argparse.Namespace(), args)

    o = "spg_options"  # bad: bad values, two methods at once: parser errors naming them
    good = [(o, "--icg_scale 0.5", dict(ICG, sg_scale=0.0))]
    good += [(o, "--sg_preset mdm-a2m", SG)]
    good += [(o, "--spg_scale 0.3 --spg_noise posterior", dict(spg_noise="posterior"))]
    bad = [(o, "--spg_scale 0.3 --icg_scale 0.5", "--spg_scale and --icg_scale")]
    bad += [(o, "--sg_scale 0.3", "--sg_shift"), (o, "--spg_noise pink", "--spg_noise")]
    n = common.flags_err(good, parse, lambda opt, w: w.items() <= vars(opt).items())
    n += common.bad_flags_err(bad, parse)
    check = "compare: flags (options/spg_options.py) resolve; bad ones, two at once: "
    return [Row(check + "errors naming them", len(good) + len(bad), n, 0.0)]
