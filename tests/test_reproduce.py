"""python -m spg_motion.reproduce: the tables, the dry run, and the log-to-table step on logs in each upstream's own format.

The logs below are written with the upstreams' own format strings (copied from their logging
code; file:line in FORMATS). With ``SPG_UPSTREAM_<NAME>`` set, each format string is checked to
stand verbatim in that checkout's source, so a fixture cannot drift from what the script writes.
The row-to-command mapping through the patched parsers is a row of the upstream checks
(``compare: reproduce TABLE ...``, spg_motion.verify.upstream.methods.reproduce_rows).
"""

import json
import os
import re
import subprocess
import sys

import pytest

from spg_motion.reproduce import logs, tables
from spg_motion.reproduce import __main__ as rep

from _util import ROOT

# (upstream, file, the format statements the fixtures use, verbatim)
FORMATS = [
    (
        "mdm",
        "eval/eval_humanml.py",
        [
            "print('========== %s Summary ==========' % metric_name, file=f, flush=True)",
            "print(f'---> [{model_name}] Mean: {mean:.4f} CInterval: {conf_interval:.4f}', file=f, flush=True)",
            "line += '(top %d) Mean: %.4f CInt: %.4f;' % (i+1, mean[i], conf_interval[i])",
            "print(f'---> [{model_name}] FID: {fid:.4f}', file=file, flush=True)",
        ],
    ),
    (
        "mdm",
        "eval/a2m/tools.py",
        [
            'def format_metrics(metrics, formatter="{:.6}"):',
            "newmetrics[key] = formatter.format(val)",
        ],
    ),
    (
        "motionclr",
        "eval/eval_t2m.py",
        [
            "print(f'---> [{motion_loader_name}] Matching Score: {matching_score:.4f}', file=file, flush=True)",
            "line += '(top %d): %.4f ' % (i+1, R_precision[i])",
            "print(f'---> [{model_name}] FID: {fid:.4f}', file=file, flush=True)",
            "print(f'---> [{model_name}] Diversity: {diversity:.4f}', file=file, flush=True)",
        ],
    ),
    (
        "gmd",
        "eval/eval_humanml_condition.py",
        [
            "line += '(%s): Mean: %.4f CInt: %.4f; ' % (traj_err_key[i], mean[i], conf_interval[i])",
        ],
    ),
]


def mdm_summary(values, loader="vald"):
    """The Summary blocks of MDM's eval_humanml.py (l.210-227), with the script's own format strings."""
    out = []
    for metric, v in values.items():
        out.append("========== %s Summary ==========" % metric)
        for name, (mean, ci) in (("ground truth", (9.0, 0.0)), (loader, v)):
            if isinstance(mean, list):
                line = f"---> [{name}]"
                for i in range(len(mean)):
                    line += "(top %d) Mean: %.4f CInt: %.4f;" % (i + 1, mean[i], ci[i])
                out.append(line)
            else:
                out.append(f"---> [{name}] Mean: {mean:.4f} CInterval: {ci:.4f}")
    return "\n".join(out) + "\n"


def test_summary_blocks_parse():
    text = "==================== Replication 0 ====================\n"
    text += "---> [vald] FID: 0.5000\n" + mdm_summary(
        {
            "Matching Score": (3.1234, 0.0101),
            "R_precision": ([0.41, 0.6, 0.7], [0.003, 0.002, 0.001]),
            "FID": (0.5, 0.01),
            "Diversity": (9.5, 0.07),
            "MultiModality": (float("nan"), float("nan")),
        }
    )
    got = logs.pick(logs.summary(text), ("vald",))
    assert got["FID"] == (0.5, 0.01) and got["R_precision top3"] == (0.7, 0.001)
    assert got["Matching Score"] == (3.1234, 0.0101)
    assert logs.summary(text)["ground truth"]["FID"] == (9.0, 0.0)


def test_trajectory_summary_parses():
    # GMD / CondMDI / OmniControl: '(%s): Mean: %.4f CInt: %.4f; ' per key
    keys = [
        "traj_fail_20cm",
        "traj_fail_50cm",
        "kps_fail_20cm",
        "kps_fail_50cm",
        "kps_mean_err(m)",
    ]
    line = "---> [vald]"
    for i, k in enumerate(keys):
        line += "(%s): Mean: %.4f CInt: %.4f; " % (k, 0.1 * (i + 1), 0.01)
    text = "========== Trajectory Error Summary ==========\n" + line + "\n"
    got = logs.summary(text)["vald"]
    assert got["Trajectory Error kps_mean_err(m)"] == (0.5, 0.01)
    assert got["Trajectory Error traj_fail_50cm"] == (0.2, 0.01)


def test_single_replication_lines_parse():
    # MotionCLR's eval_t2m.py with --replication_times 1: no Summary, the per-run lines
    text = "Time: 2026-01-01 00:00:00\n"
    text += "---> [text2motion] batch_generate_time: 12.5s\n"
    for name, ms, r, fid, div in (
        ("ground truth", 2.9, (0.5, 0.7, 0.8), 0.002, 9.5),
        ("text2motion", 3.1, (0.45, 0.65, 0.75), 0.3, 9.4),
    ):
        text += f"---> [{name}] Matching Score: {ms:.4f}\n"
        line = f"---> [{name}] R_precision: "
        for i in range(3):
            line += "(top %d): %.4f " % (i + 1, r[i])
        text += line + "\n"
        text += (
            f"---> [{name}] FID: {fid:.4f}\n" + f"---> [{name}] Diversity: {div:.4f}\n"
        )
    got = logs.pick(logs.replications(text), ("text2motion",))
    assert got["FID"] == (0.3, None) and got["R_precision top1"] == (0.45, None)
    assert "batch_generate_time" not in got


def test_a2m_yaml_parses_without_running_code():
    yaml = pytest.importorskip("yaml")
    np = pytest.importorskip("numpy")
    fmt = lambda v: "{:.6}".format(v)  # noqa: E731  (eval/a2m/tools.py format_metrics)
    feats = {
        "fid_gen": [fmt(0.1 + 0.01 * i) for i in range(20)],
        "accuracy_gen": [fmt(0.99)] * 20,
        "fid_gt2": [fmt(0.02)] * 20,
    }
    text = yaml.dump({"feats": dict(feats, fid_unconstrained=np.float64(0.123))})
    got = logs.a2m_yaml(text)
    mean, ci = got["gen"]["fid"]
    assert mean == pytest.approx(0.195) and ci == pytest.approx(
        1.96 * np.std([0.1 + 0.01 * i for i in range(20)]) / np.sqrt(20), rel=1e-4
    )
    assert got["gen"]["accuracy"] == (pytest.approx(0.99), pytest.approx(0.0))
    assert got["unconstrained"]["fid"] == (pytest.approx(0.123), None)
    # gru_eval.py puts the unconstrained metrics into feats: one value (the script) or, with the
    # comparison patch's --unconstrained_repetitions, one per repetition; precision None when fast
    reps = {"fid_unconstrained": [1.0, 2.0, 3.0], "precision_unconstrained": None}
    got = logs.a2m_yaml(yaml.dump({"feats": reps}))["unconstrained"]
    assert got["fid"] == (2.0, pytest.approx(1.96 * np.std([1, 2, 3]) / np.sqrt(3)))
    assert "precision" not in got
    evil = "x: !!python/object/apply:os.system ['echo pwned']\n"
    with pytest.raises(yaml.constructor.ConstructorError):
        logs.a2m_yaml(evil)


@pytest.mark.parametrize("upstream, path, statements", FORMATS)
def test_fixture_formats_are_the_upstreams_own(upstream, path, statements):
    top = os.environ.get("SPG_UPSTREAM_%s" % upstream.upper())
    if not top:
        pytest.skip("SPG_UPSTREAM_%s not set" % upstream.upper())
    text = open(os.path.join(top, path)).read()
    for s in statements:
        assert s in text, (path, s)


# The paper's Table 7 (supplementary), transcribed here independently of spg_core / compare:
# SPG (s, k), ICG s, SG (s, delta t); "cfg" = the CFG + X column.
TABLE7 = {
    "mdm-humanml3d": dict(
        spg=(0.3, 5),
        icg=1.5,
        sg=(0.7, 20),
        cfg_spg=(0.3, 5),
        cfg_icg=1.0,
        cfg_sg=(1.0, 20),
    ),
    "mdm-kit": dict(
        spg=(0.1, 7),
        icg=1.2,
        sg=(0.5, 20),
        cfg_spg=(0.1, 7),
        cfg_icg=0.5,
        cfg_sg=(0.1, 40),
    ),
    "motionclr": dict(
        spg=(0.1, 11),
        icg=0.3,
        sg=(0.1, 40),
        cfg_spg=(0.1, 9),
        cfg_icg=0.3,
        cfg_sg=(0.1, 40),
    ),
    "gmd": dict(
        spg=(0.1, 7),
        icg=0.5,
        sg=(0.5, 40),
        cfg_spg=(0.25, 3),
        cfg_icg=0.5,
        cfg_sg=(0.75, 40),
    ),
    "omnicontrol-spatial": dict(spg=(0.1, 3), sg=(0.3, 20)),
    # Table 7 has no CFG + X values for OmniControl: the CFG rows reuse the ones without CFG
    "omnicontrol-spatial-prompt": dict(
        spg=(0.2, 3),
        icg=0.7,
        sg=(1.0, 20),
        cfg_spg=(0.2, 3),
        cfg_icg=0.7,
        cfg_sg=(1.0, 20),
    ),
    "mdm-a2m": dict(spg=(0.2, 3), icg=0.5, sg=(0.3, 40)),
    "mdm-uestc": dict(spg=(0.2, 3), icg=0.5, sg=(0.3, 40)),
    "mdm-unconstrained": dict(spg=(0.7, 5), sg=(0.7, 20)),
}
CFG_ON = {
    "mdm": ["--guidance_param", "2.5"],
    "omnicontrol": ["--guidance_param", "2.5"],
}
PAPER_TABLE = {
    "mdm-humanml3d": "Table 2",
    "mdm-kit": "Table 2",
    "motionclr": "Table 3",
    "gmd": "Table 3",
    "omnicontrol-spatial": "Table 4",
    "omnicontrol-spatial-prompt": "Table 4",
    "mdm-a2m": "Table 5",
    "mdm-uestc": "Table 5",
    "mdm-unconstrained": "Table 5",
}


def _settings(flags):
    """(spg (s, k) or None, icg s or 0, sg (s, dt) or None) of a row's flags, through the presets."""
    import spg_core

    got = tables.expected_settings(flags)
    spg = None
    if "--spg_preset" in flags:
        p = spg_core.PRESETS[flags[flags.index("--spg_preset") + 1]]
        spg = (p["scale"], p["kernel"])
    sg = (got["sg_scale"], got["sg_shift"]) if got["sg_scale"] else None
    return spg, got["icg_scale"], sg


def test_every_table_is_a_paper_table_with_its_own_table_7_values():
    assert sorted(tables.TABLES) == sorted(TABLE7)
    for key, want in TABLE7.items():
        t = tables.TABLES[key]
        assert t.paper == PAPER_TABLE[key], key
        for row in tables.applicable(t):
            spg, icg, sg = _settings(t.rows[row])
            method = row.replace("cfg_", "") if row.startswith("cfg_") else row
            col = ("cfg_" + method) if row.startswith("cfg_") else method
            assert spg == (want[col] if method == "spg" else None), (key, row)
            assert icg == (want[col] if method == "icg" else 0.0), (key, row)
            assert sg == (want[col] if method == "sg" else None), (key, row)
            on = CFG_ON.get(t.upstream)
            if on is not None:
                cfg = row.startswith("cfg")
                assert (t.rows[row][:2] == on) == cfg, (key, row)
    # CFG at the paper's s = 1.5 = the upstreams' 2.5; MotionCLR's X rows switch its CFG off
    assert tables.TABLES["motionclr"].rows["none"] == ["--no_cfg"]
    assert tables.TABLES["motionclr"].rows["cfg"] == []


def test_modes_give_the_paper_s_repetitions_and_columns():
    t2m = tables.TABLES["mdm-humanml3d"]
    assert t2m.mode == ("--eval_mode", "mm_short")  # 5 replications, with MultiModality
    assert tables.TABLES["motionclr"].mode == ("--replication_times", "5")
    assert tables.TABLES["mdm-a2m"].mode == ("--eval_mode", "full")  # 20 seeds
    unc = tables.TABLES["mdm-unconstrained"].mode
    assert unc[unc.index("--unconstrained_repetitions") + 1] == "20"
    assert "--precision_recall" in unc
    omni = tables.TABLES["omnicontrol-spatial-prompt"]
    assert omni.repeat == ("--seed", 5)  # one replication per run
    assert tables.runs(omni) == [["--seed", str(i)] for i in range(5)]
    assert tables.runs(omni, check=True) == [["--seed", "0"]]
    for t in tables.TABLES.values():
        cols = [c for _, c in t.metrics]
        for row in tables.PAPER.get(t.key, {}).values():
            assert set(row) <= set(
                cols
            ), t.key  # every paper column is read from the log


def _paper_md_tables(text):
    """{(table header, first cell(s)): [numbers]} of TABLES.md's markdown tables."""
    out, head = {}, None
    for line in text.splitlines():
        if (
            line.startswith("## ")
            or line.startswith("A2M")
            or line.startswith("Unconstrained")
        ):
            head = line
        if not line.startswith("| ") or line.startswith("| ---"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        nums = []
        for c in cells:
            try:
                nums.append(float(c))
            except ValueError:
                nums.append(None if c == "-" else c)
        out.setdefault(head, []).append(nums)
    return out


def test_paper_numbers_match_the_transcription_in_shared_paper():
    path = os.path.join(ROOT, "..", "shared", "paper", "TABLES.md")
    if not os.path.exists(path):
        pytest.skip("../shared/paper/TABLES.md not here")
    md = _paper_md_tables(open(path).read())
    names = {
        "ground truth": "gt",
        "X (none)": "none",
        "ICG": "icg",
        "SG": "sg",
        "SPG": "spg",
        "CFG": "cfg",
        "CFG + ICG": "cfg_icg",
        "CFG + SG": "cfg_sg",
        "CFG + SPG": "cfg_spg",
    }
    keys = {
        ("## Table 2", "HumanML3D"): "mdm-humanml3d",
        ("## Table 2", "KIT"): "mdm-kit",
        ("## Table 3", "MotionCLR"): "motionclr",
        ("## Table 3", "GMD"): "gmd",
        ("## Table 4", "spatial constraint"): "omnicontrol-spatial",
        ("## Table 4", "spatial + prompt"): "omnicontrol-spatial-prompt",
        ("A2M:", "HumanAct12"): "mdm-a2m",
        ("A2M:", "UESTC"): "mdm-uestc",
    }
    seen = 0
    for head, rows in md.items():
        for (h, first), key in keys.items():
            if not head or not head.startswith(h):
                continue
            cols = [c for c in rows[0] if isinstance(c, str)][2:]
            for r in rows[1:]:
                if r[0] != first:
                    continue
                row = names[r[1]]
                for col, v in zip(cols, r[2:]):
                    col = {
                        "Matching score": "Matching score",
                        "MultiModality": "MultiModality",
                    }.get(col, col)
                    if v is None:
                        assert col not in tables.PAPER[key][row]
                    else:
                        assert tables.PAPER[key][row][col] == v, (key, row, col)
                        seen += 1
    unc = md["Unconstrained generation (HumanAct12):"]
    for r in unc[1:]:
        for col, v in zip(["FID", "KID", "Precision", "Recall"], r[1:]):
            assert tables.PAPER["mdm-unconstrained"][names[r[0]]][col] == v
            seen += 1
    assert seen == sum(len(r) for t in tables.PAPER.values() for r in t.values())


def test_list_names_every_table():
    p = subprocess.run(
        [sys.executable, "-m", "spg_motion.reproduce", "list"],
        stdout=subprocess.PIPE,
        universal_newlines=True,
        cwd=ROOT,
    )
    assert p.returncode == 0
    for key, t in tables.TABLES.items():
        assert "| %s | %s |" % (key, t.paper) in p.stdout


@pytest.mark.parametrize("key", sorted(tables.TABLES))
@pytest.mark.parametrize("check", [False, True])
def test_dry_run_prints_every_run_of_every_row_at_table_7(key, check, capsys):
    argv = ["run", key, "--upstream", "/nowhere", "--dry-run"] + (
        ["--check"] if check else []
    )
    assert rep.main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    t = tables.TABLES[key]
    assert out[0] == "# %s: %s (the paper's %s)" % (key, t.title, t.paper)
    assert out[1] == "# settings: %s" % t.settings
    runs = [l for l in out if l.startswith("python ")]
    n = len(tables.runs(t, check))
    assert len(runs) == n * len(tables.applicable(t))
    mode = " ".join(t.check if check else t.mode)
    for k, row in enumerate(tables.applicable(t)):
        for line in runs[k * n : (k + 1) * n]:
            assert line.endswith("# " + tables.ROW_NAMES[row])
            assert t.model in line and mode in line
    skipped = [l for l in out if "not run:" in l]
    assert len(skipped) == len(tables.ROWS) - len(tables.applicable(t))
    assert "not in the sources" not in "\n".join(out)


def test_rows_that_cannot_run_say_why():
    with pytest.raises(ValueError, match="no condition"):
        tables.command(tables.TABLES["mdm-unconstrained"], "icg")
    with pytest.raises(ValueError, match="never reads the text"):
        tables.command(tables.TABLES["omnicontrol-spatial"], "icg")
    with pytest.raises(ValueError, match="row must be one of"):
        tables.command(tables.TABLES["mdm-a2m"], "nope")


FAKE = """#!%s
import os, sys
a = sys.argv[1:]
model = a[a.index('--model_path') + 1]
tag = '_'.join(x.strip('-') for x in a[a.index('--model_path') + 2:] if x not in ('--seed',) and not x.isdigit())
if os.environ.get('FAKE_FAIL') and os.environ['FAKE_FAIL'] in tag:
    sys.exit(3)
seed = int(a[a.index('--seed') + 1]) if '--seed' in a else 0
fid = 0.5 + 0.01 * len(tag) + 0.1 * seed
with open(os.path.join(os.path.dirname(model), 'calls.txt'), 'a') as f:
    f.write(tag + '\\n')
path = os.path.join(os.path.dirname(model), 'eval_humanml_m_%%s_omnicontrol.log' %% tag)
open(path, 'w').write(%r %% (fid, fid))
"""
LOG = (
    "========== FID Summary ==========\n---> [ground truth] Mean: 0.0020 CInterval: 0.0000\n"
    "---> [vald] Mean: %.4f CInterval: 0.0100\n========== Diversity Summary ==========\n"
    "---> [vald] Mean: %.4f CInterval: 0.0500\n"
)


def _fake_upstream(tmp_path, table):
    """A checkout with both patches' vendored files, every input of table, and a stand-in python."""
    top = tmp_path / "up"
    model = top / "save" / "m" / "model.pt"
    model.parent.mkdir(parents=True)
    model.write_text("")
    for name in ("spg_core.py", "spg_compare.py"):
        (top / name).write_text("")
    for i in tables.TABLES[table].inputs:
        p = top / i.path.replace("{model}", "save/m")
        p.parent.mkdir(parents=True, exist_ok=True)
        if "." in os.path.basename(i.path):
            p.write_text("")
        else:
            p.mkdir(exist_ok=True)
    fake = tmp_path / "fakepython"
    fake.write_text(FAKE % (sys.executable, LOG))
    fake.chmod(0o755)
    return top, fake, model.parent


def test_run_finds_each_row_s_log_and_writes_measured_paper_and_difference(tmp_path):
    top, fake, folder = _fake_upstream(tmp_path, "mdm-humanml3d")
    out = tmp_path / "table.md"
    argv = [
        "run",
        "mdm-humanml3d",
        "--upstream",
        str(top),
        "--model",
        "./save/m/model.pt",
    ]
    argv += ["--python", str(fake), "--rows", "none,spg,cfg_icg", "--out", str(out)]
    assert rep.main(argv) == 0
    text = out.read_text()
    state = json.load(open(str(folder / "spg_reproduce" / "mdm-humanml3d.json")))
    assert set(state["rows"]) == {"none", "spg", "cfg_icg"}
    tag = "eval_mode_mm_short_guidance_param"  # the stand-in leaves out numbers
    none = state["rows"]["none"]["result"]["FID"][0]
    assert none == pytest.approx(0.5 + 0.01 * len(tag), abs=1e-4)
    line = [l for l in text.splitlines() if l.startswith("| X (no guidance) |")][0]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1:4] == ["%.4f ± 0.0100" % none, "0.714", "%+.4f" % (none - 0.714)]
    gt = [l for l in text.splitlines() if l.startswith("| ground truth |")][0]
    assert "0.0020 ± 0.0000 | 0.007 | -0.0050" in gt
    assert "(ground truth) in the X (no guidance) row's run." in text
    assert "MINIATURE" not in text and "Missing:" not in text
    # the re-run skips the complete rows; --force runs them again
    calls = (folder / "calls.txt").read_text().splitlines()
    assert len(calls) == 3
    assert rep.main(argv) == 0
    assert len((folder / "calls.txt").read_text().splitlines()) == 3
    assert rep.main(argv + ["--force"]) == 0
    assert len((folder / "calls.txt").read_text().splitlines()) == 6


def test_a_failed_row_leaves_the_others_and_the_table_says_why(tmp_path, monkeypatch):
    top, fake, folder = _fake_upstream(tmp_path, "mdm-humanml3d")
    (top / "SPG_MINIATURE.json").write_text("{}")
    argv = [
        "run",
        "mdm-humanml3d",
        "--upstream",
        str(top),
        "--model",
        "./save/m/model.pt",
    ]
    argv += ["--python", str(fake), "--rows", "none,sg,spg"]
    monkeypatch.setenv("FAKE_FAIL", "sg_preset")
    assert rep.main(argv) == 1
    md = (folder / "spg_reproduce" / "mdm-humanml3d.md").read_text()
    assert md.startswith(rep.NOTICE)
    assert "Missing: X + SG (exit 3 after" in md
    assert re.search(r"\| X \+ SPG \| \d", md) and re.search(
        r"\| X \(no guidance\) \| \d", md
    )
    assert "its output: spg_reproduce/mdm-humanml3d_sg.out" in md
    monkeypatch.delenv("FAKE_FAIL")
    assert rep.main(argv) == 0  # only the missing row runs again
    assert (
        (folder / "calls.txt")
        .read_text()
        .splitlines()[-1]
        .endswith("sg_preset_mdm-humanml3d")
    )
    assert len((folder / "calls.txt").read_text().splitlines()) == 3


def test_the_ground_truth_names_the_run_it_came_from(tmp_path):
    top, fake, folder = _fake_upstream(tmp_path, "mdm-humanml3d")
    argv = [
        "run",
        "mdm-humanml3d",
        "--upstream",
        str(top),
        "--model",
        "./save/m/model.pt",
    ]
    assert rep.main(argv + ["--python", str(fake), "--rows", "cfg_sg,cfg_spg"]) == 0
    md = (folder / "spg_reproduce" / "mdm-humanml3d.md").read_text()
    assert "(ground truth) in the CFG + SG row's run." in md, md


def test_repeated_runs_are_combined_as_the_upstreams_statistics(tmp_path):
    top, fake, folder = _fake_upstream(tmp_path, "omnicontrol-spatial")
    argv = [
        "run",
        "omnicontrol-spatial",
        "--upstream",
        str(top),
        "--model",
        "./save/m/model.pt",
    ]
    assert rep.main(argv + ["--python", str(fake), "--rows", "none"]) == 0
    state = json.load(open(str(folder / "spg_reproduce" / "omnicontrol-spatial.json")))
    fids = [r["result"]["FID"][0] for r in state["rows"]["none"]["runs"]]
    assert len(fids) == 5 and fids[4] - fids[0] == pytest.approx(0.4, abs=1e-4)
    import numpy as np

    mean, ci = state["rows"]["none"]["result"]["FID"]
    assert mean == pytest.approx(np.mean(fids)) and ci == pytest.approx(
        1.96 * np.std(fids) / np.sqrt(5)
    )


def test_missing_inputs_are_named_with_the_upstream_s_flag_before_any_row(
    tmp_path, capsys
):
    top, fake, folder = _fake_upstream(tmp_path, "motionclr")
    (
        os.remove(str(top / "data" / "glove"))
        if (top / "data" / "glove").is_file()
        else os.rmdir(str(top / "data" / "glove"))
    )
    argv = ["run", "motionclr", "--upstream", str(top), "--model", "./save/m/model.pt"]
    assert rep.main(argv + ["--python", str(fake)]) == 2
    err = capsys.readouterr().err
    assert "data/glove" in err and "--glove_dir" in err
    assert not (folder / "calls.txt").exists()
    top2, _, _ = _fake_upstream(tmp_path / "b", "mdm-humanml3d")
    os.remove(str(top2 / "dataset" / "HumanML3D" / "Mean.npy"))
    assert (
        rep.main(
            [
                "run",
                "mdm-humanml3d",
                "--upstream",
                str(top2),
                "--model",
                "./save/nope/model.pt",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "save/nope/model.pt (--model_path)" in err
    assert "dataset/HumanML3D/Mean.npy" in err and "no flag" in err


def test_run_refuses_an_unpatched_checkout(tmp_path, capsys):
    assert rep.main(["run", "mdm-a2m", "--upstream", str(tmp_path)]) == 2
    assert "spg-patch apply mdm" in capsys.readouterr().err


def test_the_model_path_comes_right_after_the_script():
    # OmniControl's parser takes the first bare word as the model path (get_model_path_from_args)
    for t in tables.TABLES.values():
        for row in tables.applicable(t):
            for check in (False, True):
                argv = tables.command(t, row, check=check)
                assert argv[:2] == ["python", "-m"] and argv[3:5] == [
                    t.model_flag,
                    t.model,
                ]
                assert all(
                    not a.startswith("--") or a != t.model_flag for a in argv[5:]
                )
