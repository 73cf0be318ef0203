"""Before ``git apply``: say whether a checkout can take a patch, and if not, what to do.

``python -m spg_motion.patches check NAME DIR`` reports whether DIR is the pinned commit, whether the
patch applies, whether it is already applied (and with which ``spg_core`` version), and
otherwise what to do: check out the pin, or use the runtime adapter. ``python -m spg_motion.patches
apply NAME DIR`` runs the same check and then ``git apply``. Both exit 0 only when the patch
can be (or was) applied; they never change DIR otherwise. ``--compare`` does the same for the SPG
patch and the comparison patch stacked on it (``compare/NAME.patch``: ICG, SG, SAG's noise): it
checks both on a temporary copy of the tree (git cannot check a stacked patch in place), and
``apply --compare`` applies the SPG patch unless it is there already, then the comparison patch.
"""

import os
import re
import subprocess
from typing import List, NamedTuple, Optional, Sequence

from spg_motion.patches import (
    COMPARE,
    CORE,
    PINS,
    compare_patch_file,
    patch_file,
    refresh,
)

__all__ = ["Result", "check", "apply", "check_compare", "apply_compare", "core_version"]


class Result(NamedTuple):
    """ok: the patch can be applied (check) or was applied (apply); message: what to tell the user."""

    ok: bool
    message: str


def _git(args: Sequence[str], cwd: str) -> subprocess.CompletedProcess:
    """git in cwd, output captured as text (never raises on a git error)."""
    return subprocess.run(
        ["git", "-c", "safe.directory=*"] + list(args),
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        universal_newlines=True,
    )


def core_version(text: bytes) -> str:
    """The __version__ string of an spg_core.py's bytes ('unknown' if it has none)."""
    m = re.search(rb'^__version__ = ["\']([^"\']+)["\']', text, re.M)
    return m.group(1).decode("utf-8", "replace") if m else "unknown"


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def _adapter_hint(name: str) -> str:
    """How to use SPG on this upstream without patching it."""
    obj = "pipeline" if name == "motionclr" else "diffusion"
    return (
        "or leave the tree unpatched and use the runtime adapter: "
        "`from spg_motion.adapters.%s import enable_spg; enable_spg(%s, scale, kernel)` "
        "(docs/%s.md, 'Without patching')" % (name, obj, name)
    )


def _clean_apply(patch: str, path: str, extra: Sequence[str] = ()) -> Optional[str]:
    """None if `git apply --check PATCH` passes in path with no offset/fuzz/whitespace note, else git's words."""
    p = _git(
        ["apply", "--check", "-v", "--whitespace=error"] + list(extra) + [patch], path
    )
    noise = [
        l
        for l in (p.stdout + p.stderr).splitlines()
        if l.strip()
        and not re.match(r"^Checking patch .*\.\.\.$", l)
        and not re.match(r"^Applied patch .* cleanly\.$", l)
    ]
    if p.returncode == 0 and not noise:
        return None
    return "\n".join(noise) or "git apply --check failed"


def _reverses(patch: str, path: str, exclude: Optional[str] = None) -> bool:
    """Whether `git apply -R --check PATCH` (optionally without one file) passes in path."""
    extra = ["--exclude=%s" % exclude] if exclude else []
    return _git(["apply", "-R", "--check"] + extra + [patch], path).returncode == 0


def check(name: str, path: str, patch: Optional[str] = None, pin=None) -> Result:
    """Whether spg_motion/patches/NAME.patch can be applied to the checkout at path, and what to do if not.

    patch, pin: another patch file and (repository, commit) than the project's (for tests).
    """
    pins = PINS
    if pin is None:
        if name not in pins:
            return Result(
                False,
                "unknown upstream %r; known: %s" % (name, ", ".join(sorted(pins))),
            )
        pin = pins[name]
    repo, commit = pin
    patch = os.path.abspath(patch or patch_file(name))
    if not os.path.isfile(patch):
        return Result(False, "%s: no patch file %s" % (name, patch))
    text = _read(patch)
    rel = next(
        (
            refresh.section_path(s)
            for s in refresh.split_sections(text)[1]
            if refresh.is_core(s)
        ),
        "spg_core.py",
    )
    touched = {refresh.section_path(s) for s in refresh.split_sections(text)[1]}
    ours = _read(CORE)
    fresh = (
        "clone it and check out the pin: `git clone https://github.com/%s %s && "
        "git -C %s checkout %s`" % (repo, path, path, commit)
    )
    if not os.path.isdir(path):
        return Result(False, "%s: %s is not a directory; %s" % (name, path, fresh))
    path = os.path.realpath(path)
    top = _git(["rev-parse", "--show-toplevel"], path)
    if top.returncode != 0 or os.path.realpath(top.stdout.strip()) != path:
        return Result(
            False, "%s: %s is not the top of a git checkout; %s" % (name, path, fresh)
        )
    rev = _git(["rev-parse", "--verify", "-q", "HEAD"], path)
    head = rev.stdout.strip() if rev.returncode == 0 else "(no commit)"
    at_pin = "at the pinned commit %s of %s" % (commit[:12], repo)
    if head != commit:
        at_pin = "at commit %s, not the pinned commit %s of %s" % (
            head[:12],
            commit[:12],
            repo,
        )
    undo = "`git -C %s apply -R %s`" % (path, patch)

    vendored = os.path.join(path, rel)
    if os.path.lexists(vendored):
        theirs = _read(vendored)
        version = core_version(theirs)
        if theirs == ours and _reverses(patch, path):
            return Result(
                False,
                "%s: %s is %s and the patch is already applied (spg_core %s, the "
                "project's own copy): nothing to do. Undo it with %s."
                % (name, path, at_pin, version, undo),
            )
        if _reverses(patch, path, exclude=rel):
            return Result(
                False,
                "%s: %s has the patch applied with an older spg_core.py (version %s; "
                "this project's is %s). Update it with: `git -C %s apply -R --exclude=%s "
                "%s && rm %s && spg-patch apply %s %s`"
                % (
                    name,
                    path,
                    version,
                    core_version(ours),
                    path,
                    rel,
                    patch,
                    vendored,
                    name,
                    path,
                ),
            )
        return Result(
            False,
            "%s: %s already has an spg_core.py (version %s) from another version of the "
            "patch. Undo that one with the patch file it came from (`git apply -R "
            "OLD.patch`), or drop the changes (`git -C %s checkout -- . && rm %s`), then "
            "run `spg-patch apply %s %s`."
            % (name, path, version, path, vendored, name, path),
        )

    status = _git(["status", "--porcelain", "--untracked-files=no"], path)
    dirty = [l[3:] for l in status.stdout.splitlines() if l.strip()]
    why = _clean_apply(patch, path)
    if head != commit:
        anyway = (
            "`git apply --check` happens to pass here, but only the pinned commit is verified"
            if why is None
            else "the patch does not apply here"
        )
        return Result(
            False,
            "%s: %s is %s (%s). Check out the pin: `git -C %s checkout %s`, then "
            "`spg-patch apply %s %s`; %s."
            % (
                name,
                path,
                at_pin,
                anyway,
                path,
                commit,
                name,
                path,
                _adapter_hint(name),
            ),
        )
    clash = sorted(set(dirty) & touched)
    if clash:
        return Result(
            False,
            "%s: %s is %s but has uncommitted changes to files the patch changes (%s). "
            "Commit or stash them (`git -C %s stash`) and run again; %s."
            % (name, path, at_pin, ", ".join(clash), path, _adapter_hint(name)),
        )
    if why is not None:
        return Result(
            False,
            "%s: %s is %s, but the patch does not apply cleanly:\n%s"
            % (name, path, at_pin, why),
        )
    note = ""
    if dirty:
        note = (
            " (uncommitted changes to %s, which the patch does not touch)"
            % ", ".join(dirty[:5] + ["..."] * (len(dirty) > 5))
        )
    return Result(
        True,
        "%s: %s is %s and the patch applies cleanly%s. Apply it with `spg-patch "
        "apply %s %s` (or `git -C %s apply %s`)."
        % (name, path, at_pin, note, name, path, path, patch),
    )


def apply(name: str, path: str, patch: Optional[str] = None, pin=None) -> Result:
    """check(), then `git apply` in path; Result(ok, message) of the whole."""
    first = check(name, path, patch, pin)
    if not first.ok:
        return first
    patch = os.path.abspath(patch or patch_file(name))
    path = os.path.realpath(path)
    p = _git(["apply", "--whitespace=error", patch], path)
    if p.returncode != 0:
        return Result(
            False,
            "%s: git apply failed in %s:\n%s%s" % (name, path, p.stdout, p.stderr),
        )
    return Result(
        True,
        "%s: applied %s to %s (spg_core %s). Undo with `git -C %s apply -R %s`."
        % (name, os.path.basename(patch), path, core_version(_read(CORE)), path, patch),
    )


def _spg_applied(name: str, path: str, patch: str) -> bool:
    """Whether path holds this project's SPG patch (its spg_core.py, and the patch reverses cleanly)."""
    rel = _core_rel(patch)
    vendored = os.path.join(path, rel)
    return (
        os.path.lexists(vendored)
        and _read(vendored) == _read(CORE)
        and _reverses(patch, path)
    )


def _core_rel(patch: str) -> str:
    """Where a patch puts spg_core.py, relative to the upstream root."""
    sections = refresh.split_sections(_read(patch))[1]
    paths = [refresh.section_path(s) for s in sections if refresh.is_core(s)]
    return paths[0] if paths else "spg_core.py"


def check_compare(
    name: str, path: str, patch: Optional[str] = None, pin=None
) -> Result:
    """Whether the SPG patch (unless applied already) and then compare/NAME.patch apply to path."""
    import shutil
    import tempfile

    spg = os.path.abspath(patch or patch_file(name))
    compare = compare_patch_file(name)
    if not os.path.isfile(compare):
        return Result(False, "%s: no comparison patch %s" % (name, compare))
    top = os.path.realpath(path) if os.path.isdir(path) else path
    vendored = os.path.join(top, os.path.dirname(_core_rel(spg)), "spg_compare.py")
    if os.path.lexists(vendored) and _read(vendored) == _read(COMPARE):
        if _reverses(compare, top):
            return Result(
                False,
                "%s: %s has both patches applied: nothing to do. Undo them with `git -C %s "
                "apply -R %s` and then `git -C %s apply -R %s`."
                % (name, top, top, compare, top, spg),
            )
    if os.path.isdir(path) and _spg_applied(name, top, spg):
        why = _clean_apply(compare, top)
        if why is not None:
            return Result(
                False,
                "%s: %s has the SPG patch, but the comparison patch does not apply "
                "cleanly:\n%s" % (name, top, why),
            )
        return Result(
            True,
            "%s: %s has the SPG patch and the comparison patch applies cleanly. Apply it "
            "with `spg-patch apply %s %s --compare` (or `git -C %s apply %s`)."
            % (name, top, name, top, top, compare),
        )
    first = check(name, path, patch, pin)
    if not first.ok:
        return first
    tmp = tempfile.mkdtemp(prefix="spg-preflight-")
    try:  # git cannot check a stacked patch in place: a copy of the tracked files
        copy = os.path.join(tmp, "tree")
        for rel in filter(None, _git(["ls-files", "-z"], top).stdout.split("\0")):
            src = os.path.join(top, rel)
            if os.path.lexists(src) and not os.path.isdir(src):
                os.makedirs(os.path.dirname(os.path.join(copy, rel)), exist_ok=True)
                shutil.copy2(src, os.path.join(copy, rel))
        _git(["init", "-q"], copy)
        applied = _git(["apply", "--whitespace=error", spg], copy)
        why = _clean_apply(compare, copy) if applied.returncode == 0 else applied.stderr
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if why is not None:
        return Result(
            False,
            "%s: the SPG patch applies to %s, but the comparison patch does not apply "
            "cleanly on top of it:\n%s" % (name, top, why),
        )
    return Result(
        True,
        "%s: %s is at the pinned commit and the SPG and the comparison patch apply cleanly. "
        "Apply them with `spg-patch apply %s %s --compare` (or `git -C %s apply` %s, then %s)."
        % (name, top, name, top, top, spg, compare),
    )


def apply_compare(
    name: str, path: str, patch: Optional[str] = None, pin=None
) -> Result:
    """check_compare(), then `git apply` the SPG patch (unless there) and the comparison patch."""
    first = check_compare(name, path, patch, pin)
    if not first.ok:
        return first
    spg = os.path.abspath(patch or patch_file(name))
    path = os.path.realpath(path)
    if not _spg_applied(name, path, spg):
        done = apply(name, path, patch, pin)
        if not done.ok:
            return done
    compare = compare_patch_file(name)
    p = _git(["apply", "--whitespace=error", compare], path)
    if p.returncode != 0:
        return Result(
            False,
            "%s: git apply %s failed in %s:\n%s%s"
            % (name, compare, path, p.stdout, p.stderr),
        )
    return Result(
        True,
        "%s: applied the SPG and the comparison patch to %s. Undo with `git -C %s apply -R %s` "
        "and then `git -C %s apply -R %s`." % (name, path, path, compare, path, spg),
    )


def parser():
    """The command line of spg-patch (python -m spg_motion.patches)."""
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m spg_motion.patches", description=__doc__.splitlines()[0]
    )
    ap.add_argument("command", choices=("check", "apply"))
    ap.add_argument("name", help="upstream: %s" % ", ".join(sorted(PINS)))
    ap.add_argument("dir", help="the upstream checkout")
    ap.add_argument(
        "--compare",
        action="store_true",
        help="also the comparison methods' patch (ICG, SG, SAG's noise), stacked on the SPG patch",
    )
    return ap


def main(argv: Optional[List[str]] = None) -> int:
    """`python -m spg_motion.patches {check,apply} NAME DIR`: print the result; exit 0 iff ok."""
    import sys

    a = parser().parse_args(argv)
    if a.compare:
        result = (check_compare if a.command == "check" else apply_compare)(
            a.name, a.dir
        )
    else:
        result = (check if a.command == "check" else apply)(a.name, a.dir)
    print(result.message, file=sys.stdout if result.ok else sys.stderr)
    return 0 if result.ok else 1
