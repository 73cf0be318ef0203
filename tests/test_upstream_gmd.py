"""GMD: the patch text, the GMD adapter, and (with SPG_UPSTREAM_GMD=PATH) the upstream checks.

The upstream tests run ``verify.upstream.run("gmd", PATH)`` (GMD's own loops, unpatched vs
patched, in child processes; ``SPG_UPSTREAM_PYTHON`` picks their interpreter) and skip
unless ``SPG_UPSTREAM_GMD`` points at a checkout of korrawe/guided-motion-diffusion at the
pinned commit. The others need no checkout.
"""

import argparse
import re

import pytest
import torch

import _util
import spg_core
from _util import PYTHON
from adapters import gmd as adapter
from verify import reference as ref
from verify.minidiffusion import MiniDiffusion
from verify.mocks import MockDenoiser, make_mask

CHECKOUT = _util.checkout("gmd")
needs_checkout = _util.needs_checkout("gmd")


# ---------------------------------------------------------------- the patch text


def test_patch_touches_only_the_expected_files():
    assert _util.touched("gmd") == {
        "spg_core.py",
        "diffusion/gaussian_diffusion.py",
        "utils/parser_util.py",
        "utils/model_util.py",
        "sample/generate.py",
        "eval/eval_humanml.py",
        "eval/eval_humanml_condition.py",
    }


def test_patch_hook_runs_weak_call_in_autocast_without_grad():
    added = [
        l[1:]
        for l in _util.read_patch("gmd").decode().splitlines()
        if l.startswith("+")
    ]
    text = "\n".join(added)
    hook = text[text.index("def spg_guide") :]
    hook = hook[: hook.index("return pred_xstart")]
    assert re.search(
        r"with th\.no_grad\(\):\s+with amp\.autocast\(enabled=self\.conf\.fp16\)", hook
    )
    assert "process_xstart" not in hook
    assert "_predict_eps_from_xstart" in hook


# ---------------------------------------------------------------- the adapter (no checkout)


def _mini(mean_type="EPSILON", n=20):
    betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 1000 // n))
    return MiniDiffusion(betas, tmap, mean_type=mean_type)


class _TwoHeadMini(MiniDiffusion):
    """MiniDiffusion that, like GMD's p_mean_variance, keeps the first head of a tuple output."""

    seconds = []

    def p_mean_variance(self, model, x, t, **kwargs):
        def first(x_, ts, **kw):
            out = model(x_, ts, **kw)
            self.seconds.append(out[1])
            return out[0]

        return super().p_mean_variance(first, x, t, **kwargs)


def test_adapter_two_head_guides_first_head_and_keeps_second():
    mock = MockDenoiser(4, pred="eps", seed=3)
    y = {"mask": make_mask([12, 16], 16)}
    betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 50))

    def two_head(x, ts, y=None):
        out = mock(x, ts, y)
        return out, out * 0 + 7.0

    single = adapter.enable_spg(MiniDiffusion(betas, tmap, "EPSILON"), 0.25, 3)
    torch.manual_seed(0)
    want = single.ddim_sample_loop(mock, (2, 4, 1, 16), model_kwargs={"y": y})
    double = adapter.enable_spg(_TwoHeadMini(betas, tmap, "EPSILON"), 0.25, 3)
    _TwoHeadMini.seconds = []
    torch.manual_seed(0)
    got = double.ddim_sample_loop(two_head, (2, 4, 1, 16), model_kwargs={"y": y})
    assert torch.equal(got, want)
    assert _TwoHeadMini.seconds and all(
        bool((s == 7.0).all()) for s in _TwoHeadMini.seconds
    )


@pytest.mark.parametrize(
    "args, want",
    [
        (argparse.Namespace(), None),
        (
            argparse.Namespace(spg_preset="gmd", spg_scale=None, spg_kernel=None),
            (0.1, 7),
        ),
        (
            argparse.Namespace(spg_preset="gmd-cfg", spg_scale=None, spg_kernel=5),
            (0.25, 5),
        ),
        (
            argparse.Namespace(
                spg_scale=0.3, spg_kernel=9, spg_start=0.2, spg_stop=0.6
            ),
            (0.3, 9),
        ),
        # the trajectory model (traj_only) takes spg_traj_*, not the motion preset
        (
            argparse.Namespace(
                traj_only=True, spg_preset="gmd", spg_traj_scale=0.2, spg_traj_kernel=3
            ),
            (0.2, 3),
        ),
        (argparse.Namespace(traj_only=True, spg_preset="gmd"), None),
    ],
)
def test_adapter_enable_from_args(args, want):
    d = adapter.enable_from_args(_mini(), args)
    state = getattr(d, "_spg_adapter", None)
    if want is None:
        assert state is None
    else:
        assert (state["scale"], state["kernel"]) == want
        assert (state["start"], state["stop"]) == (
            getattr(args, "spg_start", 0.0),
            getattr(args, "spg_stop", 1.0),
        )
    adapter.disable_spg(d)
    assert not hasattr(d, "_spg_adapter")


def test_adapter_presets_are_the_papers():
    assert adapter.PRESETS == ("gmd", "gmd-cfg")
    assert spg_core.PRESETS["gmd"] == {"scale": 0.1, "kernel": 7}
    assert spg_core.PRESETS["gmd-cfg"] == {"scale": 0.25, "kernel": 3}


# ---------------------------------------------------------------- the upstream checks


@pytest.fixture(scope="module")
def rows():
    from verify import upstream

    return upstream.run("gmd", CHECKOUT, python=PYTHON)


@needs_checkout
def test_upstream_gmd_all_rows_pass(rows):
    _util.assert_all_pass(rows)


@needs_checkout
def test_upstream_gmd_covers_the_required_checks(rows):
    _util.assert_covers(
        rows,
        [
            "patch applies",
            "SPG off: patched loops bit-identical",
            "SPG off: same model calls",
            "motion p_sample_loop vs reference",
            "motion ddim_sample_loop vs reference",
            "traj p_sample_loop vs reference",
            "traj ddim_sample_loop vs reference",
            "adapter on unpatched == patched",
            "weak term detached",
            "autocast",
            "flags parse",
            "two stages",
            "bad SPG flags",
        ],
    )
