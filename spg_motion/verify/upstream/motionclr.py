"""MotionCLR's harness file: its pipeline, nets, loop, reference and options for the shared rows (``contract``): ``DiffusePipeline.generate_batch`` on CPU, ``[B, T, C]``; a ``LoggingMock`` and the tiny real ``models/unet.py``."""

import contextlib
import functools
import io
import itertools
import json
import os
import shutil
import sys
import zlib
from types import SimpleNamespace
from typing import Any, Dict, List

import torch

from spg_motion import compare
from spg_motion.verify import mocks, reference
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, methods, stubs

NAMES = dict(ddpm="DDPM", ddim="DDIM")  # the schedulers
NAMES["dpmsolver"] = "DPM-Solver++ (upstream default: SDE, Karras sigmas)"
PREDICTIONS = ("sample", "epsilon", "v_prediction")
STEPS, FEATS = 10, 12  # MotionCLR's default --num_inference_steps; the mock's features
CAPTIONS = ["a person walks forward", "someone jumps twice", "a man waves his hand"]
LENS = (40, 29, 17)  # T = 40; the shorter two rows have padding frames
SPG_ON = (0.5, 5, 0.0, 1.0)  # scale, kernel, start, stop
ZERO = dict(spg_scale=0.0, spg_kernel=7, spg_start=0.2, spg_stop=0.9)  # off, all set
# errors of the final samples: max |a - b| / max(1, max |b|) (common.scaled_err; |b| ~ 15)
TOL_F32 = 1e-4  # the mock in float32, 10 steps (SPG's and the comparison rows)
TOL_NET = 1e-3  # the real network (attention, group norms) in float32
TOL_F16 = 5e-2  # float16 model, sample and scheduler (the upstream default)
COUNTER_STEPS = 12  # crosses forward_with_cfg's reset of the counters every 10 calls
COUNTER_NAMES = ("SELF_ATTN", "MONITOR_ATTN")
CPU = torch.device("cpu")
OPT = dict(diffusion_steps=1000, beta_schedule="linear")  # MotionCLR's training keys
# alpha-bar of MotionCLR's training schedule (linear, 1000 steps), float64 [1000]
ABAR = torch.cumprod(1 - torch.tensor(reference.betas_for("linear", 1000)).double(), 0)
# the real network, tiny (edit_config and cond_mask_prob per case)
TINY = dict(input_feats=8, base_dim=64, dim_mults=(1, 2), time_dim=16, latent_dim=16)
TINY.update(text_latent_dim=16, text_ff_size=32, num_text_layers=1, zero=False)
TINY.update(dropout=0.1, no_eff=True, self_attention=True, out_path=None)


def _case(how: str, settings: Any = SPG_ON, method: str = "spg", **extra):
    """A case; how: 'SCHEDULER PREDICTION [cfg]'; extra: group (label, tol), lens, net, dtype."""
    s, p, *cfg = how.split()
    settings = contract.spg("", *settings).settings if method == "spg" else settings
    name = [method, how] + ["%s=%s" % kv for kv in extra.items() if kv[0] != "group"]
    extra = dict(dict(lens=LENS, net="mock", dtype=torch.float32), **extra)
    extra.update(scheduler=s, pred=p)
    return contract.Case(" ".join(name), method, settings, cfg=bool(cfg), extra=extra)


GRID = [  # SPG on: 3 schedulers x 3 predictions x CFG off/on
    _case(s + " " + p + c, group=(NAMES[s] + " (3 predictions x CFG on/off)", TOL_F32))
    for s, p, c in itertools.product(NAMES, PREDICTIONS, ("", " cfg"))
]
INTERVAL = ("step interval [0.2, 0.7), kernel 9, no padding", TOL_F32)
REAL = ("real MotionCLR net (tiny, random weights; CFG on/off)", TOL_NET)
F16 = ("model.half(), the upstream default", TOL_F16)
REAL_RUNS = ("dpmsolver sample cfg", "ddim sample")
F16_RUNS = ("dpmsolver sample cfg", "ddim epsilon cfg", "ddpm v_prediction cfg")
CASES = GRID + [  # GRID first: the extra rows use the same seeds
    _case(s + " sample cfg", (0.3, 9, 0.2, 0.7), lens=(24,) * 3, group=INTERVAL)
    for s in NAMES
]
CASES += [_case(h, lens=(40, 21), net="real", group=REAL) for h in REAL_RUNS]
CASES += [_case(h, dtype=torch.float16, group=F16) for h in F16_RUNS]
COUNTERS = _case("dpmsolver sample cfg", lens=(24, 24), net="edit")
SAG = dict(spg_scale=0.5, spg_noise="posterior")
COMPARE = [
    _case("dpmsolver sample cfg", dict(icg_scale=0.5), "icg"),
    _case("ddim epsilon", dict(icg_scale=1.0), "icg"),
    _case("dpmsolver sample cfg", dict(sg_scale=0.3, sg_shift=40), "sg"),
    _case("ddpm v_prediction", dict(sg_scale=0.3, sg_shift=20), "sg"),
    _case("ddim sample cfg", SAG, "spg_posterior"),
]


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """MotionCLR at tree for the shared rows (cwd = work, with the tree's diffuser_params.yaml)."""
    from spg_motion.adapters import motionclr as ad

    common.setup()  # deterministic reductions across the processes
    os.chdir(work)  # DiffusePipeline opens config/diffuser_params.yaml relative to cwd
    os.makedirs("config", exist_ok=True)
    shutil.copy(os.path.join(tree, "config", "diffuser_params.yaml"), "config")
    path = os.path.join(tree, "models", "gaussian_diffusion.py")
    gd = common.load_by_path("motionclr_gaussian_diffusion", path)

    def diffusion(case, settings):
        """The case's DiffusePipeline; opt: MotionCLR's training keys (an old opt.txt) + settings."""
        e, cfg = case.extra, case.cfg
        model = MockCLR(e["pred"], cfg) if e["net"] == "mock" else _real_net(tree, case)
        opt = SimpleNamespace(**OPT, prediction_type=e["pred"], **(settings or {}))
        return gd.DiffusePipeline(opt, model, e["scheduler"], STEPS, CPU, e["dtype"])

    up = contract.Upstream(
        name="motionclr",
        cases=CASES,
        compare=COMPARE,
        diffusion=diffusion,
        adapter=lambda d, case: ad.enable_spg(d, *common.settings_of(case.settings)),
        sample=_sample,
        reference=lambda case, seed: _reference(diffusion(case, None), case, seed),
        float64=None,  # the diffusers schedulers step in the sample's dtype
        calls_per_step=lambda case: 1,  # forward_with_cfg is one batched call
        steps=lambda d: ([int(t) for t in d.scheduler.timesteps], 1000),
        groups=lambda case: (None,) + tuple(case.extra["group"]),
        compare_tol=TOL_F32,
        vendored=lambda: common.vendored_row(tree, __import__("spg_core"), gd),
        from_args=lambda overrides: diffusion(CASES[0], overrides),
        cli=lambda: [_flags_row(SPG_CLI, FLAGS, BAD)],
        compare_cli=lambda: [_flags_row(COMPARE_CLI, COMPARE_GOOD, COMPARE_BAD, NO_CFG)]
        + methods.reproduce_rows("motionclr", lambda p, flags: _options(1, flags)),
        extra=lambda role, saved: _extra(up, ad, role, saved),
        f32_err=common.scaled_err,
    )
    return up


child = contract.child(make)


def _text(captions, *shape) -> torch.Tensor:
    """A fixed code per caption (normal draws seeded by its CRC32): [B, *shape]."""
    g = [torch.Generator().manual_seed(zlib.crc32(c.encode())) for c in captions]
    return torch.stack([torch.randn(*shape, generator=x) for x in g])


class MockCLR(common.LoggingMock):
    """LoggingMock's clean sample as a MotionCLR model predicting kind (x [B, T, C], t [B])."""

    def __init__(self, kind: str, cfg: bool) -> None:
        super().__init__(FEATS, pred="x0", layout="btc", seed=0)
        self.kind, self.input_feats, self.cond_mask_prob = kind, FEATS, 0.1 * cfg

    def encode_text(self, raw_text, device) -> torch.Tensor:
        return _text(raw_text, self.cond_dim).to(device)

    def forward(self, x, timesteps, text=None, uncond=False, enc_text=None, y=None):
        y = y or ({"uncond": True} if uncond else {"cond": enc_text})
        ab = ABAR[timesteps.long().cpu()].view(-1, 1, 1)
        return _x0(self.kind, x, super().forward(x, timesteps, y), ab, True).to(x.dtype)

    def forward_with_cfg(self, x, timesteps, text=None, enc_text=None, cfg_scale=2.5):
        y = {"cond": torch.cat([enc_text, torch.zeros_like(enc_text)])}
        out = self.forward(torch.cat([x, x]), torch.cat([timesteps, timesteps]), y=y)
        out_cond, out_uncond = torch.split(out, len(out) // 2, dim=0)
        return out_uncond + (cfg_scale * (out_cond - out_uncond))


def _real_net(tree: str, case):
    """models/unet.py's MotionCLR (clip stubbed), tiny, random weights (seed 1234), eval mode, logging its calls; net 'edit': edit mode."""
    import yaml  # MotionCLR's dependency (imported here: the unit tests need no yaml)

    if "models.unet" not in sys.modules:
        stubs.install("clip", *stubs.missing("matplotlib"))
        path = os.path.join(tree, "models", "unet.py")
        common.load_by_path("models.unet", path, register=True)
    edit = case.extra["net"] == "edit"
    with open(os.path.join(tree, "options", "no" * (not edit) + "edit.yaml")) as f:
        config = yaml.safe_load(f)
    if edit:  # editing features whose steps are counted with SELF_ATTN / MONITOR_ATTN
        config["manipulation"]["use"] = config["time_shift"]["use"] = True
    ns = json.loads(json.dumps(config), object_hook=lambda d: SimpleNamespace(**d))

    class TinyMotionCLR(sys.modules["models.unet"].MotionCLR):
        """MotionCLR with a fixed text embedding [B, 8, 16] instead of clip (not under test)."""

        def load_and_freeze_clip(self, clip_version):
            return None

        def encode_text(self, raw_text, device):
            return _text(raw_text, 8, 16).to(device)

    with torch.random.fork_rng():
        torch.manual_seed(1234)
        model = TinyMotionCLR(cond_mask_prob=0.1 * case.cfg, edit_config=ns, **TINY)
    model.log = []  # one entry a unet call, i.e. a forward(_with_cfg)

    def log(module, inputs):  # CondUnet1D.forward's time_mlp(t): the unet's t
        model.log.append((inputs[0].detach().clone(), torch.is_grad_enabled()))

    model.unet.time_mlp.register_forward_pre_hook(log)
    return model.eval()


def _sample(pipe, case, seed: int):
    """generate_batch of the case: (sample [B, T, C] in the pipeline's dtype, the model's call log)."""
    lens = case.extra["lens"]
    del pipe.model.log[:]
    torch.manual_seed(seed)
    out = pipe.generate_batch(CAPTIONS[: len(lens)], torch.LongTensor(list(lens)))
    return out.detach().clone(), list(pipe.model.log)


def _x0(kind: str, x_t, v, ab, inverse: bool = False) -> torch.Tensor:
    """float64 at x_t = a x0 + s eps (a, s = sqrt(ab), sqrt(1 - ab)): the clean sample of model output v (of prediction type kind); inverse: the output meaning clean sample v."""
    x_t, v, a, s = x_t.double(), v.double(), ab**0.5, (1 - ab) ** 0.5
    if kind == "epsilon":
        return (x_t - a * v) / s if inverse else (x_t - s * v) / a
    if kind == "v_prediction":  # v = a eps - s x0
        return a * ((x_t - a * v) / s) - s * v if inverse else a * x_t - s * v
    return v


@torch.no_grad()
def _reference(pipe, case, seed: int) -> torch.Tensor:
    """generate_batch written out without grad, the case's method in float64 (SPG, SAG's noise: on x0; ICG, SG: on the output), stepped by pipe.scheduler: [B, T, C]."""
    model, sched, dtype, s = pipe.model, pipe.scheduler, pipe.torch_dtype, case.settings
    kind, lens, method = sched.config.prediction_type, case.extra["lens"], case.method
    B, T = len(lens), max(lens)
    torch.manual_seed(seed)
    sample = torch.randn((B, T, model.input_feats), dtype=dtype)
    sched.set_timesteps(STEPS, CPU)
    enc = model.encode_text(CAPTIONS[:B], CPU)
    call = model.forward_with_cfg if model.cond_mask_prob > 0 else model
    mask, n = mocks.make_mask_btc(list(lens), T), len(sched.timesteps)
    start, stop = s.get("spg_start", 0.0), s.get("spg_stop", 1.0)
    posterior = s.get("spg_noise") == "posterior"  # SAG's noise, else fresh

    def denoise(x):  # SPG's weak call at the step's t and ab, in the sample's dtype
        x = x.to(dtype)
        return _x0(kind, x, call(x, t, enc_text=enc), ab)

    for i, t0 in enumerate(sched.timesteps):
        t = torch.full((B,), int(t0), dtype=torch.long)
        ab = float(sched.alphas_cumprod[int(t0)])  # the hook's noise level
        predict = call(sample, t, enc_text=enc)
        if method in ("icg", "sg"):  # the weak call: random condition / later t
            shift = compare.sg_steps(s["sg_shift"], 1000) if method == "sg" else 0
            e_w = reference.random_embedding(enc).to(dtype) if method == "icg" else enc
            weak = call(sample, (t + shift).clamp(max=999), enc_text=e_w)
            predict = reference.guide(predict, weak, s[method + "_scale"]).to(dtype)
        elif reference.guided_step(i, n, start, stop):
            x0_hat = _x0(kind, sample, predict, ab)
            noise = reference.posterior_noise(sample, x0_hat, ab) if posterior else None
            k, kw = s.get("spg_kernel", 5), dict(dim=1, mask=mask, noise=noise)
            x0 = reference.spg(denoise, x0_hat, ab, s["spg_scale"], k, **kw)
            predict = _x0(kind, sample, x0, ab, inverse=True).to(dtype)
        sample = sched.step(predict, t0, sample).prev_sample
    return sample


def _extra(up, ad, role: str, saved: Dict[str, Any]) -> List[Row]:
    """Base: the adapter at scale 0, the counter traces (saved); patched: their rows, spg_scale=0 with the rest set, per prediction type, the schedule, the patch's counters."""
    n, pipe = len(GRID), functools.partial(up.diffusion, COUNTERS)  # pipe(settings)
    base, bits, calls = role == "base", [], 0.0
    by_pred = {}  # type: Dict[str, List[float]]
    for i, c in enumerate(GRID):  # base: the adapter at scale 0; patched: ZERO, SPG on
        off, seed = saved[c.name]["off"], up.seed(i)  # SPG off: (sample, calls)
        d = ad.enable_spg(up.diffusion(c, None), 0.0) if base else up.diffusion(c, ZERO)
        out, log = up.sample(d, c, seed)
        bits.append(common.bit_diff(out, off[0]))
        calls += int(contract.steps_log(log) != off[1])
        if not base:
            on, _ = up.sample(up.diffusion(c, c.settings), c, seed)
            err = common.scaled_err(on, up.reference(c, seed))
            by_pred.setdefault(c.extra["pred"], []).append(err)
    if base:
        traces = _trace(pipe(None)), _trace(ad.enable_spg(pipe(None), *SPG_ON))
        saved["extra"] = dict(same=common.worst(*bits), traces=traces)
        return []
    off = "SPG off, spg_scale=0 with kernel 7 and interval [0.2, 0.9): "
    rows = [Row(off + "bit-identical to unpatched", n, common.worst(*bits), 0.0)]
    rows.append(Row(off + "same model calls as unpatched", n, calls, 0.0))
    check = "adapter with scale 0 = upstream, bit-identical"
    rows.append(Row(check, n, saved["extra"]["same"], 0.0))
    check = "SPG on: loops (float32) vs reference, prediction_type %s (3 schedulers x CFG on/off)"
    for p, e in by_pred.items():
        rows.append(Row(check % p, len(e), common.worst(*e), TOL_F32))
    abar = up.diffusion(GRID[0], None).scheduler.alphas_cumprod.double()
    check = "abar_t = scheduler.alphas_cumprod matches the reference linear schedule"
    rows.append(Row(check, 1000, float((abar - ABAR).abs().max()), 1e-5))
    rows += _counter_rows(*saved["extra"]["traces"], label="[adapter]")
    traces = _trace(pipe(None)), _trace(pipe(COUNTERS.settings))
    return rows + _counter_rows(*traces, label="[patch]")


def _trace(pipe) -> Dict[str, list]:
    """What the editing code sees in a fresh pipe's generate_batch of COUNTERS (12 steps, vis_attn on): 'after' each step (before scheduler.step) the counters' entry lengths and last entries' ids; per call of a counter's first attention module (NAME), the counter's length and its last entry's id; the maps drawn."""
    unet, model, step = sys.modules["models.unet"], pipe.model, pipe.scheduler.step
    unet.SELF_ATTN, unet.MONITOR_ATTN = [], []
    trace = dict(after=[], drawn=[], SELF_ATTN=[], MONITOR_ATTN=[])

    def last(name):  # forward_with_cfg rebinds the counters (module globals): read anew
        return id(getattr(unet, name)[-1]) if getattr(unet, name) else None

    def seen(name, module, inputs):
        trace[name].append((len(getattr(unet, name)), last(name)))

    def draw(att, **kw):
        trace["drawn"].append(tuple(kw[k] for k in ("step", "layer", "shape", "type_")))

    def traced_step(*args, **kwargs):
        lens = tuple(tuple(len(c) for c in getattr(unet, n)) for n in COUNTER_NAMES)
        trace["after"].append((lens, tuple(last(n) for n in COUNTER_NAMES)))
        return step(*args, **kwargs)

    for name, kind in zip(COUNTER_NAMES, (unet.SelfAttention, unet.CrossAttention)):
        first = next(m for m in model.modules() if isinstance(m, kind))
        first.register_forward_pre_hook(functools.partial(seen, name))
    vis, unet.vis_attn, model.vis_attn = unet.vis_attn, draw, True
    pipe.scheduler.step, pipe.num_inference_steps = traced_step, COUNTER_STEPS
    with contextlib.redirect_stdout(io.StringIO()):  # vis_attn prints
        _sample(pipe, COUNTERS, 7)
    unet.vis_attn = vis
    return trace


def _counter_rows(off: Dict[str, list], on: Dict[str, list], label: str) -> List[Row]:
    """Rows comparing a trace with SPG on at every step (calls: main, weak, main, ...) to one with SPG off."""
    n, m = len(off["after"]), len(on["after"])
    lens = sum(a[0] != b[0] for a, b in zip(off["after"], on["after"])) + abs(n - m)
    mine, rows = abs(n - m), []  # mine: the last entries are the main call's, as off
    for j, name in enumerate(COUNTER_NAMES):
        main, weak = on[name][0::2], on[name][1::2]
        for a, b, x, y in zip(off["after"], on["after"], off[name], main):
            mine += (a[1][j] == x[1]) != (b[1][j] == y[1])
        count = [x[0] for x in off[name]]  # each call sees the counters as off
        bad = abs(len(count) - len(main)) + abs(len(count) - len(weak))
        bad += sum(a != b[0] for calls in (main, weak) for a, b in zip(count, calls))
        check = "main and weak call see the counter %s of SPG off %s" % (name, label)
        rows.append(Row(check, n, float(bad), 0.0))
    drawn = int(off["drawn"] != on["drawn"]) + int(not off["drawn"])  # the main calls'
    check = "attention maps drawn (vis_attn): SPG on = off " + label
    rows.append(Row(check, len(off["drawn"]), float(drawn), 0.0))
    after = "attention counters after every step"
    mine = Row(after + " hold the main call's entries " + label, n, float(mine), 0.0)
    return [Row(after + ": SPG on = off " + label, n, float(lens), 0.0), mine] + rows


def _options(which: int, flags):
    """opt of GenerateOptions (0), TestOptions (1), or TestOptions and get_opt of the opt.txt in cwd (2) on flags (a string or a list), SPG resolved."""
    from options import evaluate_options as ev, generate_options as gen, get_opt

    o = (gen.GenerateOptions, ev.TestOptions, ev.TestOptions)[which]()
    o.opt = o.parser.parse_args(flags.split() if isinstance(flags, str) else flags)
    o.resolve_spg()
    if which == 2:
        get_opt.get_opt(o.opt, "opt.txt")
    return o.opt


def _flags_row(check: str, good, bad, opt_txt=()) -> Row:
    """Both options classes on good (flags, opt's attributes) and bad (flags, the flags a parser error names, exit 2); opt_txt: (flags, opt's attributes) after get_opt of a CFG model's opt.txt."""
    with open("opt.txt", "w") as f:  # cwd = work
        f.write("dataset_name: t2m\ncond_mask_prob: 0.1\n")
    both = lambda table: [(w, f, want) for w in (0, 1) for f, want in table]  # noqa
    has = lambda opt, want: want.items() <= vars(opt).items()  # noqa: E731
    n = common.flags_err(both(good) + [(2,) + c for c in opt_txt], _options, has)
    n += common.bad_flags_err(both(bad), _options)
    return Row(check, 2 * len(good + bad) + len(opt_txt), float(n), 0.0)


SPG_CLI = "flags --spg_* (generate and evaluate options): presets, explicit values win, bad values rejected"
FLAGS = [  # flags -> opt's SPG settings (scale, kernel, start, stop)
    ("", (0.0, 5)),
    ("--spg_preset motionclr", (0.1, 11)),
    ("--spg_preset motionclr-cfg", (0.1, 9)),
    ("--spg_preset motionclr-cfg --spg_scale 0.2 --spg_stop 0.5", (0.2, 9, 0.0, 0.5)),
]
FLAGS = [(f, contract.spg("", *w).settings) for f, w in FLAGS]
# bad values: exit 2, the parser error naming the first flag
BAD = ["--spg_kernel 4", "--spg_start 0.8 --spg_stop 0.2", "--spg_preset mdm-kit"]
BAD = [(f, f.split()[0]) for f in BAD]
COMPARE_CLI = "compare: flags (generate, evaluate options) reach opt; bad ones, two at once: errors naming them"
COMPARE_GOOD = [  # flags -> opt's attributes
    ("--icg_scale 0.5", dict(icg_scale=0.5, sg_scale=0.0, sg_shift=None)),
    ("--sg_preset mdm-a2m", dict(icg_scale=0.0, sg_scale=0.3, sg_shift=40)),
    ("--spg_preset motionclr-cfg --spg_noise posterior", dict(spg_noise="posterior")),
    ("--no_cfg", dict(no_cfg=True, cond_mask_prob=0.0)),
    ("", dict(no_cfg=False)),
]
# --no_cfg survives get_opt of a CFG model's opt.txt; without it, the opt.txt's value stays
NO_CFG = [("--no_cfg", dict(cond_mask_prob=0.0)), ("", dict(cond_mask_prob=0.1))]
COMPARE_BAD = [  # flags -> the flags the parser error names
    ("--spg_preset motionclr --icg_scale 0.5", "--spg_scale and --icg_scale"),
    ("--sg_scale 0.3", "--sg_shift"),
    ("--icg_scale 0.1 --sg_scale 0.3 --sg_shift 2", "--icg_scale and --sg_scale"),
    ("--spg_noise pink", "--spg_noise"),
]
