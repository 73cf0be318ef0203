"""CondMDI: the patch text, the CondMDI adapter, and (with SPG_UPSTREAM_CONDMDI=PATH) the upstream checks.

The upstream tests run ``spg_motion.verify.upstream.run("condmdi", PATH)`` (CondMDI's own loops, keyframe
paths, CFG wrapper and CLI, unpatched vs patched, in child processes; ``SPG_UPSTREAM_PYTHON``
picks their interpreter) and skip unless ``SPG_UPSTREAM_CONDMDI`` points at a checkout of
setarehc/diffusion-motion-inbetweening at the pinned commit. The others need no checkout.
"""

import argparse
import ast
import re
import sys

import pytest

import _util
import spg_core
from _util import PYTHON, snapshot
from spg_motion.adapters import condmdi as adapter
from spg_motion.verify import reference as ref
from spg_motion.verify.minidiffusion import MiniDiffusion

NAME = "condmdi"
CHECKOUT = _util.checkout(NAME)
needs_checkout = _util.needs_checkout(NAME)
GD = "diffusion/gaussian_diffusion.py"
ENTRY_POINTS = [
    "sample/synthesize.py",
    "sample/conditional_synthesis.py",
    "sample/edit.py",
    "eval/eval_humanml_condmdi.py",
]


def _added(path: str) -> str:
    return _util.added(NAME, path)


# ---------------------------------------------------------------- the patch text


def test_patch_touches_only_the_expected_files():
    assert _util.touched(NAME) == {
        "spg_core.py",
        GD,
        "utils/parser_util.py",
        "utils/model_util.py",
    } | set(ENTRY_POINTS)


def test_patch_removes_only_lines_it_extends():
    # sampling code only gains lines; elsewhere an import or a name is extended
    removed = {
        GD: [],
        "utils/model_util.py": [],
        "utils/parser_util.py": ["from typing import Tuple, Union"],
        "sample/synthesize.py": ["from utils.parser_util import generate_args"],
        "sample/conditional_synthesis.py": [
            "from utils.parser_util import cond_synt_args"
        ],
        "sample/edit.py": ["from utils.parser_util import cond_synt_args"],
        "eval/eval_humanml_condmdi.py": [
            "from utils.parser_util import our_eval_args # , evaluation_parser",
            "    save_dir = os.path.join(os.path.dirname(args.model_path), "
            "f'eval_cond_{niter}{if_ddim}')",
        ],
    }
    for path, want in removed.items():
        assert _util.lines(NAME, path, "-") == want, path


def test_hook_sits_after_the_model_output_and_before_the_imputation():
    # get_conv_model_output (the one model call of p_mean_variance, used by every branch):
    # model call in autocast, tuple unpacked, then the hook, then the branches that impute
    # keyframes or guide by reconstruction on what it returns
    s = _util.section(NAME, GD)
    hunk = s[s.rindex("\n@@ ", 0, s.index("self.spg_guide(")) :]
    unpack = hunk.index("\n                 model_output, _ = model_output\n")
    hook = hunk.index(
        "\n+                model_output = self.spg_guide(model, x, t, model_output,"
    )
    ret = hunk.index("\n             return model_output\n")
    branch = hunk.index(
        "\n         if inpainting_util.requires_reconstruction_guidance(model_kwargs, t):"
    )
    assert unpack < hook < ret < branch
    assert s.count("self.spg_guide(") == 1


def test_hook_uses_the_spaced_t_no_grad_autocast_and_the_mask():
    _util.assert_guide_uses_spaced_t_no_grad_and_mask(NAME)
    guide = _util.spg_guide(NAME)
    guide = guide[: guide.index("return pred_xstart")]
    assert re.search(
        r"with th\.no_grad\(\):\s+with amp\.autocast\(enabled=self\.conf\.fp16\)", guide
    )
    assert (
        "model_kwargs)" in guide
    )  # the weak call gets the same kwargs (obs_x0, obs_mask)
    assert "process_xstart" not in guide and "inpaint" not in guide


def test_flags_in_sampling_options_not_in_the_overwritten_groups():
    s = _util.section(NAME, "utils/parser_util.py")
    added = _added("utils/parser_util.py")
    for flag in ["spg_scale", "spg_kernel", "spg_start", "spg_stop", "spg_preset"]:
        assert "    %s: " % flag in added
    # the fields follow SamplingOptions' last field (keyframe_guidance_param, "weight w2")
    fields = s.index("+    spg_preset: Optional[str] = field(")
    hunk = s[s.rindex("\n@@ ", 0, fields) : fields]
    assert "@@ class SamplingOptions:" in hunk and "specifies the weight w2." in hunk
    for group in ("DataOptions", "ModelOptions", "DiffusionOptions", "TrainingOptions"):
        assert "class %s" % group not in s  # parse_and_load_from_model overwrites these
    assert (
        '"choices": list(spg_core.PRESETS)' in added
    )  # the paper's; none is CondMDI's
    assert "prefix='--spg_'" in added and "parser.error(str(e))" in added
    assert (
        "if hasattr(args, 'spg_scale'):\n        apply_spg_rules(parser, args)" in added
    )


def test_create_gaussian_diffusion_treats_absent_settings_as_off():
    _util.assert_absent_settings_off(NAME)
    added = _added("utils/parser_util.py")
    assert "if getattr(args, 'spg_scale', 0.) == 0:\n        return ''" in added
    conf = _added(GD)
    for line in ["spg_scale: float = 0.", "spg_kernel: int = 5"]:
        assert line in conf  # DiffusionConfig's defaults: off


def test_entry_points_name_their_outputs_with_the_settings():
    for path in ENTRY_POINTS:
        added = _added(path)
        assert "spg_name" in added and "import" in added, path
        assert "spg_name(args)" in added, path
    ev = _added("eval/eval_humanml_condmdi.py")
    assert "log_file += spg_name(args)" in ev and "save_dir" in ev


def test_added_python_parses_as_python_37():
    if sys.version_info < (3, 8):
        pytest.skip("ast.parse(feature_version=...) needs Python 3.8+")
    guide = _util.spg_guide(NAME)
    ast.parse("class X:\n    " + guide, feature_version=(3, 7))  # novermin
    parser = _added("utils/parser_util.py")
    tail = parser[parser.index("def apply_spg_rules") :]
    ast.parse(tail, feature_version=(3, 7))  # novermin
    for path in ENTRY_POINTS + ["utils/model_util.py"]:
        for line in _util.lines(NAME, path, "+"):
            stmt = line.strip().rstrip(",")
            if stmt.startswith(
                ("from ", "import ", "out_path", "log_file", "save_dir")
            ):
                ast.parse(stmt, feature_version=(3, 7))  # novermin


# ---------------------------------------------------------------- the adapter (no checkout)


def _mini(mean_type="START_X", n=20):
    betas, tmap = ref.respace(ref.betas_for("cosine", 1000), range(0, 1000, 1000 // n))
    return MiniDiffusion(betas, tmap, mean_type=mean_type)


@pytest.mark.parametrize(
    "args, want",
    [
        (argparse.Namespace(), None),  # an old args.json, training args: off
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
        (argparse.Namespace(spg_preset="gmd", spg_scale=0, spg_kernel=None), None),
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


def test_adapter_is_the_shared_one_and_claims_no_presets():
    from spg_motion.adapters import guided_diffusion

    assert adapter.enable_spg is guided_diffusion.enable_spg
    assert adapter.disable_spg is guided_diffusion.disable_spg
    assert not hasattr(adapter, "PRESETS")
    assert not [p for p in spg_core.PRESETS if "condmdi" in p or "inbetween" in p]


# ---------------------------------------------------------------- the upstream checks


@pytest.fixture(scope="module")
def verified():
    from spg_motion.verify import upstream

    before = snapshot(CHECKOUT)
    rows = upstream.run(NAME, CHECKOUT, python=PYTHON)
    return rows, before, snapshot(CHECKOUT)


@needs_checkout
def test_upstream_condmdi_all_rows_pass(verified):
    _util.assert_all_pass(verified[0])


@needs_checkout
def test_upstream_condmdi_covers_the_required_checks(verified):
    _util.assert_covers(
        verified[0],
        [
            "patch applies",
            "imports its spg_core.py == project's",
            "SPG off: patched loops bit-identical to unpatched",
            "SPG off: same model calls as unpatched",
            "step, pred_xstart vs reference (imputation",
            "step, pred_xstart vs reference (reconstruction guidance",
            "step, pred_xstart vs reference (keyframe-conditioned",
            "keyframes of pred_xstart == observed motion exactly",
            "reverse order (SPG after the overwrite) is told apart",
            "keyframes of the sample == observed motion",
            "p_sample_loop (float64 run) vs reference",
            "ddim_sample_loop (float64 run) vs reference",
            "SPG on: loops (float32) vs reference",
            "float32 floor",
            "+1 model call per guided step",
            "weak calls never",
            "weak term detached",
            "autocast",
            "adapter on unpatched == patched",
            "no extra host read",
            "imputation loop: no extra host read",
            "only spg_scale and spg_kernel given (no interval): every step guided",
            "flags parse",
            "flags in SamplingOptions",
            "output/log names",
            "bad SPG flags: parser error naming the flag",
            "absent SPG args",
            "bad spg_* config values",
        ],
    )


@needs_checkout
def test_upstream_condmdi_leaves_the_checkout_untouched(verified):
    assert verified[1] == verified[2]
