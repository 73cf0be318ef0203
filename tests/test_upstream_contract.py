"""The upstream harness contract (spg_motion.verify.upstream.contract) on a toy upstream: every shared
row passes on a correct one and the row for each planted defect fails (no checkout needed).
"""

import os
import shutil

import pytest

torch = pytest.importorskip("torch")

import toy_upstream  # noqa: E402
from spg_motion.patches import COMPARE  # noqa: E402
from spg_motion.verify.upstream import contract  # noqa: E402


def _rows(tmp_path, monkeypatch, broken=""):
    """Every role's rows of the toy (broken in the roles after base) as {check: row}."""
    tree = str(tmp_path / "tree")
    os.makedirs(tree)
    shutil.copy(COMPARE, os.path.join(tree, "spg_compare.py"))
    monkeypatch.syspath_prepend(tree)
    monkeypatch.delitem(__import__("sys").modules, "spg_compare", raising=False)
    run = contract.child(lambda t, w, role: toy_upstream.make(t, w, role, broken))
    out = {}
    for role in ("base", "patched", "compare"):
        for row in run(role, tree, str(tmp_path)):
            out[row.check] = row
    return out


def _failing(rows):
    return sorted(c for c, r in rows.items() if not r.err <= r.tol)


def test_a_correct_upstream_passes_every_shared_row(tmp_path, monkeypatch):
    rows = _rows(tmp_path, monkeypatch)
    assert _failing(rows) == []
    names = set(rows)
    for check in (
        "SPG off: patched loops bit-identical to unpatched",
        "SPG on: loops (float32) vs reference, toy",
        "SPG on: +1 model call per guided step, 0 unguided",
        "SPG on: weak call under no_grad (with_grad loop)",
        "adapter on unpatched == patched (bit-identical)",
        "SPG on, only spg_scale and spg_kernel given (no interval): every step guided",
        "compare: SPG with SAG's deterministic noise (float32) vs reference",
        "compare: every method off: loops bit-identical to unpatched",
    ):
        assert check in names
    assert rows["SPG off: patched loops bit-identical to unpatched"].cases == 3
    assert rows["SPG on: loops (float32) vs reference, toy"].err < 1e-5


@pytest.mark.parametrize(
    "broken, check",
    [
        ("off", "SPG off: patched loops bit-identical to unpatched"),
        ("interval", "SPG on: +1 model call per guided step, 0 unguided"),
        ("interval", "SPG on: loops (float32) vs reference, toy"),
        ("interval", "adapter on unpatched == patched (bit-identical)"),
        (
            "args",
            "SPG on, only spg_scale and spg_kernel given (no interval): every step guided",
        ),
        ("grad", "SPG on: weak call under no_grad (with_grad loop)"),
    ],
)
def test_each_planted_defect_fails_its_row(tmp_path, monkeypatch, broken, check):
    rows = _rows(tmp_path, monkeypatch, broken)
    assert check in _failing(rows)


def test_a_nan_error_in_any_case_fails_its_row():
    from spg_motion.verify.table import Row
    from spg_motion.verify.upstream import common

    assert common.worst(0.1, 0.3, 0.2) == 0.3
    nan = common.worst(0.0, 0.1, float("nan"))  # max(0.0, 0.1, nan) is 0.1
    assert nan != nan and not Row("x", 3, nan, 1.0).ok
