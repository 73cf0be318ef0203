"""GMD: the patch text, the GMD adapter, and (with SPG_UPSTREAM_GMD=PATH) the upstream checks.

The upstream tests run ``spg_motion.verify.upstream.run("gmd", PATH)`` (GMD's own loops, unpatched vs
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
from spg_motion.adapters import gmd as adapter
from spg_motion.verify import reference as ref
from spg_motion.verify.minidiffusion import MiniDiffusion
from spg_motion.verify.mocks import MockDenoiser, make_mask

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


def test_patch_create_gaussian_diffusion_reads_spg_star_whatever_traj_only():
    # the bug: create_gaussian_diffusion took spg_traj_* whenever args.traj_only, so a
    # trajectory model sampled on its own ignored --spg_scale
    _util.assert_absent_settings_off("gmd")
    text = _util.added("gmd", "utils/model_util.py")
    assert "traj_only" not in text and "spg_traj" not in text


@pytest.mark.parametrize(
    "path, parser",
    [
        ("sample/generate.py", "generate_args"),
        ("eval/eval_humanml_condition.py", "eval_args"),
    ],
)
def test_patch_load_traj_model_gives_its_model_spg_traj(path, parser):
    # the choice is made where two-stage sampling loads its trajectory model: right after
    # load_traj_model re-parses the command line, before its create_model_and_diffusion
    s = _util.section("gmd", path)
    assert "def load_traj_model(data):" in s, "no hunk in load_traj_model"
    hunk = s[s.index("def load_traj_model(data):") :].split("\n@@")[0].splitlines()
    i = hunk.index("     args_traj = %s(model_path=traj_model_path)" % parser)
    added = []
    for line in hunk[i + 1 :]:
        if not line.startswith("+"):
            break
        added.append(line[1:].strip())
    assert [l for l in added if not l.startswith("#")] == [
        "args_traj.spg_scale = args_traj.spg_traj_scale",
        "args_traj.spg_kernel = args_traj.spg_traj_kernel",
    ]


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


_TWO = dict(two_stage_traj=True)


@pytest.mark.parametrize(
    "args, kw, want",
    [
        (argparse.Namespace(), {}, None),
        (
            argparse.Namespace(spg_preset="gmd", spg_scale=None, spg_kernel=None),
            {},
            (0.1, 7),
        ),
        (
            argparse.Namespace(spg_preset="gmd-cfg", spg_scale=None, spg_kernel=5),
            {},
            (0.25, 5),
        ),
        (
            argparse.Namespace(
                spg_scale=0.3, spg_kernel=9, spg_start=0.2, spg_stop=0.6
            ),
            {},
            (0.3, 9),
        ),
        # a trajectory model sampled on its own (traj_only) takes spg_*, as any sampled model
        (argparse.Namespace(traj_only=True, spg_scale=0.1, spg_kernel=5), {}, (0.1, 5)),
        (
            argparse.Namespace(
                traj_only=True, spg_preset="gmd", spg_traj_scale=0.2, spg_traj_kernel=3
            ),
            {},
            (0.1, 7),
        ),
        (argparse.Namespace(traj_only=True, spg_traj_scale=0.2), {}, None),
        # the trajectory model of two-stage generation takes spg_traj_*, never the preset
        (
            argparse.Namespace(
                spg_preset="gmd",
                spg_scale=0.1,
                spg_kernel=7,
                spg_traj_scale=0.2,
                spg_traj_kernel=3,
                spg_start=0.1,
            ),
            _TWO,
            (0.2, 3),
        ),
        (argparse.Namespace(traj_only=True, spg_traj_scale=0.2), _TWO, (0.2, 5)),
        (argparse.Namespace(spg_preset="gmd", spg_scale=0.1, spg_kernel=7), _TWO, None),
        (argparse.Namespace(), _TWO, None),
    ],
)
def test_adapter_enable_from_args(args, kw, want):
    d = adapter.enable_from_args(_mini(), args, **kw)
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


def test_adapter_two_stage_traj_is_keyword_only():
    with pytest.raises(TypeError):
        adapter.enable_from_args(_mini(), argparse.Namespace(), True)


def test_adapter_from_args_guides_a_directly_sampled_trajectory_model():
    # GMD's args of a trajectory model (traj_only from its args.json) with --spg_scale 0.1:
    # the eps loop is guided, as enable_spg(d, 0.1, 5) guides it; --spg_traj_scale is not
    mock = MockDenoiser(4, pred="eps", seed=4)
    y = {"mask": make_mask([12, 16], 16)}

    def run(d):
        torch.manual_seed(1)
        return d.ddim_sample_loop(mock, (2, 4, 1, 16), model_kwargs={"y": y})

    args = argparse.Namespace(traj_only=True, spg_scale=0.1, spg_traj_scale=0.0)
    off = run(_mini())
    got = run(adapter.enable_from_args(_mini(), args))
    assert torch.equal(got, run(adapter.enable_spg(_mini(), 0.1, 5)))
    assert (got - off).abs().max() > 1e-3
    args = argparse.Namespace(traj_only=True, spg_scale=0.0, spg_traj_scale=0.2)
    assert torch.equal(run(adapter.enable_from_args(_mini(), args)), off)
    assert not torch.equal(run(adapter.enable_from_args(_mini(), args, **_TWO)), off)


def test_adapter_presets_are_the_papers():
    assert adapter.PRESETS == ("gmd", "gmd-cfg")
    assert spg_core.PRESETS["gmd"] == {"scale": 0.1, "kernel": 7}
    assert spg_core.PRESETS["gmd-cfg"] == {"scale": 0.25, "kernel": 3}


# ---------------------------------------------------------------- the upstream checks


@pytest.fixture(scope="module")
def rows():
    from spg_motion.verify import upstream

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
            "vs reference, motion p_sample_loop",
            "vs reference, motion ddim_sample_loop",
            "vs reference, traj p_sample_loop",
            "vs reference, traj ddim_sample_loop",
            "motion ddim_sample_loop (float64 run) vs reference",
            "float32 floor: SPG off",
            "one p_mean_variance step",
            "only spg_scale and spg_kernel given",
            "adapter on unpatched == patched",
            "weak term detached",
            "autocast",
            "flags parse",
            "direct sampling of an eps trajectory model (traj_only in its args.json): "
            "its diffusion gets --spg_*, not --spg_traj_*",
            "direct sampling of an eps trajectory model, --spg_scale 0.1: loop vs reference",
            "--spg_traj_scale alone: loop bit-identical to SPG off",
            "two stages (load_traj_model) of generate, eval_humanml_condition: "
            "trajectory diffusion gets --spg_traj_*, motion --spg_*",
            "two stages (load_traj_model): guided loops vs reference",
            "two stages (load_traj_model): unguided stage bit-identical to SPG off",
            "direct and two stages: adapter (enable_from_args) on unpatched == patched",
            "bad SPG flags",
        ],
    )
