"""The paper's numbers (arXiv 2503.02577v1, Tables 2-5): ``PAPER[table][row][column]``, to print beside measured ones.

Transcribed from the paper (its text and ``TABLES.md`` beside it in the project's shared sources);
``tests/test_reproduce.py`` checks every number against ``TABLES.md`` where that file is present.
Rows: ``gt`` (ground truth, as the paper prints it), then ``tables.ROWS``. Columns: the paper's
headers. KIT's ground-truth and X R precision (0.423, 0.370) are as printed (the other KIT rows are
near 0.7).
"""

from typing import Dict, Sequence

T2M = ("FID", "Matching score", "R precision (top 3)", "Diversity", "MultiModality")
CONTROL = ("FID", "Diversity", "Control L2", "Skating ratio", "R precision (top 3)")
A2M = ("Accuracy", "Diversity", "FID", "Multimodality")
UNCONSTRAINED = ("FID", "KID", "Precision", "Recall")
ROWS = ("gt", "none", "icg", "sg", "spg", "cfg", "cfg_icg", "cfg_sg", "cfg_spg")


def _table(
    columns: Sequence[str], rows: Sequence[str], values
) -> Dict[str, Dict[str, float]]:
    """{row: {column: value}}; None in values = the paper prints no number there."""
    return {
        r: {c: v for c, v in zip(columns, vs) if v is not None}
        for r, vs in zip(rows, values)
    }


PAPER = {
    # Table 2: MDM, text-to-motion
    "mdm-humanml3d": _table(
        T2M,
        ROWS,
        [
            (0.007, 2.920, 0.804, 9.348, None),
            (0.714, 3.738, 0.676, 9.691, 3.129),
            (0.607, 3.534, 0.716, 9.775, 2.766),
            (0.457, 3.745, 0.672, 9.504, 3.300),
            (0.192, 3.618, 0.688, 9.542, 3.235),
            (0.532, 3.309, 0.752, 10.001, 2.172),
            (0.527, 3.318, 0.750, 9.962, 2.139),
            (0.426, 3.347, 0.740, 9.889, 2.353),
            (0.271, 3.244, 0.763, 9.913, 2.271),
        ],
    ),
    "mdm-kit": _table(
        T2M,
        ROWS,
        [
            (0.025, 2.797, 0.423, 11.065, None),
            (0.692, 3.422, 0.370, 10.660, 2.643),
            (0.595, 3.227, 0.708, 10.707, 2.400),
            (0.688, 3.518, 0.680, 10.701, 2.845),
            (0.528, 3.421, 0.691, 10.711, 2.718),
            (0.515, 3.110, 0.723, 10.852, 1.898),
            (0.495, 3.090, 0.733, 10.769, 1.887),
            (0.510, 3.113, 0.732, 10.756, 1.936),
            (0.411, 3.168, 0.720, 10.758, 1.928),
        ],
    ),
    # Table 3: GMD and MotionCLR, text-to-motion, HumanML3D (no ground-truth row for MotionCLR)
    "motionclr": _table(
        T2M,
        ROWS[1:],
        [
            (0.937, 3.789, 0.680, 8.178, 2.941),
            (0.975, 3.822, 0.686, 8.242, 2.853),
            (0.990, 3.796, 0.681, 8.1667, 2.955),
            (0.563, 3.823, 0.679, 8.008, 2.989),
            (0.278, 3.448, 0.756, 8.438, 2.063),
            (0.280, 3.455, 0.757, 8.382, 2.029),
            (0.291, 3.444, 0.756, 8.438, 2.064),
            (0.231, 3.486, 0.744, 8.279, 2.108),
        ],
    ),
    "gmd": _table(
        T2M,
        ROWS,
        [
            (0.001, 2.967, 0.797, 9.594, None),
            (0.358, 5.782, 0.568, 9.596, 3.571),
            (0.339, 5.803, 0.561, 9.521, 3.591),
            (0.391, 5.974, 0.547, 9.301, 3.781),
            (0.197, 5.645, 0.583, 9.466, 3.655),
            (0.287, 5.276, 0.655, 10.037, 2.472),
            (0.229, 5.259, 0.650, 9.932, 2.439),
            (0.399, 5.469, 0.626, 9.711, 2.686),
            (0.176, 5.165, 0.667, 9.791, 2.532),
        ],
    ),
    # Table 4: OmniControl, pelvis trajectory following, HumanML3D
    "omnicontrol-spatial": _table(
        CONTROL,
        ("gt", "none", "icg", "sg", "spg"),
        [
            (0.007, 9.494, None, None, 0.506),
            (0.651, 9.169, 0.052, 0.074, 0.371),
            (0.968, 8.972, 0.068, 0.082, 0.266),
            (0.624, 9.322, 0.053, 0.079, 0.344),
            (0.435, 9.193, 0.050, 0.067, 0.398),
        ],
    ),
    "omnicontrol-spatial-prompt": _table(
        CONTROL,
        ROWS[1:],
        [
            (0.216, 9.576, 0.042, 0.072, 0.627),
            (0.619, 8.847, 0.063, 0.073, 0.616),
            (0.164, 9.376, 0.047, 0.086, 0.630),
            (0.112, 9.639, 0.042, 0.060, 0.637),
            (0.158, 9.766, 0.044, 0.063, 0.665),
            (0.285, 9.244, 0.054, 0.065, 0.683),
            (0.145, 9.691, 0.045, 0.065, 0.674),
            (0.130, 9.819, 0.047, 0.053, 0.672),
        ],
    ),
    # Table 5: MDM models not trained with CFG
    "mdm-a2m": _table(
        A2M,
        ROWS[:5],
        [
            (0.994, 6.879, 0.001, 2.583),
            (0.985, 6.880, 0.100, 2.529),
            (0.986, 6.875, 0.102, 2.526),
            (0.983, 6.872, 0.099, 2.556),
            (0.985, 6.864, 0.094, 2.552),
        ],
    ),
    "mdm-uestc": _table(
        A2M,
        ROWS[:5],
        [
            (0.988, 33.34, 2.79, 14.16),
            (0.947, 32.96, 12.94, 14.26),
            (0.947, 32.97, 13.01, 14.40),
            (0.944, 32.96, 12.77, 14.35),
            (0.947, 33.00, 12.12, 14.40),
        ],
    ),
    "mdm-unconstrained": _table(
        UNCONSTRAINED,
        ("none", "sg", "spg"),
        [
            (31.261, 0.368, 0.702, 0.691),
            (28.015, 0.276, 0.697, 0.607),
            (26.783, 0.281, 0.704, 0.666),
        ],
    ),
}
