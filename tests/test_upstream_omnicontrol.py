"""OmniControl: the patch text, the adapter, and (with SPG_UPSTREAM_OMNICONTROL=PATH) the upstream checks.

The upstream tests run ``verify.upstream.run("omnicontrol", PATH)`` (OmniControl's own
sampling loop, ControlNet model, spatial guidance, CFG wrapper and CLI, unpatched vs patched,
in child processes; ``SPG_UPSTREAM_PYTHON`` picks their interpreter). They skip unless
``SPG_UPSTREAM_OMNICONTROL`` points at a checkout of neu-vi/OmniControl at the pinned commit.
The tests of the patch text and of the adapter need no checkout and always run.
"""

import argparse
import ast
import hashlib
import os
import subprocess
import sys

import pytest

import spg_core
from patches import refresh
from verify import upstream

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATCH = os.path.join(ROOT, "patches", "omnicontrol.patch")
CHECKOUT = os.environ.get("SPG_UPSTREAM_OMNICONTROL")
PYTHON = os.environ.get("SPG_UPSTREAM_PYTHON") or None
REPO, COMMIT = upstream.PINS["omnicontrol"]
OMNI_PRESETS = ["omnicontrol-spatial", "omnicontrol-spatial-prompt"]

needs_checkout = pytest.mark.skipif(
    not CHECKOUT,
    reason="set SPG_UPSTREAM_OMNICONTROL to a checkout of %s at %s" % (REPO, COMMIT),
)


def _patch() -> bytes:
    with open(PATCH, "rb") as f:
        return f.read()


def _section(path: str) -> str:
    for s in refresh.split_sections(_patch())[1]:
        if refresh.section_path(s) == path:
            return s.decode("utf-8")
    raise AssertionError("the patch does not touch %s" % path)


def _lines(path: str, sign: str):
    return [
        l[1:]
        for l in _section(path).splitlines()
        if l.startswith(sign) and not l.startswith(sign * 3 + " ")
    ]


def _added(path: str) -> str:
    return "\n".join(_lines(path, "+"))


# ---------------------------------------------------------------- the patch text


def test_patch_header_names_repo_and_pinned_commit():
    header = refresh.split_sections(_patch())[0].decode()
    assert "Repository: %s" % REPO in header
    assert "Commit:     %s" % COMMIT in header


def test_patch_touches_only_the_expected_files():
    paths = {refresh.section_path(s) for s in refresh.split_sections(_patch())[1]}
    assert paths == {
        "spg_core.py",
        "diffusion/gaussian_diffusion.py",
        "utils/parser_util.py",
        "utils/model_util.py",
        "sample/generate.py",
        "eval/eval_humanml.py",
    }


def test_vendored_core_is_byte_identical():
    with open(os.path.join(ROOT, "spg_core.py"), "rb") as f:
        assert refresh.vendored(_patch()) == f.read()
    assert refresh.refreshed(_patch(), refresh.vendored(_patch())) == _patch()


def test_sampling_code_only_gains_lines():
    # p_mean_variance, the inpainting block, guide() and p_sample keep every upstream line
    assert _lines("diffusion/gaussian_diffusion.py", "-") == []
    assert _lines("utils/parser_util.py", "-") == []


def test_hook_sits_after_the_model_call_and_before_inpainting():
    s = _section("diffusion/gaussian_diffusion.py")
    call = s.index(" model_output = model(x, self._scale_timesteps(t), **model_kwargs)")
    hook = s.index("+            model_output = self.spg_guide(")
    inpaint = s.index(" if 'inpainting_mask' in model_kwargs['y'].keys()")
    assert call < hook < inpaint
    assert "self.guide(" not in _added("diffusion/gaussian_diffusion.py")


def test_weak_call_gets_the_same_model_kwargs_spaced_t_no_grad_and_mask():
    added = _added("diffusion/gaussian_diffusion.py")
    guide = added[added.index("def spg_guide") :]
    # the same model (CFG wrapper + ControlNet) and the same kwargs (text, hint, CFG scale)
    assert "model(x_t, self._scale_timesteps(t), **model_kwargs)" in guide
    assert "with th.no_grad():" in guide
    assert "_extract_into_tensor(self.alphas_cumprod, t, x.shape)" in guide
    assert "mask=model_kwargs['y'].get('mask')" in guide
    assert "_predict_eps_from_xstart" in guide and "_predict_xstart_from_eps" in guide
    read = guide.index("int(t[0])")
    assert 0 <= guide.find("if (self.spg_start, self.spg_stop) != (0., 1.):") < read
    assert guide.count("int(t[0])") == 1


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
    added = _added("utils/model_util.py")
    for key, default in [
        ("scale", "0."),
        ("kernel", "5"),
        ("start", "0."),
        ("stop", "1."),
    ]:
        assert "spg_%s=getattr(args, 'spg_%s', %s)" % (key, key, default) in added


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

    from verify.minidiffusion import MiniDiffusion

    return MiniDiffusion(np.linspace(1e-4, 0.02, 10))


def test_adapter_enable_from_args_resolves_presets_and_absent_is_off():
    from adapters import omnicontrol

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


def _snapshot(path: str):
    """HEAD, full status (untracked too) and a hash of every path, size and mtime outside .git."""
    h = hashlib.sha1()
    for d, dirs, files in os.walk(path):
        dirs[:] = sorted(x for x in dirs if x != ".git")
        for f in sorted(files) + dirs:
            st = os.lstat(os.path.join(d, f))
            h.update(
                (
                    "%s %d %d\n" % (os.path.join(d, f), st.st_size, st.st_mtime_ns)
                ).encode()
            )

    def git(*args):
        return subprocess.run(
            ["git"] + list(args),
            cwd=path,
            stdout=subprocess.PIPE,
            universal_newlines=True,
        ).stdout

    return git("rev-parse", "HEAD"), git("status", "--porcelain"), h.hexdigest()


@pytest.fixture(scope="module")
def verified():
    before = _snapshot(CHECKOUT)
    rows = upstream.run("omnicontrol", CHECKOUT, python=PYTHON)
    return rows, before, _snapshot(CHECKOUT)


@needs_checkout
def test_upstream_omnicontrol_all_rows_pass(verified):
    rows = verified[0]
    failed = [r for r in rows if not r.ok]
    assert rows and not failed, failed


@needs_checkout
def test_upstream_omnicontrol_covers_the_required_checks(verified):
    names = " | ".join(r.check for r in verified[0])
    for part in [
        "patch applies",
        "imports its spg_core.py == project's",
        "SPG off: patched p_sample_loop bit-identical to unpatched",
        "SPG off: same model calls as unpatched",
        "SPG on, no hint: patched vs reference (1000 steps",
        "SPG on, no hint: patched vs reference (50 steps",
        "+1 model call per guided step",
        "adapter on unpatched == patched, with and without hint",
        "hint: every call (main, weak, CFG uncond) gets hint+text, runs ControlNet",
        "hint: spatial guide() once per step after SPG",
        "no extra host read",
        "flags parse",
        "bad SPG flags",
        "absent SPG args",
    ]:
        assert part in names, part


@needs_checkout
def test_upstream_omnicontrol_leaves_the_checkout_untouched(verified):
    assert verified[1] == verified[2]
