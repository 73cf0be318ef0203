"""OmniControl: the patch text, the adapter, and (with SPG_UPSTREAM_OMNICONTROL=PATH) the upstream checks.

The upstream tests run ``spg_motion.verify.upstream.run("omnicontrol", PATH)`` (OmniControl's own
sampling loop, ControlNet model, spatial guidance, CFG wrapper and CLI, unpatched vs patched,
in child processes; ``SPG_UPSTREAM_PYTHON`` picks their interpreter). They skip unless
``SPG_UPSTREAM_OMNICONTROL`` points at a checkout of neu-vi/OmniControl at the pinned commit.
The tests of the patch text and of the adapter need no checkout and always run.
"""

import argparse
import ast
import sys

import pytest

import _util
import spg_core
from _util import PYTHON, snapshot
from spg_motion.verify import upstream

CHECKOUT = _util.checkout("omnicontrol")
OMNI_PRESETS = ["omnicontrol-spatial", "omnicontrol-spatial-prompt"]
needs_checkout = _util.needs_checkout("omnicontrol")


def _section(path: str) -> str:
    return _util.section("omnicontrol", path)


def _lines(path: str, sign: str):
    return _util.lines("omnicontrol", path, sign)


def _added(path: str) -> str:
    return _util.added("omnicontrol", path)


# ---------------------------------------------------------------- the patch text


def test_patch_touches_only_the_expected_files():
    assert _util.touched("omnicontrol") == {
        "spg_core.py",
        "diffusion/gaussian_diffusion.py",
        "utils/parser_util.py",
        "utils/model_util.py",
        "sample/generate.py",
        "eval/eval_humanml.py",
    }


def test_sampling_code_only_gains_lines():
    # p_mean_variance, the inpainting block, guide() and p_sample keep every upstream line
    assert _lines("diffusion/gaussian_diffusion.py", "-") == []
    assert _lines("utils/parser_util.py", "-") == []


def test_hook_sits_after_the_model_call_and_before_inpainting():
    _util.assert_hook_after_model_call_before_inpainting("omnicontrol")
    assert "self.guide(" not in _added("diffusion/gaussian_diffusion.py")


def test_weak_call_gets_the_same_model_kwargs_spaced_t_no_grad_and_mask():
    # the same model (CFG wrapper + ControlNet) and the same kwargs (text, hint, CFG scale)
    guide = _util.spg_guide("omnicontrol")
    assert "model(x_t, self._scale_timesteps(t), **model_kwargs)" in guide
    _util.assert_guide_uses_spaced_t_no_grad_and_mask("omnicontrol")


def test_flags_in_sampling_and_evaluation_options_with_omnicontrol_presets():
    s = _section("utils/parser_util.py")
    for flag in ["--spg_scale", "--spg_kernel", "--spg_start", "--spg_stop"]:
        assert flag in s
    added = _added("utils/parser_util.py")
    assert "choices=%r" % OMNI_PRESETS in added.replace('"', "'")
    assert all(p in spg_core.PRESETS for p in OMNI_PRESETS)
    assert "prefix='--spg_'" in added and "spg_core.resolve(" in added
    assert s.count("+    add_spg_options(group)") == 2
    assert "def add_diffusion_options" not in s  # no hunk in the diffusion group


def test_create_gaussian_diffusion_treats_absent_settings_as_off():
    _util.assert_absent_settings_off("omnicontrol")


def test_entry_points_record_the_settings():
    assert "_spg{args.spg_scale}_k{args.spg_kernel}" in _added("eval/eval_humanml.py")
    gen = _added("sample/generate.py")
    assert "'spg': spg" in gen and "'_spg{}_k{}'" in gen


def test_added_python_parses_as_python_37():
    if sys.version_info < (3, 8):
        pytest.skip("ast.parse(feature_version=...) needs Python 3.8+")
    added = _added("diffusion/gaussian_diffusion.py")
    method = added[added.index("    def spg_guide") :]
    ast.parse("class X:\n" + method, feature_version=(3, 7))
    added = _added("utils/parser_util.py")
    for name in ("def apply_spg_rules", "def add_spg_options"):
        body = added[added.index(name) :].split("\n\n\n")[0]
        ast.parse(body, feature_version=(3, 7))


# ---------------------------------------------------------------- the adapter


def _mini():
    import numpy as np

    from spg_motion.verify.minidiffusion import MiniDiffusion

    return MiniDiffusion(np.linspace(1e-4, 0.02, 10))


def test_adapter_enable_from_args_resolves_presets_and_absent_is_off():
    from spg_motion.adapters import omnicontrol

    assert list(omnicontrol.PRESETS) == OMNI_PRESETS
    d = omnicontrol.enable_from_args(
        _mini(), argparse.Namespace(spg_preset="omnicontrol-spatial")
    )
    state = d._spg_adapter
    assert (state["scale"], state["kernel"]) == (0.1, 3)
    d = omnicontrol.enable_from_args(
        _mini(),
        argparse.Namespace(
            spg_preset="omnicontrol-spatial-prompt",
            spg_scale=None,
            spg_kernel=5,
            spg_start=0.0,
            spg_stop=0.5,
        ),
    )
    state = d._spg_adapter
    assert (state["scale"], state["kernel"], state["stop"]) == (0.2, 5, 0.5)
    omnicontrol.disable_spg(d)
    assert not hasattr(d, "_spg_adapter")
    d = omnicontrol.enable_from_args(_mini(), argparse.Namespace())
    assert not hasattr(d, "_spg_adapter")


# ---------------------------------------------------------------- with a checkout


@pytest.fixture(scope="module")
def verified():
    before = snapshot(CHECKOUT)
    rows = upstream.run("omnicontrol", CHECKOUT, python=PYTHON)
    return rows, before, snapshot(CHECKOUT)


@needs_checkout
def test_upstream_omnicontrol_all_rows_pass(verified):
    _util.assert_all_pass(verified[0])


@needs_checkout
def test_upstream_omnicontrol_covers_the_required_checks(verified):
    _util.assert_covers(
        verified[0],
        [
            "patch applies",
            "imports its spg_core.py == project's",
            "SPG off: patched loops bit-identical to unpatched",
            "SPG off: same model calls as unpatched",
            "no hint, all 3 (float64 run) vs reference",
            "loops (float32) vs reference, no hint (1000 steps",
            "loops (float32) vs reference, no hint (50 steps",
            "SPG off: patched vs reference (1000 steps +cfg; float32 drift)",
            "+1 model call per guided step",
            "adapter on unpatched == patched",
            "only spg_scale and spg_kernel given",
            "hint: every call (main, weak, CFG uncond) gets hint+text, runs ControlNet",
            "hint: spatial guide() once per step after SPG",
            "no extra host read",
            "flags parse",
            "bad SPG flags",
            "absent SPG args",
        ],
    )


@needs_checkout
def test_upstream_omnicontrol_leaves_the_checkout_untouched(verified):
    assert verified[1] == verified[2]
