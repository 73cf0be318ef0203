"""MotionDiffuse: the patch text, the adapter, and the upstream checks (``spg_motion.verify.upstream.run("motiondiffuse", PATH)``).

The patch-text and adapter tests always run. The upstream run skips unless
SPG_UPSTREAM_MOTIONDIFFUSE points at a checkout of mingyuan-zhang/MotionDiffuse at the pinned
commit; SPG_UPSTREAM_PYTHON optionally picks the children's interpreter (e.g. Python 3.7 with
torch 1.7.1, MotionDiffuse's own environment).
"""

import argparse
import contextlib
import io
import types

import pytest
import torch

import _util
import spg_core
from _util import PYTHON

NAME = "motiondiffuse"
GD = "text2motion/models/gaussian_diffusion.py"
TRAINER = "text2motion/trainers/ddpm_trainer.py"
OPTIONS = "text2motion/options/spg_options.py"
VIS = "text2motion/tools/visualization.py"
EVAL = "text2motion/tools/evaluation.py"
CORE = "text2motion/spg_core.py"


# ---------------------------------------------------------------- the patch text


def test_patch_touches_the_sampler_trainer_scripts_and_vendors_spg_core_in_text2motion():
    assert _util.touched(NAME) == {GD, TRAINER, OPTIONS, VIS, EVAL, CORE}
    from spg_motion import patches

    assert patches.core_path(NAME) == CORE  # where the code imports it from
    for path in (GD, TRAINER, VIS, EVAL):
        assert not _util.lines(NAME, path, "-") or path == EVAL  # insertions only


def test_hook_right_after_the_model_call_in_p_mean_variance():
    s = _util.section(NAME, GD)
    call = s.index(" model_output = model(x, self._scale_timesteps(t), **model_kwargs)")
    hook = s.index("+            model_output = self.spg_guide(")
    after = s.index(" if self.model_var_type in [ModelVarType.LEARNED")
    assert call < hook < after
    assert "+        if self.spg_scale != 0:\n" in s  # off: nothing else runs


def test_spg_guide_x0_space_time_dim_1_mask_from_length_no_grad():
    text = _util.added(NAME, GD)
    guide = text[text.index("def spg_guide") :]
    assert "with th.no_grad():" in guide
    assert "_extract_into_tensor(self.alphas_cumprod, t, x.shape)" in guide
    assert "_predict_xstart_from_eps" in guide and "_predict_eps_from_xstart" in guide
    assert "dim=1," in guide and "mask=mask," in guide
    assert 'th.as_tensor(model_kwargs["length"], device=x.device)' in guide
    assert "mask = (frames[None, :] < length.reshape(-1, 1))[:, :, None]" in guide
    # t is read on the host once, and only behind the interval test
    assert guide.count("int(t[0])") == 1
    assert (
        0
        <= guide.find("if (self.spg_start, self.spg_stop) != (0.0, 1.0):")
        < (guide.index("int(t[0])"))
    )
    assert (
        'spg_core.check(spg_scale, spg_kernel, spg_start, spg_stop, prefix="spg_")'
        in (text)
    )


def test_trainer_reads_absent_settings_as_off():
    text = _util.added(NAME, TRAINER)
    for key, default in [
        ("scale", "0."),
        ("kernel", "5"),
        ("start", "0."),
        ("stop", "1."),
    ]:
        assert "spg_%s=getattr(args, 'spg_%s', %s)" % (key, key, default) in text


def test_both_scripts_parse_resolve_and_pass_the_flags_and_name_their_outputs():
    for path in (VIS, EVAL):
        text = _util.added(NAME, path)
        assert "add_spg_options(parser)" in text
        assert "resolve_spg_options(parser, args)" in text
        assert "set_spg_options(opt, args)" in text
    assert "spg_suffix(args) + '.gif'" in _util.added(NAME, VIS)
    assert "log_file = './t2m_evaluation%s.log' % spg_suffix(args)" in _util.added(
        NAME, EVAL
    )
    # evaluation.py keeps its positional command line: opt.txt [GPU_ID]
    text = _util.added(NAME, EVAL)
    assert "parser.add_argument('opt_path'" in text
    assert "parser.add_argument('gpu_id', type=int, nargs='?', default=0" in text


def _spg_options():
    """The patch's options/spg_options.py, executed as a module (it imports only spg_core)."""
    module = types.ModuleType("spg_options")
    exec(compile(_util.added(NAME, OPTIONS) + "\n", OPTIONS, "exec"), vars(module))
    return module


def _parse(flags):
    m = _spg_options()
    p = argparse.ArgumentParser()
    p.add_argument("opt_path")
    m.add_spg_options(p)
    args = p.parse_args(["opt.txt"] + list(flags))
    m.resolve_spg_options(p, args)
    return args, m


@pytest.mark.parametrize(
    "flags, want, suffix",
    [
        ([], (0.0, 5, 0.0, 1.0), ""),
        (["--spg_scale", "0.3"], (0.3, 5, 0.0, 1.0), "_spg0.3_k5"),
        (["--spg_preset", "mdm-kit"], (0.1, 7, 0.0, 1.0), "_spg0.1_k7"),
        (
            ["--spg_preset", "mdm-kit", "--spg_kernel", "3"],
            (0.1, 3, 0.0, 1.0),
            "_spg0.1_k3",
        ),
        (["--spg_preset", "mdm-kit", "--spg_scale", "0"], (0.0, 7, 0.0, 1.0), ""),
        (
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
            "_spg0.5_k7_from0.2_to0.6",
        ),
    ],
)
def test_spg_options_defaults_presets_explicit_values_win_and_suffix(
    flags, want, suffix
):
    args, m = _parse(flags)
    assert (args.spg_scale, args.spg_kernel, args.spg_start, args.spg_stop) == want
    assert m.spg_suffix(args) == suffix
    opt = argparse.Namespace()
    with contextlib.redirect_stdout(io.StringIO()):
        m.set_spg_options(opt, args)
    assert (opt.spg_scale, opt.spg_kernel, opt.spg_start, opt.spg_stop) == want
    assert m.spg_suffix(argparse.Namespace()) == ""  # an opt without SPG settings


@pytest.mark.parametrize(
    "flags, flag",
    [
        (["--spg_kernel", "4"], "--spg_kernel"),
        (["--spg_kernel", "4.5"], "--spg_kernel"),
        (["--spg_scale", "nan"], "--spg_scale"),
        (["--spg_stop", "1.5"], "--spg_stop"),
        (["--spg_start", "0.7", "--spg_stop", "0.2"], "--spg_start"),
        (["--spg_preset", "motiondiffuse"], "--spg_preset"),
    ],
)
def test_spg_options_bad_values_are_parser_errors_naming_the_flag(flags, flag):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as e:
        _parse(flags)
    assert e.value.code == 2 and flag in err.getvalue()


def test_no_preset_is_invented_for_motiondiffuse():
    assert not [p for p in spg_core.PRESETS if "diffuse" in p]
    assert "choices=sorted(spg_core.PRESETS)" in _util.added(NAME, OPTIONS)


# ---------------------------------------------------------------- the adapter (no checkout)


def test_length_mask_shapes_and_values():
    from spg_motion.adapters.guided_diffusion import length_mask

    x = torch.zeros(3, 6, 2)
    m = length_mask(torch.tensor([6, 2, 0]), x, dim=1)
    assert m.shape == (3, 6, 1) and m.dtype == torch.bool
    assert m[:, :, 0].tolist() == [[True] * 6, [True, True] + [False] * 4, [False] * 6]
    assert torch.equal(
        length_mask(torch.tensor([[6], [2], [0]]), x, dim=1), m
    )  # [B, 1]
    assert torch.equal(length_mask([6, 2, 0], x, dim=1), m)
    assert torch.equal(
        length_mask(torch.tensor([9, 2, 0]), x, dim=1), m
    )  # > T: all real
    m4 = length_mask(torch.tensor([4, 1, 6]), torch.zeros(3, 5, 1, 6), dim=-1)
    assert m4.shape == (3, 1, 1, 6) and m4[1, 0, 0].tolist() == [True] + [False] * 5


def _mini(steps=25):
    from spg_motion.verify import reference as ref
    from spg_motion.verify.minidiffusion import MiniDiffusion

    return MiniDiffusion(ref.betas_for("linear", steps), None, "EPSILON")


def test_enable_spg_defaults_dim_1_and_the_length_mask():
    from spg_motion.adapters import motiondiffuse as md

    d = md.enable_spg(_mini(), 0.3, 5)
    s = d._spg_adapter
    assert (s["scale"], s["kernel"], s["start"], s["stop"]) == (0.3, 5, 0.0, 1.0)
    assert (s["dim"], s["mask_fn"], s["noise"]) == (1, md.mask_from_length, "fresh")
    md.disable_spg(d)
    assert not hasattr(d, "_spg_adapter")
    assert not hasattr(md.enable_spg(_mini(), 0.0, 5), "_spg_adapter")  # off


def test_enable_from_args_absent_off_preset_explicit_wins():
    from spg_motion.adapters import motiondiffuse as md

    assert not hasattr(
        md.enable_from_args(_mini(), argparse.Namespace()), "_spg_adapter"
    )
    ns = argparse.Namespace(spg_preset="mdm-humanml3d", spg_kernel=7, spg_stop=0.5)
    s = md.enable_from_args(_mini(), ns)._spg_adapter
    assert (s["scale"], s["kernel"], s["start"], s["stop"], s["dim"]) == (
        0.3,
        7,
        0.0,
        0.5,
        1,
    )
    assert s["mask_fn"] is md.mask_from_length


def test_bad_settings_raise_value_error_naming_the_argument():
    from spg_motion.adapters import guided_diffusion as gd
    from spg_motion.adapters import motiondiffuse as md

    with pytest.raises(ValueError, match="kernel"):
        md.enable_spg(_mini(), 0.3, 4)
    with pytest.raises(ValueError, match="stop"):
        md.enable_spg(_mini(), 0.3, 5, 0.0, 1.5)
    with pytest.raises(ValueError, match="mask_fn"):
        gd.enable_spg(_mini(), 0.3, 5, mask_fn=3)


class _LengthMock(torch.nn.Module):
    """A [B, T, C] epsilon mock called the MotionDiffuse way: model(x, t, length=..., xf_proj=...)."""

    def __init__(self):
        super().__init__()
        from spg_motion.verify.mocks import MockDenoiser

        self.mock = MockDenoiser(6, pred="eps", layout="btc", seed=4, cond_dim=3)
        self.lengths = []

    def forward(self, x, timesteps, length=None, xf_proj=None, xf_out=None):
        self.lengths.append(length)
        return self.mock(x, timesteps, {"cond": xf_proj})


def test_adapter_loop_matches_the_reference_with_the_mask_from_length():
    from spg_motion.adapters import motiondiffuse as md
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import make_mask_btc

    lengths = [16, 9, 4]
    cond = torch.randn(3, 3, generator=torch.Generator().manual_seed(2))
    kwargs = dict(length=torch.tensor(lengths), xf_proj=cond, xf_out=None)
    model = _LengthMock()
    d = md.enable_spg(_mini(50), 0.5, 5, 0.1, 0.8)
    torch.manual_seed(1)
    got = d.p_sample_loop(model, (3, 16, 6), model_kwargs=kwargs)
    assert len(model.lengths) == 50 + sum(
        ref.guided_step(i, 50, 0.1, 0.8) for i in range(50)
    )
    torch.manual_seed(1)
    want = ref.sample(
        model,
        (3, 16, 6),
        ref.betas_for("linear", 50),
        pred="eps",
        model_kwargs=kwargs,
        spg=dict(
            scale=0.5,
            kernel=5,
            start=0.1,
            stop=0.8,
            dim=1,
            mask=make_mask_btc(lengths, 16),
        ),
    )
    # on the sample's scale (~60): eps -> x0 at the noisy end amplifies float32 rounding
    err = (got.double() - want).abs().max() / want.abs().max()
    assert float(err) < 2e-5
    # without the mask (the shared adapter's y lookup finds nothing) the result differs
    torch.manual_seed(1)
    from spg_motion.adapters import guided_diffusion as gd

    unmasked = gd.enable_spg(_mini(50), 0.5, 5, 0.1, 0.8, dim=1)
    other = unmasked.p_sample_loop(_LengthMock(), (3, 16, 6), model_kwargs=kwargs)
    assert float((other - got).abs().max()) > 1e-3


def test_adapter_passes_the_length_mask_to_spg_core(monkeypatch):
    from spg_motion.adapters import guided_diffusion as gd
    from spg_motion.adapters import motiondiffuse as md

    seen = {}

    def spy(denoise, x0, abar, scale, kernel, dim=-1, mask=None, noise=None):
        seen.update(dim=dim, mask=mask)
        return x0

    monkeypatch.setattr(gd.spg_core, "spg", spy)
    d = md.enable_spg(_mini(), 0.3, 5)
    x = torch.randn(2, 7, 6)
    kwargs = dict(length=torch.tensor([[7], [3]]), xf_proj=torch.zeros(2, 3))
    d.p_mean_variance(_LengthMock(), x, torch.tensor([5, 5]), model_kwargs=kwargs)
    assert seen["dim"] == 1 and seen["mask"].shape == (2, 7, 1)
    assert seen["mask"][:, :, 0].tolist() == [[True] * 7, [True] * 3 + [False] * 4]


# ---------------------------------------------------------------- the upstream run


@pytest.fixture(scope="module")
def rows():
    from spg_motion.verify import upstream

    return upstream.run(NAME, _util.checkout(NAME), python=PYTHON)


@_util.needs_checkout(NAME)
def test_upstream_motiondiffuse_all_rows_pass(rows):
    _util.assert_all_pass(rows)


@_util.needs_checkout(NAME)
def test_upstream_motiondiffuse_covers_the_required_checks(rows):
    _util.assert_covers(
        rows,
        [
            "patch applies",
            "patched tree imports its spg_core.py == project's",
            "SPG off: patched loops bit-identical to unpatched",
            "SPG off: same model calls as unpatched",
            "SPG on: p_sample_loop (float64 run) vs reference",
            "SPG on: ddim_sample_loop (float64 run) vs reference",
            "SPG on: loops (float32) vs reference, on the sample's scale",
            "the float32 floor",
            "SPG on: +1 model call per guided step, 0 unguided",
            "adapter on unpatched == patched (bit-identical)",
            "adapter on unpatched: same model calls as patched",
            "no extra host read",
            "SPG on, only spg_scale and spg_kernel given (no interval): every step guided",
            "mask from length: padding content of x_T leaves real frames bit-identical",
            "control: without the length mask",
            "weak call under no_grad",
            "flags parse (visualization.py, evaluation.py) and reach DDPMTrainer's diffusion",
            "output names carry the SPG settings",
            "visualization.py: 1 network call per step, 2 on guided steps",
            "bad SPG flags: parser error naming the flag",
            "absent SPG settings (training options, old opt.txt): off",
            "bad spg_* kwargs: ValueError naming the argument",
        ],
    )
    assert all(r.check.startswith("motiondiffuse: ") for r in rows)
