"""MotionCLR checks of the upstream harness: ``child(role, tree, work)`` yields verify-table rows.

MotionCLR samples in ``DiffusePipeline.generate_batch`` (``models/gaussian_diffusion.py``) with
diffusers schedulers; ``generate()`` calls ``torch.cuda.synchronize()``, so the checks drive
``generate_batch`` directly, on CPU. The one file is loaded by path (no ``models/__init__``, so no
clip); the pipeline reads ``config/diffuser_params.yaml`` from the working directory, which is
WORK (the file is copied there from TREE). Denoisers: a MotionCLR-shaped wrapper of
``spg_motion.verify.mocks.MockDenoiser`` (``[B, T, C]``, one batched call for CFG), and the real
``models/unet.py`` network in a tiny configuration with random weights (clip stubbed, the text
encoder replaced by a fixed embedding), which also carries the attention-editing counters.

Role ``base`` (unpatched tree): SPG off runs and the adapter (``spg_motion/adapters/motionclr.py``) with SPG
on, saved to WORK; adapter rows of the attention-counter checks. Role ``patched``: the patch off
(bit-identical, same calls), on against the reference (generate_batch's loop written out, the
guided prediction from ``spg_motion.verify.reference`` in float64, stepped by the same diffusers
scheduler), adapter = patch, fp16, the attention counters and the CLI flags.

Errors marked "(rel.)" are max |x - x_ref| / max(1, max |x_ref|) over the final samples (the
samples reach |x| ~ 15); bit-identity rows and call counts have tolerance 0. The attention
checks use the real network in edit mode (manipulation and time shift on, vis_attn on) over
12 steps, so they cross forward_with_cfg's reset of the counters every 10 calls.
"""

import argparse
import math
import os
import shutil
import sys
import types
import zlib
from typing import Any, Dict, Iterator, List, Tuple

import torch
import torch.nn as nn

from spg_motion.verify import mocks, reference
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods, stubs

SCHEDULERS = ("ddpm", "ddim", "dpmsolver")
SCHEDULER_NAMES = {
    "ddpm": "DDPM",
    "ddim": "DDIM",
    "dpmsolver": "DPM-Solver++ (upstream default: SDE, Karras sigmas)",
}
PREDICTIONS = ("sample", "epsilon", "v_prediction")
STEPS = 10  # MotionCLR's default --num_inference_steps
FEATS = 12
CAPTIONS = ["a person walks forward", "someone jumps twice", "a man waves his hand"]
LENS = (40, 29, 17)  # T = 40; the shorter two rows have padding frames
SPG_ON = dict(scale=0.5, kernel=5, start=0.0, stop=1.0)
SPG_INTERVAL = dict(scale=0.3, kernel=9, start=0.2, stop=0.7)
TOL_F32 = 1e-4  # float32 model and scheduler, float64 reference guidance, 10 steps
TOL_NET = 1e-3  # the real network (attention, group norms) in float32, 10 steps
TOL_F16 = 5e-2  # float16 model, sample and scheduler (the upstream default)
# (scheduler, CFG) runs of the real network; (scheduler, prediction) runs in float16 with CFG
REAL = (("dpmsolver", True), ("ddim", False))
FP16 = (("dpmsolver", "sample"), ("ddim", "epsilon"), ("ddpm", "v_prediction"))


# ----------------------------------------------------------------------------- loading


def _gaussian_diffusion(tree: str, work: str):
    """models/gaussian_diffusion.py of tree, loaded by path (needs diffusers, yaml, tqdm only)."""
    cfg = os.path.join(work, "config")
    os.makedirs(cfg, exist_ok=True)
    shutil.copy(os.path.join(tree, "config", "diffuser_params.yaml"), cfg)
    os.chdir(work)  # DiffusePipeline opens config/diffuser_params.yaml relative to cwd
    path = os.path.join(tree, "models", "gaussian_diffusion.py")
    return common.load_by_path("motionclr_gaussian_diffusion", path)


def _unet(tree: str):
    """models/unet.py of tree, loaded by path as sys.modules['models.unet'] (clip stubbed)."""
    if "models.unet" in sys.modules:
        return sys.modules["models.unet"]
    stubs.install("clip", *stubs.missing("matplotlib"))
    path = os.path.join(tree, "models", "unet.py")
    return common.load_by_path("models.unet", path, register=True)


def _namespace(d: Any) -> Any:
    """A yaml mapping as nested attribute namespaces (the edit_config MotionCLR reads)."""
    if isinstance(d, dict):
        return types.SimpleNamespace(**{k: _namespace(v) for k, v in d.items()})
    return d


# ----------------------------------------------------------------------------- models


class MockCLR(nn.Module):
    """MotionCLR-shaped mock: forward(x [B, T, C], t [B], enc_text) and forward_with_cfg (one batched call).

    Its clean prediction is spg_motion.verify.mocks.MockDenoiser's; for epsilon and v_prediction it returns
    the noise or velocity that this prediction implies at x_t under MotionCLR's training schedule
    (linear, 1000 steps), so every prediction type stays on a sensible trajectory.
    """

    def __init__(self, pred: str, cfg: bool, seed: int = 0) -> None:
        super().__init__()
        self.net = mocks.MockDenoiser(FEATS, pred="x0", layout="btc", seed=seed)
        self.pred = pred
        self.input_feats = FEATS
        self.cond_mask_prob = 0.1 if cfg else 0.0
        abar, run = [], 1.0
        for b in reference.betas_for("linear", 1000):
            run *= 1.0 - float(b)
            abar.append(run)
        self.abar = torch.tensor(abar, dtype=torch.float64)

    def _net(self, x, timesteps, y):
        """The prediction of self.pred type, in x's dtype."""
        x0 = self.net(x, timesteps, y)
        if self.pred == "sample":
            return x0
        ab = self.abar[timesteps.long().cpu()].view(-1, 1, 1)
        a, s, xd = ab.sqrt(), (1 - ab).sqrt(), x.double()
        eps = (xd - a * x0.double()) / s
        out = eps if self.pred == "epsilon" else a * eps - s * x0.double()
        return out.to(x.dtype)

    @property
    def calls(self) -> int:
        return self.net.calls

    def encode_text(self, raw_text, device) -> torch.Tensor:
        """Deterministic text code [B, cond_dim] per caption (CRC32-seeded)."""
        rows = []
        for s in raw_text:
            g = torch.Generator()
            g.manual_seed(zlib.crc32(s.encode("utf-8")))
            rows.append(torch.randn(self.net.cond_dim, generator=g))
        return torch.stack(rows).to(device)

    def forward(self, x, timesteps, text=None, uncond=False, enc_text=None):
        y = {"uncond": True} if uncond else {"cond": enc_text}
        return self._net(x, timesteps, y)

    def forward_with_cfg(self, x, timesteps, text=None, enc_text=None, cfg_scale=2.5):
        zero = torch.zeros_like(enc_text)
        out = self._net(
            torch.cat([x, x]),
            torch.cat([timesteps, timesteps]),
            {"cond": torch.cat([enc_text, zero])},
        )
        out_cond, out_uncond = torch.split(out, len(out) // 2, dim=0)
        return out_uncond + (cfg_scale * (out_cond - out_uncond))


def _real_net(tree: str, cfg: bool, edit: bool):
    """The real MotionCLR network of models/unet.py, tiny, random weights (seeded), eval mode."""
    import yaml  # MotionCLR's dependency (imported here: the unit tests need no yaml)

    unet = _unet(tree)
    name = "edit.yaml" if edit else "noedit.yaml"
    with open(os.path.join(tree, "options", name)) as f:
        config = yaml.safe_load(f)
    if edit:  # editing features whose steps are counted with SELF_ATTN / MONITOR_ATTN
        config["manipulation"]["use"] = True
        config["time_shift"]["use"] = True
    text_dim = 16

    class TinyMotionCLR(unet.MotionCLR):
        """MotionCLR with a fixed text embedding instead of clip (not under test)."""

        def load_and_freeze_clip(self, clip_version):
            return None

        def encode_text(self, raw_text, device):
            rows = []
            for s in raw_text:
                g = torch.Generator()
                g.manual_seed(zlib.crc32(s.encode("utf-8")))
                rows.append(torch.randn(8, text_dim, generator=g))
            return torch.stack(rows).to(device)

    state = torch.random.get_rng_state()
    torch.manual_seed(1234)
    model = TinyMotionCLR(
        input_feats=8,
        base_dim=64,
        dim_mults=(1, 2),
        time_dim=16,
        latent_dim=16,
        text_latent_dim=text_dim,
        text_ff_size=32,
        num_text_layers=1,
        zero=False,
        dropout=0.1,
        no_eff=True,
        self_attention=True,
        cond_mask_prob=0.1 if cfg else 0.0,
        edit_config=_namespace(config),
        out_path=None,
    )
    torch.random.set_rng_state(state)
    return model.eval()


# ----------------------------------------------------------------------------- running


def _pipeline(gd, model, scheduler: str, pred: str, dtype=torch.float32, **opt):
    """DiffusePipeline(opt, model, scheduler, STEPS, cpu, dtype); opt gets MotionCLR's training keys plus opt."""
    o = argparse.Namespace(
        diffusion_steps=1000, beta_schedule="linear", prediction_type=pred, **opt
    )
    return gd.DiffusePipeline(
        opt=o,
        model=model,
        diffuser_name=scheduler,
        num_inference_steps=STEPS,
        device=torch.device("cpu"),
        torch_dtype=dtype,
    )


def _lens(lens=LENS) -> torch.Tensor:
    return torch.LongTensor(list(lens))


def _generate(pipe, seed: int, lens=LENS) -> Tuple[torch.Tensor, int]:
    """(generate_batch output, model calls) for CAPTIONS[:len(lens)] from seed."""
    calls = _calls(pipe.model)
    torch.manual_seed(seed)
    out = pipe.generate_batch(CAPTIONS[: len(lens)], _lens(lens))
    return out.detach().clone(), _calls(pipe.model) - calls


def _calls(model) -> int:
    return getattr(model, "calls", 0)


def _x0(kind: str, x_t, out, ab: float) -> torch.Tensor:
    """Clean sample in float64 from a model output at x_t (x_t = sqrt(ab) x0 + sqrt(1-ab) eps, v = sqrt(ab) eps - sqrt(1-ab) x0)."""
    x_t, out = x_t.double(), out.double()
    if kind == "sample":
        return out
    if kind == "epsilon":
        return (x_t - math.sqrt(1.0 - ab) * out) / math.sqrt(ab)
    # v: x0 = sqrt(ab) x_t - sqrt(1 - ab) v
    return math.sqrt(ab) * x_t - math.sqrt(1.0 - ab) * out


def _output(kind: str, x_t, x0, ab: float) -> torch.Tensor:
    """The model output (float64) that means clean sample x0 at x_t."""
    x_t, x0 = x_t.double(), x0.double()
    if kind == "sample":
        return x0
    eps = (x_t - math.sqrt(ab) * x0) / math.sqrt(1.0 - ab)
    if kind == "epsilon":
        return eps
    return math.sqrt(ab) * eps - math.sqrt(1.0 - ab) * x0


def _reference(pipe, seed: int, spg: Dict[str, Any], lens=LENS) -> torch.Tensor:
    """generate_batch written out: SPG's guided prediction from spg_motion.verify.reference (float64), stepped by pipe.scheduler."""
    model, sched, dtype = pipe.model, pipe.scheduler, pipe.torch_dtype
    kind = sched.config.prediction_type
    B, T = len(lens), max(lens)
    caption = CAPTIONS[:B]
    torch.manual_seed(seed)
    sample = torch.randn((B, T, model.input_feats), dtype=dtype)
    sched.set_timesteps(STEPS, torch.device("cpu"))
    enc = model.encode_text(caption, torch.device("cpu"))
    call = model.forward_with_cfg if model.cond_mask_prob > 0 else model
    mask = mocks.make_mask_btc(list(lens), T)
    n = len(sched.timesteps)
    for i, t0 in enumerate(sched.timesteps):
        t = torch.full((B,), int(t0), dtype=torch.long)
        with torch.no_grad():
            predict = call(sample, t, enc_text=enc)
        if spg["scale"] != 0 and reference.guided_step(i, n, spg["start"], spg["stop"]):
            ab = float(sched.alphas_cumprod[int(t0)])  # the hook's noise level

            def denoise(x):
                xin = x.to(dtype)  # the model sees the sample's dtype
                with torch.no_grad():
                    return _x0(kind, xin, call(xin, t, enc_text=enc), ab)

            x0_hat = _x0(kind, sample, predict, ab)
            noise = None  # fresh; 'posterior': SAG's deterministic noise (the ablation)
            if spg.get("noise") == "posterior":
                noise = reference.posterior_noise(sample, x0_hat, ab)
            x0 = reference.spg(
                denoise,
                x0_hat,
                ab,
                spg["scale"],
                spg["kernel"],
                dim=1,
                mask=mask,
                noise=noise,
            )
            predict = _output(kind, sample, x0, ab).to(dtype)
        sample = sched.step(predict, t0, sample).prev_sample
    return sample


def _expected_calls(spg: Dict[str, Any]) -> int:
    """Model calls of one generate_batch with SPG: one per step plus one per guided step."""
    return STEPS + sum(
        reference.guided_step(i, STEPS, spg["start"], spg["stop"]) for i in range(STEPS)
    )


def _err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| in float64 (inf on a shape mismatch, nan propagates)."""
    if tuple(a.shape) != tuple(b.shape):
        return math.inf
    return float((a.double() - b.double()).abs().max())


def _rel(a: torch.Tensor, ref: torch.Tensor) -> float:
    """max |a - ref| / max(1, max |ref|): the error relative to the sample's scale."""
    return _err(a, ref) / max(1.0, float(ref.double().abs().max()))


def _grid() -> Iterator[Tuple[str, str, bool]]:
    for s in SCHEDULERS:
        for p in PREDICTIONS:
            for cfg in (False, True):
                yield s, p, cfg


def _key(*parts) -> str:
    return "/".join(str(p) for p in parts)


def _seed(key: str) -> int:
    return zlib.crc32(key.encode("utf-8")) % 100000


# ----------------------------------------------------------------------------- attention counters


def _counter_trace(pipe, unet, seed: int, steps: int) -> Dict[str, list]:
    """Run generate_batch (real net, edit mode, vis_attn on) and record what the editing code sees.

    Per attention call: the counters len(SELF_ATTN), len(MONITOR_ATTN) and the id of the call's
    entry (the last list). Per step, before scheduler.step: the lengths of the counters and of
    their entries, and whether the last entries are the main call's. Every attention map drawn.
    """
    model = pipe.model
    unet.SELF_ATTN, unet.MONITOR_ATTN = [], []
    trace = dict(after=[], seen=[], drawn=[])
    names = ("SELF_ATTN", "MONITOR_ATTN")

    def last(name):
        calls = getattr(unet, name)
        return id(calls[-1]) if calls else None

    def seen(name):
        def hook(module, inputs):
            trace["seen"].append((name, len(getattr(unet, name)), last(name)))

        return hook

    def draw(att, out_path, step, layer, shape, type_="self", lines=True):
        trace["drawn"].append((step, layer, shape, type_))

    sa = [m for m in model.modules() if isinstance(m, unet.SelfAttention)][0]
    ca = [m for m in model.modules() if isinstance(m, unet.CrossAttention)][0]
    hooks = [
        sa.register_forward_pre_hook(seen("SELF_ATTN")),
        ca.register_forward_pre_hook(seen("MONITOR_ATTN")),
    ]
    step = pipe.scheduler.step

    def traced_step(*args, **kwargs):
        lens = tuple(tuple(len(c) for c in getattr(unet, n)) for n in names)
        trace["after"].append((lens, tuple(last(n) for n in names)))
        return step(*args, **kwargs)

    vis, model.vis_attn, unet_vis = model.vis_attn, True, unet.vis_attn
    unet.vis_attn = draw
    pipe.scheduler.step = traced_step
    pipe.num_inference_steps = steps
    stdout = sys.stdout
    sys.stdout = open(os.devnull, "w")  # forward_with_cfg prints with vis_attn on
    try:
        torch.manual_seed(seed)
        pipe.generate_batch(CAPTIONS[:2], _lens((24, 24)))
    finally:
        sys.stdout.close()
        sys.stdout = stdout
        del pipe.scheduler.step
        unet.vis_attn, model.vis_attn = unet_vis, vis
        for h in hooks:
            h.remove()
    return trace


def _counter_rows(off: Dict[str, list], on: Dict[str, list], label: str) -> List[Row]:
    """Rows comparing a trace with SPG on at every step (calls: main, weak, main, ...) to one with SPG off."""
    n = len(off["after"])
    rows = []
    # 1. the counters (and their entries' lengths) before every scheduler.step
    lens = sum(a[0] != b[0] for a, b in zip(off["after"], on["after"]))
    rows.append(
        Row(
            "attention counters after every step: SPG on = off %s" % label,
            n,
            float(lens + abs(n - len(on["after"]))),
            0.0,
        )
    )
    # 2. ... and their last entries are the main call's, as with SPG off
    bad = abs(n - len(on["after"]))
    for j, name in enumerate(("SELF_ATTN", "MONITOR_ATTN")):
        s_off = [x for x in off["seen"] if x[0] == name]
        s_on = [x for x in on["seen"] if x[0] == name]
        main, weak = s_on[0::2], s_on[1::2]
        for i in range(min(n, len(s_off), len(main), len(on["after"]))):
            mine_off = off["after"][i][1][j] == s_off[i][2]
            mine_on = on["after"][i][1][j] == main[i][2]
            bad += mine_off != mine_on
        # 3. every call (main and weak) sees the counters of the call with SPG off
        count = [x[1] for x in s_off]
        bad_seen = sum(a != b[1] for a, b in zip(count, main))
        bad_seen += sum(a != b[1] for a, b in zip(count, weak))
        bad_seen += abs(len(count) - len(main)) + abs(len(count) - len(weak))
        rows.append(
            Row(
                "main and weak call see the counter %s of SPG off %s" % (name, label),
                n,
                float(bad_seen),
                0.0,
            )
        )
    rows.insert(
        1,
        Row(
            "attention counters after every step hold the main call's entries %s"
            % label,
            n,
            float(bad),
            0.0,
        ),
    )
    # 4. the attention maps drawn (vis_attn): the main calls' only
    drawn = int(off["drawn"] != on["drawn"]) + int(not off["drawn"])
    rows.append(
        Row(
            "attention maps drawn (vis_attn): SPG on = off %s" % label,
            len(off["drawn"]),
            float(drawn),
            0.0,
        )
    )
    return rows


COUNTER_STEPS = 12  # crosses forward_with_cfg's reset of the counters every 10 calls


# ----------------------------------------------------------------------------- roles


def child(role: str, tree: str, work: str) -> Iterator[Row]:
    """Rows of one role (base: unpatched tree; patched: patched tree)."""
    common.setup()  # deterministic reductions across the two processes
    gd = _gaussian_diffusion(tree, work)
    return common.by_role(
        role,
        lambda: _base(gd, tree, work),
        lambda: _patched(gd, tree, work),
        lambda: methods.rows(_upstream(gd, tree, work), tree),
    )


def _adapter():
    from spg_motion.adapters import motionclr

    return motionclr


def _base(gd, tree: str, work: str) -> List[Row]:
    """Unpatched upstream: SPG off runs; the adapter with SPG on; adapter counter rows."""
    ad = _adapter()
    saved = {"off": {}, "adapter": {}}
    same = 0.0
    for s, p, cfg in _grid():
        k = _key(s, p, cfg)
        pipe = _pipeline(gd, MockCLR(p, cfg), s, p)
        saved["off"][k] = _generate(pipe, _seed(k))
        ad.enable_spg(pipe, 0.0)  # off: installs nothing
        out, _ = _generate(pipe, _seed(k))
        same = max(same, _err(out, saved["off"][k][0]))
        ad.enable_spg(pipe, **SPG_ON)
        saved["adapter"][k] = _generate(pipe, _seed(k))
    for s in SCHEDULERS:
        k = _key(s, "interval")
        pipe = _pipeline(gd, MockCLR("sample", True), s, "sample")
        saved["adapter"][k] = _generate(
            ad.enable_spg(pipe, **SPG_INTERVAL), _seed(k), (24, 24, 24)
        )
    for s, p in FP16:
        k = _key(s, p, "fp16")
        pipe = _pipeline(gd, MockCLR(p, True), s, p, torch.float16)
        saved["off"][k] = _generate(pipe, _seed(k))
        saved["adapter"][k] = _generate(ad.enable_spg(pipe, **SPG_ON), _seed(k))
    for s, cfg in REAL:
        k = _key(s, "real", cfg)
        pipe = _pipeline(gd, _real_net(tree, cfg, False), s, "sample")
        saved["off"][k] = _generate(pipe, _seed(k), (40, 21))
        saved["adapter"][k] = _generate(
            ad.enable_spg(pipe, **SPG_ON), _seed(k), (40, 21)
        )
    common.save_base(work, "motionclr", saved)

    rows = [Row("adapter with scale 0 = upstream, bit-identical", 18, same, 0.0)]
    unet = _unet(tree)
    pipe = _pipeline(gd, _real_net(tree, True, True), "dpmsolver", "sample")
    off = _counter_trace(pipe, unet, 7, COUNTER_STEPS)
    ad.enable_spg(pipe, **SPG_ON)
    on = _counter_trace(pipe, unet, 7, COUNTER_STEPS)
    return rows + _counter_rows(off, on, "[adapter]")


def _patched(gd, tree: str, work: str) -> List[Row]:
    """Patched upstream: off, on vs reference, adapter = patch, fp16, counters, flags."""
    saved = common.load_base(work, "motionclr")
    rows = [_schedule_row(gd)]

    # SPG off: bit-identical with the same calls, with an old opt (no spg keys) and spg_scale=0
    off_err, off_calls, n = 0.0, 0.0, 0
    for s, p, cfg in _grid():
        k = _key(s, p, cfg)
        ref, ref_calls = saved["off"][k]
        for opt in ({}, dict(spg_scale=0.0, spg_kernel=7, spg_start=0.2, spg_stop=0.9)):
            out, calls = _generate(
                _pipeline(gd, MockCLR(p, cfg), s, p, **opt), _seed(k)
            )
            off_err = max(off_err, _err(out, ref))
            off_calls = max(off_calls, abs(calls - ref_calls))
            n += 1
    rows.append(
        Row(
            "SPG off = upstream, bit-identical (3 schedulers x 3 predictions x CFG on/off, old opt and spg_scale=0)",
            n,
            off_err,
            0.0,
        )
    )
    rows.append(Row("SPG off: same model calls as upstream", n, off_calls, 0.0))

    # SPG on: against the reference; adapter = patch
    by_sched = {s: 0.0 for s in SCHEDULERS}
    by_pred = {p: 0.0 for p in PREDICTIONS}
    calls_err, adapter_err, adapter_calls, n_on = 0.0, 0.0, 0.0, 0
    opt_on = {"spg_" + k: v for k, v in SPG_ON.items()}
    for s, p, cfg in _grid():
        k = _key(s, p, cfg)
        pipe = _pipeline(gd, MockCLR(p, cfg), s, p, **opt_on)
        out, calls = _generate(pipe, _seed(k))
        e = _rel(out, _reference(pipe, _seed(k), SPG_ON))
        by_sched[s], by_pred[p] = max(by_sched[s], e), max(by_pred[p], e)
        calls_err = max(calls_err, abs(calls - _expected_calls(SPG_ON)))
        a_out, a_calls = saved["adapter"][k]
        adapter_err = max(adapter_err, _err(out, a_out))
        adapter_calls = max(adapter_calls, abs(calls - a_calls))
        n_on += 1
    for s in SCHEDULERS:
        rows.append(
            Row(
                "SPG on = reference (rel.), %s (3 predictions x CFG on/off)"
                % SCHEDULER_NAMES[s],
                6,
                by_sched[s],
                TOL_F32,
            )
        )
    for p in PREDICTIONS:
        rows.append(
            Row(
                "SPG on = reference (rel.), prediction_type %s (3 schedulers x CFG on/off)"
                % p,
                6,
                by_pred[p],
                TOL_F32,
            )
        )
    interval_err, interval_calls = 0.0, 0.0
    opt_iv = {"spg_" + k: v for k, v in SPG_INTERVAL.items()}
    for s in SCHEDULERS:
        k = _key(s, "interval")
        pipe = _pipeline(gd, MockCLR("sample", True), s, "sample", **opt_iv)
        out, calls = _generate(pipe, _seed(k), (24, 24, 24))
        interval_err = max(
            interval_err, _rel(out, _reference(pipe, _seed(k), SPG_INTERVAL, (24,) * 3))
        )
        interval_calls = max(interval_calls, abs(calls - _expected_calls(SPG_INTERVAL)))
        a_out, a_calls = saved["adapter"][k]
        adapter_err = max(adapter_err, _err(out, a_out))
        adapter_calls = max(adapter_calls, abs(calls - a_calls))
        n_on += 1
    rows.append(
        Row(
            "SPG on = reference (rel.), step interval [0.2, 0.7), kernel 9, no padding",
            3,
            interval_err,
            TOL_F32,
        )
    )
    rows.append(
        Row(
            "SPG on: model calls = steps + guided steps (CFG+SPG: 2 batched calls a step)",
            n_on,
            max(calls_err, interval_calls),
            0.0,
        )
    )

    # the real network (tiny, random weights), float32
    real_err, real_off = 0.0, 0.0
    for s, cfg in REAL:
        k = _key(s, "real", cfg)
        pipe = _pipeline(gd, _real_net(tree, cfg, False), s, "sample", **opt_on)
        out, _ = _generate(pipe, _seed(k), (40, 21))
        ref = _reference(pipe, _seed(k), SPG_ON, (40, 21))
        real_err = max(real_err, _rel(out, ref))
        adapter_err = max(adapter_err, _err(out, saved["adapter"][k][0]))
        off_pipe = _pipeline(gd, _real_net(tree, cfg, False), s, "sample")
        off, _ = _generate(off_pipe, _seed(k), (40, 21))
        real_off = max(real_off, _err(off, saved["off"][k][0]))
        n_on += 1
    rows.append(
        Row(
            "real MotionCLR net (tiny, random weights; CFG on/off): SPG on = reference (rel.)",
            len(REAL),
            real_err,
            TOL_NET,
        )
    )
    rows.append(
        Row(
            "real MotionCLR net: SPG off = upstream, bit-identical",
            len(REAL),
            real_off,
            0.0,
        )
    )

    # float16, the upstream default
    f16_err, f16_off = 0.0, 0.0
    for s, p in FP16:
        k = _key(s, p, "fp16")
        pipe = _pipeline(gd, MockCLR(p, True), s, p, torch.float16, **opt_on)
        out, _ = _generate(pipe, _seed(k))
        ok = out.dtype == torch.float16 and bool(torch.isfinite(out).all())
        e = _rel(out, _reference(pipe, _seed(k), SPG_ON)) if ok else math.inf
        f16_err = max(f16_err, e)
        adapter_err = max(adapter_err, _err(out, saved["adapter"][k][0]))
        off_pipe = _pipeline(gd, MockCLR(p, True), s, p, torch.float16)
        f16_off = max(
            f16_off, _err(_generate(off_pipe, _seed(k))[0], saved["off"][k][0])
        )
        n_on += 1
    rows.append(
        Row(
            "float16 (model.half()): SPG on runs, finite, close to the reference (rel.)",
            3,
            f16_err,
            TOL_F16,
        )
    )
    rows.append(Row("float16: SPG off = upstream, bit-identical", 3, f16_off, 0.0))
    rows.append(
        Row(
            "adapter (unpatched upstream) = patch, bit-identical, same calls",
            n_on,
            max(adapter_err, adapter_calls),
            0.0,
        )
    )

    # attention-editing counters
    unet = _unet(tree)
    model = _real_net(tree, True, True)
    off = _counter_trace(
        _pipeline(gd, model, "dpmsolver", "sample"), unet, 7, COUNTER_STEPS
    )
    on_pipe = _pipeline(gd, model, "dpmsolver", "sample", **opt_on)
    on = _counter_trace(on_pipe, unet, 7, COUNTER_STEPS)
    rows += _counter_rows(off, on, "[patch]")
    rows.append(_flags_row(tree))
    return rows


def _schedule_row(gd) -> Row:
    """The hook's abar_t (diffusers' float32 alphas_cumprod) against the reference's float64 linear schedule."""
    pipe = _pipeline(gd, MockCLR("sample", False), "ddpm", "sample")
    betas = reference.betas_for("linear", 1000)
    abar, run = [], 1.0
    for b in betas:
        run *= 1.0 - float(b)
        abar.append(run)
    err = _err(pipe.scheduler.alphas_cumprod, torch.tensor(abar, dtype=torch.float64))
    return Row(
        "abar_t = scheduler.alphas_cumprod matches the reference linear schedule",
        1000,
        err,
        1e-5,
    )


def _flags_row(tree: str) -> Row:
    """--spg_* flags of options/generate_options.py and evaluate_options.py: presets, explicit values win, bad values exit."""
    from options.evaluate_options import TestOptions
    from options.generate_options import GenerateOptions

    failures, cases = 0, 0
    for cls in (GenerateOptions, TestOptions):
        for argv, want in (
            ([], (0.0, 5, 0.0, 1.0)),
            (["--spg_preset", "motionclr"], (0.1, 11, 0.0, 1.0)),
            (["--spg_preset", "motionclr-cfg"], (0.1, 9, 0.0, 1.0)),
            (
                [
                    "--spg_preset",
                    "motionclr-cfg",
                    "--spg_scale",
                    "0.2",
                    "--spg_stop",
                    "0.5",
                ],
                (0.2, 9, 0.0, 0.5),
            ),
            (["--spg_kernel", "4"], None),
            (["--spg_start", "0.8", "--spg_stop", "0.2"], None),
            (["--spg_preset", "mdm-kit"], None),
        ):
            cases += 1
            o = cls()
            stderr, sys.stderr = sys.stderr, open(os.devnull, "w")
            try:
                o.opt = o.parser.parse_args(argv)
                o.resolve_spg()
                got = (
                    o.opt.spg_scale,
                    o.opt.spg_kernel,
                    o.opt.spg_start,
                    o.opt.spg_stop,
                )
                failures += got != want
            except SystemExit as e:
                failures += want is not None or e.code != 2
            finally:
                sys.stderr.close()
                sys.stderr = stderr
    return Row(
        "flags --spg_* (generate and evaluate options): presets, explicit values win, bad values rejected",
        cases,
        float(failures),
        0.0,
    )


# ----------------------------------------------------------------------------- role compare


class LoggedCLR(MockCLR):
    """MockCLR logging the timesteps of every call (forward_with_cfg: one batched call)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.told = []  # type: List[int]

    def forward(self, x, timesteps, text=None, uncond=False, enc_text=None):
        self.told.append(timesteps)
        return super().forward(x, timesteps, text, uncond, enc_text)

    def forward_with_cfg(self, x, timesteps, text=None, enc_text=None, cfg_scale=2.5):
        self.told.append(timesteps)
        return super().forward_with_cfg(x, timesteps, text, enc_text, cfg_scale)


def _ccase(name, method, settings, scheduler, pred, cfg) -> methods.Case:
    extra = dict(scheduler=scheduler, pred=pred)
    return methods.Case(name, method, settings, cfg=cfg, extra=extra)


COMPARE = [
    _ccase(
        "icg dpmsolver sample +cfg",
        "icg",
        dict(icg_scale=0.5),
        "dpmsolver",
        "sample",
        True,
    ),
    _ccase("icg ddim epsilon", "icg", dict(icg_scale=1.0), "ddim", "epsilon", False),
    _ccase(
        "sg dpmsolver sample +cfg (dt 40)",
        "sg",
        dict(sg_scale=0.3, sg_shift=40),
        "dpmsolver",
        "sample",
        True,
    ),
    _ccase(
        "sg ddpm v_prediction",
        "sg",
        dict(sg_scale=0.3, sg_shift=20),
        "ddpm",
        "v_prediction",
        False,
    ),
    _ccase(
        "spg posterior ddim sample +cfg",
        "spg_posterior",
        dict(spg_scale=0.5, spg_noise="posterior"),
        "ddim",
        "sample",
        True,
    ),
]


def _cpipe(gd, case: methods.Case, settings):
    """The compare tree's pipeline of a case, the settings in its opt (SPG's kernel 5)."""
    c = case.extra
    opt = {k: v for k, v in (settings or {}).items()}
    if opt.get("spg_scale"):
        opt["spg_kernel"] = 5
    return _pipeline(
        gd, LoggedCLR(c["pred"], case.cfg), c["scheduler"], c["pred"], **opt
    )


def _csample(pipe, case: methods.Case, seed: int):
    """generate_batch of a compare case: (sample, [(told timestep, False)] per model call)."""
    pipe.model.told = []
    out, _ = _generate(pipe, seed)
    return out, [(int(t.reshape(-1)[0]), False) for t in pipe.model.told]


def _creference(gd, case: methods.Case, seed: int) -> torch.Tensor:
    """generate_batch written out with the case's method: SAG's noise through _reference's SPG;
    ICG / SG guide the model's own output in float64 (the same x_t), stepped by pipe.scheduler.
    """
    from spg_motion import compare

    s = case.settings
    pipe = _cpipe(gd, case, None)
    if case.method == "spg_posterior":
        return _reference(
            pipe,
            seed,
            dict(
                scale=s["spg_scale"], kernel=5, start=0.0, stop=1.0, noise="posterior"
            ),
        )
    model, sched, dtype = pipe.model, pipe.scheduler, pipe.torch_dtype
    B, T = len(LENS), max(LENS)
    torch.manual_seed(seed)
    sample = torch.randn((B, T, model.input_feats), dtype=dtype)
    sched.set_timesteps(STEPS, torch.device("cpu"))
    enc = model.encode_text(CAPTIONS[:B], torch.device("cpu"))
    call = model.forward_with_cfg if model.cond_mask_prob > 0 else model
    for t0 in sched.timesteps:
        t = torch.full((B,), int(t0), dtype=torch.long)
        with torch.no_grad():
            predict = call(sample, t, enc_text=enc).double()
            if case.method == "icg":
                weak = call(
                    sample, t, enc_text=reference.random_embedding(enc).to(dtype)
                )
                scale = s["icg_scale"]
            else:
                shift = compare.sg_steps(s["sg_shift"], 1000)
                weak = call(sample, (t + shift).clamp(max=999), enc_text=enc)
                scale = s["sg_scale"]
        predict = (predict + scale * (predict - weak.double())).to(dtype)
        sample = sched.step(predict, t0, sample).prev_sample
    return sample


def _upstream(gd, tree: str, work: str) -> methods.Upstream:
    """MotionCLR for the shared compare rows (generate_batch on the mock; role base saved only call counts)."""
    saved = common.load_base(work, "motionclr")

    def off_runs():
        out = []
        for s, p, cfg in _grid():
            k = _key(s, p, cfg)
            got, calls = _generate(_pipeline(gd, MockCLR(p, cfg), s, p), _seed(k))
            out.append(
                (k, got, [(0, False)] * calls)
            )  # counts: base saved no timesteps
        return out

    base_off = {
        k: (v[0], [(0, False)] * v[1])
        for k, v in saved["off"].items()
        if "fp16" not in k and "real" not in k
    }

    def steps(pipe):
        return [int(t) for t in pipe.scheduler.timesteps], 1000

    def cli():
        return [_compare_flags_row(tree)] + methods.reproduce_rows(
            "motionclr", _test_options
        )

    return methods.Upstream(
        name="motionclr",
        cases=COMPARE,
        diffusion=lambda case, settings: _cpipe(gd, case, settings),
        sample=_csample,
        reference=lambda case, seed: _creference(gd, case, seed),
        float64=None,  # the diffusers schedulers step in the sample's dtype
        calls_per_step=lambda case: 1,  # forward_with_cfg is one batched call
        steps=steps,
        f32_tol=TOL_F32,
        off_runs=off_runs,
        base_off=base_off,
        cli=cli,
    )


def _compare_flags_row(tree: str) -> Row:
    """--icg_*, --sg_*, --spg_noise through options/{evaluate,generate}_options.py: good values reach
    opt, bad ones and two methods at once are parser errors naming the flags."""
    import contextlib
    import io

    from options.evaluate_options import TestOptions
    from options.generate_options import GenerateOptions

    good = (
        (["--icg_scale", "0.5"], dict(icg_scale=0.5, sg_scale=0.0, sg_shift=None)),
        (["--sg_preset", "mdm-a2m"], dict(icg_scale=0.0, sg_scale=0.3, sg_shift=40)),
        (
            ["--spg_preset", "motionclr-cfg", "--spg_noise", "posterior"],
            dict(spg_noise="posterior"),
        ),
        (["--no_cfg"], dict(no_cfg=True, cond_mask_prob=0.0)),
        ([], dict(no_cfg=False)),
    )
    bad = (
        (
            ["--spg_preset", "motionclr", "--icg_scale", "0.5"],
            ("--spg_scale", "--icg_scale"),
        ),
        (["--sg_scale", "0.3"], ("--sg_shift",)),
        (
            ["--icg_scale", "0.1", "--sg_scale", "0.3", "--sg_shift", "2"],
            ("--icg_scale", "--sg_scale"),
        ),
        (["--spg_noise", "pink"], ("--spg_noise",)),
    )
    failures = 0
    for cls in (GenerateOptions, TestOptions):
        for argv, want in good:
            o = cls()
            try:
                o.opt = o.parser.parse_args(argv)
                o.resolve_spg()
                failures += int(any(getattr(o.opt, k) != v for k, v in want.items()))
            except SystemExit:
                failures += 1
        for argv, names in bad:
            o, err, code = cls(), io.StringIO(), None
            try:
                with contextlib.redirect_stderr(err):
                    o.opt = o.parser.parse_args(argv)
                    o.resolve_spg()
            except SystemExit as e:
                code = e.code
            failures += int(code != 2 or not all(n in err.getvalue() for n in names))
    failures += _no_cfg_kept()
    return Row(
        "compare: flags (generate, evaluate options) reach opt; bad ones, two at once: errors naming them",
        2 * (len(good) + len(bad)) + 2,
        failures,
        0.0,
    )


def _no_cfg_kept() -> int:
    """Failures of --no_cfg surviving get_opt (an opt.txt with cond_mask_prob 0.1), and of its absence
    leaving the opt.txt's value: the model is built without / with CFG."""
    import tempfile

    from options.evaluate_options import TestOptions
    from options.get_opt import get_opt

    failures = 0
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "opt.txt")
        with open(path, "w") as f:
            f.write("dataset_name: t2m\ncond_mask_prob: 0.1\n")
        for argv, want in ((["--no_cfg"], 0.0), ([], 0.1)):
            o = TestOptions()
            o.opt = o.parser.parse_args(argv)
            o.resolve_spg()
            get_opt(o.opt, path)
            failures += int(getattr(o.opt, "cond_mask_prob", None) != want)
    return failures


def _test_options(parser: str, flags):
    """options/evaluate_options.py's TestOptions on flags, SPG and the comparison methods resolved."""
    from options.evaluate_options import TestOptions

    o = TestOptions()
    o.opt = o.parser.parse_args(list(flags))
    o.resolve_spg()
    return o.opt
