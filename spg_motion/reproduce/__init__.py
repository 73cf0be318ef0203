"""The paper's comparison tables on real weights: ``python -m spg_motion.reproduce list | run TABLE --upstream DIR``.

``tables``: each table as runs of an upstream's own evaluation script, one per row (X, ICG, SG,
SPG, CFG, CFG + ICG, CFG + SG, CFG + SPG) at Table 7's settings by name; ``logs``: those
scripts' outputs parsed in their own formats; ``__main__``: the command (``--dry-run`` prints
the rows' commands and needs no weights or GPU).
"""
