"""The paper's comparison tables as upstream evaluation runs: one ``Table`` per paper table, one ``Row`` per method.

Every row runs the upstream's own evaluation script, in a checkout with the SPG patch and the
comparison patch (``spg-patch apply NAME DIR --compare``), with each method's settings taken from
the paper's Table 7 by name (``--spg_preset``, ``--icg_preset``, ``--sg_preset``; ``NAME-cfg`` is
Table 7's "CFG + X" column) and CFG at the paper's s = 1.5 (the upstreams' scale 2.5). The rows
are X (the model as released), ICG, SG, SPG, CFG, CFG + ICG, CFG + SG and CFG + SPG; CFG + X
wraps the CFG model, as the paper's rows do. A row that cannot run on a model says why (``na``).

Each table runs the script in the mode that gives the paper's columns and repetitions
(supplementary 7.1: 5 repetitions for text-to-motion, with MultiModality; 20 for action-to-motion
and unconstrained generation): ``mode``. Where the script makes one repetition per run
(OmniControl), ``repeat`` runs it once per seed and the mean and 95% interval are taken over the
runs as the upstreams' own ``get_metric_statistics`` does. ``check`` is the script's cheapest mode
(the pipeline check: every row once, at the smallest sample counts the script allows).
``inputs`` are the files the script reads, with the upstream's own flag for each where it has
one: ``reproduce run`` checks them before the first row.
"""

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

from spg_motion.reproduce import paper

ROWS = ("none", "icg", "sg", "spg", "cfg", "cfg_icg", "cfg_sg", "cfg_spg")
ROW_NAMES = {
    "gt": "ground truth",
    "none": "X (no guidance)",
    "icg": "X + ICG",
    "sg": "X + SG",
    "spg": "X + SPG",
    "cfg": "CFG",
    "cfg_icg": "CFG + ICG",
    "cfg_sg": "CFG + SG",
    "cfg_spg": "CFG + SPG",
}


class Input(NamedTuple):
    """A file or folder the script reads: path relative to the script's cwd (``{model}`` = the model's folder)."""

    path: str
    flag: str  # the upstream's flag for it, "" where the upstream hard-codes the path
    what: str


class Table(NamedTuple):
    """One of the paper's tables as runs of one upstream's evaluation script."""

    key: str
    paper: str  # the paper's table
    title: str
    upstream: str  # spg_motion.patches name
    cwd: str  # where the script runs, relative to the checkout
    command: Tuple[
        str, ...
    ]  # python -m the script, then its fixed flags (the model path goes between)
    mode: Tuple[str, ...]  # the flags of the paper's run (repetitions, MultiModality)
    mode_note: str  # what that mode computes
    check: Tuple[str, ...]  # the flags of the pipeline check (the cheapest mode)
    check_note: str
    model_flag: str
    model: str  # the upstream's own default path of the released model
    parser: str  # the upstream parser the script uses (what the upstream checks parse rows with)
    rows: Dict[str, Optional[List[str]]]  # row -> its flags, None = not applicable
    na: Dict[str, str]  # row -> why it does not apply
    output: str  # glob of the output the script writes, relative to the model's folder
    parse: str  # spg_motion.reproduce.logs parser
    loader: Tuple[str, ...]  # the generated motions' loader in the output
    gt_loader: str  # the real motions' loader in the output ("" when none)
    metrics: Tuple[Tuple[str, str], ...]  # (key in the parsed output, column)
    settings: str  # where the rows' settings come from, and what was chosen where Table 7 is silent
    inputs: Tuple[Input, ...]
    repeat: Optional[Tuple[str, int]] = (
        None  # (flag, runs): one run per value 0 .. runs-1
    )
    append: bool = False  # the script appends to one log: parse what a run adds


def _rows(
    name: str, spg: str, spg_cfg: str, off: List[str], on: List[str], cfg_name=None
):
    """The eight rows at Table 7's values by name: X, ICG, SG, SPG without CFG (off), then with it (on)."""
    c = cfg_name or name + "-cfg"
    return {
        "none": list(off),
        "icg": off + ["--icg_preset", name],
        "sg": off + ["--sg_preset", name],
        "spg": off + ["--spg_preset", spg],
        "cfg": list(on),
        "cfg_icg": on + ["--icg_preset", c],
        "cfg_sg": on + ["--sg_preset", c],
        "cfg_spg": on + ["--spg_preset", spg_cfg],
    }


def _only(rows: Dict[str, List[str]], why: Dict[str, str]):
    """rows with the rows named in why set to None (not applicable)."""
    return {r: (None if r in why else rows.get(r)) for r in ROWS}


T2M_METRICS = (
    ("FID", "FID"),
    ("Matching Score", "Matching score"),
    ("R_precision top3", "R precision (top 3)"),
    ("Diversity", "Diversity"),
    ("MultiModality", "MultiModality"),
    ("R_precision top1", "R precision (top 1)"),
    ("R_precision top2", "R precision (top 2)"),
)
CONTROL_METRICS = (
    ("FID", "FID"),
    ("Diversity", "Diversity"),
    ("Control_l2", "Control L2"),
    ("Skating Ratio", "Skating ratio"),
    ("R_precision top3", "R precision (top 3)"),
    ("Matching Score", "Matching score"),
    ("Trajectory Error traj_fail_50cm", "Traj. fail 50 cm"),
    ("Trajectory Error kps_fail_50cm", "Loc. fail 50 cm"),
    ("Trajectory Error kps_mean_err(m)", "Avg. error (m)"),
)
A2M_METRICS = (
    ("accuracy", "Accuracy"),
    ("diversity", "Diversity"),
    ("fid", "FID"),
    ("multimodality", "Multimodality"),
)
UNCONSTRAINED_METRICS = (
    ("fid", "FID"),
    ("kid", "KID"),
    ("precision", "Precision"),
    ("recall", "Recall"),
    ("diversity_gen", "Diversity"),
)

NO_CFG = "the released model was trained without an unconditional mode (cond_mask_prob 0): no CFG"
CFG_SCALE = (
    "2.5"  # the upstreams' CFG scale for the paper's s = 1.5 (supplementary 7.1)
)

# MDM (and the forks that read its layout): what eval_humanml.py reads, relative to the checkout.
# SMPL: every MDM-family model builds its Rotation2xyz at construction, text models too.
_SMPL = (
    Input(
        "body_models/smpl/SMPL_NEUTRAL.pkl", "", "SMPL (prepare/download_smpl_files.sh)"
    ),
    Input("body_models/smpl/J_regressor_extra.npy", "", "SMPL's extra joint regressor"),
)
_HUMANML3D = (
    Input("dataset/HumanML3D/new_joint_vecs", "", "HumanML3D motion features (263-d)"),
    Input("dataset/HumanML3D/texts", "", "HumanML3D captions with POS tags"),
    Input("dataset/HumanML3D/Mean.npy", "", "feature mean"),
    Input("dataset/HumanML3D/Std.npy", "", "feature std"),
    Input("dataset/HumanML3D/test.txt", "", "test split"),
    Input("dataset/t2m_mean.npy", "", "the T2M evaluator's feature mean"),
    Input("dataset/t2m_std.npy", "", "the T2M evaluator's feature std"),
    Input("glove/our_vab_data.npy", "", "GloVe vectors (prepare/download_glove.sh)"),
    Input("glove/our_vab_words.pkl", "", "GloVe words"),
    Input("glove/our_vab_idx.pkl", "", "GloVe index"),
    Input(
        "t2m/text_mot_match/model/finest.tar",
        "",
        "the T2M evaluators (prepare/download_t2m_evaluators.sh)",
    ),
) + _SMPL
_MDM_MODEL = Input("{model}/args.json", "--model_path", "the model's args.json")

_MDM_T2M = dict(
    upstream="mdm",
    cwd="",
    command=("python", "-m", "eval.eval_humanml"),
    mode=("--eval_mode", "mm_short"),
    mode_note="eval_humanml.py's mm_short: 5 replications of up to 1000 test samples, with "
    "MultiModality (100 captions x 30 repeats)",
    check=("--eval_mode", "debug"),
    check_note="eval_humanml.py's debug: the same 1000 samples x 5 replications without "
    "MultiModality (the script has no smaller sample count)",
    model_flag="--model_path",
    parser="evaluation_parser",
    output="eval_humanml_*.log",
    parse="summary",
    loader=("vald",),
    gt_loader="ground truth",
    metrics=T2M_METRICS,
)
_A2M = dict(
    upstream="mdm",
    cwd="",
    command=("python", "-m", "eval.eval_humanact12_uestc"),
    model_flag="--model_path",
    parser="evaluation_parser",
    output="evaluation_results_*_a2m.yaml",
    parse="a2m_yaml",
)
_A2M_ROWS = dict(
    none=[],
    icg=["--icg_preset", "mdm-a2m"],
    sg=["--sg_preset", "mdm-a2m"],
    spg=["--spg_preset", "mdm-a2m"],
)
_A2M_NA = {k: NO_CFG for k in ("cfg", "cfg_icg", "cfg_sg", "cfg_spg")}
_A2M_FULL = dict(
    mode=("--eval_mode", "full"),
    mode_note="eval_humanact12_uestc.py's full: 20 seeds of 1000 samples",
    check=("--eval_mode", "debug"),
    check_note="eval_humanact12_uestc.py's debug: 2 seeds of 10 samples",
    rows=_only(_A2M_ROWS, _A2M_NA),
    na=_A2M_NA,
)
_UNCONSTRAINED_NA = dict(
    _A2M_NA,
    icg="an unconstrained model has no condition to replace (the paper's Table 5 has no ICG row)",
)

# OmniControl: one replication per run (eval_mode omnicontrol), so five runs with their own seed.
_OMNICONTROL = dict(
    upstream="omnicontrol",
    cwd="",
    command=(
        "python",
        "-m",
        "eval.eval_humanml",
        "--control_joint",
        "0",
        "--density",
        "100",
    ),
    mode=("--eval_mode", "omnicontrol"),
    mode_note="eval_humanml.py's only mode, omnicontrol: 1 replication of up to 1000 test samples "
    "(no MultiModality, as the paper's Table 4); run 5 times, --seed 0 .. 4",
    check=("--eval_mode", "omnicontrol"),
    check_note="the same mode once (--seed 0): the script has no smaller one",
    repeat=("--seed", 5),
    model_flag="--model_path",
    model="./save/omnicontrol_ckpt/model_humanml3d.pt",
    parser="evaluation_parser",
    output="eval_humanml_*omnicontrol*.log",
    parse="summary",
    loader=("vald",),
    gt_loader="ground truth",
    metrics=CONTROL_METRICS,
    inputs=_HUMANML3D
    + (
        Input(
            "dataset/humanml_spatial_norm/Mean_raw.npy", "", "OmniControl's joint mean"
        ),
        Input(
            "dataset/humanml_spatial_norm/Std_raw.npy", "", "OmniControl's joint std"
        ),
        _MDM_MODEL,
    ),
)
_NO_TEXT = (
    "without text (--cond_mode only_spatial) there is no condition for CFG to drop"
)
_NO_TEXT_ICG = (
    "with --cond_mode only_spatial OmniControl's network never reads the text (model/cmdm.py: "
    "'text' not in cond_mode), so ICG has no condition to replace; the paper prints an ICG row here "
    "(Table 4, FID 0.968) without saying which condition it replaced"
)

_SPATIAL_NA = dict(
    {k: _NO_TEXT for k in ("cfg", "cfg_icg", "cfg_sg", "cfg_spg")}, icg=_NO_TEXT_ICG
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
                "mdm-humanml3d",
                "mdm-humanml3d",
                "mdm-humanml3d",
                ["--guidance_param", "1"],
                ["--guidance_param", CFG_SCALE],
            ),
            na={},
            settings="Table 7, MDM (HumanML3D), every row",
            inputs=_HUMANML3D + (_MDM_MODEL,),
            **_MDM_T2M,
        ),
        Table(
            key="mdm-kit",
            paper="Table 2",
            title="MDM, text-to-motion, KIT-ML",
            model="./save/kit_trans_enc_512/model000400000.pt",
            rows=_rows(
                "mdm-kit",
                "mdm-kit",
                "mdm-kit",
                ["--guidance_param", "1"],
                ["--guidance_param", CFG_SCALE],
            ),
            na={},
            settings="Table 7, MDM (KIT), every row",
            inputs=tuple(
                Input(
                    i.path.replace("HumanML3D", "KIT-ML").replace("t2m/", "kit/"),
                    i.flag,
                    i.what,
                )
                for i in _HUMANML3D
                if "t2m_" not in i.path
            )
            + (
                Input("dataset/kit_mean.npy", "", "the KIT evaluator's feature mean"),
                Input("dataset/kit_std.npy", "", "the KIT evaluator's feature std"),
                _MDM_MODEL,
            ),
            **_MDM_T2M,
        ),
        Table(
            key="mdm-a2m",
            paper="Table 5",
            title="MDM, action-to-motion, HumanAct12",
            model="./save/humanact12/model000350000.pt",
            **_A2M_FULL,
            loader=("gen",),
            gt_loader="gt2",  # a second shuffle of the real takes (gt: the same one, FID 0)
            metrics=A2M_METRICS,
            settings="Table 7, MDM A2M, every row",
            inputs=(
                Input(
                    "dataset/HumanAct12Poses/humanact12poses.pkl",
                    "",
                    "HumanAct12 (prepare/download_a2m_datasets.sh)",
                ),
                Input(
                    "assets/actionrecognition/humanact12_gru.tar",
                    "",
                    "the HumanAct12 action recogniser (prepare/download_recognition_models.sh)",
                ),
            )
            + _SMPL
            + (_MDM_MODEL,),
            **_A2M,
        ),
        Table(
            key="mdm-uestc",
            paper="Table 5",
            title="MDM, action-to-motion, UESTC",
            model="./save/uestc/model000950000.pt",
            **_A2M_FULL,
            # stgcn_eval.py: metrics per split (fid_gen_test etc.); the test split
            loader=("test",),
            gt_loader="",
            metrics=tuple((k + "_gen", c) for k, c in A2M_METRICS),
            settings="Table 7, MDM A2M (one row for HumanAct12 and UESTC), every row",
            inputs=(
                Input(
                    "dataset/uestc/info/names.txt",
                    "",
                    "UESTC (prepare/download_a2m_datasets.sh)",
                ),
                Input(
                    "dataset/uestc/info/num_frames_min.txt", "", "UESTC's frame counts"
                ),
                Input(
                    "dataset/uestc/info/action_classes.txt", "", "UESTC's 40 actions"
                ),
                Input("dataset/uestc/vibe_cache_refined.pkl", "", "UESTC's VIBE poses"),
                Input(
                    "body_models/smpl/kintree_table.pkl",
                    "",
                    "SMPL's kinematic tree (the recogniser's graph)",
                ),
                Input(
                    "assets/actionrecognition/uestc_rot6d_stgcn.tar",
                    "",
                    "the UESTC action recogniser (prepare/download_recognition_models.sh)",
                ),
            )
            + _SMPL
            + (_MDM_MODEL,),
            **_A2M,
        ),
        Table(
            key="mdm-unconstrained",
            paper="Table 5",
            title="MDM, unconstrained generation, HumanAct12",
            model="./save/unconstrained/model000450000.pt",
            mode=(
                "--eval_mode",
                "debug",
                "--unconstrained_repetitions",
                "20",
                "--precision_recall",
            ),
            mode_note="the unconstrained metrics on 1000 samples (gru_eval.py's "
            "num_samples_unconstrained, the same in every mode), 20 times (the comparison patch's "
            "--unconstrained_repetitions: the script computes them once, after re-seeding 0 .. "
            "num_seeds-1 for its A2M loop, so --seed cannot repeat them), with precision and "
            "recall (--precision_recall: the script's fast=True skips them); --eval_mode debug "
            "because full mode's 20 A2M seeds are not in this table",
            check=("--eval_mode", "debug"),
            check_note="one repetition, no precision and recall",
            rows=_only(
                dict(
                    none=[],
                    sg=["--sg_preset", "mdm-unconstrained"],
                    spg=["--spg_preset", "mdm-unconstrained"],
                ),
                _UNCONSTRAINED_NA,
            ),
            na=_UNCONSTRAINED_NA,
            loader=("unconstrained",),
            gt_loader="",
            metrics=UNCONSTRAINED_METRICS,
            settings="Table 7, MDM unconstrained, every row",
            inputs=(
                Input(
                    "dataset/HumanAct12Poses/humanact12poses.pkl",
                    "",
                    "HumanAct12 (prepare/download_unconstrained_datasets.sh)",
                ),
                Input(
                    "dataset/HumanAct12Poses/humanact12_unconstrained_modi_struct.npy",
                    "",
                    "HumanAct12 joints for the unconstrained metrics",
                ),
                Input(
                    "assets/actionrecognition/humanact12_gru.tar",
                    "",
                    "the HumanAct12 action recogniser",
                ),
                Input(
                    "assets/actionrecognition/humanact12_gru_modi_struct.pth.tar",
                    "",
                    "the unconstrained metrics' recogniser (prepare/download_recognition_unconstrained_models.sh)",
                ),
            )
            + _SMPL
            + (_MDM_MODEL,),
            **_A2M,
        ),
        Table(
            key="gmd",
            paper="Table 3",
            title="GMD, text-to-motion, HumanML3D",
            upstream="gmd",
            cwd="",
            command=("python", "-m", "eval.eval_humanml"),
            mode=("--eval_mode", "mm_short"),
            mode_note="GMD's eval_humanml.py mm_short: 5 replications of up to 1000 test samples, "
            "with MultiModality (100 captions x 30 repeats); one motion model, no trajectory model "
            "or keyframes (eval_humanml_condition.py is GMD's keyframe benchmark, not Table 3)",
            check=("--eval_mode", "debug"),
            check_note="GMD's eval_humanml.py debug: the same samples x 5 replications without "
            "MultiModality (the script has no smaller sample count)",
            model_flag="--model_path",
            model="./save/unet_adazero_xl_x0_abs_proj10_fp16_clipwd_224/model000500000.pt",
            parser="eval_args",
            rows=_rows(
                "gmd",
                "gmd",
                "gmd-cfg",
                ["--guidance_param", "1"],
                ["--guidance_param", CFG_SCALE],
            ),
            na={},
            output="eval_humanml_*.log",
            parse="summary",
            loader=("vald",),
            gt_loader="ground truth",
            metrics=T2M_METRICS,
            settings="Table 7, GMD, every row",
            inputs=_HUMANML3D
            + (
                Input(
                    "dataset/HumanML3D/Mean_abs_3d.npy",
                    "",
                    "the absolute-root feature mean (GMD ships it in dataset/HumanML3D_abs/)",
                ),
                Input(
                    "dataset/HumanML3D/Std_abs_3d.npy",
                    "",
                    "the absolute-root feature std (GMD ships it in dataset/HumanML3D_abs/)",
                ),
            )
            + (_MDM_MODEL,),
        ),
        Table(
            key="omnicontrol-spatial-prompt",
            paper="Table 4",
            title="OmniControl, pelvis control (dense) with the prompt, HumanML3D",
            rows=_rows(
                "omnicontrol-spatial-prompt",
                "omnicontrol-spatial-prompt",
                "omnicontrol-spatial-prompt",
                ["--guidance_param", "1"],
                ["--guidance_param", CFG_SCALE],
                cfg_name="omnicontrol-spatial-prompt",
            ),
            na={},
            settings="Table 7, OmniControl spatial + prompt; Table 7 lists no CFG + X values for "
            "OmniControl (Table 4 has the rows), so CFG + ICG / SG / SPG use the same values as "
            "without CFG (ICG s 0.7; SG s 1.0, dt 20; SPG s 0.2, k 3), as MDM HumanML3D's CFG + SPG "
            "does",
            **_OMNICONTROL,
        ),
        Table(
            key="omnicontrol-spatial",
            paper="Table 4",
            title="OmniControl, pelvis control (dense) without text, HumanML3D",
            rows=_only(
                dict(
                    none=["--cond_mode", "only_spatial"],
                    sg=[
                        "--cond_mode",
                        "only_spatial",
                        "--sg_preset",
                        "omnicontrol-spatial",
                    ],
                    spg=[
                        "--cond_mode",
                        "only_spatial",
                        "--spg_preset",
                        "omnicontrol-spatial",
                    ],
                ),
                _SPATIAL_NA,
            ),
            na=_SPATIAL_NA,
            settings="Table 7, OmniControl spatial constraint (no CFG: the paper's Table 4 has none)",
            **_OMNICONTROL,
        ),
        Table(
            key="motionclr",
            paper="Table 3",
            title="MotionCLR, text-to-motion, HumanML3D",
            upstream="motionclr",
            cwd="",
            command=(
                "python",
                "-m",
                "scripts.evaluation",
                "--self_attention",
                "--no_eff",
            ),
            mode=("--replication_times", "5"),
            mode_note="scripts/evaluation.py: 5 replications of the whole test set, with "
            "MultiModality (100 captions x 30 repeats, the script always runs it)",
            check=(
                "--replication_times",
                "1",
                "--mm_num_samples",
                "2",
                "--mm_num_repeats",
                "2",
                "--mm_num_times",
                "1",
                "--diversity_times",
                "10",
            ),
            check_note="1 replication, MultiModality on 2 captions x 2 repeats, diversity over 10 "
            "pairs (the whole test set is still generated once: the script has no sample limit)",
            model_flag="--opt_path",
            model="./checkpoints/t2m/release/opt.txt",
            parser="TestOptions",
            rows=_rows(
                "motionclr",
                "motionclr",
                "motionclr-cfg",
                ["--no_cfg"],
                [],
            ),
            na={},
            output="eval/*.log",
            parse="summary",
            loader=("text2motion",),
            gt_loader="ground truth",
            metrics=T2M_METRICS,
            settings="Table 7, MotionCLR, every row; X rows with the comparison patch's --no_cfg (the "
            "released model otherwise always samples with CFG at its fixed scale 2.5, the paper's 1.5)",
            inputs=(
                Input(
                    "{model}/model/latest.tar",
                    "--opt_path",
                    "the model (opt.txt's folder)",
                ),
                Input("data/checkpoints", "--evaluator_dir", "the T2M evaluators"),
                Input("data", "--eval_meta_dir", "the evaluators' mean / std"),
                Input("data/glove", "--glove_dir", "GloVe"),
                Input("config/diffuser_params.yaml", "", "the scheduler settings"),
            ),
            append=True,
        ),
    ]
}
PAPER = paper.PAPER


def command(
    table: Table, row: str, model: Optional[str] = None, check: bool = False
) -> List[str]:
    """The argv of one row (one run of it; ValueError naming the row when it does not apply)."""
    if row not in ROWS:
        raise ValueError("row must be one of %s, got %r" % (ROWS, row))
    flags = table.rows.get(row)
    if flags is None:
        raise ValueError(
            "%s: row %s does not apply: %s" % (table.key, row, table.na.get(row, "n/a"))
        )
    mode = table.check if check else table.mode
    # the model right after the script: OmniControl's parser takes the first bare word as the
    # model path (utils/parser_util.py get_model_path_from_args), so no flag value may come before it
    script, fixed = list(table.command[:3]), list(table.command[3:])
    return (
        script
        + [table.model_flag, model or table.model]
        + fixed
        + list(mode)
        + list(flags)
    )


def runs(table: Table, check: bool = False) -> List[List[str]]:
    """The extra flags of each run of a row: [[]] for one run, [[flag, '0'], [flag, '1'], ...] with ``repeat``."""
    if table.repeat is None:
        return [[]]
    flag, n = table.repeat
    return [[flag, str(i)] for i in range(1 if check else n)]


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
    out = dict(icg_scale=icg, sg_scale=sg, sg_shift=shift)  # type: Dict[str, object]
    if "--no_cfg" in flags:
        out["no_cfg"] = True
    return out
