"""Every spg_motion/patches/*.patch: pinned-commit header, byte-identical vendored spg_core.py, clean added lines, the refresh tool.

With ``SPG_UPSTREAM_<NAME>`` pointing at a checkout of the pinned commit, each patch must
also pass ``git apply --check`` (no fuzz, no whitespace warning) on a copy of it.
"""

import os
import subprocess
import sys

import pytest

from spg_motion import patches
from spg_motion.patches import COMPARE, CORE, compare_patch_files, patch_files, refresh
from spg_motion.verify import upstream

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATCHES = patch_files()
NAMES = [os.path.basename(p)[: -len(".patch")] for p in PATCHES]


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def test_there_are_patches():
    assert "mdm" in NAMES


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_vendored_spg_core_is_byte_identical(path):
    assert refresh.vendored(_read(path)) == _read(CORE), (
        "%s: stale spg_core.py copy; run python -m spg_motion.patches.refresh" % path
    )


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_refresh_is_a_no_op_on_a_fresh_patch(path):
    patch = _read(path)
    assert refresh.refreshed(patch, _read(CORE)) == patch


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_header_names_the_pinned_repository_and_commit(path):
    name = os.path.basename(path)[: -len(".patch")]
    assert name in upstream.PINS, "no pinned commit for %s" % name
    repo, commit = upstream.PINS[name]
    header = refresh.split_sections(_read(path))[0].decode("utf-8")
    assert header.strip(), "%s has no header above the first diff" % path
    assert "Repository: %s" % repo in header
    assert "Commit:     %s" % commit in header
    assert "\n--- " not in header and "\n+++ " not in header  # git apply ignores it


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_vendored_section_is_a_new_file_at_the_root(path):
    # the root, or where the upstream's code imports from (MotionDiffuse runs from text2motion/)
    name = os.path.basename(path)[: -len(".patch")]
    want = {"motiondiffuse": "text2motion/spg_core.py"}.get(name, "spg_core.py")
    sections = [s for s in refresh.split_sections(_read(path))[1] if refresh.is_core(s)]
    assert len(sections) == 1
    assert refresh.section_path(sections[0]) == want == patches.core_path(name)
    assert b"\nnew file mode 100644\n" in sections[0]


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_added_lines_have_no_trailing_whitespace_or_tabs(path):
    for line in _read(path).decode("utf-8").splitlines():
        if line.startswith("+") and not line.startswith("+++ "):
            assert line == line.rstrip(), "%s: %r" % (path, line)
            assert "\t" not in line, "%s: %r" % (path, line)


def _git_diff_of_new_file(tmp_path, content: bytes) -> bytes:
    """What git itself writes for adding a file with this content."""
    repo = tmp_path / "repo"
    repo.mkdir()
    env = dict(os.environ, GIT_CEILING_DIRECTORIES=str(tmp_path))
    run = lambda *a: subprocess.run(
        ["git"] + list(a), cwd=str(repo), env=env, stdout=subprocess.PIPE, check=True
    ).stdout
    run("init", "-q")
    (repo / "spg_core.py").write_bytes(content)
    run("add", "spg_core.py")
    return run(
        "-c",
        "core.abbrev=7",
        "diff",
        "--cached",
        "--no-color",
        "--no-ext-diff",
        "--src-prefix=a/",
        "--dst-prefix=b/",
    )


@pytest.mark.parametrize(
    "content",
    [b"x = 1\n", b"x = 1", b"a\nb\n", b"a\n\nb", None],
    ids=["one-line", "no-newline", "two-lines", "no-newline-2", "spg_core"],
)
def test_new_file_section_is_what_git_writes(tmp_path, content):
    content = _read(CORE) if content is None else content
    try:
        want = _git_diff_of_new_file(tmp_path, content)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("git is not usable here")
    assert refresh.new_file_section("spg_core.py", content) == want
    assert refresh.vendored(want) == content


def test_refresh_check_and_rewrite(tmp_path):
    good = _read(os.path.join(ROOT, "spg_motion", "patches", "mdm.patch"))
    stale = tmp_path / "stale.patch"
    stale.write_bytes(good.replace(b"\n+import math\n", b"\n+import cmath\n", 1))
    missing = tmp_path / "missing.patch"
    header, sections = refresh.split_sections(good)
    missing.write_bytes(
        header + b"".join(s for s in sections if not refresh.is_core(s))
    )
    fresh = tmp_path / "fresh.patch"
    fresh.write_bytes(good)
    cmd = [sys.executable, "-m", "spg_motion.patches.refresh"]
    files = [str(stale), str(missing), str(fresh)]

    p = subprocess.run(cmd + ["--check"] + files, cwd=ROOT, stdout=subprocess.PIPE)
    assert p.returncode == 1
    out = p.stdout.decode()
    assert str(stale) in out and str(missing) in out and str(fresh) not in out
    assert stale.read_bytes() != good  # --check changes nothing

    p = subprocess.run(cmd + files, cwd=ROOT, stdout=subprocess.PIPE)
    assert p.returncode == 0
    assert stale.read_bytes() == good and fresh.read_bytes() == good
    assert refresh.vendored(missing.read_bytes()) == _read(CORE)
    p = subprocess.run(cmd + ["--check"] + files, cwd=ROOT, stdout=subprocess.PIPE)
    assert p.returncode == 0


def test_refresh_check_passes_on_the_repository():
    p = subprocess.run(
        [sys.executable, "-m", "spg_motion.patches.refresh", "--check"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
    )
    assert p.returncode == 0, p.stdout.decode()


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_git_apply_check_on_the_pinned_checkout(path, tmp_path):
    name = os.path.basename(path)[: -len(".patch")]
    checkout = os.environ.get("SPG_UPSTREAM_%s" % name.upper())
    if not checkout:
        pytest.skip(
            "set SPG_UPSTREAM_%s to a checkout of %s at %s"
            % ((name.upper(),) + upstream.PINS[name])
        )
    base, patched, err = upstream.prepare(name, checkout, str(tmp_path))
    assert err is None, err
    assert _read(os.path.join(patched, patches.core_path(name))) == _read(CORE)


# ---------------------------------------------------------------- the comparison patches (compare/NAME.patch)

COMPARE_PATCHES = compare_patch_files()
COMPARE_NAMES = [os.path.basename(p)[: -len(".patch")] for p in COMPARE_PATCHES]


def test_every_upstream_has_a_comparison_patch():
    assert sorted(COMPARE_NAMES) == sorted(NAMES)


@pytest.mark.parametrize("path", COMPARE_PATCHES, ids=COMPARE_NAMES)
def test_comparison_patch_vendors_compare_byte_identical_beside_spg_core(path):
    name = os.path.basename(path)[: -len(".patch")]
    patch = _read(path)
    assert refresh.vendored(patch, refresh.COMPARE_NAME) == _read(COMPARE)
    assert refresh.refreshed(patch, _read(COMPARE), refresh.COMPARE_NAME) == patch
    assert refresh.vendored(patch) is None  # spg_core.py comes with the SPG patch only
    sections = [
        s
        for s in refresh.split_sections(patch)[1]
        if refresh.is_core(s, refresh.COMPARE_NAME)
    ]
    want = os.path.join(os.path.dirname(patches.core_path(name)), "spg_compare.py")
    assert refresh.section_path(sections[0]) == want


@pytest.mark.parametrize("path", COMPARE_PATCHES, ids=COMPARE_NAMES)
def test_comparison_patch_header_and_clean_lines(path):
    name = os.path.basename(path)[: -len(".patch")]
    repo, commit = upstream.PINS[name]
    header = refresh.split_sections(_read(path))[0].decode("utf-8")
    assert "Repository: %s" % repo in header and "Commit:     %s" % commit in header
    assert "Apply after the SPG patch" in header
    for line in _read(path).decode("utf-8").splitlines():
        if line.startswith("+") and not line.startswith("+++ "):
            assert line == line.rstrip() and "\t" not in line, "%s: %r" % (path, line)


@pytest.mark.parametrize("path", COMPARE_PATCHES, ids=COMPARE_NAMES)
def test_comparison_patch_gives_every_network_the_text_embed_path(path):
    # ICG's weak call hands the network y['text_embed']; every text encode the patch touches reads it
    text = _read(path).decode("utf-8")
    added = [l for l in text.splitlines() if l.startswith("+")]
    removed = [
        l
        for l in text.splitlines()
        if l.startswith("-") and "encode_text(y['text'])" in l
    ]
    bypass = [
        l
        for l in added
        if "y['text_embed'] if 'text_embed' in y else self.encode_text" in l
    ]
    assert len(bypass) == len(removed)


def test_the_spg_patches_stay_as_they_were():
    # a user who wants only SPG applies no more than before: nothing of the comparison methods
    for path in PATCHES:
        text = _read(path).decode("utf-8")
        assert "spg_compare" not in text and "icg_scale" not in text, path


@pytest.mark.parametrize("path", COMPARE_PATCHES, ids=COMPARE_NAMES)
def test_comparison_patch_applies_on_top_of_the_spg_patch(path, tmp_path):
    name = os.path.basename(path)[: -len(".patch")]
    checkout = os.environ.get("SPG_UPSTREAM_%s" % name.upper())
    if not checkout:
        pytest.skip("set SPG_UPSTREAM_%s to a checkout at the pin" % name.upper())
    base, patched, err = upstream.prepare(name, checkout, str(tmp_path))
    assert err is None, err
    tree, err = upstream.prepare_compare(name, patched, str(tmp_path))
    assert err is None, err
    want = os.path.join(os.path.dirname(patches.core_path(name)), "spg_compare.py")
    assert _read(os.path.join(tree, want)) == _read(COMPARE)


@pytest.mark.parametrize("path", PATCHES, ids=NAMES)
def test_the_diffusion_builders_read_spg_settings_with_defaults(path):
    # create_gaussian_diffusion (utils/model_util.py) also builds from a saved args.json or a
    # namespace of one's own that sets only spg_scale and spg_kernel: every other setting it
    # reads must have a default (PriorMDM's print read args.spg_start unguarded and raised)
    import re

    section, bad = "", []
    for line in _read(path).decode("utf-8").splitlines():
        if line.startswith("diff --git"):
            section = line.split()[-1]
        elif section.endswith("model_util.py") and line.startswith("+"):
            if re.search(r"\bargs\.spg_(kernel|start|stop|preset)\b", line):
                bad.append(line)
    assert not bad, bad
