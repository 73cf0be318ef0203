"""The paper's comparison tables as upstream evaluation runs: one ``Table`` per model and dataset, one ``Row`` per method.

Every row runs the upstream's own evaluation script once, in a checkout with the SPG patch and
the comparison patch (``spg-patch apply NAME DIR --compare``), with the method's settings by
name where the paper's Table 7 has them (``--spg_preset``, ``--icg_preset``, ``--sg_preset``).
The rows are X (the model as released), ICG, SG, SPG, CFG, CFG + ICG, CFG + SG and CFG + SPG;
CFG + X wraps the CFG model, as the paper's rows do. A row that cannot run on a model says why
(``na``): the action-to-motion and unconstrained models were trained without an unconditional
mode (no CFG), an unconstrained model has no condition (no ICG), MotionCLR's released model
always samples with CFG.

``SETTINGS_SOURCE`` says where each table's ICG and SG settings come from. The sources this
project has give Table 7's ICG and SG values for MDM action-to-motion only (ICG s = 0.5; SG
s = 0.3, delta t = 40); the other tables use those values too until their own are filled in
here (``icg``/``sg`` of the Table), and say so in their output. ``PAPER`` holds the paper's
numbers beside which the measured ones are printed; they are not in the sources here either, so
it is empty and the markdown says so.
"""

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

ROWS = ("none", "icg", "sg", "spg", "cfg", "cfg_icg", "cfg_sg", "cfg_spg")
ROW_NAMES = {
    "none": "X (no guidance)",
    "icg": "X + ICG",
    "sg": "X + SG",
    "spg": "X + SPG",
    "cfg": "CFG",
    "cfg_icg": "CFG + ICG",
    "cfg_sg": "CFG + SG",
    "cfg_spg": "CFG + SPG",
}
# Table 7, MDM action-to-motion (the only ICG / SG values in this project's sources)
A2M_ICG = ["--icg_preset", "mdm-a2m"]  # ICG s = 0.5
A2M_SG = ["--sg_preset", "mdm-a2m"]  # SG s = 0.3, delta t = 40
ASSUMED_ICG = ["--icg_scale", "0.5"]
ASSUMED_SG = ["--sg_scale", "0.3", "--sg_shift", "40"]
ASSUMED = (
    "ICG and SG use Table 7's MDM action-to-motion values (ICG s = 0.5; SG s = 0.3, delta t = 40): "
    "this table's own are not in the sources this project has"
)


class Table(NamedTuple):
    """One of the paper's tables as runs of one upstream's evaluation script."""

    key: str
    paper: str  # the paper's table, where this project knows it ("" where not)
    title: str
    upstream: str  # spg_motion.patches name
    cwd: str  # where the script runs, relative to the checkout
    command: Tuple[str, ...]  # the script, without the model path
    model_flag: str
    model: str  # the upstream's own default path of the released model
    parser: (
        str  # the upstream parser the script uses (what the tests parse the rows with)
    )
    rows: Dict[str, Optional[List[str]]]  # row -> its flags, None = not applicable
    na: Dict[str, str]  # row -> why it does not apply
    output: (
        str  # glob of the output the script writes, relative to the model's directory
    )
    parse: str  # spg_motion.reproduce.logs parser
    loader: Tuple[str, ...]  # the generated motions' loader in the output
    metrics: Tuple[Tuple[str, str], ...]  # (key in the parsed output, column)
    settings_source: str
    append: bool = False  # the script appends to one log: parse what a run adds


def _rows(spg, spg_cfg, cfg_flag, cfg_on, cfg_off, icg=ASSUMED_ICG, sg=ASSUMED_SG):
    """The eight rows: X, ICG, SG, SPG without CFG (cfg_off), then with it (cfg_on)."""
    off, on = [cfg_flag, cfg_off], [cfg_flag, cfg_on]
    return {
        "none": off,
        "icg": off + icg,
        "sg": off + sg,
        "spg": off + spg,
        "cfg": on,
        "cfg_icg": on + icg,
        "cfg_sg": on + sg,
        "cfg_spg": on + spg_cfg,
    }


T2M_METRICS = (
    ("R_precision top1", "R-prec top1"),
    ("R_precision top2", "top2"),
    ("R_precision top3", "top3"),
    ("FID", "FID"),
    ("Matching Score", "MM-dist"),
    ("Diversity", "Diversity"),
)
# GMD's and OmniControl's control evaluation: the text metrics, then skating and the control errors.
CONTROL_METRICS = T2M_METRICS + (
    ("Skating Ratio", "Foot skating"),
    ("Trajectory Error traj_fail_50cm", "Traj err"),
    ("Trajectory Error kps_fail_50cm", "Loc err"),
    ("Trajectory Error kps_mean_err(m)", "Avg err"),
)
# OmniControl's evaluation of pelvis control (dense), with or without text.
_OMNICONTROL_EVAL = (
    "python",
    "-m",
    "eval.eval_humanml",
    "--eval_mode",
    "omnicontrol",
    "--control_joint",
    "0",
    "--density",
    "100",
)
_OMNICONTROL = dict(
    upstream="omnicontrol",
    cwd="",
    model_flag="--model_path",
    model="./save/omnicontrol_ckpt/model_humanml3d.pt",
    parser="evaluation_parser",
    output="eval_humanml_*omnicontrol*.log",
    parse="summary",
    loader=("vald",),
    metrics=CONTROL_METRICS,
)
NO_CFG = "the released model was trained without an unconditional mode (cond_mask_prob 0): no CFG"

_MDM_T2M = dict(
    upstream="mdm",
    cwd="",
    command=("python", "-m", "eval.eval_humanml", "--eval_mode", "wo_mm"),
    model_flag="--model_path",
    parser="evaluation_parser",
    na={},
    output="eval_humanml_*.log",
    parse="summary",
    loader=("vald",),
    metrics=T2M_METRICS,
    settings_source=ASSUMED,
)
_A2M = dict(
    upstream="mdm",
    cwd="",
    command=("python", "-m", "eval.eval_humanact12_uestc", "--eval_mode", "full"),
    model_flag="--model_path",
    parser="evaluation_parser",
    output="evaluation_results_*_a2m.yaml",
    parse="a2m_yaml",
)

TABLES = {
    t.key: t
    for t in [
        Table(
            key="mdm-humanml3d",
            paper="Table 2",
            title="MDM, text-to-motion, HumanML3D",
            model="./save/humanml_trans_enc_512/model000475000.pt",
            rows=_rows(
                ["--spg_preset", "mdm-humanml3d"],
                ["--spg_preset", "mdm-humanml3d"],
                "--guidance_param",
                "2.5",
                "1",
            ),
            **_MDM_T2M,
        ),
        Table(
            key="mdm-kit",
            paper="Table 2",
            title="MDM, text-to-motion, KIT-ML",
            model="./save/kit_trans_enc_512/model000400000.pt",
            rows=_rows(
                ["--spg_preset", "mdm-kit"],
                ["--spg_preset", "mdm-kit"],
                "--guidance_param",
                "2.5",
                "1",
            ),
            **_MDM_T2M,
        ),
        Table(
            key="mdm-a2m",
            paper="Table 5",
            title="MDM, action-to-motion, HumanAct12",
            model="./save/humanact12/model000350000.pt",
            rows=dict(
                none=[],
                icg=list(A2M_ICG),
                sg=list(A2M_SG),
                spg=["--spg_preset", "mdm-a2m"],
                cfg=None,
                cfg_icg=None,
                cfg_sg=None,
                cfg_spg=None,
            ),
            na={k: NO_CFG for k in ("cfg", "cfg_icg", "cfg_sg", "cfg_spg")},
            loader=("gen",),
            metrics=(
                ("fid", "FID"),
                ("accuracy", "Accuracy"),
                ("diversity", "Diversity"),
                ("multimodality", "MultiModality"),
            ),
            settings_source="Table 7 (MDM action-to-motion) for every method",
            **_A2M,
        ),
        Table(
            key="mdm-unconstrained",
            paper="Table 5",
            title="MDM, unconstrained, HumanAct12",
            model="./save/unconstrained/model000450000.pt",
            rows=dict(
                none=[],
                icg=None,
                sg=list(ASSUMED_SG),
                spg=["--spg_preset", "mdm-unconstrained"],
                cfg=None,
                cfg_icg=None,
                cfg_sg=None,
                cfg_spg=None,
            ),
            na=dict(
                {k: NO_CFG for k in ("cfg", "cfg_icg", "cfg_sg", "cfg_spg")},
                icg="an unconstrained model has no condition to replace (the paper's Table 5 has no ICG row)",
            ),
            loader=("unconstrained",),
            metrics=(
                ("fid", "FID"),
                ("kid", "KID"),
                ("diversity_gen", "Diversity"),
                ("precision", "Precision"),
                ("recall", "Recall"),
            ),
            settings_source="SG uses Table 7's MDM action-to-motion values (s = 0.3, delta t = 40): "
            "the unconstrained row's own are not in the sources this project has",
            **_A2M,
        ),
        Table(
            key="gmd",
            paper="",
            title="GMD, text-to-motion with keyframe locations (5 keyframes), HumanML3D",
            upstream="gmd",
            cwd="",
            command=("python", "-m", "eval.eval_humanml_condition"),
            model_flag="--model_path",
            model="./save/unet_adazero_xl_x0_abs_proj10_fp16_clipwd_224/model000500000.pt",
            parser="eval_args",
            rows=_rows(
                ["--spg_preset", "gmd"],
                ["--spg_preset", "gmd-cfg"],
                "--guidance_param",
                "2.5",
                "1",
            ),
            na={},
            output="eval_humanml_cond_*.log",
            parse="summary",
            loader=("vald",),
            metrics=CONTROL_METRICS,
            settings_source=ASSUMED,
        ),
        Table(
            key="omnicontrol",
            paper="",
            title="OmniControl, pelvis control (dense) with text, HumanML3D",
            command=_OMNICONTROL_EVAL,
            rows=_rows(
                ["--spg_preset", "omnicontrol-spatial-prompt"],
                ["--spg_preset", "omnicontrol-spatial-prompt"],
                "--guidance_param",
                "2.5",
                "1",
            ),
            na={},
            settings_source=ASSUMED,
            **_OMNICONTROL,
        ),
        Table(
            key="omnicontrol-spatial",
            paper="",
            title="OmniControl, pelvis control (dense) without text, HumanML3D",
            command=_OMNICONTROL_EVAL
            + ("--cond_mode", "only_spatial", "--guidance_param", "1"),
            rows=dict(
                none=[],
                icg=None,
                sg=list(ASSUMED_SG),
                spg=["--spg_preset", "omnicontrol-spatial"],
                cfg=None,
                cfg_icg=None,
                cfg_sg=None,
                cfg_spg=None,
            ),
            na=dict(
                {
                    k: "without text (--cond_mode only_spatial) there is no condition for CFG to drop"
                    for k in ("cfg", "cfg_icg", "cfg_sg", "cfg_spg")
                },
                icg="without text (--cond_mode only_spatial) ICG has no condition to replace",
            ),
            settings_source="SG uses Table 7's MDM action-to-motion values (s = 0.3, delta t = 40)",
            **_OMNICONTROL,
        ),
        Table(
            key="motionclr",
            paper="",
            title="MotionCLR, text-to-motion, HumanML3D",
            upstream="motionclr",
            cwd="",
            command=(
                "python",
                "-m",
                "scripts.evaluation",
                "--self_attention",
                "--no_eff",
                "--replication_times",
                "20",
            ),
            model_flag="--opt_path",
            model="./checkpoints/t2m/release/opt.txt",
            parser="TestOptions",
            rows=dict(
                none=None,
                icg=None,
                sg=None,
                spg=None,
                cfg=[],
                cfg_icg=list(ASSUMED_ICG),
                cfg_sg=list(ASSUMED_SG),
                cfg_spg=["--spg_preset", "motionclr-cfg"],
            ),
            na={
                k: "the released model (cond_mask_prob 0.1) always samples with CFG (forward_with_cfg)"
                for k in ("none", "icg", "sg", "spg")
            },
            output="eval/*.log",
            parse="summary",
            loader=("text2motion",),
            metrics=T2M_METRICS,
            settings_source=ASSUMED,
            append=True,
        ),
    ]
}

# The paper's numbers, {table: {row: {metric column: value}}}: not in this project's sources.
PAPER = {}  # type: Dict[str, Dict[str, Dict[str, float]]]


def command(table: Table, row: str, model: Optional[str] = None) -> List[str]:
    """The argv of one row (ValueError naming the row when it does not apply)."""
    if row not in ROWS:
        raise ValueError("row must be one of %s, got %r" % (ROWS, row))
    flags = table.rows.get(row)
    if flags is None:
        raise ValueError(
            "%s: row %s does not apply: %s" % (table.key, row, table.na.get(row, "n/a"))
        )
    return list(table.command) + [table.model_flag, model or table.model] + list(flags)


def applicable(table: Table) -> List[str]:
    """The rows of the table that run."""
    return [r for r in ROWS if table.rows.get(r) is not None]


def expected_settings(flags: Sequence[str]) -> Dict[str, object]:
    """The comparison settings a row's flags mean (as spg_compare.resolve and the presets give them)."""
    from spg_motion import compare

    def val(name, cast):
        return cast(flags[flags.index(name) + 1]) if name in flags else None

    icg, sg, shift = compare.resolve(
        val("--icg_preset", str),
        val("--sg_preset", str),
        val("--icg_scale", float),
        val("--sg_scale", float),
        val("--sg_shift", int),
    )
    return dict(icg_scale=icg, sg_scale=sg, sg_shift=shift)
