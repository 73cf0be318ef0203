"""One git-apply-able patch per upstream repository (``patches/NAME.patch``), each pinned to one commit.

Every patch says its repository and commit in a header above the first ``diff --git`` line
(``git apply`` ignores it) and adds a byte-identical copy of the project's ``spg_core.py``
as a new file; ``python -m patches.refresh`` regenerates that section of every patch and
``python -m patches.refresh --check`` reports the patches whose copy differs.
"""

import glob
import os
from typing import List

PATCH_DIR = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(PATCH_DIR)
CORE = os.path.join(ROOT, "spg_core.py")


def patch_files() -> List[str]:
    """The paths of all patches/*.patch, sorted."""
    return sorted(glob.glob(os.path.join(PATCH_DIR, "*.patch")))
