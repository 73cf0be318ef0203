"""PriorMDM: the patch text, the adapter, and (with SPG_UPSTREAM_PRIORMDM=PATH) the upstream checks.

The upstream tests run ``spg_motion.verify.upstream.run("priormdm", PATH)`` (PriorMDM's own loops:
plain, DoubleTake with its handshakes, ComMDM two-person, fine-tuned control; its CFG,
unconditioned and blending wrappers and its CLI, unpatched vs patched, in child processes;
``SPG_UPSTREAM_PYTHON`` picks their interpreter). They skip unless ``SPG_UPSTREAM_PRIORMDM``
points at a checkout of priorMDM/priorMDM at the pinned commit. The tests of the patch text
and of the adapter need no checkout and always run.
"""

import argparse
import ast
import sys

import numpy as np
import pytest
import torch

import _util
import spg_core
from _util import PYTHON, snapshot
from spg_motion.verify import upstream

CHECKOUT = _util.checkout("priormdm")
needs_checkout = _util.needs_checkout("priormdm")
ENTRY_POINTS = [
    "sample/double_take.py",
    "sample/two_person_text2motion.py",
    "sample/two_person_prefix_completion.py",
    "sample/finetuned_motion_control.py",
    "eval/eval_humanml_double_take.py",
    "eval/eval_babel.py",
    "eval/eval_finetuned_motion_control.py",
    "eval/eval_multi.py",
]


def _section(path: str) -> str:
    return _util.section("priormdm", path)


def _lines(path: str, sign: str):
    return _util.lines("priormdm", path, sign)


def _added(path: str) -> str:
    return _util.added("priormdm", path)


# ---------------------------------------------------------------- the patch text


def test_patch_touches_only_the_expected_files():
    assert _util.touched("priormdm") == {
        "spg_core.py",
        "diffusion/gaussian_diffusion.py",
        "diffusion/inpainting_gaussian_diffusion.py",
        "utils/parser_util.py",
        "utils/model_util.py",
    } | set(ENTRY_POINTS)


def test_sampling_code_only_gains_lines():
    # p_mean_variance, the inpainting block, p_sample_multi, DoubleTake: every upstream line kept
    for path in (
        "diffusion/gaussian_diffusion.py",
        "diffusion/inpainting_gaussian_diffusion.py",
        "utils/parser_util.py",
        "utils/model_util.py",
    ):
        assert _lines(path, "-") == [], path
    for path in ENTRY_POINTS:  # one import line gains spg_name
        removed, added = _lines(path, "-"), _lines(path, "+")
        assert len(removed) == 1 and removed[0].startswith(
            "from utils.parser_util import "
        )
        assert removed[0] + ", spg_name" in added
        assert any("spg_name(args)" in line for line in added), path


def test_hook_sits_after_the_model_call_and_before_inpainting():
    _util.assert_hook_after_model_call_before_inpainting("priormdm")


def test_hook_uses_the_spaced_t_no_grad_the_mask_rule_and_the_same_kwargs():
    guide = _util.spg_guide("priormdm")
    assert "with th.no_grad():" in guide
    assert "model(x_t, self._scale_timesteps(t), **model_kwargs)" in guide
    assert "_extract_into_tensor(self.alphas_cumprod, t, x.shape)" in guide
    assert "mask=self.spg_mask(x, model_kwargs['y'])" in guide
    assert "_predict_eps_from_xstart" in guide and "_predict_xstart_from_eps" in guide
    read = guide.index("int(t[0])")
    assert 0 <= guide.find("if (self.spg_start, self.spg_stop) != (0., 1.):") < read
    assert guide.count("int(t[0])") == 1
    assert "x_t * (1 - keep) + x * keep" in guide and "spg_keeps_inpainted()" in guide


def test_mask_rule_canonical_frame_then_lengths_then_mask():
    guide = _util.spg_guide("priormdm")
    rule = guide[guide.index("def spg_mask") : guide.index("def spg_keeps_inpainted")]
    two, lengths, mask = (
        rule.index("'other_motion'"),
        rule.index("if 'lengths' in y"),
        rule.index("return y.get('mask')"),
    )
    assert two < lengths < mask
    assert "mask = frames > 0" in rule
    assert "frames < lengths.view(-1, 1)" in rule
    assert "y['mask'].shape[-1] == seq_len" in rule


def test_noise_free_inpainting_is_kept_where_priormdm_keeps_it():
    assert "return self.multi_train_mode == 'prefix'" in _util.spg_guide("priormdm")
    inp = _added("diffusion/inpainting_gaussian_diffusion.py")
    assert "def spg_keeps_inpainted(self):" in inp and "return True" in inp


def test_flags_in_sampling_and_evaluation_options_and_both_parse_paths():
    s = _section("utils/parser_util.py")
    for flag in [
        "--spg_scale",
        "--spg_kernel",
        "--spg_start",
        "--spg_stop",
        "--spg_preset",
    ]:
        assert flag in s
    added = _added("utils/parser_util.py")
    assert "choices=list(spg_core.PRESETS)" in added
    assert "prefix='--spg_'" in added and "spg_core.resolve(" in added
    assert s.count("+    add_spg_options(group)") == 2  # sampling, evaluation
    # parse_and_load_from_model and parse_and_load_from_multiple_models (inpainting)
    assert added.count("        apply_spg_rules(parser, args)") == 2
    assert "def add_diffusion_options" not in s  # no hunk in the diffusion group


def test_no_priormdm_presets():
    # the paper has none for PriorMDM: the flags offer the paper's presets only
    words = ("prior", "double", "commdm", "babel", "pw3d", "finetuned")
    assert not [p for p in spg_core.PRESETS if any(w in p for w in words)]


def test_create_gaussian_diffusion_treats_absent_settings_as_off():
    _util.assert_absent_settings_off("priormdm")


def test_spg_name_suffix_like_mdm():
    added = _added("utils/parser_util.py")
    assert "f'_spg{args.spg_scale}_k{args.spg_kernel}'" in added
    assert "f'_from{args.spg_start}_to{args.spg_stop}'" in added
    assert "getattr(args, 'spg_scale', 0.) == 0." in added


def test_added_python_parses_as_python_37():
    if sys.version_info < (3, 8):
        pytest.skip("ast.parse(feature_version=...) needs Python 3.8+")
    added = _added("diffusion/gaussian_diffusion.py")
    method = added[added.index("    def spg_guide") :]
    ast.parse("class X:\n" + method, feature_version=(3, 7))  # novermin
    added = _added("utils/parser_util.py")
    for name in ("def apply_spg_rules", "def spg_name", "def add_spg_options"):
        body = added[added.index(name) :].split("\n\n\n")[0]
        ast.parse(body, feature_version=(3, 7))  # novermin


# ---------------------------------------------------------------- the adapter


def _mini(cls_name: str = "MiniDiffusion"):
    from spg_motion.verify.minidiffusion import MiniDiffusion

    from spg_motion.verify import reference as ref

    cls = type(cls_name, (MiniDiffusion,), {})
    return cls(np.asarray(ref.betas_for("cosine", 10)))


def test_adapter_mask_rule():
    from spg_motion.adapters.priormdm import spg_mask

    x = torch.zeros(2, 3, 1, 6)
    stale = torch.ones(2, 1, 1, 6, dtype=torch.bool)
    m = spg_mask(x, {"mask": stale, "lengths": torch.tensor([6, 4])})  # DoubleTake
    assert m.shape == (2, 1, 1, 6) and m[1, 0, 0].tolist() == [1, 1, 1, 1, 0, 0]
    assert spg_mask(
        x, {"mask": stale[:1, ..., :2].expand(2, 1, 1, 2), "lengths": [3, 6]}
    )[0, 0, 0].tolist() == [1, 1, 1, 0, 0, 0]
    # two persons: frame 0 (the canonical pose) never counts; y['mask'] only if it fits
    two = {"other_motion": x, "mask": torch.ones(2, 1, 1, 5, dtype=torch.bool)}
    assert spg_mask(x, two).tolist() == [0, 1, 1, 1, 1, 1]
    fit = torch.tensor([1, 1, 1, 1, 1, 0], dtype=torch.bool).view(1, 1, 1, 6)
    got = spg_mask(x, dict(two, mask=fit.expand(2, 1, 1, 6), lengths=[1, 1]))
    assert got.reshape(2, 6)[0].tolist() == [0, 1, 1, 1, 1, 0]
    assert spg_mask(x, {"mask": stale}) is stale
    assert spg_mask(x, {}) is None


def test_adapter_keeps_inpainted_only_where_priormdm_does():
    from spg_motion.adapters import priormdm

    assert priormdm.keeps_inpainted(_mini("InpaintingGaussianDiffusion"))
    prefix = _mini()
    prefix.multi_train_mode = "prefix"
    assert priormdm.keeps_inpainted(prefix)
    assert not priormdm.keeps_inpainted(_mini())
    x = torch.zeros(1, 2, 1, 3, dtype=torch.float64)
    keep = priormdm.spg_keep(x, {"inpainting_mask": torch.tensor([True, False, True])})
    assert keep.dtype == torch.float64 and keep[0, 0, 0].tolist() == [1.0, 0.0, 1.0]
    assert priormdm.spg_keep(x, {}) is None


@pytest.mark.parametrize("cls_name", ["MiniDiffusion", "InpaintingGaussianDiffusion"])
def test_adapter_step_equals_reference(cls_name):
    from spg_motion.adapters import priormdm
    from spg_motion.verify import reference as ref
    from spg_motion.verify.mocks import MockDenoiser

    d = priormdm.enable_spg(_mini(cls_name), 0.5, 3)
    mock = MockDenoiser(6, seed=3)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 6, 1, 9, generator=g)
    inp = torch.zeros(2, 6, 1, 9, dtype=torch.bool)
    inp[:, :2] = True  # two controlled features
    y = {"other_motion": torch.randn(2, 6, 1, 9, generator=g), "inpainting_mask": inp}
    t = torch.full((2,), 6, dtype=torch.long)
    torch.manual_seed(5)
    got = d.p_mean_variance(mock, x, t, model_kwargs={"y": y})["pred_xstart"]
    keep = inp.double() if cls_name != "MiniDiffusion" else None
    x64 = x.double()

    def denoise(xt):
        if keep is not None:
            xt = xt * (1 - keep) + x64 * keep
        return mock(xt, t, y)

    mask = torch.arange(9) > 0
    torch.manual_seed(5)
    want = ref.spg(denoise, mock(x64, t, y), d.alphas_cumprod[6], 0.5, 3, -1, mask)
    assert (got.double() - want).abs().max() < 1e-5
    priormdm.disable_spg(d)
    assert not hasattr(d, "_spg_adapter")


def test_adapter_enable_from_args_and_bad_hooks():
    from spg_motion.adapters import guided_diffusion, priormdm

    d = priormdm.enable_from_args(
        _mini(), argparse.Namespace(spg_preset="mdm-humanml3d", spg_kernel=7)
    )
    state = d._spg_adapter
    assert (state["scale"], state["kernel"]) == (0.3, 7)
    assert state["mask_fn"] is priormdm.mask_fn and state["keep_fn"] is None
    d = priormdm.enable_from_args(_mini(), argparse.Namespace())
    assert not hasattr(d, "_spg_adapter")
    for name in ("mask_fn", "keep_fn"):
        with pytest.raises(ValueError, match=name):
            guided_diffusion.enable_spg(_mini(), 0.3, 5, **{name: "nope"})


# ---------------------------------------------------------------- with a checkout


@pytest.fixture(scope="module")
def verified():
    before = snapshot(CHECKOUT)
    rows = upstream.run("priormdm", CHECKOUT, python=PYTHON)
    return rows, before, snapshot(CHECKOUT)


@needs_checkout
def test_upstream_priormdm_all_rows_pass(verified):
    _util.assert_all_pass(verified[0])


@needs_checkout
def test_upstream_priormdm_covers_the_required_checks(verified):
    _util.assert_covers(
        verified[0],
        [
            "patch applies",
            "imports its spg_core.py == project's",
            "SPG off: patched loops bit-identical to unpatched",
            "SPG off: same model calls as unpatched",
            "p_sample_loop (float64 run) vs reference",
            "ddim_sample_loop (float64 run) vs reference",
            "loops (float32) vs reference",
            "every step (float64 run): DoubleTake/two-person/control",
            "every step (float32): DoubleTake/two-person/control",
            "inpainting overwrites after SPG",
            "DoubleTake handshakes still shared",
            "+1 model call per guided step",
            "weak call under no_grad",
            "adapter on unpatched == patched",
            "adapter on unpatched: same model calls",
            "no extra host read",
            "no extra host read (patch, adapter), DoubleTake/two-person/control",
            "only spg_scale and spg_kernel given (no interval): every step guided",
            "flags parse",
            "bad SPG flags",
            "absent SPG args",
            "bad spg_* kwargs",
            "output/log names carry the settings",
            "compare: the tree imports its spg_compare.py",
            "compare: every method off: loops bit-identical to unpatched",
            "compare: ICG (float64 run) vs reference",
            "compare: SG (float64 run) vs reference",
            "compare: SPG with SAG's deterministic noise (float64 run) vs reference",
        ],
    )
    assert len(verified[0]) == 42  # 24 SPG rows + 18 compare rows


@needs_checkout
def test_upstream_priormdm_leaves_the_checkout_untouched(verified):
    assert verified[1] == verified[2]
