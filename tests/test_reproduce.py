"""python -m spg_motion.reproduce: the tables, the dry run, and the log-to-table step on logs in each upstream's own format.

The logs below are written with the upstreams' own format strings (copied from their logging
code; file:line in FORMATS). With ``SPG_UPSTREAM_<NAME>`` set, each format string is checked to
stand verbatim in that checkout's source, so a fixture cannot drift from what the script writes.
The row-to-command mapping through the patched parsers is a row of the upstream checks
(``compare: reproduce TABLE ...``, spg_motion.verify.upstream.methods.reproduce_rows).
"""

import json
import os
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
    text = yaml.dump({"feats": feats, "fid_unconstrained": np.float64(0.123)})
    got = logs.a2m_yaml(text)
    mean, ci = got["gen"]["fid"]
    assert mean == pytest.approx(0.195) and ci == pytest.approx(
        1.96 * np.std([0.1 + 0.01 * i for i in range(20)]) / np.sqrt(20), rel=1e-4
    )
    assert got["gen"]["accuracy"] == (pytest.approx(0.99), pytest.approx(0.0))
    assert got["unconstrained"]["fid"] == (pytest.approx(0.123), None)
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


def test_list_names_every_table():
    p = subprocess.run(
        [sys.executable, "-m", "spg_motion.reproduce", "list"],
        stdout=subprocess.PIPE,
        universal_newlines=True,
        cwd=ROOT,
    )
    assert p.returncode == 0
    for key in tables.TABLES:
        assert "| %s |" % key in p.stdout
    assert "Table 2" in p.stdout and "Table 5" in p.stdout


@pytest.mark.parametrize("key", sorted(tables.TABLES))
def test_dry_run_prints_one_command_per_row_at_table_7(key, capsys):
    assert rep.main(["run", key, "--upstream", "/nowhere", "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    t = tables.TABLES[key]
    runs = [l for l in out if l.startswith("python ")]
    assert len(runs) == len(tables.applicable(t))
    for line, row in zip(runs, tables.applicable(t)):
        assert line.endswith("# " + tables.ROW_NAMES[row])
        assert t.model in line  # the upstream's own default path
        if row.endswith("spg"):
            assert "--spg_preset" in line
        if row.endswith("icg"):
            assert "--icg_" in line and "--spg" not in line
    skipped = [l for l in out if "not run:" in l]
    assert len(skipped) == len(tables.ROWS) - len(tables.applicable(t))


def test_a2m_rows_use_table_7_by_name():
    t = tables.TABLES["mdm-a2m"]
    assert tables.command(t, "icg")[-2:] == ["--icg_preset", "mdm-a2m"]
    assert tables.command(t, "sg")[-2:] == ["--sg_preset", "mdm-a2m"]
    assert tables.command(t, "spg")[-2:] == ["--spg_preset", "mdm-a2m"]
    assert tables.expected_settings(["--sg_preset", "mdm-a2m"]) == dict(
        icg_scale=0.0, sg_scale=0.3, sg_shift=40
    )
    with pytest.raises(ValueError, match="no condition"):
        tables.command(tables.TABLES["mdm-unconstrained"], "icg")


def test_run_on_a_fake_upstream_finds_each_row_s_log_and_writes_the_table(tmp_path):
    """run() end to end: a stand-in 'python' that writes an MDM-format log per call (the name from its
    flags, as eval_humanml names them) in the model's folder; run finds and parses each.
    """
    top = tmp_path / "mdm"
    (top / "save" / "m").mkdir(parents=True)
    (top / "spg_core.py").write_text("")
    (top / "spg_compare.py").write_text("")
    fake = tmp_path / "fakepython"
    fake.write_text(
        "#!%s\n" % sys.executable
        + "import sys, os\n"
        + "a = sys.argv[1:]\n"
        + "model = a[a.index('--model_path') + 1]\n"
        + "tag = '_'.join(x.strip('-') for x in a[a.index('--model_path') + 2:])\n"
        + "fid = 0.5 + 0.1 * len(tag)\n"
        + "path = os.path.join(os.path.dirname(model), 'eval_humanml_m_%s.log' % tag)\n"
        + "open(path, 'w').write(%r %% (fid, fid))\n"
        % "========== FID Summary ==========\n---> [ground truth] Mean: 0.0020 CInterval: 0.0001\n---> [vald] Mean: %.4f CInterval: 0.0100\n========== Diversity Summary ==========\n---> [vald] Mean: %.4f CInterval: 0.0500\n"
    )
    fake.chmod(0o755)
    out = tmp_path / "table.md"
    code = rep.main(
        ["run", "mdm-humanml3d", "--upstream", str(top), "--model", "./save/m/model.pt"]
        + ["--python", str(fake), "--rows", "none,spg,cfg_icg", "--out", str(out)]
    )
    assert code == 0
    text = out.read_text()
    res = json.load(open(str(out).replace(".md", ".json")))
    assert set(res["results"]) == {"none", "spg", "cfg_icg"}
    none = res["results"]["none"]["FID"][0]
    assert none == pytest.approx(0.5 + 0.1 * len("guidance_param_1"), abs=1e-4)
    line = [l for l in text.splitlines() if l.startswith("| X (no guidance) |")][0]
    assert "%.4f ± 0.0100" % none in line and "%.4f ± 0.0500" % none in line
    assert "paper columns are empty" in text


def test_run_refuses_an_unpatched_checkout(tmp_path, capsys):
    assert rep.main(["run", "mdm-a2m", "--upstream", str(tmp_path)]) == 2
    assert "spg-patch apply mdm" in capsys.readouterr().err
