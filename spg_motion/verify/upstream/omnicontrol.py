"""OmniControl child of the upstream harness: OmniControl's own sampler, ControlNet model, CFG wrapper and CLI.

Role ``base`` (the unpatched checkout) samples with SPG off and with the runtime adapter
(``spg_motion.adapters.omnicontrol.enable_spg``) on, and saves the results into WORK. Role ``patched``
samples with the patched code, compares with ``base`` and with the float64
``spg_motion.verify.reference`` sampler, and drives the patched CLI (``utils/parser_util``).

Settings (196 frames, as OmniControl hard-codes; ``p_sample_loop`` with ``clip_denoised=False``
as ``sample/generate.py`` and the evaluation call it):

- no hint: MockDenoiser (x0 or eps, ``[B, 263, 1, 196]``), text condition, with and without
  OmniControl's ``ClassifierFreeSampleModel``; the full 1000-step diffusion that
  ``create_gaussian_diffusion`` builds from an ``args.json`` and the CLI flags, and 1000 -> 50
  respaced ``SpacedDiffusion`` (masked lengths, step interval, eps prediction with fixed large
  variance). These match the reference.
- with a hint: OmniControl's own ``CMDM`` (ControlNet branch + MDM branch, shrunk to width 16,
  2 layers, all weights random so the zero-initialised ControlNet output matters), pelvis
  trajectory hints ``y['hint']`` ``[B, 196, 66]``, and the spatial ``guide()`` after
  ``p_mean_variance`` (autograd through ``recover_from_ric``). There the reference does not
  apply (``guide()`` is not SPG), so: patched off == unpatched, patched on == adapter, and
  every model call (main and weak, conditional and CFG-unconditional) sees the same hint and
  runs the ControlNet branch. ``guide()`` runs 500 gradient steps on each of the last 10
  (spaced) steps, so the 50-step text+hint+CFG run stops after the 40 steps above t = 10, and
  a 4-step run goes down to t = 0.

``GaussianDiffusion.__init__`` loads ``dataset/humanml_spatial_norm/{Mean_raw,Std_raw}.npy``
(66) and ``dataset/HumanML3D/{Mean,Std}.npy`` (263) relative to the working directory: the
child writes deterministic stand-ins into WORK (its cwd). Stand-ins: a deterministic text
encoder for ``clip`` and a skeleton-free ``model.rotation2xyz`` (neither is called by
sampling), scipy when it is not installed (imported, never called); ``np.float`` (removed in
numpy 1.24, used by OmniControl's quaternion module) is restored in this process only.
"""

import contextlib
import io
import os
import sys
import types
from typing import Any, Dict, Iterator, List, Optional, Sequence

import numpy as np
import torch

from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods, stubs

T, NFEATS = 196, 263  # OmniControl: 196 frames, HumanML3D features
# A float32 OmniControl loop vs the float64 reference, max |a - b| / max(1, |b|), after 50 steps
# and after 1000 steps: float32 rounding drifts over the longer run (measured 1.4e-4 with SPG
# off, see the 'SPG off ... reference' row, and 2.7e-4 with SPG on).
LOOP_TOL = 1e-4
LOOP_TOL_1000 = 1e-3
# The same loops run in float64 (see common.float64_sampling): only float64 rounding is left.
F64_TOL = 1e-9
MOCK_SEED = 11
TEXTS = ["a person walks forward", "a person jumps over an obstacle"]
CFG = 2.5  # OmniControl's default --guidance_param
PRESET_TEXT = ["--spg_preset", "omnicontrol-spatial-prompt"]  # scale 0.2, kernel 3
PRESET_SPATIAL = ["--spg_preset", "omnicontrol-spatial"]  # scale 0.1, kernel 3
INTERVAL = ["--spg_scale", "0.5", "--spg_kernel", "7"]
INTERVAL += ["--spg_start", "0.2", "--spg_stop", "0.6"]
SETTINGS = {
    tuple(PRESET_TEXT): (0.2, 3, 0.0, 1.0),
    tuple(PRESET_SPATIAL): (0.1, 3, 0.0, 1.0),
    tuple(INTERVAL): (0.5, 7, 0.2, 0.6),
}

# kind 'args': OmniControl's generate_args + create_gaussian_diffusion (1000 steps, x0, fixed
# small); 'ddimN' / 'ddimN-eps': SpacedDiffusion(space_timesteps(1000, 'ddimN')) built directly
# (eps: epsilon prediction with fixed large variance). model 'mock' or 'cmdm'; steps: how many
# sampling steps to run (None = all, down to t = 0).
CASES = [
    dict(
        name="1000 steps +cfg",
        kind="args",
        model="mock",
        cfg=True,
        lengths=[T],
        flags=PRESET_TEXT,
        tol=LOOP_TOL_1000,
    ),
    dict(
        name="50 steps masked interval",
        kind="ddim50",
        model="mock",
        cfg=False,
        lengths=[T, 120],
        flags=INTERVAL,
    ),
    dict(
        name="50 steps eps-pred",
        kind="ddim50-eps",
        model="mock",
        cfg=True,
        lengths=[150, T],
        flags=PRESET_SPATIAL,
    ),
    dict(
        name="hint+text+cfg 50 steps to t=10",
        kind="ddim50",
        model="cmdm",
        cond_mode="both_text_spatial",
        cfg=True,
        lengths=[T, 150],
        flags=PRESET_TEXT,
        steps=40,
    ),
    dict(
        name="hint only 4 steps to t=0",
        kind="ddim4",
        model="cmdm",
        cond_mode="only_spatial",
        cfg=False,
        lengths=[T],
        flags=PRESET_SPATIAL,
    ),
]
HOST_READ_CASE = 2  # a mock case with the default interval


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """The rows of one role (base saves its samples into WORK and returns no rows)."""
    common.setup(np_float=True)  # OmniControl's quaternion.py uses np.float
    stubs.install(*stubs.missing("scipy"))
    _install_stand_ins()
    _write_stats(work)
    model_path = _write_args_json(work, role)
    return common.by_role(
        role,
        lambda: _base(work, model_path),
        lambda: _patched(tree, work, model_path),
        lambda: methods.rows(_upstream(work, model_path), tree),
    )


# ---------------------------------------------------------------- stand-ins and files


class _TextEncoder(torch.nn.Module):
    """Stand-in for a CLIP model: encode_text(tokens [B, L]) -> [B, 512], deterministic."""

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator()
        g.manual_seed(3)
        table = torch.randn(128, 512, generator=g, dtype=torch.float64) * 0.5
        self.table = torch.nn.Parameter(table.float(), requires_grad=False)

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        w = torch.arange(1, tokens.shape[1] + 1, dtype=torch.float32) / tokens.shape[1]
        return (self.table[tokens % 128] * w[None, :, None]).sum(1)


def _install_stand_ins() -> None:
    """sys.modules entries for clip and model.rotation2xyz (SMPL files), before OmniControl imports them."""
    clip = types.ModuleType("clip")

    def load(version, device="cpu", jit=False):
        return _TextEncoder(), None

    def tokenize(texts, context_length=77, truncate=True):
        rows = [[ord(c) for c in s[:context_length]] for s in texts]
        return torch.tensor([r + [0] * (context_length - len(r)) for r in rows])

    clip.load, clip.tokenize = load, tokenize
    clip.model = types.SimpleNamespace(convert_weights=lambda model: None)
    sys.modules["clip"] = clip

    r2x = types.ModuleType("model.rotation2xyz")

    class Rotation2xyz:
        """Stand-in: sampling never converts to SMPL vertices."""

        def __init__(self, device, dataset="amass"):
            self.smpl_model = torch.nn.Module()

        def __call__(self, *args, **kwargs):
            raise NotImplementedError("stand-in Rotation2xyz")

    r2x.Rotation2xyz = Rotation2xyz
    sys.modules["model.rotation2xyz"] = r2x


def _stats() -> Dict[str, np.ndarray]:
    """Deterministic stand-ins for the four normalisation files (float32, right shapes)."""
    g = np.random.RandomState(5)
    return {
        "dataset/humanml_spatial_norm/Mean_raw.npy": (g.randn(66) * 0.3).astype(
            np.float32
        ),
        "dataset/humanml_spatial_norm/Std_raw.npy": g.uniform(0.2, 1.0, 66).astype(
            np.float32
        ),
        "dataset/HumanML3D/Mean.npy": (g.randn(NFEATS) * 0.1).astype(np.float32),
        "dataset/HumanML3D/Std.npy": g.uniform(0.05, 0.3, NFEATS).astype(np.float32),
    }


def _write_stats(work: str) -> None:
    """Write the stand-ins into WORK (the child's cwd), where GaussianDiffusion looks for them."""
    if os.path.realpath(os.getcwd()) != os.path.realpath(work):
        raise RuntimeError(
            "the child must run with cwd = WORK (%s), not %s" % (work, os.getcwd())
        )
    for rel, arr in _stats().items():
        os.makedirs(os.path.dirname(os.path.join(work, rel)), exist_ok=True)
        np.save(os.path.join(work, rel), arr)


def _write_args_json(work: str, role: str) -> str:
    """args.json of an OmniControl model (its option defaults: cosine, sigma_small); the model path."""
    return common.write_args_json(
        os.path.join(work, "model-" + role), "model_humanml3d.pt"
    )


def _parse(parser: str, model_path: str, flags: Sequence[str]):
    """OmniControl's own parser function (generate_args, evaluation_parser) on these flags."""
    return common.parse(parser, model_path, flags)


# ---------------------------------------------------------------- diffusion, models, inputs


def _spg_kwargs(flags: Sequence[str]) -> Dict[str, Any]:
    if not flags:
        return {}
    s = SETTINGS[tuple(flags)]
    return dict(spg_scale=s[0], spg_kernel=s[1], spg_start=s[2], spg_stop=s[3])


def _diffusion(case: Dict[str, Any], model_path: str, flags: Sequence[str]):
    """The case's diffusion; flags go through OmniControl's CLI (kind 'args') or become spg_* kwargs."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    if case["kind"] == "args":
        return create_gaussian_diffusion(_parse("generate_args", model_path, flags))
    spacing, _, eps = case["kind"].partition("-")
    return SpacedDiffusion(
        use_timesteps=space_timesteps(1000, spacing),
        betas=gd.get_named_beta_schedule("cosine", 1000),
        model_mean_type=gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X,
        model_var_type=(
            gd.ModelVarType.FIXED_LARGE if eps else gd.ModelVarType.FIXED_SMALL
        ),
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
        lambda_vel=0.0,
        lambda_rcxyz=0.0,
        lambda_fc=0.0,
        dataset="humanml",
        **_spg_kwargs(flags),
    )


def _record(module: torch.nn.Module, hint_block: Optional[torch.nn.Module] = None):
    """Log every forward of module as (timesteps, y) (no host read) and count hint_block calls."""
    module.log = []
    module.hint_calls = [0]
    forward = type(module).forward

    def logged(x, timesteps, y=None):
        module.log.append((timesteps.detach().clone(), y))
        return forward(module, x, timesteps, y)

    module.forward = logged
    if hint_block is not None:
        hint_block.register_forward_hook(
            lambda m, i, o: module.hint_calls.__setitem__(0, module.hint_calls[0] + 1)
        )
    return module


def _cmdm(cond_mode: str):
    """OmniControl's CMDM at width 16, 2 layers, every weight random (ControlNet zero-init undone)."""
    from model.cmdm import CMDM

    with contextlib.redirect_stdout(io.StringIO()):
        m = CMDM(
            "",
            NFEATS,
            1,
            1,
            True,
            "rot6d",
            True,
            True,
            latent_dim=16,
            ff_size=32,
            num_layers=2,
            num_heads=4,
            dropout=0.1,
            activation="gelu",
            data_rep="hml_vec",
            dataset="humanml",
            arch="trans_enc",
            clip_version="ViT-B/32",
            cond_mode=cond_mode,
            cond_mask_prob=0.1,
        )
    g = torch.Generator()
    g.manual_seed(MOCK_SEED)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.startswith("clip_model."):
                continue
            fan_in = p.shape[-1] if p.dim() > 1 else 16
            p.copy_(
                torch.randn(p.shape, generator=g, dtype=torch.float64).float()
                / fan_in**0.5
            )
    m.eval()
    return _record(m, m.input_hint_block)


def _model(case: Dict[str, Any]):
    """(model to sample with, the inner logged model): mock or CMDM, in OmniControl's CFG wrapper if cfg."""
    from model.cfg_sampler import ClassifierFreeSampleModel
    from spg_motion.verify.mocks import MockDenoiser

    if case["model"] == "cmdm":
        inner = _cmdm(case["cond_mode"])
    else:
        pred = "eps" if case["kind"].endswith("-eps") else "x0"
        inner = _record(MockDenoiser(NFEATS, pred=pred, layout="bcft", seed=MOCK_SEED))
        inner.cond_mode = "only_text"  # what OmniControl's CFG wrapper accepts
        inner.eval()
    model = ClassifierFreeSampleModel(inner) if case["cfg"] else inner
    model.eval()
    return model, inner


def _hint(lengths: Sequence[int]) -> torch.Tensor:
    """Normalised pelvis-trajectory hints [B, 196, 66] as OmniControl's dataset builds them (0 = no control)."""
    mean, std = (
        _stats()["dataset/humanml_spatial_norm/Mean_raw.npy"],
        _stats()["dataset/humanml_spatial_norm/Std_raw.npy"],
    )
    g = torch.Generator()
    g.manual_seed(17)
    hint = torch.zeros(len(lengths), T, 22, 3)
    for b, n in enumerate(lengths):
        path = torch.cumsum(torch.randn(n, 3, generator=g) * 0.05, 0)
        path[:, 1] += 0.9  # pelvis height
        # even samples: dense control (every frame), odd: sparse (every 25th frame)
        frames = torch.arange(n) if b % 2 == 0 else torch.arange(0, n, 25)
        hint[b, frames, 0] = path[frames]
    joints = hint.reshape(len(lengths), T, 66)
    norm = (joints - torch.from_numpy(mean)) / torch.from_numpy(std)
    return norm * (joints != 0).float()  # uncontrolled joints stay 0, as in the dataset


def _kwargs(case: Dict[str, Any]) -> Dict[str, Any]:
    """model_kwargs as OmniControl's collate builds them: y with mask, lengths, text (+ hint, CFG scale)."""
    from spg_motion.verify.mocks import make_mask

    lengths = case["lengths"]
    y = {
        "mask": make_mask(lengths, T),
        "lengths": torch.tensor(lengths),
        "text": (
            TEXTS[: len(lengths)]
            if case.get("cond_mode") != "only_spatial"
            else [""] * len(lengths)
        ),
    }
    if case["model"] == "cmdm":
        y["hint"] = _hint(lengths)
    if case["cfg"]:
        y["scale"] = torch.ones(len(lengths)) * CFG
    return {"y": y}


def _sample(diffusion, case: Dict[str, Any], seed: int):
    """OmniControl's p_sample_loop (or its progressive loop, stopped after case['steps'] steps) for the case.

    Returns (sample [B, 263, 1, T], pred_xstart of the last step run, inner-model call log,
    ControlNet (hint block) calls, guide() calls, model_kwargs).
    """
    model, inner = _model(case)
    kwargs = _kwargs(case)
    guides = [0]
    # an instance attribute: the class's guide() runs unchanged inside it
    counted = ["guide"] if "hint" in kwargs["y"] else []
    with common.count_calls(diffusion, counted, guides):
        out, xstart = _loop(diffusion, case, model, kwargs, seed)
    calls = [(ts, y) for ts, y in inner.log]
    return (
        out.detach().clone(),
        xstart.detach().clone(),
        calls,
        inner.hint_calls[0],
        guides[0],
        kwargs,
    )


def _loop(diffusion, case: Dict[str, Any], model, kwargs: Dict[str, Any], seed: int):
    """(sample, pred_xstart) of p_sample_loop, or of the progressive loop's step case['steps']."""
    shape = (len(case["lengths"]), NFEATS, 1, T)
    torch.manual_seed(seed)
    if case.get("steps") is None:
        out = diffusion.p_sample_loop(
            model, shape, clip_denoised=False, model_kwargs=kwargs, progress=False
        )
        xstart = out
    else:
        loop = diffusion.p_sample_loop_progressive(
            model, shape, clip_denoised=False, model_kwargs=kwargs, progress=False
        )
        for i, step in enumerate(loop):
            if i + 1 == case["steps"]:
                break
        loop.close()
        out, xstart = step["sample"], step["pred_xstart"]
    return out, xstart


def _steps(calls) -> List[int]:
    """A model's call log as original timesteps (reads them on the host, after sampling)."""
    return [int(ts.reshape(-1)[0]) for ts, _ in calls]


def _hint_err(calls, kwargs, hint_calls: int, cfg: bool) -> int:
    """Calls that did not see the given hint/text/CFG pattern, plus ControlNet calls missing."""
    want = kwargs["y"]
    bad = abs(hint_calls - len(calls))
    for k, (_, y) in enumerate(calls):
        uncond = bool(y.get("uncond", False))
        hint, text = y.get("hint"), y.get("text")
        ok = torch.is_tensor(hint) and torch.equal(hint, want["hint"])
        ok = ok and text is not None and list(text) == list(want["text"])
        ok = ok and uncond == (cfg and k % 2 == 1)  # CFG: (cond, uncond) per model call
        bad += int(not ok)
    return bad


def _host_reads(diffusion, case: Dict[str, Any], seed: int) -> int:
    return common.host_reads(lambda: _sample(diffusion, case, seed))


def _seed(i: int) -> int:
    return 2000 + i


def _summary(run) -> Dict[str, Any]:
    """What role base saves of one run."""
    out, xstart, calls, hint_calls, guides, kwargs = run
    return dict(
        out=out,
        xstart=xstart,
        steps=_steps(calls),
        hint_calls=hint_calls,
        guides=guides,
    )


# ---------------------------------------------------------------- role base


def _base(work: str, model_path: str) -> List[Row]:
    """Unpatched OmniControl: SPG off, and the adapter with SPG on; saved to WORK/omnicontrol_base.pt."""
    from spg_motion.adapters.omnicontrol import enable_spg

    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(CASES):
        off = _sample(_diffusion(case, model_path, []), case, _seed(i))
        d = enable_spg(
            _diffusion(case, model_path, []), *SETTINGS[tuple(case["flags"])]
        )
        on = _sample(d, case, _seed(i))
        saved[case["name"]] = dict(off=_summary(off), adapter=_summary(on))
    case = CASES[HOST_READ_CASE]
    saved["host_reads_off"] = _host_reads(_diffusion(case, model_path, []), case, 0)
    d = enable_spg(_diffusion(case, model_path, []), *SETTINGS[tuple(case["flags"])])
    saved["host_reads_adapter"] = _host_reads(d, case, 0)
    common.save_base(work, "omnicontrol", saved)
    return []


# ---------------------------------------------------------------- role patched


def _reference(case: Dict[str, Any], seed: int, spg_on: bool = True) -> torch.Tensor:
    """spg_motion.verify.reference.sample for the (no-hint) case with SPG on or off (float64)."""
    from spg_motion.verify import reference as ref

    scale, kernel, start, stop = SETTINGS[tuple(case["flags"])]
    base = ref.betas_for("cosine", 1000)
    if case["kind"] == "args":
        betas, tmap = base, None
    else:
        n = int(case["kind"].split("-")[0][len("ddim") :])
        betas, tmap = ref.respace(base, range(0, 1000, 1000 // n))
    eps = case["kind"].endswith("-eps")
    model, _ = _model(case)
    kwargs = _kwargs(case)
    torch.manual_seed(seed)
    return ref.sample(
        model,
        (len(case["lengths"]), NFEATS, 1, T),
        betas,
        tmap,
        method="ddpm",
        var="large" if eps else "small",
        pred="eps" if eps else "x0",
        model_kwargs=kwargs,
        spg=dict(
            scale=scale if spg_on else 0.0,
            kernel=kernel,
            start=start,
            stop=stop,
            dim=-1,
            mask=kwargs["y"]["mask"],
        ),
    )


def _expected_steps(case: Dict[str, Any], diffusion, spg_on: bool) -> Dict[int, int]:
    """Inner-model calls per original timestep: 1 (2 with CFG) per step, twice that on guided steps."""
    _, _, start, stop = SETTINGS[tuple(case["flags"])]
    k = 2 if case["cfg"] else 1
    return common.expected_calls(diffusion, start, stop, k, spg_on, case.get("steps"))


def _patched(tree: str, work: str, model_path: str) -> List[Row]:
    """Compare the patched OmniControl with the unpatched run, the adapter and the reference; check the CLI."""
    import spg_core

    import diffusion.gaussian_diffusion as gd

    base = common.load_base(work, "omnicontrol")
    rows = [common.vendored_row(tree, spg_core, gd)]
    hinted = [c for c in CASES if c["model"] == "cmdm"]
    off_diff = off_calls = on_calls = adapter_diff = adapter_calls = 0.0
    ref_err = {LOOP_TOL: 0.0, LOOP_TOL_1000: 0.0}
    adapter_ref = dict(ref_err)
    ref_names = {LOOP_TOL: [], LOOP_TOL_1000: []}  # type: Dict[float, List[str]]
    drift = f64 = 0.0
    hint_err = guide_err = 0
    changed = 0
    for i, case in enumerate(CASES):
        got = base[case["name"]]
        d_off = _diffusion(case, model_path, [])
        off = _summary(_sample(d_off, case, _seed(i)))
        for key in ("out", "xstart"):
            off_diff = max(off_diff, common.bit_diff(off[key], got["off"][key]))
        off_calls += abs(len(off["steps"]) - len(got["off"]["steps"]))
        off_calls += common.calls_err(off["steps"], _expected_steps(case, d_off, False))

        d_on = _diffusion(case, model_path, case["flags"])
        run = _sample(d_on, case, _seed(i))
        on = _summary(run)
        on_calls += common.calls_err(on["steps"], _expected_steps(case, d_on, True))
        for key in ("out", "xstart"):
            adapter_diff = max(
                adapter_diff, common.bit_diff(on[key], got["adapter"][key])
            )
        adapter_calls += abs(len(on["steps"]) - len(got["adapter"]["steps"]))
        adapter_calls += abs(on["hint_calls"] - got["adapter"]["hint_calls"])
        if case["model"] == "cmdm":
            hint_err += _hint_err(run[2], run[5], run[3], case["cfg"])
            ran = case.get("steps") or d_on.num_timesteps
            guide_err += abs(on["guides"] - ran) + abs(off["guides"] - ran)
            guide_err += abs(got["adapter"]["guides"] - ran)
            changed += int(torch.equal(on["out"], off["out"]))
        else:
            tol = case.get("tol", LOOP_TOL)
            ref = _reference(case, _seed(i))
            ref_err[tol] = max(ref_err[tol], common.rel_err(on["out"], ref))
            adapter_ref[tol] = max(
                adapter_ref[tol], common.rel_err(got["adapter"]["out"], ref)
            )
            ref_names[tol].append(case["name"])
            with common.float64_sampling():
                on64 = _sample(d_on, case, _seed(i))[0]
            f64 = max(f64, common.rel_err(on64, ref))
            if tol == LOOP_TOL_1000:
                drift = max(
                    drift, common.rel_err(off["out"], _reference(case, _seed(i), False))
                )

    n = len(CASES)
    ref_rows = [
        Row(
            "SPG on, no hint: patched loop run in float64 vs reference (all %d)"
            % len(ref_names[LOOP_TOL_1000] + ref_names[LOOP_TOL]),
            len(ref_names[LOOP_TOL_1000] + ref_names[LOOP_TOL]),
            f64,
            F64_TOL,
        )
    ]
    for tol in (LOOP_TOL, LOOP_TOL_1000):
        names = ", ".join(ref_names[tol])
        ref_rows.append(
            Row(
                "SPG on, no hint: patched vs reference (%s)" % names,
                len(ref_names[tol]),
                ref_err[tol],
                tol,
            )
        )
        ref_rows.append(
            Row(
                "adapter on unpatched vs reference (%s)" % names,
                len(ref_names[tol]),
                adapter_ref[tol],
                tol,
            )
        )
    ref_rows.append(
        Row(
            "SPG off: patched vs reference (%s; float32 drift)"
            % ", ".join(ref_names[LOOP_TOL_1000]),
            len(ref_names[LOOP_TOL_1000]),
            drift,
            LOOP_TOL_1000,
        )
    )
    rows += [
        Row(
            "SPG off: patched p_sample_loop bit-identical to unpatched",
            n,
            off_diff,
            0.0,
        ),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    rows += ref_rows
    rows += [
        Row(
            "SPG on: +1 model call per guided step (CFG: +2), 0 unguided",
            n,
            on_calls,
            0.0,
        ),
        Row(
            "adapter on unpatched == patched, with and without hint (bit-identical)",
            n,
            adapter_diff,
            0.0,
        ),
        Row(
            "adapter on unpatched: same model and ControlNet calls as patched",
            n,
            adapter_calls,
            0.0,
        ),
        Row(
            "hint: every call (main, weak, CFG uncond) gets hint+text, runs ControlNet",
            len(hinted),
            hint_err,
            0.0,
        ),
        Row(
            "hint: spatial guide() once per step after SPG (patch, adapter, off)",
            len(hinted),
            guide_err,
            0.0,
        ),
        Row("hint: SPG on changes the sample", len(hinted), changed, 0.0),
        _host_read_row(base, model_path),
    ]
    rows += _cli_rows(work, model_path)
    return rows


def _host_read_row(base: Dict[str, Any], model_path: str) -> Row:
    """Host reads of tensors in one loop: patched with SPG on at the default interval == unpatched."""
    case = CASES[HOST_READ_CASE]
    reads = _host_reads(_diffusion(case, model_path, case["flags"]), case, 0)
    return common.host_read_row(reads, base)


# ---------------------------------------------------------------- CLI


def _cli_rows(work: str, model_path: str) -> List[Row]:
    """Flags through OmniControl's parser_util into create_gaussian_diffusion; bad values; absent = off."""
    good = [
        ("generate_args", [], (0.0, 5, 0.0, 1.0)),
        (
            "generate_args",
            PRESET_SPATIAL + ["--cond_mode", "only_spatial"],
            (0.1, 3, 0.0, 1.0),
        ),
        ("generate_args", PRESET_TEXT + ["--text_prompt", ""], (0.2, 3, 0.0, 1.0)),
        ("generate_args", PRESET_TEXT + ["--spg_kernel", "5"], (0.2, 5, 0.0, 1.0)),
        ("generate_args", PRESET_SPATIAL + ["--spg_scale", "0"], (0.0, 3, 0.0, 1.0)),
        ("generate_args", INTERVAL, (0.5, 7, 0.2, 0.6)),
        ("evaluation_parser", [], (0.0, 5, 0.0, 1.0)),
        (
            "evaluation_parser",
            PRESET_SPATIAL + ["--control_joint", "0", "--density", "100"],
            (0.1, 3, 0.0, 1.0),
        ),
        (
            "evaluation_parser",
            ["--spg_scale", "0.25", "--spg_stop", "0.5"],
            (0.25, 5, 0.0, 0.5),
        ),
    ]
    bad_good = common.good_flags_err(good, model_path, 1000)

    bad = [
        ("generate_args", ["--spg_kernel", "4"], "--spg_kernel"),
        ("generate_args", ["--spg_stop", "-0.5"], "--spg_stop"),
        (
            "evaluation_parser",
            ["--spg_start", "0.8", "--spg_stop", "0.3"],
            "--spg_start",
        ),
        ("generate_args", ["--spg_scale", "nan"], "--spg_scale"),
        ("evaluation_parser", ["--spg_kernel", "0"], "--spg_kernel"),
        ("evaluation_parser", ["--spg_kernel", "4.5"], "--spg_kernel"),
        ("generate_args", ["--spg_preset", "mdm-humanml3d"], "--spg_preset"),
    ]
    bad_err = common.bad_flags_err(bad, model_path)

    # Absent settings: training args, an old args.json loaded as a namespace.
    absent = common.absent_err(os.path.join(work, "train"), common.old_args(model_path))

    # Bad keyword arguments of the patched GaussianDiffusion name the argument.
    kw_err = common.value_error_err(
        lambda kw: common.spaced_x0(1000, "ddim4", **kw),
        [
            (dict(spg_kernel=4), "spg_kernel"),
            (dict(spg_stop=1.5), "spg_stop"),
            (dict(spg_scale=float("inf")), "spg_scale"),
            (dict(spg_start=0.7, spg_stop=0.2), "spg_start"),
        ],
    )
    return [
        Row(
            "flags parse (generate_args, evaluation_parser) and reach the diffusion",
            len(good),
            bad_good,
            0.0,
        ),
        Row("bad SPG flags: parser error naming the flag", len(bad), bad_err, 0.0),
        Row("absent SPG args (train args, old args.json): off", 2, absent, 0.0),
        Row("bad spg_* kwargs: ValueError naming the argument", 4, kw_err, 0.0),
    ]


# ---------------------------------------------------------------- role compare (ICG, SG, SAG's noise)


def _ccase(name, method, settings, **kw) -> methods.Case:
    """A compare case on the mock (the reference runs it); extra: this harness's case keys."""
    extra = dict(
        dict(name=name, model="mock", cfg=False, lengths=[T, 120], flags=[]), **kw
    )
    return methods.Case(name, method, settings, cfg=extra["cfg"], extra=extra)


COMPARE = [
    _ccase("icg 50 steps masked", "icg", dict(icg_scale=0.5), kind="ddim50"),
    _ccase("icg 50 steps +cfg", "icg", dict(icg_scale=0.5), kind="ddim50", cfg=True),
    _ccase(
        "sg 1000 steps (dt 40)",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        kind="args",
        lengths=[T],
    ),
    _ccase(
        "sg 50 steps eps +cfg",
        "sg",
        dict(sg_scale=0.3, sg_shift=20),
        kind="ddim50-eps",
        cfg=True,
    ),
    _ccase(
        "spg posterior 50 steps +cfg",
        "spg_posterior",
        dict(spg_scale=0.2, spg_noise="posterior"),
        kind="ddim50",
        cfg=True,
    ),
]


def _cdiffusion(case: methods.Case, settings, model_path: str):
    """The compare tree's diffusion: OmniControl's CLI for kind 'args', else SpacedDiffusion kwargs."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps
    from utils.model_util import create_gaussian_diffusion

    c, settings = case.extra, dict(settings or {})
    if c["kind"] == "args":
        flags = []
        if settings.get("sg_scale"):
            flags += [
                "--sg_scale",
                repr(settings["sg_scale"]),
                "--sg_shift",
                str(settings["sg_shift"]),
            ]
        if settings.get("icg_scale"):
            flags += ["--icg_scale", repr(settings["icg_scale"])]
        return create_gaussian_diffusion(_parse("generate_args", model_path, flags))
    kw = {k: v for k, v in settings.items() if v is not None}
    if kw.get("spg_scale"):
        kw["spg_kernel"] = 3
    spacing, _, eps = c["kind"].partition("-")
    return SpacedDiffusion(
        use_timesteps=space_timesteps(1000, spacing),
        betas=gd.get_named_beta_schedule("cosine", 1000),
        model_mean_type=gd.ModelMeanType.EPSILON if eps else gd.ModelMeanType.START_X,
        model_var_type=(
            gd.ModelVarType.FIXED_LARGE if eps else gd.ModelVarType.FIXED_SMALL
        ),
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
        lambda_vel=0.0,
        lambda_rcxyz=0.0,
        lambda_fc=0.0,
        dataset="humanml",
        **kw,
    )


def _creference(case: methods.Case, seed: int) -> torch.Tensor:
    """spg_motion.verify.reference.sample with the case's method (float64, no hint)."""
    from spg_motion.verify import reference as ref

    c = case.extra
    base = ref.betas_for("cosine", 1000)
    if c["kind"] == "args":
        betas, tmap = base, None
    else:
        n = int(c["kind"].split("-")[0][len("ddim") :])
        betas, tmap = ref.respace(base, range(0, 1000, 1000 // n))
    eps = c["kind"].endswith("-eps")
    model, inner = _model(c)
    kwargs = _kwargs(c)
    kw = methods.reference_methods(
        case, 1000, kwargs["y"]["mask"], 3, encode=inner.encode_text
    )
    torch.manual_seed(seed)
    return ref.sample(
        model,
        (len(c["lengths"]), NFEATS, 1, T),
        betas,
        tmap,
        method="ddpm",
        var="large" if eps else "small",
        pred="eps" if eps else "x0",
        model_kwargs=kwargs,
        original_num_steps=1000,
        **kw,
    )


def _cmdm_text_embed_row() -> Row:
    """The patched CMDM reads y['text_embed'] in both branches: the text's own embedding gives the
    text's bits, a random one changes the output (ICG's weak call reaches the network).
    """
    from spg_motion import compare

    case = dict(CASES[3])
    model, inner = _model(case)
    kw = _kwargs(case)
    x = torch.randn(
        len(case["lengths"]), NFEATS, 1, T, generator=torch.Generator().manual_seed(4)
    )
    t = torch.tensor([500, 300])
    with torch.no_grad():
        plain = inner(x, t, kw["y"])
        own = inner(x, t, dict(kw["y"], text_embed=inner.encode_text(kw["y"]["text"])))
        torch.manual_seed(0)
        emb = compare.random_embedding(inner.encode_text(kw["y"]["text"]))
        other = inner(x, t, dict(kw["y"], text_embed=emb))
    err = common.bit_diff(own, plain) + float(torch.equal(other, plain))
    return Row(
        "compare: CMDM reads y['text_embed'] (ICG's condition) in both branches",
        2,
        err,
        0.0,
    )


def _upstream(work: str, model_path: str) -> methods.Upstream:
    """OmniControl for the shared compare rows (mock cases; the CMDM's text_embed path in its own row)."""
    base = common.load_base(work, "omnicontrol")

    def sample(d, case, seed):
        out, _, calls, _, _, _ = _sample(d, case.extra, seed)
        return out, [(t, False) for t in _steps(calls)]

    def off_runs():
        out = []
        for i, case in enumerate(CASES):
            run = _summary(_sample(_diffusion(case, model_path, []), case, _seed(i)))
            out.append((case["name"], run["out"], [(t, False) for t in run["steps"]]))
        return out

    def cli():
        rows = _compare_cli(work, model_path) + [_cmdm_text_embed_row()]
        parse = lambda parser, flags: _parse(parser, model_path, flags)  # noqa: E731
        return rows + methods.reproduce_rows("omnicontrol", parse)

    return methods.Upstream(
        name="omnicontrol",
        cases=COMPARE,
        diffusion=lambda case, settings: _cdiffusion(case, settings, model_path),
        sample=sample,
        reference=_creference,
        float64=common.float64_sampling,
        calls_per_step=lambda case: 2 if case.cfg else 1,
        steps=lambda d: (d.timestep_map[::-1], d.original_num_steps),
        f32_tol=LOOP_TOL_1000,
        off_runs=off_runs,
        base_off={
            c["name"]: (
                base[c["name"]]["off"]["out"],
                [(t, False) for t in base[c["name"]]["off"]["steps"]],
            )
            for c in CASES
        },
        cli=cli,
    )


def _compare_cli(work: str, model_path: str) -> List[Row]:
    """ICG / SG / SAG's-noise flags through OmniControl's parsers (generate, evaluation)."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    good = [
        ("generate_args", ["--icg_scale", "0.5"], dict(icg_scale=0.5)),
        (
            "evaluation_parser",
            ["--sg_scale", "0.3", "--sg_shift", "40"],
            dict(sg_scale=0.3, sg_shift=40),
        ),
        (
            "evaluation_parser",
            PRESET_TEXT + ["--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
        ("generate_args", ["--sg_preset", "mdm-a2m"], dict(sg_scale=0.3, sg_shift=40)),
    ]
    bad = [
        (
            "generate_args",
            PRESET_TEXT + ["--sg_scale", "0.3", "--sg_shift", "4"],
            "--spg_scale and --sg_scale",
        ),
        (
            "evaluation_parser",
            ["--icg_scale", "0.5", "--sg_preset", "mdm-a2m"],
            "--icg_scale and --sg_scale",
        ),
        ("generate_args", ["--sg_scale", "0.3"], "--sg_shift"),
        (
            "generate_args",
            ["--icg_scale", "0.5", "--cond_mode", "only_spatial"],
            "--icg_scale",
        ),
        ("evaluation_parser", ["--spg_noise", "x"], "--spg_noise"),
    ]
    with common.argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        train = parser_util.train_args()

    def kwargs(kw):
        case = methods.Case("k", "icg", {}, extra=dict(kind="ddim50"))
        return _cdiffusion(case, dict(methods.OFF, **kw), model_path)

    return methods.cli_rows(
        good,
        bad,
        lambda parser, flags: _parse(parser, model_path, flags),
        create_gaussian_diffusion,
        [train, common.old_args(model_path)],
        kwargs,
    )
