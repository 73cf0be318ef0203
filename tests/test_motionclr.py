"""MotionCLR: the patch text and the adapter on a stand-in DiffusePipeline (no checkout needed).

The stand-in has MotionCLR's interface (``generate_batch(caption, m_lens)`` predicting
``[B, T, C]`` with ``model.forward_with_cfg`` or ``model(...)``, then ``scheduler.step``) and
a small DDIM scheduler with the diffusers attributes the hook reads (``alphas_cumprod``,
``timesteps``, ``config.prediction_type``). The reference is
``spg_motion.verify.upstream.motionclr._reference`` (of a case): that loop written out with ``spg_motion.verify.reference.spg``.
"""

import argparse
import sys
import types

import pytest
import torch

import _util
import spg_core
from spg_motion.adapters import motionclr as adapter
from spg_motion.verify.upstream import common
from spg_motion.verify.upstream import motionclr as mc

# ---------------------------------------------------------------- stand-ins


class Scheduler:
    """DDIM (eta 0) over MotionCLR's linear 1000-step schedule, with diffusers' attribute names."""

    def __init__(self, prediction_type: str = "sample") -> None:
        self.config = types.SimpleNamespace(prediction_type=prediction_type)
        betas = torch.linspace(1e-4, 0.02, 1000, dtype=torch.float32)
        self.alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)
        self.timesteps = torch.tensor([], dtype=torch.long)

    def set_timesteps(self, n: int, device=None) -> None:
        self.timesteps = torch.arange(n - 1, -1, -1, device=device) * (1000 // n)

    def step(self, out, t, x):
        ab = self.alphas_cumprod[int(t)]
        prev = int(t) - 1000 // len(self.timesteps)
        ab_prev = self.alphas_cumprod[prev] if prev >= 0 else torch.tensor(1.0)
        kind = self.config.prediction_type
        if kind == "sample":
            x0 = out
        elif kind == "epsilon":
            x0 = (x - (1 - ab).sqrt() * out) / ab.sqrt()
        else:
            x0 = ab.sqrt() * x - (1 - ab).sqrt() * out
        eps = (x - ab.sqrt() * x0) / (1 - ab).sqrt()
        prev_sample = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
        return types.SimpleNamespace(prev_sample=prev_sample.to(x.dtype))


class Pipeline:
    """Stand-in for MotionCLR's DiffusePipeline (CPU): the same generate_batch interface."""

    def __init__(self, model, prediction_type="sample", dtype=torch.float32, steps=10):
        self.model = model.half() if dtype == torch.float16 else model
        self.scheduler = Scheduler(prediction_type)
        self.device = torch.device("cpu")
        self.torch_dtype = dtype
        self.num_inference_steps = steps

    def generate_batch(self, caption, m_lens):
        B, T = len(caption), int(m_lens.max())
        sample = torch.randn(
            (B, T, self.model.input_feats), device=self.device, dtype=self.torch_dtype
        )
        self.scheduler.set_timesteps(self.num_inference_steps, self.device)
        enc_text = self.model.encode_text(caption, self.device)
        for t0 in self.scheduler.timesteps:
            t = torch.full((B,), int(t0), dtype=torch.long)
            with torch.no_grad():
                if getattr(self.model, "cond_mask_prob", 0) > 0:
                    predict = self.model.forward_with_cfg(sample, t, enc_text=enc_text)
                else:
                    predict = self.model(sample, t, enc_text=enc_text)
            sample = self.scheduler.step(predict, t0, sample).prev_sample
        return sample


def _run(pipe, seed=0, lens=mc.LENS):
    torch.manual_seed(seed)
    calls = pipe.model.calls
    out = pipe.generate_batch(mc.CAPTIONS[: len(lens)], torch.LongTensor(list(lens)))
    return out, pipe.model.calls - calls


# ---------------------------------------------------------------- the adapter


@pytest.mark.parametrize("pred", mc.PREDICTIONS)
@pytest.mark.parametrize("cfg", [False, True])
def test_adapter_matches_reference(pred, cfg):
    pipe = adapter.enable_spg(Pipeline(mc.MockCLR(pred, cfg), pred), 0.5, 5)
    got, calls = _run(pipe, 3)
    want = mc._reference(pipe, mc._case("ddim " + pred), 3)
    assert common.scaled_err(got, want) < 1e-5
    assert calls == 2 * mc.STEPS


@pytest.mark.parametrize("pred", mc.PREDICTIONS)
def test_adapter_posterior_noise_matches_reference_and_draws_nothing(pred):
    pipe = Pipeline(mc.MockCLR(pred, True), pred)
    plain, _ = _run(pipe, 5)
    after_plain = torch.randn(3)
    adapter.enable_spg(pipe, 0.5, 5, noise="posterior")
    got, calls = _run(pipe, 5)
    assert torch.equal(torch.randn(3), after_plain)  # SAG's noise: no random draw
    case = mc._case(
        "ddim " + pred + " cfg", mc.SAG, "spg_posterior"
    )  # scale 0.5, kernel 5
    want = mc._reference(pipe, case, 5)
    assert common.scaled_err(got, want) < 1e-5 and calls == 2 * mc.STEPS
    adapter.enable_spg(pipe, 0.5, 5)
    assert (
        common.scaled_err(_run(pipe, 5)[0], want) > 1e-3
    )  # fresh noise is another method
    with pytest.raises(ValueError, match="noise must be one of"):
        adapter.enable_spg(pipe, 0.5, 5, noise="sag")


def test_adapter_interval_guides_only_those_steps():
    settings = dict(scale=0.3, kernel=9, start=0.2, stop=0.7)
    pipe = adapter.enable_spg(
        Pipeline(mc.MockCLR("epsilon", True), "epsilon"), **settings
    )
    got, calls = _run(pipe, 4)
    assert calls == mc.STEPS + 5  # steps 2, 3, 4, 5, 6 of 10
    want = mc._reference(pipe, mc._case("ddim epsilon cfg", (0.3, 9, 0.2, 0.7)), 4)
    assert common.scaled_err(got, want) < 1e-5


def test_adapter_off_installs_nothing_and_disable_restores():
    pipe = Pipeline(mc.MockCLR("sample", True))
    want, calls = _run(pipe)
    assert adapter.enable_spg(pipe, 0.0, 7) is pipe
    assert "generate_batch" not in vars(pipe) and not hasattr(pipe, "_spg_adapter")
    adapter.enable_spg(pipe, preset="motionclr-cfg")
    assert vars(pipe)["_spg_adapter"]["kernel"] == 9
    adapter.disable_spg(pipe)
    assert "generate_batch" not in vars(pipe) and not hasattr(pipe, "_spg_adapter")
    got, got_calls = _run(pipe)
    assert torch.equal(got, want) and got_calls == calls


def test_adapter_passes_mask_dim_and_noise_level_to_spg_core(monkeypatch):
    seen = []
    real = spg_core.spg

    def spy(denoise, x0_hat, alpha_bar, scale, kernel, **kw):
        seen.append((x0_hat.shape, alpha_bar.clone(), scale, kernel, kw))
        return real(denoise, x0_hat, alpha_bar, scale, kernel, **kw)

    monkeypatch.setattr(adapter.spg_core, "spg", spy)
    pipe = adapter.enable_spg(Pipeline(mc.MockCLR("sample", False), steps=4), 0.2, 3)
    _run(pipe, lens=(7, 3))
    assert len(seen) == 4
    timesteps = [750, 500, 250, 0]
    for (shape, abar, scale, kernel, kw), t in zip(seen, timesteps):
        assert shape == (2, 7, mc.FEATS) and (scale, kernel) == (0.2, 3)
        assert kw["dim"] == 1
        assert kw["mask"].shape == (2, 7, 1)
        assert kw["mask"][:, :, 0].tolist() == [[True] * 7, [True] * 3 + [False] * 4]
        assert abar.shape == (2, 1, 1)
        assert torch.equal(abar.view(-1), pipe.scheduler.alphas_cumprod[[t, t]])


def test_adapter_accepts_evaluation_lengths_of_shape_b_by_1():
    # MotionCLR's evaluation loader stacks [1]-shaped lengths into m_lens of shape [B, 1]
    pipe = adapter.enable_spg(Pipeline(mc.MockCLR("sample", True)), 0.5, 5)
    torch.manual_seed(2)
    got = pipe.generate_batch(mc.CAPTIONS, torch.LongTensor([[l] for l in mc.LENS]))
    torch.manual_seed(2)
    want = pipe.generate_batch(mc.CAPTIONS, torch.LongTensor(list(mc.LENS)))
    assert torch.equal(got, want)


def test_adapter_restores_model_even_if_generation_fails():
    pipe = adapter.enable_spg(Pipeline(mc.MockCLR("sample", False)), 0.1, 5)
    model = pipe.model
    with pytest.raises(Exception):
        pipe.generate_batch(
            mc.CAPTIONS, torch.LongTensor([5, 5])
        )  # 3 captions, 2 lengths
    assert pipe.model is model


def test_adapter_float16_runs_and_stays_close():
    half = adapter.enable_spg(
        Pipeline(mc.MockCLR("v_prediction", True), "v_prediction", torch.float16),
        0.5,
        5,
    )
    got, _ = _run(half, 5)
    assert got.dtype == torch.float16 and bool(torch.isfinite(got).all())
    want = mc._reference(half, mc._case("ddim v_prediction cfg"), 5)
    assert common.scaled_err(got, want) < 5e-2


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(scale=0.1, kernel=4), "kernel"),
        (dict(scale=float("nan"), kernel=5), "scale"),
        (dict(scale=0.1, kernel=5, start=0.6, stop=0.5), "start"),
        (dict(preset="mdm-kit-typo"), "preset"),
    ],
)
def test_adapter_rejects_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        adapter.enable_spg(Pipeline(mc.MockCLR("sample", False)), **kwargs)


def test_adapter_refuses_patched_pipeline_and_unknown_prediction_type():
    pipe = Pipeline(mc.MockCLR("sample", False))
    pipe.spg_scale = 0.1
    with pytest.raises(ValueError, match="already patched"):
        adapter.enable_spg(pipe, 0.1, 5)
    pipe = Pipeline(mc.MockCLR("sample", False), "flow_prediction")
    with pytest.raises(ValueError, match="prediction_type"):
        adapter.enable_spg(pipe, 0.1, 5)


@pytest.mark.parametrize(
    "opt, want",
    [
        (argparse.Namespace(), None),
        (argparse.Namespace(spg_preset="motionclr"), (0.1, 11, 0.0, 1.0)),
        (
            argparse.Namespace(spg_preset="motionclr-cfg", spg_scale=0.2, spg_stop=0.5),
            (0.2, 9, 0.0, 0.5),
        ),
        (argparse.Namespace(spg_scale=0.3, spg_kernel=7), (0.3, 7, 0.0, 1.0)),
    ],
)
def test_adapter_enable_from_opt(opt, want):
    pipe = adapter.enable_from_opt(Pipeline(mc.MockCLR("sample", True)), opt)
    state = getattr(pipe, "_spg_adapter", None)
    if want is None:
        assert state is None
    else:
        assert (state["scale"], state["kernel"], state["start"], state["stop"]) == want


# ---------------------------------------------------------------- attention counters


class CountingCLR(mc.MockCLR):
    """MockCLR whose forward_with_cfg keeps models.unet's SELF_ATTN / MONITOR_ATTN like MotionCLR's
    (one new entry per call, one item per attention layer, reset every 10 calls) and draws maps.
    """

    def __init__(self, unet) -> None:
        super().__init__("sample", True)
        self.unet, self.vis_attn, self.seen = unet, False, []

    def forward_with_cfg(self, x, timesteps, text=None, enc_text=None, cfg_scale=2.5):
        u = self.unet
        u.SELF_ATTN.append([])
        u.MONITOR_ATTN.append([])
        self.seen.append((len(u.SELF_ATTN), len(u.MONITOR_ATTN), id(u.SELF_ATTN[-1])))
        for layer in range(3):
            u.SELF_ATTN[-1].append(layer)
            u.MONITOR_ATTN[-1].append(layer)
        if self.vis_attn:
            u.drawn.append(len(u.SELF_ATTN))
        out = super().forward_with_cfg(x, timesteps, text, enc_text, cfg_scale)
        if len(u.SELF_ATTN) % 10 == 0:
            u.SELF_ATTN, u.MONITOR_ATTN = [], []
        return out


@pytest.fixture
def unet(monkeypatch):
    module = types.ModuleType("models.unet")
    module.SELF_ATTN, module.MONITOR_ATTN, module.drawn = [], [], []
    monkeypatch.setitem(sys.modules, "models.unet", module)
    return module


def _trace(pipe, unet, steps=12):
    pipe.num_inference_steps = steps
    unet.SELF_ATTN, unet.MONITOR_ATTN, unet.drawn = [], [], []
    pipe.model.seen = []
    after, step = [], pipe.scheduler.step

    def traced(*args):
        last = id(unet.SELF_ATTN[-1]) if unet.SELF_ATTN else None
        after.append(
            (
                [list(c) for c in unet.SELF_ATTN],
                [list(c) for c in unet.MONITOR_ATTN],
                last,
            )
        )
        return step(*args)

    pipe.scheduler.step = traced
    pipe.model.vis_attn = True
    _run(pipe, 9, (24, 24))
    del pipe.scheduler.step
    return after, pipe.model.seen, list(unet.drawn)


def test_adapter_keeps_attention_counters_as_without_spg(unet):
    pipe = Pipeline(CountingCLR(unet))
    after_off, seen_off, drawn_off = _trace(pipe, unet)
    adapter.enable_spg(pipe, 0.5, 5)
    after_on, seen_on, drawn_on = _trace(pipe, unet)
    # the counters after every step (across the reset), holding the main call's entry
    assert [a[:2] for a in after_on] == [a[:2] for a in after_off]
    main = [
        a[2] == c[2] for a, c in zip(after_on, seen_on[0::2])
    ]  # after the step, the last entry is the main call's
    assert main == [a[2] == c[2] for a, c in zip(after_off, seen_off)] and any(main)
    # main and weak calls see the counters of the call without SPG
    assert [c[:2] for c in seen_on[0::2]] == [c[:2] for c in seen_off]
    assert [c[:2] for c in seen_on[1::2]] == [c[:2] for c in seen_off]
    assert drawn_on == drawn_off and drawn_off  # maps are drawn by the main calls only
    assert pipe.model.vis_attn is True


# ---------------------------------------------------------------- the patch text


def _added(path: str) -> str:
    return _util.added("motionclr", path)


def test_patch_touches_only_the_expected_files():
    assert _util.touched("motionclr") == {
        "spg_core.py",
        "models/gaussian_diffusion.py",
        "options/generate_options.py",
        "options/evaluate_options.py",
    }


def test_patch_hook_reads_opt_and_guides_in_x0_space():
    text = _added("models/gaussian_diffusion.py")
    for key, default in (("scale", "0.0"), ("kernel", "5"), ("start", "0.0")):
        assert 'getattr(opt, "spg_%s", %s)' % (key, default) in text
    assert "scheduler.alphas_cumprod.to(sample.device)[t]" in text
    assert "dim=1" in text and "m_lens" in text
    assert "forward_with_cfg(x_t, t, enc_text=enc_text)" in text
    assert "torch.no_grad()" in text and "_set_attn_state(attn)" in text
    for flag in ("scale", "kernel", "start", "stop", "preset"):
        for path in ("options/generate_options.py", "options/evaluate_options.py"):
            assert '"--spg_%s"' % flag in _added(path)
