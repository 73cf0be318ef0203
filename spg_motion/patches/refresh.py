"""Regenerate the vendored files of every patch: spg_core.py (spg_motion/patches/*.patch) and spg_compare.py (compare/*.patch).

``python -m spg_motion.patches.refresh`` rewrites the ``new file`` diff of ``spg_core.py`` in each
SPG patch, and of ``spg_compare.py`` (from ``spg_motion/compare.py``) in each comparison patch, so
that applying it yields the project's file byte for byte (a patch without one gets one appended,
at the upstream root). ``--check`` changes nothing and exits 1, naming each patch whose copy
differs. Works on bytes: the rest of a patch is kept exactly as it is.
"""

import argparse
import hashlib
import os
import sys
from typing import List, Optional, Tuple

from spg_motion.patches import COMPARE, CORE, compare_patch_files, patch_files

DIFF = b"diff --git "
NAME = "spg_core.py"
COMPARE_NAME = "spg_compare.py"


def split_sections(patch: bytes) -> Tuple[bytes, List[bytes]]:
    """(header above the first 'diff --git' line, [one bytes chunk per file diff])."""
    lines = patch.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.startswith(DIFF)]
    if not starts:
        return patch, []
    bounds = starts + [len(lines)]
    header = b"".join(lines[: starts[0]])
    return header, [b"".join(lines[a:b]) for a, b in zip(bounds, bounds[1:])]


def section_path(section: bytes) -> str:
    """The b/ path of a file diff ('diff --git a/X b/X' -> 'X')."""
    first = section.split(b"\n", 1)[0].decode("utf-8", "replace").rstrip("\r")
    return first.rsplit(" b/", 1)[-1]


def is_core(section: bytes, name: str = NAME) -> bool:
    """Whether a file diff adds spg_core.py (or name) at any directory of the upstream."""
    return os.path.basename(section_path(section)) == name


def blob_id(content: bytes) -> str:
    """Git's blob id of content (sha1 of 'blob <size>\\0' + content)."""
    return hashlib.sha1(b"blob %d\0" % len(content) + content).hexdigest()


def new_file_section(path: str, content: bytes, abbrev: int = 7) -> bytes:
    """The 'git diff' of adding content as the new file path (mode 100644), as git writes it."""
    lines = content.splitlines(keepends=True)
    n = len(lines)
    out = [
        b"diff --git a/%s b/%s\n" % (path.encode(), path.encode()),
        b"new file mode 100644\n",
        b"index %s..%s\n" % (b"0" * abbrev, blob_id(content)[:abbrev].encode()),
    ]
    if n == 0:
        return b"".join(out)
    out += [
        b"--- /dev/null\n",
        b"+++ b/%s\n" % path.encode(),
        (b"@@ -0,0 +1 @@\n" if n == 1 else b"@@ -0,0 +1,%d @@\n" % n),
    ]
    out += [b"+" + line for line in lines]
    if not lines[-1].endswith(b"\n"):
        out.append(b"\n\\ No newline at end of file\n")
    return b"".join(out)


def vendored(patch: bytes, name: str = NAME) -> Optional[bytes]:
    """The content of spg_core.py (or name) that applying the patch creates, or None if it adds none."""
    for section in split_sections(patch)[1]:
        if is_core(section, name):
            body = section.split(b"\n@@ ", 1)
            if len(body) < 2:
                return b""
            lines = body[1].splitlines(keepends=True)[1:]
            out = []
            for line in lines:
                if line.startswith(b"+"):
                    out.append(line[1:])
                elif line.startswith(b"\\") and out:  # "\ No newline at end of file"
                    out[-1] = out[-1].rstrip(b"\n")
            return b"".join(out)
    return None


def refreshed(patch: bytes, core: bytes, name: str = NAME) -> bytes:
    """The patch with its spg_core.py (or name) section regenerated from core (appended if missing)."""
    header, sections = split_sections(patch)
    for i, section in enumerate(sections):
        if is_core(section, name):
            index = [l for l in section.splitlines() if l.startswith(b"index ")]
            abbrev = len(index[0].split(b"..")[-1].split()[0]) if index else 7
            sections[i] = new_file_section(section_path(section), core, abbrev)
            break
    else:
        if sections and not sections[-1].endswith(b"\n"):
            sections[-1] += b"\n"
        sections.append(new_file_section(name, core))
    return header + b"".join(sections)


def parser() -> argparse.ArgumentParser:
    """The command line of python -m spg_motion.patches.refresh."""
    ap = argparse.ArgumentParser(
        prog="python -m spg_motion.patches.refresh", description=__doc__
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="change nothing; exit 1 and name the patches whose vendored copy differs",
    )
    ap.add_argument(
        "patches",
        nargs="*",
        help="patch files (default: spg_motion/patches/*.patch and compare/*.patch)",
    )
    return ap


def main(argv: Optional[List[str]] = None) -> int:
    """Refresh (or with --check, only compare) every spg_motion/patches/*.patch; exit status 1 if a copy differs."""
    args = parser().parse_args(argv)
    sources = {}
    for name, path in ((NAME, CORE), (COMPARE_NAME, COMPARE)):
        with open(path, "rb") as f:
            sources[name] = f.read()
    stale = []
    for path in args.patches or patch_files() + compare_patch_files():
        with open(path, "rb") as f:
            patch = f.read()
        compare = os.path.basename(os.path.dirname(os.path.abspath(path))) == "compare"
        name = COMPARE_NAME if compare else NAME
        new = refreshed(patch, sources[name], name)
        if new == patch:
            continue
        stale.append(path)
        if args.check:
            why = "has no copy" if vendored(patch, name) is None else "has a stale copy"
            print(
                "%s: %s of %s (run python -m spg_motion.patches.refresh)"
                % (path, why, name)
            )
        else:
            with open(path, "wb") as f:
                f.write(new)
            print("refreshed %s" % path)
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
