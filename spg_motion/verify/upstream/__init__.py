"""Verification against a real upstream checkout: ``run("mdm", "/path/to/mdm") -> List[Row]``.

``run`` never writes into the user's checkout. It refuses (``UpstreamError``) a path that
is missing, not the top of a git checkout, not at the pinned commit, already patched (has
``spg_core.py``) or dirty. It copies the tracked files (no ``.git``) into a temporary
``base/`` and ``patched/``, applies ``spg_motion/patches/NAME.patch`` to ``patched/`` with
``git apply --check`` then ``git apply`` (any fuzz or whitespace warning fails), and runs
the child ``python -m spg_motion.verify.upstream._child NAME ROLE TREE WORK`` twice, role ``base``
first, then ``patched``, each in its own process (the upstreams share package names such
as ``diffusion`` and ``utils``), with cwd ``WORK`` (a temp dir both roles share, for the
tensors they exchange) and ``PYTHONPATH`` = ``TREE`` + the project root.

A child module ``spg_motion/verify/upstream/NAME.py`` defines ``child(role, tree, work)`` returning (or
yielding) ``spg_motion.verify.table.Row`` s; ``_child`` prints each as a ``SPGROW <json>`` line. ``run``
collects them, prefixes each check with ``"NAME: "``, and turns a failed ``git apply`` or a
non-zero exit of a child into a failing row (the child's output is shown only then).
"""

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from typing import Dict, List, Optional, Sequence, Tuple

from spg_motion.patches import PINS, ROOT, compare_patch_file, core_path, patch_file
from spg_motion.verify.table import Row

__all__ = ["PINS", "UpstreamError", "run", "check_checkout", "prepare", "patch_file"]
__all__ += ["core_path"]

PREFIX = "SPGROW "
_PIPE = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True)
ROLES = ("base", "patched", "compare")


class UpstreamError(Exception):
    """The checkout cannot be verified (missing, wrong commit, dirty, patched); the message says why."""


def _git(args: Sequence[str], cwd: str, env: Optional[Dict[str, str]] = None):
    """Run git (read-only use of the user's tree); returns the CompletedProcess."""
    try:
        cmd = ["git", "-c", "safe.directory=*"] + list(args)
        return subprocess.run(cmd, cwd=cwd, env=env, **_PIPE)
    except OSError as e:
        raise UpstreamError("cannot run git: %s" % e)


def check_checkout(name: str, path: str) -> str:
    """Return the absolute top of the checkout at path, or raise UpstreamError saying what is wrong."""
    if name not in PINS:
        known = ", ".join(sorted(PINS))
        raise UpstreamError("unknown upstream %r; known: %s" % (name, known))
    repo, commit = PINS[name]
    if not os.path.exists(path):
        raise UpstreamError("%s: path %s does not exist" % (name, path))
    if not os.path.isdir(path):
        raise UpstreamError("%s: path %s is not a directory" % (name, path))
    path = os.path.realpath(path)
    top = _git(["rev-parse", "--show-toplevel"], path)
    if top.returncode != 0 or os.path.realpath(top.stdout.strip()) != path:
        raise UpstreamError(
            "%s: %s is not the top of a git checkout of %s (clone it and check out %s)"
            % (name, path, repo, commit)
        )
    rev = _git(["rev-parse", "--verify", "-q", "HEAD"], path)
    head = rev.stdout.strip() if rev.returncode == 0 else ""
    if head != commit:
        raise UpstreamError(
            "%s: %s is at commit %s, but the patch is pinned to %s of %s "
            "(run `git -C %s checkout %s`)"
            % (name, path, head or "(no commit)", commit, repo, path, commit)
        )
    if os.path.lexists(os.path.join(path, core_path(name))):
        raise UpstreamError(
            "%s: %s is already patched (it has %s); verify needs the unpatched "
            "checkout (undo with `git apply -R %s`)"
            % (name, path, core_path(name), patch_file(name))
        )
    status = _git(["status", "--porcelain", "--untracked-files=no"], path)
    if status.returncode != 0:
        msg = "%s: git status failed in %s: %s"
        raise UpstreamError(msg % (name, path, status.stderr))
    lines = [l for l in status.stdout.splitlines() if l.strip()]
    if lines:
        changed = ", ".join(l[3:] for l in lines[:5]) + ", ..." * (len(lines) > 5)
        msg = (
            "%s: %s has uncommitted changes to tracked files (%s); commit or stash them"
        )
        raise UpstreamError(msg % (name, path, changed))
    return path


def _copy_tracked(src: str, dst: str) -> int:
    """Copy the tracked files of the checkout src (present on disk; no .git) to dst; returns the count."""
    ls = _git(["ls-files", "-z"], src)
    if ls.returncode != 0:
        raise UpstreamError("git ls-files failed in %s: %s" % (src, ls.stderr))
    n = 0
    for rel in ls.stdout.split("\0"):
        s = os.path.join(src, rel)
        if not rel or not os.path.lexists(s):  # e.g. left out by a sparse checkout
            continue
        d = os.path.join(dst, rel)
        os.makedirs(os.path.dirname(d), exist_ok=True)
        if os.path.islink(s):
            os.symlink(os.readlink(s), d)
        else:
            shutil.copy2(s, d)
        n += 1
    return n


def _apply(name: str, tree: str, patch: Optional[str] = None) -> Optional[str]:
    """git apply patch (default spg_motion/patches/NAME.patch) in tree (check first); None on success, else the reason."""
    patch = patch or patch_file(name)
    if not os.path.isfile(patch):
        return "no patch file %s" % patch
    # Never let git find a repository above the temporary tree.
    env = dict(os.environ, GIT_CEILING_DIRECTORIES=os.path.dirname(tree))
    for args in (["apply", "--check"], ["apply"]):
        p = _git(args + ["-v", "--whitespace=error", patch], tree, env)
        # -v names a hunk applied at an offset; only these two kinds of line are clean
        clean = r"^(Checking patch .*\.\.\.|Applied patch .* cleanly\.)$"
        lines = (p.stdout + p.stderr).splitlines()
        noise = [l for l in lines if l.strip() and not re.match(clean, l)]
        if p.returncode != 0 or noise:
            msg = "git %s %s failed:\n%s%s"
            return msg % (" ".join(args), patch, p.stdout, p.stderr)
    return None


def prepare(name: str, path: str, dest: str) -> Tuple[str, str, Optional[str]]:
    """Check path, copy it to dest/base and dest/patched, patch the latter: (base, patched, error or None)."""
    path = check_checkout(name, path)
    base, patched = os.path.join(dest, "base"), os.path.join(dest, "patched")
    for tree in (base, patched):
        os.makedirs(tree)
        _copy_tracked(path, tree)
    return base, patched, _apply(name, patched)


def prepare_compare(name: str, patched: str, dest: str) -> Tuple[Optional[str], ...]:
    """A copy of the patched tree with the comparison patch on top: (tree or None without one, error or None)."""
    patch = compare_patch_file(name)
    if not os.path.isfile(patch):
        return None, None
    tree = os.path.join(dest, "compare")
    shutil.copytree(patched, tree, symlinks=True)
    return tree, _apply(name, tree, patch)


def _parse(stdout: str) -> List[Row]:
    """The rows of a child's SPGROW lines."""
    rows = []
    for line in stdout.splitlines():
        if line.startswith(PREFIX):
            d = json.loads(line[len(PREFIX) :])
            if isinstance(d, dict):
                d = [d["check"], d["cases"], d["err"], d["tol"]]
            rows.append(Row(str(d[0]), int(d[1]), float(d[2]), float(d[3])))
    return rows


def run_child(name, role, tree, work, python=None, timeout=3600.0) -> List[Row]:
    """Run the child for one role in its own process; its rows, plus a failing row if it exited non-zero."""
    py = python or sys.executable
    env = dict(os.environ)
    paths = [tree, ROOT] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env.setdefault("PYTHONHASHSEED", "0")
    cmd = [py, "-m", "spg_motion.verify.upstream._child", name, role, tree, work]
    try:
        p = subprocess.run(cmd, cwd=work, env=env, timeout=timeout, **_PIPE)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = -1, _text(e.stdout), _text(e.stderr) + "\ntimed out"
    rows = _parse(out)
    if rc != 0:
        msg = "---- %s %s child (%s) exited with %s ----\n%s\n%s\n----\n"
        sys.stderr.write(msg % (name, role, " ".join(cmd), rc, out, err))
        rows.append(Row("%s child exits 0 (exit status %s)" % (role, rc), 1, 1.0, 0.0))
    return rows


def _text(b) -> str:
    """bytes/str/None from a TimeoutExpired as str."""
    if b is None:
        return ""
    return b.decode("utf-8", "replace") if isinstance(b, bytes) else b


def run(name: str, path: str, python=None, *, keep=None, timeout=3600.0) -> List[Row]:
    """Verify the patch and SPG on the checkout at path (never modified) in child processes; the table rows.

    python: interpreter for the children (default: this one). keep: a directory to keep the
    temporary trees in (default: a temp dir, removed afterwards).
    """
    if python is not None:
        found = shutil.which(python)
        if found is None:
            msg = "%s: interpreter %s is not an executable"
            raise UpstreamError(msg % (name, python))
        python = found
    check_checkout(name, path)
    if keep is not None and os.path.exists(keep) and os.listdir(keep):
        raise UpstreamError("%s: keep directory %s is not empty" % (name, keep))
    tmp = keep or tempfile.mkdtemp(prefix="spg-%s-" % name)
    try:

        def named(rows):
            return [r._replace(check=name + ": " + r.check) for r in rows]

        base, patched, err = prepare(name, path, os.path.join(tmp, "trees"))
        check = "patch applies (git apply, no fuzz, no whitespace warning)"
        rows = [Row(check, 1, float(err is not None), 0.0)]
        if err is not None:
            sys.stderr.write(err + "\n")
            return named(rows)
        compare, cerr = prepare_compare(name, patched, os.path.join(tmp, "trees"))
        if compare is not None:
            check = "comparison patch applies on top (git apply, no fuzz)"
            rows.append(Row(check, 1, float(cerr is not None), 0.0))
            if cerr is not None:
                sys.stderr.write(cerr + "\n")
        work = os.path.join(tmp, "work")
        os.makedirs(work)
        trees = [(ROLES[0], base), (ROLES[1], patched)]
        if compare is not None and cerr is None:
            trees.append((ROLES[2], compare))
        for role, tree in trees:
            if role != ROLES[0] and any(not r.ok for r in rows):
                check = "%s child skipped (an earlier step failed)" % role
                rows.append(Row(check, 1, 1.0, 0.0))
                break
            rows += run_child(name, role, tree, work, python, timeout)
        return named(rows)
    finally:
        if keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
