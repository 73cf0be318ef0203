"""GMD's harness file for ``contract`` (diffusion, loops: ``gdconfig``; docs/gmd.md).

Special: loops always ``cond_fn_with_grad``; x0 motion, eps trajectory, two-head models,
CFG's ``y['scale']``, ``cond_fn``, clip, fp16; generate.py and two stages run as is.
"""

import contextlib
import importlib
import io
import os
from typing import Any, Dict, List
from unittest.mock import patch

import torch

from spg_motion.adapters.gmd import enable_from_args, enable_spg
from spg_motion.verify import reference as ref
from spg_motion.verify.mocks import make_mask
from spg_motion.verify.upstream import common, contract, gdconfig, methods, stubs
from spg_motion.verify.upstream.gdconfig import row

B, T, STEPS, G, E = 2, 196, 1000, "generate_args", "eval_args"
LENGTHS, ACTIONS, CFG_SCALE = [120, 196], [3, 17], [2.5, 1.5]  # y['scale'], per sample
TEXTS = ["a person walks in a circle", "a person jumps forward"]
CHANNELS = dict(motion=263, traj=4, twohead=4)
MOCK_SEED = dict(motion=11, traj=12, twohead=12)
MEAN = dict(motion="START_X", traj="EPSILON")  # the model_mean_type of a kind
# A float32 loop vs the float64 reference: max |a - b| / max(1, |b|). DDIM's 100
# deterministic steps amplify float32 rounding (the "float32 floor" rows, SPG off).
LOOP_TOL = 2e-3
STEP_TOL = 2e-5  # one float32 p_mean_variance step vs the float64 reference.spg
GRAD_TOL = 1e-4  # d pred_xstart/dx with SPG vs (1 + s) x without: max |a - b| / max |b|
GMD, GMD_CFG = (0.1, 7, 0.0, 1.0), (0.25, 3, 0.0, 1.0)  # --spg_preset gmd, gmd-cfg
TRAJ, INTERVAL, OFF = (0.2, 5, 0.0, 1.0), (0.5, 5, 0.2, 0.6), common.OFF
# spec flags: cfg, ref (the reference models the loop: no cond_fn, fp16 output, 1000
# steps), cond (a cond_fn), clip, fp16 (conf.fp16), half (fp16 output), kN (a kernel)
FLAGS = ("ref", "cond", "clip", "fp16", "half", "wgrad")  # wgrad: the weak term's grad


def _case(name: str, method: str, settings, spec: str):
    """A case of spec 'KIND SPACING FLAGS' (KIND motion x0, traj/twohead eps)."""
    kind, spacing, *flags = spec.split()
    ddim, eps = spacing == "ddim100", kind != "motion"
    x = dict(kind=kind, text=method != "spg", eps=eps, shape=(B, CHANNELS[kind], 1, T))
    x.update({k: k in flags for k in FLAGS}, loop="ddim" if ddim else "ddpm")
    x.update(spacing=spacing if ddim else [int(spacing)])
    x.update(("spg_kernel", int(f[1:])) for f in flags if f[0] == "k")
    x["group"] = "%s %s" % ("traj" if eps else "motion", gdconfig.LOOPS[x["loop"]])
    kw = dict(cfg="cfg" in flags, grad=True, extra=x)
    if method == "spg":
        return contract.spg(name, *settings, **kw)
    return methods.Case(name, method, settings, **kw)


CASES = [
    _case("motion ddpm50+cfg", "spg", GMD_CFG, "motion 50 cfg ref"),
    _case("motion ddim100", "spg", GMD, "motion ddim100 ref wgrad"),
    _case("motion ddim100+cfg interval", "spg", INTERVAL, "motion ddim100 cfg ref"),
    _case("motion ddpm50+cfg cond_fn", "spg", GMD_CFG, "motion 50 cfg cond"),
    _case("traj ddpm1000+cfg clip", "spg", TRAJ, "traj 1000 cfg clip"),
    _case("traj ddpm50+cfg", "spg", TRAJ, "traj 50 cfg ref wgrad"),
    _case("traj ddim100 interval", "spg", INTERVAL, "traj ddim100 ref"),
    _case("traj ddim100+cfg cond_fn clip", "spg", TRAJ, "traj ddim100 cfg cond clip"),
    _case("two-head ddim100", "spg", TRAJ, "twohead ddim100 ref"),
    _case("motion ddim100 fp16 output", "spg", GMD, "motion ddim100 fp16 half"),
    _case("traj ddim100+cfg fp16", "spg", TRAJ, "traj ddim100 cfg fp16 clip ref"),
]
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
AUTOCAST = []  # type: List[int]  # compare: per fp16 run, its calls outside autocast
_REF = {}  # type: Dict[Any, torch.Tensor]  # reference samples
CHECKS = {
    "step": "SPG on: one p_mean_variance step, pred_xstart vs reference.spg (%s; patch, adapter)",
    "floor": "float32 floor: SPG off, %s vs reference",
    "grad": "SPG on: weak term detached, d pred_xstart/dx = (1+s) x unguided (x0, eps; patch, adapter)",
    "amp": "SPG on, conf.fp16: every call (main, weak) inside autocast(enabled) (patch, adapter)",
    "half": "SPG on, fp16 x0 output: weak call input in the sample's dtype (patch, adapter)",
    "compare amp": "compare: weak call inside the model call's autocast (fp16)",
    "good": "flags parse (generate_args/eval_args) and --spg_* reach the --model_path model's diffusion (motion x0; traj eps, not with --spg_traj_*)",
}
STEP_KINDS = ("x0 motion", "eps traj/two-head, x sqrt(abar)")  # by eps
# args.json of a motion model (x0), a trajectory model (eps, traj_only); --use_ddim
X0 = dict(predict_xstart=True, abs_3d=True)
MODELS = dict(motion=X0, traj=dict(X0, predict_xstart=False, traj_only=True))
MODELS["ddim"] = dict(X0, use_ddim=True)
TWO = "--spg_preset gmd --spg_traj_scale 0.2 --spg_traj_kernel 3"
FROM_TO = "--spg_start 0.2 --spg_stop 0.6"
# (parser, model, flags, its diffusion's SPG settings); traj alone: --spg_*
GOOD = [(G, "motion", "", OFF), (G, "motion", "--spg_preset gmd", GMD)]
GOOD += [(G, "motion", "--spg_preset gmd-cfg --guidance_param 2.5", GMD_CFG)]
GOOD += [(E, "motion", "--spg_preset gmd-cfg --spg_kernel 5", (0.25, 5, 0.0, 1.0))]
GOOD += [(E, "motion", "--spg_preset gmd --spg_scale 0", (0.0, 7, 0.0, 1.0))]
GOOD += [(G, "motion", "--spg_scale 0.5 --spg_kernel 9 " + FROM_TO, (0.5, 9, 0.2, 0.6))]
GOOD += [(G, "traj", TWO, GMD), (E, "traj", "--spg_preset gmd-cfg", GMD_CFG)]
GOOD += [(G, "traj", "--spg_scale 0.1", (0.1, 5, 0.0, 1.0))]
GOOD += [(E, "traj", "--spg_traj_scale 0.2", OFF)]
# spg_name (the output and log names of generate and both evals) of eval_args with flags
NAMES = [("", ""), ("--spg_preset gmd", "_spg0.1_k7"), ("--spg_traj_scale 0.2", "")]
TWO_NAME = "_spg0.1_k7_spgtraj0.2_k3_from0.0_to0.5"  # one-stage: no trajectory setting
NAMES.insert(2, (TWO + " --gen_two_stages --spg_stop 0.5", TWO_NAME))
BAD = [(G, "--spg_kernel 4"), (G, "--spg_stop -0.5"), (G, "--spg_scale nan")]
BAD += [(E, "--spg_start 0.8 --spg_stop 0.3"), (E, "--spg_kernel 4.5")]
BAD += [(G, "--spg_preset mdm-kit"), (G, "--spg_traj_kernel 4")]
BAD += [(E, "--spg_traj_scale inf")]
BAD = [(p, f, f.split()[0]) for p, f in BAD]  # the parser error names the first flag
CGOOD = [(G, "--icg_scale 0.5", ICG), (E, "--sg_scale 0.3 --sg_shift 40", SG)]
CGOOD += [(E, "--sg_preset mdm-a2m --sg_shift 20", dict(SG, sg_shift=20))]
CGOOD += [(G, "--spg_preset gmd --spg_noise posterior", NOISE)]
CGOOD += [(G, "--icg_scale 0.5 --spg_traj_scale 0.2", ICG)]  # CGOOD, CBAD: comparison
CBAD = [(G, "--spg_preset gmd --icg_scale 0.5", "--spg_scale and --icg_scale")]
CBAD += [(E, "--icg_scale 0.5 --sg_scale 1 --sg_shift 2", "--icg_scale and --sg_scale")]
CBAD += [(E, "--sg_scale 0.3", "--sg_shift"), (G, "--icg_scale inf", "--icg_scale")]
CBAD += [(G, "--spg_noise pink", "--spg_noise")]
# Entry points: load_traj_model loads two stages' trajectory model from TRAJ_DIR in the
# working directory; both ddim100, cond_mask_prob 0.1 (CFG at --guidance_param 2.5).
TRAJ_DIR = os.path.join("save", "traj_unet_adazero_swxs_eps_abs_fp16_clipwd_224")
TRAJ_MODEL = dict(MODELS["traj"], use_ddim=True)
SPG_ARGS = dict(spg_preset=None, spg_scale=0.0, spg_kernel=5)  # the parser's, no flags
SPG_ARGS.update(spg_traj_scale=0.0, spg_traj_kernel=5, spg_start=0.0, spg_stop=1.0)
ALONE = "--spg_traj_scale 0.2 --spg_traj_kernel 3"
A_TRAJ = dict(spg_traj_scale=0.2, spg_traj_kernel=3)
A_GMD = dict(spg_scale=0.1, spg_kernel=7)
A_BOTH = dict(A_GMD, spg_preset="gmd", spg_start=0.1, **A_TRAJ)  # an interval too
BOTH = "--spg_preset gmd --spg_start 0.1 --gen_two_stages " + ALONE
# mode: (--model_path, scripts, [(flags, the patched parser's args beyond SPG_ARGS)])
GEN, EVAL = ("sample.generate", G), ("eval.eval_humanml_condition", E)
DIRECT = [("--spg_scale 0.1", dict(spg_scale=0.1)), (ALONE, A_TRAJ)]
STAGED = [("--spg_scale 0.1 --spg_kernel 7", A_GMD), (ALONE, A_TRAJ), (BOTH, A_BOTH)]
MODES = dict(direct=(TRAJ_DIR, [GEN], DIRECT), two=("ddim", [GEN, EVAL], STAGED))
# stage: (its kind, SPG flags, seed); motion: --model_path's, traj: load_traj_model's
STAGES = dict(direct=("traj", "spg_", 3000), motion=("motion", "spg_", 3001))
STAGES["traj"] = ("traj", "spg_traj_", 3002)
ENTRY_CHECKS = {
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
# (tol, agg) of an entry row by kind (the rest: 0, max): settings, flat count
KINDS = dict(settings=(0.0, sum), ref=(LOOP_TOL, None), flat=(0.0, sum))


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """GMD at tree (stand-ins, also for the scripts' plotting imports; args.json in work)."""
    common.setup(np_float=True)  # GMD's quaternion module reads np.float at import
    optional = stubs.missing("scipy", "matplotlib", "mpl_toolkits", "seaborn", "PIL")
    stubs.install("spacy", "clip", "einops", "smplx", *optional)
    paths = gdconfig.write_model_dirs(work, "gmd-model-", MODELS)
    paths.update(gdconfig.write_model_dirs(work, "", {TRAJ_DIR: TRAJ_MODEL}))
    m, on = paths["motion"], gdconfig.role_spg(role, _diffusion, enable_spg)
    up = dict(cases=CASES, compare=COMPARE, diffusion=_diffusion, sample=_sample)
    up.update(reference=_reference, groups=_groups, compare_tol=LOOP_TOL)
    up.update(cli=lambda: _cli_rows(work, paths), seed=lambda i: 2000 + i)
    up.update(extra=lambda role, saved: _extra(role, saved, on, work, paths))
    parse = lambda p, f: common.parse(p, m, f)  # noqa: E731
    amp = lambda: [row(CHECKS["compare amp"], AUTOCAST, agg=sum)]  # noqa: E731
    cli = lambda: gdconfig.compare_cli_rows(work, m, CGOOD, CBAD) + amp()  # noqa: E731
    up.update(compare_cli=lambda: cli() + methods.reproduce_rows("gmd", parse))
    guided = contract.guided(tree, enable_spg, old=gdconfig.old_of(paths["ddim"]))
    return contract.Upstream(name="gmd", **up, **guided)


child = contract.child(make)


def _groups(case):
    """Rows per kind and loop (the float32 row names its cases); None: no reference."""
    g = case.extra["group"]
    names = ", ".join(c.name for c in CASES if c.extra["ref"] and c.extra["group"] == g)
    return (g, "%s (%s)" % (g, names), LOOP_TOL) if case.extra["ref"] else None


def _diffusion(case, settings):
    """GMD's SpacedDiffusion as create_gaussian_diffusion builds it (eps: traj_only)."""
    eps = case.extra["eps"]
    return gdconfig.diffusion(case.extra, settings, eps, traj_only=eps)


class _Wrap(torch.nn.Module):
    """out(x, timesteps, inner's output), with the attributes GMD's CFG wrapper, ICG read."""

    def __init__(self, inner, out=None) -> None:  # out None: eps of x0 (_Wrap.eps)
        super().__init__()
        self.inner, self.out = inner, out or self.eps
        names = "cond_mask_prob rot2xyz translation njoints nfeats data_rep cond_mode"
        for name in (names + " encode_text").split():
            setattr(self, name, getattr(inner, name))

    def forward(self, x, timesteps, y=None):
        return self.out(x, timesteps, self.inner(x, timesteps, y))

    @staticmethod
    def eps(x, timesteps, x0):  # the eps [B,C,1,T] of x0 at the original timesteps [B]
        a, b = (v[timesteps.long()].to(x.dtype) for v in gdconfig.sqrt_abar())
        return (x - a.view(-1, 1, 1, 1) * x0) / b.view(-1, 1, 1, 1)


def _model(case, reference: bool = False):
    """(model, its mock): x0 mock, eps, two heads, fp16 output, CFG (reference: float64)."""
    x, k = case.extra, case.extra["kind"]
    mock = gdconfig.Mock(CHANNELS[k], pred="x0", layout="bcft", seed=MOCK_SEED[k])
    mock.eval()
    mock.cond_mode = "text" if x["text"] else mock.cond_mode
    model = mock if k == "motion" else _Wrap(mock)
    if reference and case.cfg:
        return gdconfig.cfg64(model, "scale"), mock
    if k == "twohead" and not reference:  # p_mean_variance keeps the first
        model = _Wrap(model, lambda z, ts, out: (out, 0.5 * out))
    if x["half"]:  # an fp16 network under autocast (the sample stays float32)
        model = _Wrap(model, lambda z, ts, out: out.half())
    if case.cfg:
        cfg = importlib.import_module("model.cfg_sampler").ClassifierFreeSampleModel
        model = cfg(model)
    return model, mock


def _kwargs(case) -> Dict[str, Any]:
    """GMD's model_kwargs: y with mask [B,1,1,T], lengths, action [B] or text, scale [B]."""
    text = case.extra["text"]  # GMD's models are text-conditioned (the compare cases)
    y = {"mask": make_mask(LENGTHS, T), "lengths": torch.tensor(LENGTHS)}
    y.update(dict(text=list(TEXTS)) if text else dict(action=torch.tensor(ACTIONS)))
    return {"y": dict(y, scale=torch.tensor(CFG_SCALE)) if case.cfg else y}


def _sample(d, case, seed: int, model=None):
    """One GMD loop: (sample float32 [B,C,1,T], the mock's log); model: another (log None)."""
    ex, (model, mock) = case.extra, _model(case) if model is None else (model, None)
    target = torch.randn(ex["shape"], generator=torch.Generator().manual_seed(5)) * 0.5

    def cond_fn(x, t, p_mean_var, y=None, **kwargs):  # key-location guidance, GMD-style
        with torch.enable_grad():
            loss = ((p_mean_var["pred_xstart"] - target) ** 2 * y["mask"]).sum()
            return -0.05 * torch.autograd.grad(loss, x)[0]

    kw = dict(clip_denoised=ex["clip"], cond_fn=cond_fn if ex["cond"] else None)
    out = gdconfig.run_loop(d, ex, model, ex["shape"], _kwargs(case), seed, **kw)
    if case.method != "spg" and ex["fp16"]:
        AUTOCAST.append(sum(int(not a) for _, _, a, _ in mock.log))
    return out, None if mock is None else mock.log


def _reference(case, seed: int, on: bool = True) -> torch.Tensor:
    """reference.sample [B,C,1,T] of the case, its method on (or off), float64; cached."""
    key, x = (case.name, repr(sorted(case.settings.items())), seed, on), case.extra
    if key not in _REF:
        model, mock = _model(case, reference=True)
        pred = "eps" if x["eps"] else "x0"
        args = mock.encode_text, x["shape"], _kwargs(case), pred, on
        _REF[key] = gdconfig.reference(case, seed, model, *args)
    return _REF[key]


def _step_err(case, d, fresh) -> float:
    """d's pred_xstart at 6 steps vs reference.spg of the float64 model (eps: x sqrt(abar))."""
    scale, kernel, start, stop = common.settings_of(case.settings)
    m64, x, (sqrt_a, sqrt_1ma) = _model(case, True)[0], case.extra, gdconfig.sqrt_abar()
    tmap, mask = gdconfig.use_timesteps(x["spacing"]), make_mask(LENGTHS, T)

    def want(i, t, z, kw):  # the same noise for SPG's draw in both
        a, b = float(sqrt_a[tmap[t]]), float(sqrt_1ma[tmap[t]])
        ts = torch.full((B,), tmap[t], dtype=torch.long)
        out = lambda v: m64(v, ts, kw["y"])  # noqa: E731
        x0 = lambda v: (v - b * out(v)) / a if x["eps"] else out(v)  # noqa: E731
        with torch.no_grad():
            x0_t = x0(z.double())
            if ref.guided_step(i, d.num_timesteps, start, stop):
                x0_t = ref.spg(x0, x0_t, a * a, scale, kernel, -1, mask)
        return x0_t, a if x["eps"] else 1.0  # eps: x sqrt(abar), x0's float32 condition

    return gdconfig.step_err(d, x["shape"], fresh, x["fp16"], want)


def _extra(role: str, saved: Dict[str, Any], on, work: str, paths: Dict[str, str]):
    """This role's errors per row, measured alike; base saves them, patched makes rows."""
    mine = {}  # type: Dict[str, List[float]]
    add = lambda key, *errs: mine.setdefault(key, []).extend(errs)  # noqa: E731
    for i, c in enumerate(CASES):
        x, fresh = c.extra, lambda: (_model(c)[0], _kwargs(c))  # noqa: E731
        if not x["half"]:  # fp16 rounding of the output is no float32 step error
            add(STEP_KINDS[x["eps"]], _step_err(c, on(c), fresh))
        if x["wgrad"]:
            args = x["shape"], on(c), _diffusion(c, None), c.settings["spg_scale"]
            add("grad", gdconfig.grad_ratio_err(fresh, *args))
        log = _sample(on(c), c, 2000 + i)[1] if x["fp16"] or x["half"] else []
        add("amp", *[not e[2] for e in log if x["fp16"]])  # inside an enabled autocast
        add("half", *[not e[3] for e in log if x["half"]])  # the input float32
    outs = _entry(work, paths, None if role == "base" else saved["gmd entry"], mine)
    if role == "base":
        saved.update({"gmd": mine, "gmd entry": outs})
        return []
    v = lambda key: mine.get(key, []) + saved["gmd"].get(key, [])  # noqa: E731
    rows = [row(CHECKS["step"] % k, v(k), STEP_TOL, 6 * len(v(k))) for k in STEP_KINDS]
    rows += [row(CHECKS["grad"], v("grad"), GRAD_TOL)]
    rows += [row(CHECKS[k], v(k), agg=sum) for k in ("amp", "half")]
    floor = lambda c: c.extra["ref"] and (CHECKS["floor"] % c.extra["group"], LOOP_TOL)
    rows += gdconfig.reference_rows(CASES, 2000, saved, _reference, floor, LOOP_TOL)
    for key, check in ENTRY_CHECKS.items():
        tol, agg = KINDS.get(key.split()[1], (0.0, None))
        check = check % LOOP_TOL if "%" in check else check
        rows.append(row(check, v(key), tol, agg=agg))
    return rows


def _cli_rows(work: str, paths: Dict[str, str]):
    """Flags through GMD's parser_util into create_gaussian_diffusion; gdconfig.cli_rows."""
    diffusion = importlib.import_module("utils.model_util").create_gaussian_diffusion

    def ok(args, want) -> bool:  # want: settings, steps, mean type, args' scale, kernel
        d = diffusion(args)
        got = common.settings_of(d), d.num_timesteps, d.model_mean_type.name
        return got + ((args.spg_scale, args.spg_kernel),) == want

    good = [(p, (k, f), (w, STEPS, MEAN[k], w[:2])) for p, k, f, w in GOOD]
    parse = lambda p, flags: common.parse(p, paths[flags[0]], flags[1])  # noqa: E731
    rows = [row(CHECKS["good"], [common.flags_err(good, parse, ok)], n=len(good))]
    m, ddim = paths["motion"], paths["ddim"]
    return rows + gdconfig.cli_rows(work, "gmd-train", m, ddim, BAD, NAMES, (E,))


def _script(script: str, parser: str, work: str, path: str, flags: str):
    """(args, {stage: (diffusion, model or None)}) of GMD's script run as is in work."""
    diffusion = importlib.import_module("utils.model_util").create_gaussian_diffusion

    def create(args, data):  # the mock; the script wraps it in CFG
        spec = ("traj" if args.traj_only else "motion") + " ddim100"
        return _model(_case("", "spg", OFF, spec))[0], diffusion(args)

    module, cwd = importlib.import_module(script), os.getcwd()
    fake = dict(create_model_and_diffusion=create, load_saved_model=lambda m, *a: m)
    argv = common.argv([script, "--model_path", path] + flags.split())
    quiet = contextlib.redirect_stdout(io.StringIO())
    os.chdir(work)
    try:
        with patch.multiple(module, **fake), argv, quiet:
            args = getattr(module, parser)()
            module.args, d = args, diffusion(args)  # eval's load_traj_model reads args
            if args.traj_only:  # direct: generate.py on the trajectory model
                return args, {"direct": (d, None)}
            traj_model, traj_d = module.load_traj_model(None)
            return args, {"motion": (d, None), "traj": (traj_d, traj_model)}
    finally:
        os.chdir(cwd)


def _entry(work: str, paths: Dict[str, str], base, errs: Dict[str, List[Any]]):
    """Errors per ENTRY_CHECKS key into errs, this role's samples {(mode, flags, stage)}."""
    outs, same = {}, errs.setdefault("all same", []) if base is not None else []
    for mode, (model_dir, scripts, scenarios) in MODES.items():
        add = lambda k, *e: errs.setdefault(mode + " " + k, []).extend(e)  # noqa: E731
        # base: the unpatched generate.py, SPG off (flags None), the adapter on the args
        todo = [(None, {})] + scenarios if base is None else scenarios
        runs = [(s, p) for s in todo for p in scripts[: 1 if base is None else None]]
        for (flags, extra), (script, parser) in runs:
            a, argv = dict(SPG_ARGS, **extra), "" if base is None else flags
            args, stages = _script(script, parser, work, paths[model_dir], argv)
            if base is not None:  # the parser gives the SPG args base gave the adapter
                add("settings", any(getattr(args, k) != v for k, v in a.items()))
            for stage, (d, model) in stages.items():
                (kind, p, seed), key = STAGES[stage], (mode, flags, stage)
                want = (a[p + "scale"], a[p + "kernel"], a["spg_start"], a["spg_stop"])
                case = _case(stage, "spg", want, kind + " ddim100 cfg")
                if base is not None:
                    bad = common.settings_of(d) != want
                    add("settings", bad or d.model_mean_type.name != MEAN[kind])
                    if script != "sample.generate":
                        continue  # eval_humanml_condition: the same diffusions
                elif flags is not None:  # base: the adapter on the args
                    vars(args).update(a)
                    enable_from_args(d, args, two_stage_traj=stage == "traj")
                    s = getattr(d, "_spg_adapter", None)
                    s = s and tuple(s[k] for k in ("scale", "kernel", "start", "stop"))
                    add("settings", s != (want if want[0] else None))
                outs[key], _ = _sample(d, case, seed, model)
                if flags is None:
                    continue
                off = (outs if base is None else base)[(mode, None, stage)]
                if base is not None:
                    same.append(common.bit_diff(outs[key], base[key]))
                if want[0] == 0:  # not guided: exactly SPG off
                    add("off", common.bit_diff(outs[key], off))
                    continue
                add("ref", common.rel_err(outs[key], _reference(case, seed)))
                add("flat", common.rel_err(outs[key], off) <= LOOP_TOL)
    return outs
