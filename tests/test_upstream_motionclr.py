"""MotionCLR upstream checks (``spg_motion.verify.upstream.run("motionclr", PATH)``), skipped unless SPG_UPSTREAM_MOTIONCLR is set.

SPG_UPSTREAM_MOTIONCLR points at a checkout of IDEA-Research/MotionCLR at the pinned commit;
SPG_UPSTREAM_PYTHON optionally picks the children's interpreter (e.g. Python 3.10 with
torch 1.12.1, MotionCLR's own environment). The children need diffusers and einops.
"""

import pytest

import _util
from _util import PYTHON

CHECKOUT = _util.checkout("motionclr")
pytestmark = _util.needs_checkout("motionclr")


@pytest.fixture(scope="module")
def rows():
    from spg_motion.verify import upstream

    return upstream.run("motionclr", CHECKOUT, python=PYTHON)


def test_upstream_motionclr_all_rows_pass(rows):
    _util.assert_all_pass(rows)


def test_upstream_motionclr_covers_the_required_checks(rows):
    _util.assert_covers(
        rows,
        [
            "patch applies",
            "patched tree imports its spg_core.py",
            "SPG off: patched loops bit-identical to unpatched",
            "SPG off: same model calls as unpatched",
            "SPG off, spg_scale=0 with kernel 7 and interval",
            "SPG on: loops (float32) vs reference, DDPM",
            "SPG on: loops (float32) vs reference, DDIM",
            "SPG on: loops (float32) vs reference, DPM-Solver++",
            "prediction_type sample",
            "prediction_type epsilon",
            "prediction_type v_prediction",
            "step interval",
            "real MotionCLR net",
            "float16",
            "SPG on: +1 model call per guided step",
            "adapter on unpatched == patched",
            "adapter on unpatched: same model calls",
            "adapter with scale 0 = upstream",
            "no extra host read",
            "only spg_scale and spg_kernel given",
            "abar_t = scheduler.alphas_cumprod",
            "attention counters after every step: SPG on = off [patch]",
            "attention counters after every step: SPG on = off [adapter]",
            "see the counter SELF_ATTN",
            "see the counter MONITOR_ATTN",
            "attention maps drawn",
            "flags --spg_*",
            "compare: ICG",
            "compare: SG",
            "compare: SPG with SAG's deterministic noise",
            "compare: flags (generate, evaluate options)",
        ],
    )
