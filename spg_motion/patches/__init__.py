"""One git-apply-able patch per upstream repository (``spg_motion/patches/NAME.patch``), each pinned to one commit.

Every patch says its repository and commit in a header above the first ``diff --git`` line
(``git apply`` ignores it) and adds a byte-identical copy of the project's ``spg_core.py``
as a new file. ``compare/NAME.patch`` stacks the paper's comparison methods (ICG, SG, SAG's
noise) on the SPG patch and adds a copy of ``spg_motion/compare.py`` as ``spg_compare.py``; a user
who wants only SPG applies only NAME.patch. ``python -m spg_motion.patches.refresh`` regenerates
the vendored sections of every patch and ``--check`` reports the patches whose copy differs.
"""

import glob
import os
from typing import List

# name -> (GitHub repository, pinned commit); the patches are made against these commits.
PINS = {
    "mdm": (
        "GuyTevet/motion-diffusion-model",
        "d4fd88c86d9210b85323783a73acb9b794d73e44",
    ),
    "gmd": (
        "korrawe/guided-motion-diffusion",
        "2f6264a9b793333556ef911981983082a1113049",
    ),
    "omnicontrol": (
        "neu-vi/OmniControl",
        "76336a6e78f074f3ba7059643414b91a1eced9f2",
    ),
    "motionclr": (
        "IDEA-Research/MotionCLR",
        "a6f44a791940682fe335c82f1b436bae05a1cebb",
    ),
    # beyond the paper: forks of the same guided-diffusion code, and MotionDiffuse
    "condmdi": (
        "setarehc/diffusion-motion-inbetweening",
        "0c58473066ef582b9464a66d5542e0d1b6ae66c8",
    ),
    "priormdm": (
        "priorMDM/priorMDM",
        "587d10b0d79845ec429e73cd3d83eb7e6dfaa928",
    ),
    "motiondiffuse": (
        "mingyuan-zhang/MotionDiffuse",
        "aba848edd22133919ca96b67f4908399c67685b1",
    ),
}

PATCH_DIR = os.path.dirname(os.path.abspath(__file__))
# The project's spg_core.py, next to the package (in the source tree or in site-packages); not
# ``spg_core.__file__``, which inside a patched upstream is the upstream's vendored copy.
ROOT = os.path.dirname(os.path.dirname(PATCH_DIR))
CORE = os.path.join(ROOT, "spg_core.py")
# vendored by the comparison patches
COMPARE = os.path.join(ROOT, "spg_motion", "compare.py")


def patch_file(name: str) -> str:
    """Path of the package's patch for upstream name (spg_motion/patches/NAME.patch)."""
    return os.path.join(PATCH_DIR, name + ".patch")


def compare_patch_file(name: str) -> str:
    """Path of the comparison methods' patch for upstream name, stacked on the SPG patch (compare/NAME.patch)."""
    return os.path.join(PATCH_DIR, "compare", name + ".patch")


def patch_files() -> List[str]:
    """The paths of all spg_motion/patches/*.patch (the SPG patches), sorted."""
    return sorted(glob.glob(os.path.join(PATCH_DIR, "*.patch")))


def compare_patch_files() -> List[str]:
    """The paths of all spg_motion/patches/compare/*.patch, sorted."""
    return sorted(glob.glob(os.path.join(PATCH_DIR, "compare", "*.patch")))


def core_path(name: str) -> str:
    """Where spg_motion/patches/NAME.patch puts its copy of spg_core.py, relative to the upstream root.

    The root, unless the upstream's code imports from a subfolder (MotionDiffuse: text2motion/).
    """
    from spg_motion.patches import refresh

    try:
        with open(patch_file(name), "rb") as f:
            sections = refresh.split_sections(f.read())[1]
    except OSError:
        return "spg_core.py"
    paths = [refresh.section_path(s) for s in sections if refresh.is_core(s)]
    return paths[0] if paths else "spg_core.py"
