"""GMD's harness file: its diffusion, loops, models, entry points and CLI for ``contract``'s rows.

GMD's ``SpacedDiffusion`` over its 1000-step cosine schedule (``gdconfig``), its loops (which
force ``cond_fn_with_grad``: every case checks the weak call's grad). Models: a MockDenoiser x0
motion model ``[B, 263, 1, 196]``, an eps trajectory model ``[B, 4, 1, 196]`` (also two-head),
B = 2, lengths 120 and 196, an action condition (text: comparison cases); with and without GMD's
``ClassifierFreeSampleModel`` (``y['scale']``), a ``cond_fn`` on ``pred_xstart``, clip_denoised,
``conf.fp16`` under a recording stand-in of ``torch.cuda.amp``. Entry points: generate.py on a
trajectory model (``--spg_*``); two stages, whose ``load_traj_model`` (generate.py,
eval_humanml_condition.py, run as is with a mock) loads a trajectory model (``--spg_traj_*``).
Stand-ins for spacy, clip, einops, smplx (scipy, matplotlib, seaborn, PIL if missing).
"""

import argparse
import contextlib
import importlib
import io
import os
from typing import Any, Dict, List

import torch

from spg_motion.adapters.gmd import enable_from_args, enable_spg
from spg_motion.verify import reference as ref
from spg_motion.verify.mocks import make_mask
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, gdconfig, methods, stubs
from spg_motion.verify.upstream.gdconfig import row

B, T, STEPS, G, E = 2, 196, 1000, "generate_args", "eval_args"
LENGTHS, ACTIONS, CFG_SCALE = [120, 196], [3, 17], [2.5, 1.5]  # y['scale'], per sample
TEXTS = ["a person walks in a circle", "a person jumps forward"]
CHANNELS = dict(motion=263, traj=4, twohead=4)
MOCK_SEED = dict(motion=11, traj=12, twohead=12)
# A float32 GMD loop vs the float64 reference: max |a - b| / max(1, |b|). DDIM's 100
# deterministic steps amplify float32 rounding (see the "float32 floor" rows, SPG off).
LOOP_TOL = 2e-3
STEP_TOL = 2e-5  # one float32 p_mean_variance step vs the float64 reference.spg
GRAD_TOL = 1e-4  # d pred_xstart/dx with SPG vs (1 + s) x without: max |a - b| / max |b|
GMD, GMD_CFG = (0.1, 7, 0.0, 1.0), (0.25, 3, 0.0, 1.0)  # --spg_preset gmd, gmd-cfg
TRAJ, INTERVAL, OFF = (0.2, 5, 0.0, 1.0), (0.5, 5, 0.2, 0.6), (0.0, 5, 0.0, 1.0)
# spec flags: cfg (GMD's CFG wrapper), ref (the float64 reference models the loop: not with a
# cond_fn, an fp16 output, nor 1000 steps), cond (a cond_fn), clip (clip_denoised), fp16
# (conf.fp16: autocast), half (an fp16 network: the output in float16), kN (SPG's kernel)
FLAGS = ("ref", "cond", "clip", "fp16", "half")


def _case(name: str, method: str, settings, spec: str):
    """A case of spec 'KIND SPACING FLAGS' (motion x0, traj/twohead eps; n: ddpm, ddim100;
    shape [B, C, 1, T])."""
    kind, spacing, *flags = spec.split()
    x = dict(kind=kind, text=method != "spg", **{k: k in flags for k in FLAGS})
    x["loop"] = "ddim" if spacing == "ddim100" else "ddpm"
    x["spacing"] = spacing if x["loop"] == "ddim" else [int(spacing)]
    x.update(("spg_kernel", int(f[1:])) for f in flags if f[0] == "k")
    # eps: trajectory and two-head; group: of the reference rows, kind and loop
    x.update(eps=kind != "motion", shape=(B, CHANNELS[kind], 1, T))
    x["group"] = "%s %s" % ("traj" if x["eps"] else "motion", gdconfig.LOOPS[x["loop"]])
    kw = dict(cfg="cfg" in flags, grad=True, extra=x)
    if method == "spg":
        return contract.spg(name, *settings, **kw)
    return methods.Case(name, method, settings, **kw)


CASES = [
    _case("motion ddpm50+cfg", "spg", GMD_CFG, "motion 50 cfg ref"),
    _case("motion ddim100", "spg", GMD, "motion ddim100 ref"),
    _case("motion ddim100+cfg interval", "spg", INTERVAL, "motion ddim100 cfg ref"),
    _case("motion ddpm50+cfg cond_fn", "spg", GMD_CFG, "motion 50 cfg cond"),
    _case("traj ddpm1000+cfg clip", "spg", TRAJ, "traj 1000 cfg clip"),
    _case("traj ddpm50+cfg", "spg", TRAJ, "traj 50 cfg ref"),
    _case("traj ddim100 interval", "spg", INTERVAL, "traj ddim100 ref"),
    _case("traj ddim100+cfg cond_fn clip", "spg", TRAJ, "traj ddim100 cfg cond clip"),
    _case("two-head ddim100", "spg", TRAJ, "twohead ddim100 ref"),
    _case("motion ddim100 fp16 output", "spg", GMD, "motion ddim100 fp16 half"),
    _case("traj ddim100+cfg fp16", "spg", TRAJ, "traj ddim100 cfg fp16 clip ref"),
]
GRAD_CASES = ("motion ddim100", "traj ddpm50+cfg")  # the weak term's gradient: x0, eps
ICG, SG = dict(icg_scale=0.5), dict(sg_scale=0.3, sg_shift=40)
P, NOISE = "spg_posterior", dict(spg_noise="posterior")
POST = lambda scale: dict(NOISE, spg_scale=scale)  # noqa: E731
COMPARE = [
    _case("icg motion ddim100", "icg", ICG, "motion ddim100"),
    _case("icg motion ddpm50+cfg", "icg", dict(icg_scale=1.0), "motion 50 cfg"),
    _case("icg traj eps ddim100+cfg fp16", "icg", ICG, "traj ddim100 cfg fp16"),
    _case("sg motion ddim100 (dt 40 of 1000)", "sg", SG, "motion ddim100"),
    _case("sg traj eps ddpm50+cfg", "sg", dict(SG, sg_shift=20), "traj 50 cfg"),
    _case("sg two-head ddim100", "sg", SG, "twohead ddim100"),
    _case("spg posterior motion ddim100", P, POST(0.1), "motion ddim100 k7"),
    _case("spg posterior traj eps ddpm50+cfg", P, POST(0.25), "traj 50 cfg k3"),
]


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """GMD at tree for the shared rows (stand-ins installed, np.float shimmed; args.json in work)."""
    common.setup(np_float=True)  # GMD's quaternion module reads np.float at import
    # (matplotlib, seaborn, PIL: imported by sample/generate.py, eval_humanml_condition.py)
    optional = stubs.missing("scipy", "matplotlib", "mpl_toolkits", "seaborn", "PIL")
    stubs.install("spacy", "clip", "einops", "smplx", *optional)
    paths = gdconfig.write_model_dirs(work, "gmd-model-", MODELS)
    paths.update(gdconfig.write_model_dirs(work, "", ENTRY_MODELS))
    m, autocast = paths["motion"], []  # compare: per fp16 run, calls outside autocast
    on = gdconfig.role_spg(role, _diffusion, enable_spg)

    def sample(d, case, seed):
        out, log = _sample(d, case, seed)
        if case.method != "spg" and case.extra["fp16"]:
            autocast.append(sum(int(not a) for _, _, a, _ in log))
        return out, log

    def compare_cli():
        rows = gdconfig.compare_cli_rows(work, m, COMPARE_GOOD, COMPARE_BAD)
        rows.append(row(CHECKS["compare amp"], autocast, agg=sum))
        return rows + methods.reproduce_rows("gmd", lambda p, f: common.parse(p, m, f))

    return contract.Upstream(
        name="gmd",
        cases=CASES,
        compare=COMPARE,
        diffusion=_diffusion,
        sample=sample,
        reference=_reference,
        groups=_groups,
        compare_tol=LOOP_TOL,
        cli=lambda: _cli_rows(work, paths),
        compare_cli=compare_cli,
        extra=lambda role, saved: _extra(role, saved, on, work, paths),
        seed=lambda i: 2000 + i,
        **contract.guided(tree, enable_spg, old=gdconfig.old_of(paths["ddim"])),
    )


child = contract.child(make)


def _groups(case):
    """Rows per kind and loop (the float32 row names its cases); None: no reference."""
    key = case.extra["group"]
    if not case.extra["ref"]:
        return None
    names = [c.name for c in CASES if c.extra["ref"] and c.extra["group"] == key]
    return key, "%s (%s)" % (key, ", ".join(names)), LOOP_TOL


def _diffusion(case, settings):
    """GMD's SpacedDiffusion as create_gaussian_diffusion builds it (eps: trajectory models)."""
    eps = case.extra["eps"]
    return gdconfig.diffusion(case.extra, settings, eps, traj_only=eps)


class _Wrap(torch.nn.Module):
    """out(x, timesteps, inner's output), with the attributes GMD's CFG wrapper and ICG read."""

    def __init__(self, inner, out) -> None:
        super().__init__()
        self.inner, self.out = inner, out
        names = "cond_mask_prob rot2xyz translation njoints nfeats data_rep cond_mode"
        for name in (names + " encode_text").split():
            setattr(self, name, getattr(inner, name))

    def forward(self, x, timesteps, y=None):
        return self.out(x, timesteps, self.inner(x, timesteps, y))


def _eps_from_x0(x, timesteps, x0):
    """The eps [B,C,1,T] whose x0 is x0 at the original timesteps [B] (cosine; x's dtype)."""
    a, b = (v[timesteps.long()].to(x.dtype) for v in gdconfig.sqrt_abar())
    return (x - a.view(-1, 1, 1, 1) * x0) / b.view(-1, 1, 1, 1)


def _model(case, reference: bool = False):
    """(model, its mock): x0 mock, eps, two heads, fp16 output, CFG (reference: float64 CFG)."""
    x, seed = case.extra, MOCK_SEED[case.extra["kind"]]
    mock = gdconfig.Mock(CHANNELS[x["kind"]], pred="x0", layout="bcft", seed=seed)
    mock.cond_mode = "text" if x["text"] else mock.cond_mode
    mock.eval()
    model = mock if x["kind"] == "motion" else _Wrap(mock, _eps_from_x0)
    if reference and case.cfg:
        return gdconfig.cfg64(model, "scale"), mock
    if x["kind"] == "twohead" and not reference:  # p_mean_variance keeps the first
        model = _Wrap(model, lambda z, ts, out: (out, 0.5 * out))
    if x["half"]:  # an fp16 network under autocast (the sample stays float32)
        model = _Wrap(model, lambda z, ts, out: out.half())
    if case.cfg:
        from model.cfg_sampler import ClassifierFreeSampleModel

        model = ClassifierFreeSampleModel(model)
    return model, mock


def _kwargs(case) -> Dict[str, Any]:
    """GMD's model_kwargs: y with mask [B,1,1,T], lengths, action [B] or text, (CFG) scale [B]."""
    y = {"mask": make_mask(LENGTHS, T), "lengths": torch.tensor(LENGTHS)}
    if case.extra["text"]:  # GMD's models are text-conditioned (the compare cases)
        y["text"] = list(TEXTS)
    else:
        y["action"] = torch.tensor(ACTIONS)
    if case.cfg:
        y["scale"] = torch.tensor(CFG_SCALE)
    return {"y": y}


def _cond_fn(case):
    """GMD-style cond_fn (key-location guidance): -grad_x of a masked loss on pred_xstart."""
    g = torch.Generator()
    g.manual_seed(5)
    target = torch.randn(case.extra["shape"], generator=g) * 0.5

    def cond_fn(x, t, p_mean_var, y=None, **kwargs):
        with torch.enable_grad():
            loss = ((p_mean_var["pred_xstart"] - target) ** 2 * y["mask"]).sum()
            return -0.05 * torch.autograd.grad(loss, x)[0]

    return cond_fn


def _sample(d, case, seed: int, model=None):
    """One GMD loop: (sample float32 [B,C,1,T], the mock's log); model: another (log None)."""
    mock, x = None, case.extra
    if model is None:
        model, mock = _model(case)
    kw = dict(clip_denoised=x["clip"], cond_fn=_cond_fn(case) if x["cond"] else None)
    out = gdconfig.run_loop(d, x, model, x["shape"], _kwargs(case), seed, **kw)
    return out, None if mock is None else mock.log


_REF = {}  # type: Dict[Any, torch.Tensor]


def _reference(case, seed: int, on: bool = True) -> torch.Tensor:
    """reference.sample [B,C,1,T] of the case, its method on (or off), float64; cached."""
    key = (case.name, repr(sorted(case.settings.items())), seed, on)
    if key not in _REF:
        model, mock = _model(case, reference=True)
        pred = "eps" if case.extra["eps"] else "x0"
        args = mock.encode_text, case.extra["shape"], _kwargs(case), pred, on
        _REF[key] = gdconfig.reference(case, seed, model, *args)
    return _REF[key]


# ---------------------------------------------------------------- GMD's own rows

CHECKS = {
    "step": "SPG on: one p_mean_variance step, pred_xstart vs reference.spg (%s; patch, adapter)",
    "floor": "float32 floor: SPG off, %s vs reference",
    "grad": "SPG on: weak term detached, d pred_xstart/dx = (1+s) x unguided (x0, eps; patch, adapter)",
    "amp": "SPG on, conf.fp16: every call (main, weak) inside autocast(enabled) (patch, adapter)",
    "half": "SPG on, fp16 x0 output: weak call input in the sample's dtype (patch, adapter)",
    "compare amp": "compare: weak call inside the model call's autocast (fp16)",
    "good": "flags parse (generate_args/eval_args) and --spg_* reach the --model_path model's diffusion (motion x0; traj eps, not with --spg_traj_*)",
}
STEP_KINDS = {False: "x0 motion", True: "eps traj/two-head, x sqrt(abar)"}  # by eps


def _step_err(case, d, fresh) -> float:
    """d's pred_xstart at 6 steps vs reference.spg of the float64 model (eps: x sqrt(abar))."""
    scale, kernel, start, stop = common.settings_of(case.settings)
    m64, eps = _model(case, reference=True)[0], case.extra["eps"]
    tmap, n = gdconfig.use_timesteps(case.extra["spacing"]), d.num_timesteps
    sqrt_a, sqrt_1ma = gdconfig.sqrt_abar()
    mask = make_mask(LENGTHS, T)

    def want(i, t, x, kwargs):  # the same noise for SPG's draw in both
        a, b = float(sqrt_a[tmap[t]]), float(sqrt_1ma[tmap[t]])
        orig = torch.full((B,), tmap[t], dtype=torch.long)

        def x0(z):
            out = m64(z, orig, kwargs["y"])
            return (z - b * out) / a if eps else out

        with torch.no_grad():
            x0_t = x0(x.double())
            if ref.guided_step(i, n, start, stop):
                x0_t = ref.spg(x0, x0_t, a * a, scale, kernel, -1, mask)
        # for an eps model the error is scaled by sqrt(abar_t), x0's float32 condition
        return x0_t, a if eps else 1.0

    return gdconfig.step_err(d, case.extra["shape"], fresh, case.extra["fp16"], want)


def _extra(role: str, saved: Dict[str, Any], on, work: str, paths: Dict[str, str]):
    """Base: the adapter's step, gradient errors, fp16 flags, entry runs; patched: rows."""
    got = dict(step={}, grad={}, flags={})  # type: Dict[str, Dict[str, Any]]
    for i, c in enumerate(CASES):
        fresh = lambda: (_model(c)[0], _kwargs(c))  # noqa: E731
        # (fp16 rounding of the output is no float32 step error)
        if not c.extra["half"]:
            got["step"][c.name] = _step_err(c, on(c), fresh)
        if c.name in GRAD_CASES:
            args = c.extra["shape"], on(c), _diffusion(c, None), c.settings["spg_scale"]
            got["grad"][c.name] = gdconfig.grad_ratio_err(fresh, *args)
        if c.extra["fp16"] or c.extra["half"]:
            got["flags"][c.name] = [e[2:] for e in _sample(on(c), c, 2000 + i)[1]]
    if role == "base":
        saved.update(got, entry=_entry_runs(work, paths))
        return []
    return _rows(saved, got) + _entry_rows(work, paths, saved["entry"])


def _rows(base: Dict[str, Any], got: Dict[str, Dict[str, Any]]) -> List[Row]:
    """One-step, weak-term gradient, fp16, float32 floor and adapter-vs-reference rows."""
    rows = []
    for eps, what in STEP_KINDS.items():
        names = [c.name for c in CASES if c.extra["eps"] == eps and not c.extra["half"]]
        errs = [common.worst(got["step"][n], base["step"][n]) for n in names]
        rows.append(row(CHECKS["step"] % what, errs, STEP_TOL, n=12 * len(names)))
    grad = [r["grad"][n] for r in (got, base) for n in GRAD_CASES]
    logs = [(c, r["flags"].get(c.name, [])) for c in CASES for r in (got, base)]
    amp = [not a for c, log in logs if c.extra["fp16"] for a, _ in log]
    f32 = [not f for c, log in logs if c.extra["half"] for _, f in log]
    rows += [row(CHECKS["grad"], grad, GRAD_TOL), row(CHECKS["amp"], amp, agg=sum)]
    rows.append(row(CHECKS["half"], f32, agg=sum))
    floor = lambda c: c.extra["ref"] and (CHECKS["floor"] % c.extra["group"], LOOP_TOL)
    refs = gdconfig.reference_rows(CASES, 2000, base, _reference, floor, LOOP_TOL)
    return rows + refs


# ---------------------------------------------------------------- CLI

# args.json of a motion model (x0), a trajectory model (eps, traj_only) and a --use_ddim one
MODELS = dict(
    motion=dict(predict_xstart=True, abs_3d=True),
    traj=dict(predict_xstart=False, abs_3d=True, traj_only=True),
    ddim=dict(predict_xstart=True, abs_3d=True, use_ddim=True),
)
TWO = "--spg_preset gmd --spg_traj_scale 0.2 --spg_traj_kernel 3"
FROM_TO = "--spg_start 0.2 --spg_stop 0.6"
# (parser, model, flags, SPG settings of the diffusion). A trajectory model (traj_only in its
# args.json) sampled on its own takes --spg_*; --spg_traj_* are for the one that two-stage
# sampling loads (see the entry rows).
GOOD = [
    (G, "motion", "", OFF),
    (G, "motion", "--spg_preset gmd", GMD),
    (G, "motion", "--spg_preset gmd-cfg --guidance_param 2.5", GMD_CFG),
    (E, "motion", "--spg_preset gmd-cfg --spg_kernel 5", (0.25, 5, 0.0, 1.0)),
    (E, "motion", "--spg_preset gmd --spg_scale 0", (0.0, 7, 0.0, 1.0)),
    (G, "motion", "--spg_scale 0.5 --spg_kernel 9 " + FROM_TO, (0.5, 9, 0.2, 0.6)),
    (G, "traj", TWO, GMD),
    (E, "traj", "--spg_preset gmd-cfg", GMD_CFG),
    (G, "traj", "--spg_scale 0.1", (0.1, 5, 0.0, 1.0)),
    (E, "traj", "--spg_traj_scale 0.2", OFF),
]
# spg_name (the output and log names of generate and both evals) of eval_args with flags
TWO_NAME = "_spg0.1_k7" + "_spgtraj0.2_k3_from0.0_to0.5"
NAMES = [("", ""), ("--spg_preset gmd", "_spg0.1_k7")]
NAMES.append((TWO + " --gen_two_stages --spg_stop 0.5", TWO_NAME))
NAMES.append(
    ("--spg_traj_scale 0.2", "")
)  # one-stage: the trajectory setting is unused
BAD = [
    (G, "--spg_kernel 4", "--spg_kernel"),
    (G, "--spg_stop -0.5", "--spg_stop"),
    (E, "--spg_start 0.8 --spg_stop 0.3", "--spg_start"),
    (G, "--spg_scale nan", "--spg_scale"),
    (E, "--spg_kernel 4.5", "--spg_kernel"),
    (G, "--spg_preset mdm-kit", "--spg_preset"),
    (G, "--spg_traj_kernel 4", "--spg_traj_kernel"),
    (E, "--spg_traj_scale inf", "--spg_traj_scale"),
]
COMPARE_GOOD = [
    (G, "--icg_scale 0.5", ICG),
    (E, "--sg_scale 0.3 --sg_shift 40", SG),
    (E, "--sg_preset mdm-a2m --sg_shift 20", dict(SG, sg_shift=20)),
    (G, "--spg_preset gmd --spg_noise posterior", NOISE),
    (G, "--icg_scale 0.5 --spg_traj_scale 0.2", ICG),
]
COMPARE_BAD = [
    (G, "--spg_preset gmd --icg_scale 0.5", "--spg_scale and --icg_scale"),
    (E, "--icg_scale 0.5 --sg_scale 1 --sg_shift 2", "--icg_scale and --sg_scale"),
    (E, "--sg_scale 0.3", "--sg_shift"),
    (G, "--icg_scale inf", "--icg_scale"),
    (G, "--spg_noise pink", "--spg_noise"),
]


def _cli_rows(work: str, paths: Dict[str, str]) -> List[Row]:
    """Flags through GMD's parser_util into create_gaussian_diffusion; gdconfig.cli_rows."""
    from utils.model_util import create_gaussian_diffusion

    def ok(
        args, want
    ) -> bool:  # args: scale, kernel; the diffusion: settings, mean, steps
        d, (settings, mean) = create_gaussian_diffusion(args), want
        good = common.settings_of(d) == settings and d.num_timesteps == STEPS
        good = good and (args.spg_scale, args.spg_kernel) == tuple(settings[:2])
        return good and d.model_mean_type.name == mean

    mean = dict(motion="START_X", traj="EPSILON")
    good = [(p, (k, f), (w, mean[k])) for p, k, f, w in GOOD]  # flags: (model, flags)
    parse = lambda p, flags: common.parse(p, paths[flags[0]], flags[1])  # noqa: E731
    rows = [Row(CHECKS["good"], len(good), common.flags_err(good, parse, ok), 0.0)]
    m, ddim = paths["motion"], paths["ddim"]
    return rows + gdconfig.cli_rows(work, "gmd-train", m, ddim, BAD, NAMES, (E,))


# ---------------------------------------------------------------- entry points

# load_traj_model (sample/generate.py, eval/eval_humanml_condition.py) loads the trajectory
# model of two-stage generation from this folder, relative to the working directory. Both
# models 'ddim100'; cond_mask_prob stays GMD's default 0.1, so with --guidance_param 2.5 (the
# default) GMD's scripts wrap both in ClassifierFreeSampleModel.
TRAJ_DIR = os.path.join("save", "traj_unet_adazero_swxs_eps_abs_fp16_clipwd_224")
ENTRY_MODELS = {
    TRAJ_DIR: dict(predict_xstart=False, abs_3d=True, traj_only=True, use_ddim=True),
    "gmd-entry-motion": dict(predict_xstart=True, abs_3d=True, use_ddim=True),
}
# --model_path per mode: direct = sample/generate.py on the eps trajectory model (traj_only in
# its args.json); two stages = on the motion model, load_traj_model adds the other.
ENTRY_PATH = {"direct": TRAJ_DIR, "two": "gmd-entry-motion"}
SCRIPTS = dict(direct=[("sample.generate", G)])
SCRIPTS.update(two=SCRIPTS["direct"] + [("eval.eval_humanml_condition", E)])
# The SPG args of the patched parser without SPG flags.
SPG_ARGS = dict(spg_preset=None, spg_scale=0.0, spg_kernel=5, spg_traj_scale=0.0)
SPG_ARGS.update(spg_traj_kernel=5, spg_start=0.0, spg_stop=1.0)
ALONE = "--spg_traj_scale 0.2 --spg_traj_kernel 3"
A_TRAJ = dict(spg_traj_scale=0.2, spg_traj_kernel=3)
A_GMD = dict(spg_scale=0.1, spg_kernel=7)
A_BOTH = dict(A_GMD, spg_preset="gmd", spg_start=0.1, **A_TRAJ)
BOTH = "--spg_preset gmd --spg_start 0.1 --gen_two_stages " + ALONE
# mode: [(scenario, flags, what the patched parser makes of them beyond SPG_ARGS)]. The base
# role hands the same values to the adapter (enable_from_args) on the unpatched parser's args.
MODES = dict(
    direct=[
        ("--spg_scale 0.1", "--spg_scale 0.1", dict(spg_scale=0.1)),
        ("--spg_traj_scale 0.2 alone", ALONE, A_TRAJ),
    ],
    two=[
        ("--spg_scale 0.1 alone", "--spg_scale 0.1 --spg_kernel 7", A_GMD),
        ("--spg_traj_scale 0.2 alone", ALONE, A_TRAJ),
        ("both, interval", BOTH, A_BOTH),
    ],
)
# The diffusions of a run, each with its own seed: 'direct' (the --model_path trajectory
# model's), 'motion' (the --model_path motion model's), 'traj' (load_traj_model's).
ENTRY_SEED = {"direct": 3000, "motion": 3001, "traj": 3002}
ENTRY_CHECKS = {  # mode errors: check (the errors' sum for settings, flat; else their max)
    "direct settings": "direct sampling of an eps trajectory model (traj_only in its args.json): its diffusion gets --spg_*, not --spg_traj_* (patch, adapter)",
    "direct ref": "direct sampling of an eps trajectory model, --spg_scale 0.1: loop vs reference (patch, adapter)",
    "direct flat": "direct sampling of an eps trajectory model, --spg_scale 0.1: loops within %g of SPG off (patch, adapter)",
    "direct off": "direct sampling of an eps trajectory model, --spg_traj_scale alone: loop bit-identical to SPG off (patch, adapter)",
    "two settings": "two stages (load_traj_model) of generate, eval_humanml_condition: trajectory diffusion gets --spg_traj_*, motion --spg_* (patch, adapter)",
    "two ref": "two stages (load_traj_model): guided loops vs reference (motion with --spg_scale, trajectory with --spg_traj_scale; patch, adapter)",
    "two flat": "two stages (load_traj_model): guided loops within %g of SPG off (patch, adapter)",
    "two off": "two stages (load_traj_model): unguided stage bit-identical to SPG off (trajectory with --spg_scale alone, motion with --spg_traj_scale alone; patch, adapter)",
    "all same": "direct and two stages: adapter (enable_from_args) on unpatched == patched (bit-identical)",
}


def _stage(stage: str, extra: Dict[str, Any]):
    """(a stage's case: ddim100, CFG; its settings: spg_traj_* for load_traj_model's, or spg_*)."""
    a, p = dict(SPG_ARGS, **extra), "spg_traj_" if stage == "traj" else "spg_"
    want = (a[p + "scale"], a[p + "kernel"], a["spg_start"], a["spg_stop"])
    spec = ("motion" if stage == "motion" else "traj") + " ddim100 cfg"
    return _case(stage, "spg", want, spec), want


def _script(script: str, parser: str, work: str, path: str, flags: str, mode: str):
    """(args, {stage: (diffusion, model or None: the case's)}) of GMD's script, run as is in
    work (quiet): its create_model_and_diffusion makes a mock, load_saved_model loads nothing.
    """
    from unittest import mock

    from utils.model_util import create_gaussian_diffusion

    def create(args, data):  # the mock; the script wraps it in CFG
        spec = ("traj" if args.traj_only else "motion") + " ddim100"
        return _model(_case("", "spg", OFF, spec))[0], create_gaussian_diffusion(args)

    module, cwd = importlib.import_module(script), os.getcwd()
    load = lambda model, *args, **kwargs: model  # noqa: E731 (loads nothing)
    fake = dict(create_model_and_diffusion=create, load_saved_model=load)
    argv = [script, "--model_path", path] + flags.split()
    quiet = contextlib.redirect_stdout(io.StringIO())
    os.chdir(work)
    try:
        with mock.patch.multiple(module, **fake), common.argv(argv), quiet:
            args = getattr(module, parser)()
            d = create_gaussian_diffusion(args)  # as main() gets it
            if mode == "direct":
                return args, {"direct": (d, None)}
            if script == "eval.eval_humanml_condition":
                module.args = args  # its load_traj_model reads the script's global args
            traj_model, traj_d = module.load_traj_model(None)
            return args, {"motion": (d, None), "traj": (traj_d, traj_model)}
    finally:
        os.chdir(cwd)


def _entry_runs(work: str, paths: Dict[str, str]) -> Dict[Any, Any]:
    """Unpatched sample/generate.py: SPG off, and the adapter from the scenarios' args, per stage."""
    saved = {}  # type: Dict[Any, Any]
    for mode, scenarios in MODES.items():
        for name, _, extra in [(None, "", {})] + scenarios:
            path = paths[ENTRY_PATH[mode]]
            args, stages = _script("sample.generate", G, work, path, "", mode)
            spg_args = argparse.Namespace(**dict(vars(args), **dict(SPG_ARGS, **extra)))
            for stage, (d, model) in stages.items():
                if name is not None:
                    enable_from_args(d, spg_args, two_stage_traj=stage == "traj")
                s = getattr(d, "_spg_adapter", None)
                state = s and tuple(s[k] for k in ("scale", "kernel", "start", "stop"))
                out, _ = _sample(d, _stage(stage, extra)[0], ENTRY_SEED[stage], model)
                saved[(mode, name, stage)] = dict(out=out, state=state)
    return saved


def _entry_rows(work: str, paths: Dict[str, str], base: Dict[Any, Any]) -> List[Row]:
    """Direct and two-stage runs of the patched scripts vs SPG off, the adapter, the reference."""
    err = {}  # type: Dict[str, List[float]]
    for mode, scenarios in MODES.items():
        add = lambda k, *e: err.setdefault(mode + " " + k, []).extend(e)  # noqa: E731
        runs = [(s, p) for s in scenarios for p in SCRIPTS[mode]]
        for (name, flags, extra), (script, parser) in runs:
            path = paths[ENTRY_PATH[mode]]
            args, stages = _script(script, parser, work, path, flags, mode)
            # the parser gives the SPG args that the base role gave the adapter
            spg = dict(SPG_ARGS, **extra)
            add("settings", any(getattr(args, k) != v for k, v in spg.items()))
            for stage, (d, model) in stages.items():
                case, want = _stage(stage, extra)
                mean = "START_X" if stage == "motion" else "EPSILON"
                bad = common.settings_of(d) != want or d.model_mean_type.name != mean
                add("settings", bad)
                if script != "sample.generate":
                    continue  # eval_humanml_condition: the same diffusions, settings only
                got = base[(mode, name, stage)]
                add("settings", got["state"] != (want if want[0] else None))
                on, _ = _sample(d, case, ENTRY_SEED[stage], model)
                off, outs = base[(mode, None, stage)]["out"], (on, got["out"])
                err.setdefault("all same", []).append(common.bit_diff(*outs))
                if want[0] == 0:  # not guided: exactly SPG off
                    add("off", *[common.bit_diff(o, off) for o in outs])
                    continue
                ref64 = _reference(case, ENTRY_SEED[stage])
                add("ref", *[common.rel_err(o, ref64) for o in outs])
                # guided: farther from SPG off than the loop tolerance
                add("flat", *[common.rel_err(o, off) <= LOOP_TOL for o in outs])
    rows = []
    for key, check in ENTRY_CHECKS.items():
        kind = key.split()[1]
        tol = LOOP_TOL if kind == "ref" else 0.0
        agg = sum if kind in ("settings", "flat") else None
        check = check % LOOP_TOL if kind == "flat" else check
        rows.append(row(check, err.get(key, []), tol, agg=agg))
    return rows
