"""``python -m spg_motion.patches check|apply NAME DIR``: the preflight's verdict and advice in each state of a checkout.

The states (pin, other commit, dirty tree, already applied, older vendored core, not a checkout)
run on a small git repository made here with a patch of the project's shape (one hunk plus the
vendored spg_core.py), and, with ``SPG_UPSTREAM_MDM`` set, on temporary clones of the real MDM
checkout with ``spg_motion/patches/mdm.patch``.
"""

import os
import subprocess
import sys

import pytest

import _util
from _util import ROOT, git
from spg_motion.patches import CORE, compare_patch_file, preflight, refresh

CODE = "def f(x):\n    return x\n\n\ndef g(x):\n    return 2 * x\n"


def _run(*args, cwd):
    p = git(*args, cwd=cwd)
    assert p.returncode == 0, p.stderr
    return p.stdout.strip()


def _toy(tmp_path):
    """(checkout path, patch path, (repo, pinned commit), older commit) of a two-commit toy upstream."""
    repo = tmp_path / "toy"
    repo.mkdir()
    env = ["-c", "user.email=t@t", "-c", "user.name=t"]
    _run("init", "-q", cwd=str(repo))
    (repo / "model.py").write_text("def f(x):\n    return x\n")
    _run("add", "model.py", cwd=str(repo))
    _run(*env, "commit", "-q", "-m", "one", cwd=str(repo))
    old = _run("rev-parse", "HEAD", cwd=str(repo))
    (repo / "model.py").write_text(CODE)
    (repo / "README.md").write_text("toy\n")
    _run("add", "model.py", "README.md", cwd=str(repo))
    _run(*env, "commit", "-q", "-m", "two", cwd=str(repo))
    pin = _run("rev-parse", "HEAD", cwd=str(repo))
    (repo / "model.py").write_text(CODE.replace("2 * x", "2 * x  # SPG"))
    diff = git("diff", "--no-color", "model.py", cwd=str(repo)).stdout.encode()
    _run("checkout", "-q", "--", "model.py", cwd=str(repo))
    with open(CORE, "rb") as f:
        core = f.read()
    patch = tmp_path / "toy.patch"
    patch.write_bytes(
        b"Toy patch.\n\n" + diff + refresh.new_file_section("spg_core.py", core)
    )
    return str(repo), str(patch), ("toy/toy", pin), old


def _check(repo, patch, pin):
    return preflight.check("toy", repo, patch=patch, pin=pin)


def test_pin_clean_applies_then_apply_then_already_applied(tmp_path):
    repo, patch, pin, _ = _toy(tmp_path)
    r = _check(repo, patch, pin)
    assert (
        r.ok and "at the pinned commit" in r.message and "applies cleanly" in r.message
    )
    r = preflight.apply("toy", repo, patch=patch, pin=pin)
    assert r.ok and "applied" in r.message
    with open(os.path.join(repo, "spg_core.py"), "rb") as f, open(CORE, "rb") as g:
        assert f.read() == g.read()
    assert "# SPG" in open(os.path.join(repo, "model.py")).read()
    r = _check(repo, patch, pin)
    assert not r.ok and "already applied" in r.message
    assert "spg_core %s" % preflight.core_version(open(CORE, "rb").read()) in r.message
    r = preflight.apply("toy", repo, patch=patch, pin=pin)  # refuses, changes nothing
    assert not r.ok and "already applied" in r.message


def test_other_commit_says_check_out_the_pin_or_use_the_adapter(tmp_path):
    repo, patch, pin, old = _toy(tmp_path)
    _run("checkout", "-q", old, cwd=repo)
    r = preflight.apply("toy", repo, patch=patch, pin=pin)
    assert not r.ok
    assert "not the pinned commit %s" % pin[1][:12] in r.message
    assert "checkout %s" % pin[1] in r.message
    assert "does not apply here" in r.message
    assert "from spg_motion.adapters.toy import enable_spg" in r.message
    assert not os.path.exists(os.path.join(repo, "spg_core.py"))


def test_dirty_tree(tmp_path):
    repo, patch, pin, _ = _toy(tmp_path)
    with open(os.path.join(repo, "model.py"), "a") as f:
        f.write("# mine\n")
    r = preflight.apply("toy", repo, patch=patch, pin=pin)
    assert (
        not r.ok
        and "uncommitted changes to files the patch changes (model.py)" in r.message
    )
    assert "stash" in r.message
    assert not os.path.exists(os.path.join(repo, "spg_core.py"))
    _run("checkout", "-q", "--", "model.py", cwd=repo)
    with open(
        os.path.join(repo, "README.md"), "a"
    ) as f:  # a file the patch does not touch
        f.write("mine\n")
    r = _check(repo, patch, pin)
    assert r.ok and "uncommitted changes to README.md" in r.message


def test_older_vendored_core_gives_the_update_command(tmp_path):
    repo, patch, pin, _ = _toy(tmp_path)
    assert preflight.apply("toy", repo, patch=patch, pin=pin).ok
    core = os.path.join(repo, "spg_core.py")
    text = open(core).read()
    old = text.replace(
        '__version__ = "%s"' % preflight.core_version(text.encode()),
        '__version__ = "0.0.1"',
    )
    assert old != text
    open(core, "w").write(old)
    r = _check(repo, patch, pin)
    assert not r.ok and "older spg_core.py (version 0.0.1" in r.message
    cmd = r.message.split("Update it with: `", 1)[1].rstrip("`")
    first, rest = cmd.split(" && rm ")
    subprocess.run(first, shell=True, check=True, cwd=repo)
    os.remove(core)
    assert _check(repo, patch, pin).ok  # the advice leads back to a clean pin
    assert "spg-patch apply toy %s" % repo in rest


def test_not_a_checkout_and_unknown_name(tmp_path):
    r = preflight.check("mdm", str(tmp_path / "nope"))
    assert not r.ok and "not a directory" in r.message and "git clone" in r.message
    r = preflight.check("mdm", str(tmp_path))
    assert not r.ok and "not the top of a git checkout" in r.message
    r = preflight.check("nope", str(tmp_path))
    assert not r.ok and "unknown upstream 'nope'" in r.message and "mdm" in r.message


def test_cli_exit_status(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "spg_motion.patches", "check", "mdm", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        universal_newlines=True,
    )
    assert p.returncode == 1 and "not the top of a git checkout" in p.stderr
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "spg_motion.patches",
            "frobnicate",
            "mdm",
            str(tmp_path),
        ],
        cwd=ROOT,
        stderr=subprocess.PIPE,
    )
    assert p.returncode == 2


# ---------------------------------------------------------------- the real MDM checkout

CHECKOUT = _util.checkout("mdm")


def _clone(tmp_path) -> str:
    """A sparse clone of SPG_UPSTREAM_MDM at the pin (the snapshots lack the big GIFs)."""
    from spg_motion.verify.upstream import PINS

    dst = str(tmp_path / "mdm")
    _run("clone", "-q", "--no-checkout", CHECKOUT, dst, cwd=str(tmp_path))
    _run("sparse-checkout", "init", "--no-cone", cwd=dst)
    with open(os.path.join(dst, ".git", "info", "sparse-checkout"), "w") as f:
        f.write("/*\n!*.gif\n!*.mp4\n")
    _run("checkout", "-q", PINS["mdm"][1], cwd=dst)
    return dst


@_util.needs_checkout("mdm")
def test_real_mdm_checkout_states(tmp_path):
    clone = _clone(tmp_path)
    assert preflight.check("mdm", clone).ok
    with open(os.path.join(clone, "diffusion", "gaussian_diffusion.py"), "a") as f:
        f.write("# mine\n")
    r = preflight.check("mdm", clone)
    assert not r.ok and "diffusion/gaussian_diffusion.py" in r.message
    _run("checkout", "-q", "--", ".", cwd=clone)
    assert preflight.apply("mdm", clone).ok
    r = preflight.check("mdm", clone)
    assert not r.ok and "already applied" in r.message
    core = os.path.join(clone, "spg_core.py")
    text = open(core).read()
    open(core, "w").write(text.replace("__version__ = ", "__version__ = '0.0.1'  #", 1))
    r = preflight.check("mdm", clone)
    assert not r.ok and "older spg_core.py (version 0.0.1" in r.message
    _run("checkout", "-q", "--", ".", cwd=clone)
    os.remove(core)
    _run("checkout", "-q", "HEAD~1", cwd=clone)
    r = preflight.check("mdm", clone)
    assert not r.ok and "not the pinned commit" in r.message
    assert "spg_motion.adapters.mdm" in r.message


def test_compare_on_a_real_checkout(tmp_path):
    """check/apply --compare on a copy of an MDM checkout: both patches, then each state reported."""
    mdm = os.environ.get("SPG_UPSTREAM_MDM")
    if not mdm:
        pytest.skip("SPG_UPSTREAM_MDM not set")
    import shutil

    tree = str(tmp_path / "mdm")
    shutil.copytree(mdm, tree, symlinks=True)
    r = preflight.check_compare("mdm", tree)
    assert r.ok and "the SPG and the comparison patch apply cleanly" in r.message
    assert not os.path.exists(
        os.path.join(tree, "spg_core.py")
    )  # a check changes nothing
    r = preflight.apply_compare("mdm", tree)
    assert r.ok, r.message
    assert os.path.exists(os.path.join(tree, "spg_compare.py"))
    r = preflight.check_compare("mdm", tree)
    assert not r.ok and "both patches applied" in r.message
    git("apply", "-R", compare_patch_file("mdm"), cwd=tree)
    r = preflight.check_compare("mdm", tree)
    assert r.ok and "has the SPG patch" in r.message
    assert preflight.apply_compare("mdm", tree).ok
