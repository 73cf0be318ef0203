"""SPG for motion diffusion around ``spg_core``: adapters, upstream patches, verification, comparison methods, paper tables, testbed.

``spg_core`` (the math) is a top-level module of its own, next to this package; it is the
module that every patch vendors into an upstream as ``import spg_core``.
"""

__version__ = "0.1.0"
