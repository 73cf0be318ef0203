"""The built wheel, installed (not editable) into a fresh venv: its top-level names, package data and commands.

An editable install reads the source tree, so it hides package data left out of the wheel.
Here the wheel is built from a copy of the tracked files, installed with ``--no-deps`` into a
venv that sees torch and numpy of this interpreter through a path entry (no download, and not
this interpreter's editable install of the project), and then ``spg-verify``, ``spg-patch check``
and every adapter import run from the venv.
"""

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile

import pytest

from _util import ROOT, git

ADAPTERS = (
    "condmdi",
    "gmd",
    "guided_diffusion",
    "mdm",
    "motionclr",
    "motiondiffuse",
    "omnicontrol",
    "priormdm",
)
UPSTREAMS = ("condmdi", "gmd", "mdm", "motionclr", "motiondiffuse", "omnicontrol")
UPSTREAMS += ("priormdm",)


def _run(cmd, **kw):
    return subprocess.run(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        universal_newlines=True,
        **kw,
    )


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> str:
    """The project's wheel, built from a copy of its tracked files (no stale build/ can leak in)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    files = _run(["git", "ls-files", "-z"], cwd=ROOT).stdout.split("\0")
    for rel in filter(None, files):
        if os.path.exists(os.path.join(ROOT, rel)):
            os.makedirs(os.path.dirname(str(src / rel)), exist_ok=True)
            shutil.copy2(os.path.join(ROOT, rel), str(src / rel))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    p = _run(cmd + ["-q", "-w", str(tmp / "dist"), str(src)])
    assert p.returncode == 0, p.stderr
    (whl,) = os.listdir(str(tmp / "dist"))
    return str(tmp / "dist" / whl)


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> str:
    """A fresh venv with the wheel installed; torch and numpy come from this interpreter's site-packages."""
    env = str(tmp_path_factory.mktemp("venv") / "env")
    assert _run([sys.executable, "-m", "venv", "--without-pip", env]).returncode == 0
    py = os.path.join(env, "bin", "python")
    p = _run(
        [sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps"]
        + ["--no-index", wheel]
    )
    assert p.returncode == 0, p.stderr
    site = _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    outer = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    # A path line, not a site dir: the .pth files there (this project's editable install) stay unread.
    with open(os.path.join(site.stdout.strip(), "_outer.pth"), "w") as f:
        f.write("\n".join(sorted(outer)) + "\n")
    return env


def test_the_wheel_installs_only_spg_motion_and_spg_core(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/", 1)[0] for n in names}
    dist = {t for t in top if t.endswith(".dist-info")}
    assert top - dist == {"spg_core.py", "spg_motion"}, sorted(top)
    for name in UPSTREAMS:
        assert "spg_motion/patches/%s.patch" % name in names, name
        assert "spg_motion/patches/compare/%s.patch" % name in names, name
    for data in ("checkpoint.pt", "NOTICE", "results/results.json"):
        assert "spg_motion/testbed/" + data in names, data
    assert not [n for n in names if n.startswith("tests/") or "/tests/" in n]


def test_the_venv_uses_the_installed_copy(venv):
    py = os.path.join(venv, "bin", "python")
    code = "import spg_core, spg_motion; print(spg_core.__file__); print(spg_motion.__file__)"
    p = _run([py, "-c", code], cwd=venv)
    assert p.returncode == 0, p.stderr
    for path in p.stdout.split():
        assert os.path.realpath(path).startswith(os.path.realpath(venv) + os.sep), path


def test_spg_verify_from_the_wheel(venv):
    p = _run([os.path.join(venv, "bin", "spg-verify")], cwd=venv)
    assert p.returncode == 0, p.stdout + p.stderr
    assert re.search(r"\n\d+ checks, all pass", p.stdout), p.stdout


def test_spg_patch_check_from_the_wheel(venv, tmp_path):
    toy = str(tmp_path / "toy")
    os.makedirs(toy)
    with open(os.path.join(toy, "README.md"), "w") as f:
        f.write("not MDM\n")
    git("init", "-q", cwd=toy)
    git("add", "README.md", cwd=toy)
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "toy", cwd=toy)
    p = _run([os.path.join(venv, "bin", "spg-patch"), "check", "mdm", toy], cwd=venv)
    # The patch is package data: the preflight read it and tried it on the tree.
    assert p.returncode == 1, p.stdout + p.stderr
    assert "not the pinned commit d4fd88c86d92" in p.stderr, p.stderr
    assert (
        "the patch does not apply here" in p.stderr and "no patch file" not in p.stderr
    )
    mdm = os.environ.get("SPG_UPSTREAM_MDM")
    if mdm:
        p = _run([os.path.join(venv, "bin", "spg-patch"), "check", "mdm", mdm])
        assert p.returncode == 0 and "applies cleanly" in p.stdout, p.stderr


def test_every_adapter_imports_from_the_wheel(venv):
    py = os.path.join(venv, "bin", "python")
    code = "; ".join("import spg_motion.adapters.%s" % a for a in ADAPTERS)
    p = _run([py, "-c", code + "; import spg_motion.testbed.model"], cwd=venv)
    assert p.returncode == 0, p.stderr
