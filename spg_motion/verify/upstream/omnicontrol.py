"""OmniControl's harness file: its diffusion, loop, ControlNet model, CFG wrapper and CLI for ``contract``.

No hint: LoggingMock (x0 or eps, ``[B, 263, 1, 196]``), text, with and without OmniControl's CFG
wrapper, 1000 steps (``args.json`` + flags) and 1000 -> 50 respaced. A hint ``y['hint']`` ``[B, 196,
66]``: OmniControl's ``CMDM`` (width 16, random weights) and its spatial ``guide()``, which is not SPG:
own rows instead of a reference. Stand-ins: ``clip``, ``model.rotation2xyz``, the statistics files.
"""

import contextlib
import io
import itertools
import os
import sys
import types
from typing import Any, Dict, List, Optional

import numpy as np
import torch

from spg_motion.verify import reference as ref
from spg_motion.verify.mocks import make_mask
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, methods, stubs

T, NFEATS, MOCK_SEED, CFG = 196, 263, 11, 2.5  # CFG: OmniControl's --guidance_param
TEXTS = ["a person walks forward", "a person jumps over an obstacle"]
# float32 loops vs the float64 reference, max |a - b| / max(1, |b|), after 50 and 1000 steps:
# rounding drifts over the longer run (1.4e-4 with SPG off, the 'float32 drift' row; 2.7e-4 on)
LOOP_TOL, LOOP_TOL_1000 = 1e-4, 1e-3
TEXT = "--spg_preset omnicontrol-spatial-prompt"  # scale 0.2, kernel 3
SPATIAL = "--spg_preset omnicontrol-spatial"  # scale 0.1, kernel 3
INTERVAL = "--spg_scale 0.5 --spg_kernel 7 --spg_start 0.2 --spg_stop 0.6"
SETTINGS = {TEXT: (0.2, 3), SPATIAL: (0.1, 3), INTERVAL: (0.5, 7, 0.2, 0.6)}
G, E = "generate_args", "evaluation_parser"  # OmniControl's parsers
STATS = "dataset/humanml_spatial_norm/%s_raw.npy", "dataset/HumanML3D/%s.npy"
RUN = "_harness_run_steps"  # a diffusion's attribute: how many steps the case runs
RUNS = {}  # type: Dict[Any, Dict[str, Any]]  # a hint case's last run, SPG on / off
# bad SPG flags per parser, '; '-separated: each must exit 2 naming its first flag
BAD = {
    G: "--spg_kernel 4; --spg_stop -0.5; --spg_scale nan; --spg_preset mdm-humanml3d",
    E: "--spg_start 0.8 --spg_stop 0.3; --spg_kernel 0; --spg_kernel 4.5",
}
# A case's extra: kind ('args': the CLI's 1000 steps; 'ddimN'(-eps): respaced, eps with fixed
# large variance), lengths, steps run (None: all), hint (CMDM, y['hint']), float32 tol
DEFAULTS = dict(flags="", steps=None, hint=False, cond_mode=None, tol=LOOP_TOL)


def _spg(name: str, kind: str, flags: str, lengths, cfg=False, steps=None, **extra):
    """An SPG case (kind: 'args', 'ddimN', 'ddimN-eps'; steps run, None: all; extra: hint, cond_mode, tol)."""
    extra.update(kind=kind, flags=flags, lengths=lengths, steps=steps)
    return contract.spg(name, *SETTINGS[flags], cfg=cfg, extra=dict(DEFAULTS, **extra))


BOTH = dict(hint=True, cond_mode="both_text_spatial")
ONLY = dict(hint=True, cond_mode="only_spatial")
CASES = [
    _spg("1000 steps +cfg", "args", TEXT, [T], True, tol=LOOP_TOL_1000),
    _spg("50 steps masked interval", "ddim50", INTERVAL, [T, 120]),
    _spg("50 steps eps-pred", "ddim50-eps", SPATIAL, [150, T], True),
    _spg("hint+text+cfg 50 steps to t=10", "ddim50", TEXT, [T, 150], True, 40, **BOTH),
    _spg("hint only 4 steps to t=0", "ddim4", SPATIAL, [T], **ONLY),
]


def _cmp(name: str, method: str, kind: str, cfg=False, lengths=(T, 120), **settings):
    """A comparison case on the mock (the reference runs it)."""
    extra = dict(DEFAULTS, kind=kind, lengths=list(lengths))
    return methods.Case(name, method, settings, cfg=cfg, extra=extra)


POSTERIOR = dict(spg_scale=0.2, spg_noise="posterior")
COMPARE = [
    _cmp("icg 50 steps masked", "icg", "ddim50", icg_scale=0.5),
    _cmp("icg 50 steps +cfg", "icg", "ddim50", True, icg_scale=0.5),
    _cmp("sg 1000 steps (dt 40)", "sg", "args", False, [T], sg_scale=0.3, sg_shift=40),
    _cmp("sg 50 steps eps +cfg", "sg", "ddim50-eps", True, sg_scale=0.3, sg_shift=20),
    _cmp("spg posterior 50 steps +cfg", "spg_posterior", "ddim50", True, **POSTERIOR),
]


def make(tree: str, work: str, role: str) -> contract.Upstream:
    """OmniControl at tree for the shared rows (stand-ins, statistics and an args.json in work)."""
    common.setup(np_float=True)  # OmniControl's quaternion.py uses np.float
    stubs.install(*stubs.missing("scipy"))
    _install_stand_ins(work)
    from spg_motion.adapters.omnicontrol import enable_spg

    model = os.path.join(work, "model-" + role)
    path = common.write_args_json(model, "model_humanml3d.pt")
    old = lambda: common.old_args(path)  # noqa: E731

    def steps(d):  # the original timesteps of the case's run (RUN), in run order
        return d.timestep_map[::-1][: getattr(d, RUN, None)], d.original_num_steps

    return contract.Upstream(
        name="omnicontrol",
        cases=CASES,
        compare=COMPARE,
        diffusion=lambda case, s: _diffusion(case, s, path),
        sample=_sample,
        reference=_reference,
        groups=_groups,
        compare_tol=LOOP_TOL_1000,
        cli=lambda: _cli_rows(work, path),
        compare_cli=lambda: _compare_cli(work, path),
        extra=_extra,
        seed=lambda i: 2000 + i,
        **dict(contract.guided(tree, enable_spg, old=old), steps=steps),
    )


child = contract.child(make)


def _groups(case):
    """Mock cases: float64 all together, float32 by tolerance; hint cases: none (guide() is not SPG)."""
    if case.extra["hint"]:
        return None
    tol = case.extra["tol"]
    names = [c.name for c in CASES if not c.extra["hint"] and c.extra["tol"] == tol]
    return "no hint, all 3", "no hint (%s)" % ", ".join(names), tol


class _CLIP(torch.nn.Module):
    """Stand-in for CLIP: encode_text(tokens [B, L]) -> [B, 512], tokenize: character codes [B, L]."""

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(3)
        table = torch.randn(128, 512, generator=g, dtype=torch.float64) * 0.5
        self.table = torch.nn.Parameter(table.float(), requires_grad=False)

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        w = torch.arange(1, tokens.shape[1] + 1, dtype=torch.float32) / tokens.shape[1]
        return (self.table[tokens % 128] * w[None, :, None]).sum(1)

    @staticmethod
    def tokenize(texts, context_length=77, truncate=True) -> torch.Tensor:
        n = context_length
        return torch.tensor([(list(map(ord, s)) + [0] * n)[:n] for s in texts])


def _install_stand_ins(work: str) -> None:
    """clip and model.rotation2xyz (SMPL files) in sys.modules; stand-in statistics files in WORK (the cwd)."""
    clip = sys.modules["clip"] = types.ModuleType("clip")
    clip.load = lambda version, device="cpu", jit=False: (_CLIP(), None)
    clip.tokenize = _CLIP.tokenize
    clip.model = types.SimpleNamespace(convert_weights=lambda model: None)
    r2x = sys.modules["model.rotation2xyz"] = types.ModuleType("model.rotation2xyz")
    smpl = types.SimpleNamespace(smpl_model=torch.nn.Module())  # never called
    r2x.Rotation2xyz = lambda device, dataset: smpl
    if os.path.realpath(os.getcwd()) != os.path.realpath(work):
        raise RuntimeError("the child must run with cwd = WORK, not %s" % os.getcwd())
    # the four normalisation files: deterministic, float32, the right shapes
    g, f, (raw, hml) = np.random.RandomState(5), np.float32, STATS
    stats = {
        raw % "Mean": (g.randn(66) * 0.3).astype(f),
        raw % "Std": g.uniform(0.2, 1.0, 66).astype(f),
        hml % "Mean": (g.randn(NFEATS) * 0.1).astype(f),
        hml % "Std": g.uniform(0.05, 0.3, NFEATS).astype(f),
    }
    for rel, arr in stats.items():
        os.makedirs(os.path.dirname(os.path.join(work, rel)), exist_ok=True)
        np.save(os.path.join(work, rel), arr)


def _diffusion(case, settings: Optional[Dict[str, Any]], path: str):
    """The case's diffusion: kind 'args' through OmniControl's CLI, else a SpacedDiffusion with settings."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    x = case.extra
    if x["kind"] == "args":
        flags = "" if settings is None else x["flags"] or methods.flags(settings)
        d = create_gaussian_diffusion(common.parse(G, path, flags))
    else:
        kw = {k: v for k, v in (settings or {}).items() if v is not None}
        if kw.get("spg_scale"):
            kw.setdefault("spg_kernel", 3)  # SAG's noise: OmniControl's presets' kernel
        spacing, _, eps = x["kind"].partition("-")
        mean, var = gd.ModelMeanType, gd.ModelVarType
        d = SpacedDiffusion(
            use_timesteps=space_timesteps(1000, spacing),
            betas=gd.get_named_beta_schedule("cosine", 1000),
            model_mean_type=mean.EPSILON if eps else mean.START_X,
            model_var_type=var.FIXED_LARGE if eps else var.FIXED_SMALL,
            loss_type=gd.LossType.MSE,
            **kw,
        )
    setattr(d, RUN, x["steps"])
    return d


def _cmdm(cond_mode: str):
    """OmniControl's CMDM, width 16, 2 layers, random weights; logs (timesteps, grad, y) per call, counts ControlNet calls."""
    from model.cmdm import CMDM

    pos = ("", NFEATS, 1, 1, True, "rot6d", True, True)
    kw = dict(latent_dim=16, ff_size=32, num_layers=2, data_rep="hml_vec")
    kw.update(dataset="humanml", clip_version="ViT-B/32", cond_mask_prob=0.1)
    with contextlib.redirect_stdout(io.StringIO()):
        m = CMDM(*pos, cond_mode=cond_mode, **kw)
    g = torch.Generator().manual_seed(MOCK_SEED)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if not name.startswith("clip_model."):
                w = torch.randn(p.shape, generator=g, dtype=torch.float64).float()
                p.copy_(w / (p.shape[-1] if p.dim() > 1 else 16) ** 0.5)
    m.log, m.hint_calls, forward = [], [], type(m).forward

    def logged(x, timesteps, y=None):
        m.log.append((timesteps.detach().clone(), torch.is_grad_enabled(), y))
        return forward(m, x, timesteps, y)

    m.forward = logged
    m.input_hint_block.register_forward_hook(lambda *args: m.hint_calls.append(1))
    m.eval()  # CMDM.train returns None
    return m


def _model(case):
    """(model to sample with, the inner logging model): mock or CMDM, in OmniControl's CFG wrapper if cfg."""
    from model.cfg_sampler import ClassifierFreeSampleModel

    if case.extra["hint"]:
        inner = _cmdm(case.extra["cond_mode"])
    else:
        pred = "eps" if case.extra["kind"].endswith("-eps") else "x0"
        inner = common.LoggingMock(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED)
        inner.cond_mode = "only_text"  # what OmniControl's CFG wrapper accepts
    inner.eval()
    return (ClassifierFreeSampleModel(inner).eval() if case.cfg else inner), inner


def _kwargs(case) -> Dict[str, Any]:
    """model_kwargs as OmniControl's collate builds them: y with mask [B,1,1,T], lengths, text (+ CFG scale, hint [B,T,66]: 0 = no control)."""
    lengths, spatial = case.extra["lengths"], case.extra["cond_mode"] == "only_spatial"
    y = dict(mask=make_mask(lengths, T), lengths=torch.tensor(lengths))
    y["text"] = [""] * len(lengths) if spatial else TEXTS[: len(lengths)]
    if case.cfg:
        y["scale"] = torch.ones(len(lengths)) * CFG
    if not case.extra["hint"]:
        return {"y": y}
    # hint: pelvis trajectories, normalised with the statistics files in WORK (the cwd)
    mean, std = (torch.from_numpy(np.load(STATS[0] % k)) for k in ("Mean", "Std"))
    g = torch.Generator().manual_seed(17)
    hint = torch.zeros(len(lengths), T, 22, 3)
    for b, n in enumerate(lengths):
        path = torch.cumsum(torch.randn(n, 3, generator=g) * 0.05, 0)
        path[:, 1] += 0.9  # pelvis height
        # even samples: dense control (every frame), odd: sparse (every 25th frame)
        frames = torch.arange(n) if b % 2 == 0 else torch.arange(0, n, 25)
        hint[b, frames, 0] = path[frames]
    joints = hint.reshape(len(lengths), T, 66)
    y["hint"] = (joints - mean) / std * (joints != 0).float()  # uncontrolled: 0
    return {"y": y}


def _sample(diffusion, case, seed: int):
    """(p_sample_loop's sample [B,263,1,T] (stopped early: + pred_xstart, [2B,...]), the inner log)."""
    model, inner = _model(case)
    kwargs, guides, n = _kwargs(case), [0], case.extra["steps"]
    shape = (len(case.extra["lengths"]), NFEATS, 1, T)
    kw = dict(clip_denoised=False, model_kwargs=kwargs, progress=False)
    # an instance attribute: the class's guide() runs unchanged inside it
    with common.count_calls(diffusion, ["guide"] if case.extra["hint"] else [], guides):
        torch.manual_seed(seed)
        if n is None:
            out = diffusion.p_sample_loop(model, shape, **kw)
        else:  # the first n steps (islice stops before asking for step n + 1)
            loop = diffusion.p_sample_loop_progressive(model, shape, **kw)
            *_, step = itertools.islice(loop, n)
            loop.close()
            out = torch.cat([step["sample"], step["pred_xstart"]])
    out = out.detach().clone()
    if case.extra["hint"]:
        on = getattr(diffusion, "spg_scale", 0) or hasattr(diffusion, "_spg_adapter")
        run = dict(out=out, guides=guides[0], ran=n or diffusion.num_timesteps)
        RUNS[case.name, bool(on)] = dict(run, ctrl=len(inner.hint_calls), log=inner.log)
    return out, inner.log


def _reference(case, seed: int, spg_on: bool = True) -> torch.Tensor:
    """spg_motion.verify.reference.sample of a mock case with its method on (or SPG off), float64."""
    betas, tmap, kind = ref.betas_for("cosine", 1000), None, case.extra["kind"]
    if kind != "args":
        n = int(kind.split("-")[0][len("ddim") :])
        betas, tmap = ref.respace(betas, range(0, 1000, 1000 // n))
    (model, inner), kwargs = _model(case), _kwargs(case)
    mask = kwargs["y"]["mask"]
    if case.method == "spg":
        s = common.settings_of(case.settings)
        spg = dict(scale=s[0] if spg_on else 0.0, kernel=s[1], start=s[2], stop=s[3])
        kw = dict(spg=dict(spg, dim=-1, mask=mask))
    else:
        kw = methods.reference_methods(case, 1000, mask, 3, encode=inner.encode_text)
    eps = kind.endswith("-eps")
    kw.update(var="large" if eps else "small", pred="eps" if eps else "x0")
    shape = (len(case.extra["lengths"]), NFEATS, 1, T)
    torch.manual_seed(seed)
    return ref.sample(
        model, shape, betas, tmap, model_kwargs=kwargs, original_num_steps=1000, **kw
    )


def _extra(role: str, saved: Dict[str, Any]) -> List[Row]:
    """Base: the adapter's hint runs into saved. Patched: SPG off's float32 drift, the hint rows."""
    hinted = [c for c in CASES if c.extra["hint"]]
    if role == "base":
        for c in hinted:
            saved["adapter", c.name] = dict(RUNS[c.name, True], log=None)
        return []
    c = CASES[0]  # the unpatched run, bit-identical to the patched one (a shared row)
    drift = common.rel_err(saved[c.name]["off"][0], _reference(c, 2000, False))
    check = "SPG off: patched vs reference (%s; float32 drift)" % c.name
    hint = guide = changed = 0.0
    for c in hinted:
        off, on, ad = RUNS[c.name, False], RUNS[c.name, True], saved["adapter", c.name]
        # every call sees the hint and text (CFG: cond, uncond); ControlNet runs in each
        want = _kwargs(c)["y"]
        hint += abs(on["ctrl"] - len(on["log"])) + abs(on["ctrl"] - ad["ctrl"])
        for k, (_, _, y) in enumerate(on["log"]):
            hint_k, text = y.get("hint"), y.get("text")
            ok = torch.is_tensor(hint_k) and torch.equal(hint_k, want["hint"])
            ok = ok and text is not None and list(text) == list(want["text"])
            hint += int(not (ok and bool(y.get("uncond")) == (c.cfg and k % 2 == 1)))
        guide += sum(abs(r["guides"] - on["ran"]) for r in (on, off, ad))
        changed += float(torch.equal(on["out"], off["out"]))
    rows = [
        ("every call (main, weak, CFG uncond) gets hint+text, runs ControlNet", hint),
        ("spatial guide() once per step after SPG (patch, adapter, off)", guide),
        ("SPG on changes the sample", changed),
    ]
    rows = [Row("hint: " + k, len(hinted), err, 0.0) for k, err in rows]
    return [Row(check, 1, drift, LOOP_TOL_1000)] + rows


def _cli_rows(work: str, path: str) -> List[Row]:
    """Flags through OmniControl's parser_util into create_gaussian_diffusion; bad values; absent = off."""
    good = [
        (G, "", (0.0, 5, 0.0, 1.0)),
        (G, SPATIAL + " --cond_mode only_spatial", (0.1, 3, 0.0, 1.0)),
        (G, TEXT.split() + ["--text_prompt", ""], (0.2, 3, 0.0, 1.0)),
        (G, TEXT + " --spg_kernel 5", (0.2, 5, 0.0, 1.0)),
        (G, SPATIAL + " --spg_scale 0", (0.0, 3, 0.0, 1.0)),
        (G, INTERVAL, (0.5, 7, 0.2, 0.6)),
        (E, "", (0.0, 5, 0.0, 1.0)),
        (E, SPATIAL + " --control_joint 0 --density 100", (0.1, 3, 0.0, 1.0)),
        (E, "--spg_scale 0.25 --spg_stop 0.5", (0.25, 5, 0.0, 0.5)),
    ]
    bad = [(p, f, f.split()[0]) for p, fs in BAD.items() for f in fs.split("; ")]
    absent = common.absent_err(os.path.join(work, "train"), common.old_args(path))
    absent = Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0)
    check = "flags parse (generate_args, evaluation_parser) and reach the diffusion"
    spaced = lambda kw: common.spaced_x0(1000, "ddim4", **kw)  # noqa: E731
    return common.spg_cli_rows(check, good, bad, path, 1000, absent, spaced)


def _compare_cli(work: str, path: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through OmniControl's parsers, CMDM's text_embed, reproduce."""
    from spg_motion import compare

    sg = dict(sg_scale=0.3, sg_shift=40)
    good = [
        (G, "--icg_scale 0.5", dict(icg_scale=0.5)),
        (E, "--sg_scale 0.3 --sg_shift 40", sg),
        (E, TEXT + " --spg_noise posterior", dict(spg_noise="posterior")),
        (G, "--sg_preset mdm-a2m", sg),
    ]
    bad = [
        (G, TEXT + " --sg_scale 0.3 --sg_shift 4", "--spg_scale and --sg_scale"),
        (E, "--icg_scale 0.5 --sg_preset mdm-a2m", "--icg_scale and --sg_scale"),
        (G, "--sg_scale 0.3", "--sg_shift"),
        (G, "--icg_scale 0.5 --cond_mode only_spatial", "--icg_scale"),
        (E, "--spg_noise x", "--spg_noise"),
    ]
    case = COMPARE[0]  # bad kwargs: through its 50-step SpacedDiffusion
    make = lambda kw: _diffusion(case, dict(methods.OFF, **kw), path)  # noqa: E731
    parse = lambda parser, flags: common.parse(parser, path, flags)  # noqa: E731
    rows = common.compare_cli_rows(work, path, good, bad, make=make)
    # the patched CMDM reads y['text_embed'] in both branches (own: same bits; random: not)
    (_, inner), y = _model(CASES[3]), _kwargs(CASES[3])["y"]
    x = torch.randn(2, NFEATS, 1, T, generator=torch.Generator().manual_seed(4))
    t, emb = torch.tensor([500, 300]), inner.encode_text(y["text"])
    with torch.no_grad():
        plain, own = inner(x, t, y), inner(x, t, dict(y, text_embed=emb))
        torch.manual_seed(0)
        other = inner(x, t, dict(y, text_embed=compare.random_embedding(emb)))
    err = common.bit_diff(own, plain) + float(torch.equal(other, plain))
    check = "compare: CMDM reads y['text_embed'] (ICG's condition) in both branches"
    rows.append(Row(check, 2, err, 0.0))
    return rows + methods.reproduce_rows("omnicontrol", parse)
