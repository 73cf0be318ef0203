"""spg_motion.reproduce.miniature: the stand-in inputs in the upstreams' formats, and (with a checkout) reproduce run end to end on them.

Without a checkout the data writers are checked against the constraints the upstreams' loaders
put on them (file:line in the module's notes): HumanML3D's caption lines, lengths and entry count,
GloVe's words, SMPL's shapes, HumanAct12's batch size; and the builder never overwrites a file.
With ``SPG_UPSTREAM_MDM`` (and ``SPG_UPSTREAM_PYTHON``, an interpreter with MDM's requirements) a
copy of the checkout is patched, the miniature built, and one row of the HumanAct12 and the
HumanML3D tables runs through MDM's own evaluation scripts in their pipeline-check mode.
"""

import json
import os
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest

from spg_motion.reproduce import miniature as mini
from spg_motion.reproduce import tables

from _util import ROOT


def _stats(top, name, dims):
    d = top / "dataset"
    d.mkdir(exist_ok=True)
    np.save(str(d / ("%s_mean.npy" % name)), np.zeros(dims))
    np.save(str(d / ("%s_std.npy" % name)), np.ones(dims))


def test_text_dataset_meets_the_humanml3d_loaders_constraints(tmp_path):
    _stats(tmp_path, "t2m", 263)
    written = []
    mini.text_dataset(str(tmp_path), "HumanML3D", 263, "t2m", written)
    root = tmp_path / "dataset" / "HumanML3D"
    names = (root / "test.txt").read_text().split()
    assert len(names) == mini.MOTIONS
    entries = 0
    for name in names:
        motion = np.load(str(root / "new_joint_vecs" / (name + ".npy")))
        assert (
            motion.shape[1] == 263 and 40 <= len(motion) < 200
        )  # dataset.py's length filter
        assert np.isfinite(motion).all()
        for line in (root / "texts" / (name + ".txt")).read_text().splitlines():
            text, tokens, f, t = line.split("#")
            assert len(tokens.split()) == len(text.split())
            assert all(tok.count("/") == 1 and "_" not in tok for tok in tokens.split())
            n = (
                len(motion)
                if (f, t) == ("0.0", "0.0")
                else int(float(t) * 20) - int(float(f) * 20)
            )
            entries += int(40 <= n < 200)
    # calculate_diversity asserts > 300 motions; the loaders drop the last partial batch of 32
    assert entries // 32 * 32 > 300
    assert np.load(str(root / "Std.npy")).min() > 0
    assert set(written) >= {"dataset/HumanML3D/Mean.npy", "dataset/HumanML3D/test.txt"}


def test_glove_smpl_and_humanact12_have_the_shapes_the_loaders_read(tmp_path):
    w = []
    mini.glove(str(tmp_path), w)
    words = pickle.load(open(str(tmp_path / "glove" / "our_vab_words.pkl"), "rb"))
    idx = pickle.load(open(str(tmp_path / "glove" / "our_vab_idx.pkl"), "rb"))
    vecs = np.load(str(tmp_path / "glove" / "our_vab_data.npy"))
    assert vecs.shape == (len(words), 300) and {"unk", "sos", "eos"} <= set(words)
    assert set(mini.WORDS) <= set(words) and all(words[idx[x]] == x for x in words)
    mini.smpl(str(tmp_path), w)
    body = pickle.load(
        open(str(tmp_path / "body_models" / "smpl" / "SMPL_NEUTRAL.pkl"), "rb")
    )
    shapes = {k: v.shape for k, v in body.items()}
    assert shapes == dict(
        v_template=(6890, 3),
        shapedirs=(6890, 3, 10),
        posedirs=(6890, 3, 207),
        J_regressor=(24, 6890),
        weights=(6890, 24),
        kintree_table=(2, 24),
        f=(13776, 3),
    )
    assert np.allclose(body["weights"].sum(1), 1) and np.allclose(
        body["J_regressor"].sum(1), 1
    )
    parents = body["kintree_table"][0]
    assert all(parents[i] < i for i in range(1, 24))
    mini.humanact12(str(tmp_path), w)
    data = pickle.load(
        open(
            str(tmp_path / "dataset" / "HumanAct12Poses" / "humanact12poses.pkl"), "rb"
        )
    )
    assert (
        len(data["poses"]) % 64 == 0
    )  # gru_eval.py reshapes each processed batch to 64
    assert sorted(set(data["y"])) == list(range(12))
    assert all(p.shape[1] == 72 and p.shape[0] >= 60 for p in data["poses"])
    ref = np.load(
        str(
            tmp_path
            / "dataset"
            / "HumanAct12Poses"
            / "humanact12_unconstrained_modi_struct.npy"
        )
    )
    assert ref.shape[0] > 1000 and ref.shape[1:] == (
        16,
        3,
        60,
    )  # kid.py draws 1000 without replacement


def test_the_clip_stand_in_gives_text_dependent_embeddings(tmp_path):
    torch = pytest.importorskip("torch")
    w = []
    mini.stubs(str(tmp_path), w)
    sys.path.insert(0, str(tmp_path))
    try:
        for m in [m for m in sys.modules if m == "clip" or m.startswith("clip.")]:
            del sys.modules[m]
        import clip

        model, _ = clip.load("ViT-B/32", device="cpu", jit=False)
        assert clip.model.convert_weights(model) is model
        tok = clip.tokenize(
            ["a person walks", "someone jumps twice"], context_length=22, truncate=True
        )
        assert tok.shape == (2, 22) and tok.dtype == torch.long
        emb = model.encode_text(
            torch.cat([tok, torch.zeros(2, 55, dtype=torch.long)], 1)
        )
        assert emb.shape == (2, 512) and not torch.allclose(emb[0], emb[1])
        with pytest.raises(RuntimeError, match="too long"):
            clip.tokenize(["w " * 30], context_length=22)
    finally:
        sys.path.remove(str(tmp_path))
        for m in [m for m in sys.modules if m == "clip" or m.startswith("clip.")]:
            del sys.modules[m]
    assert w == ["clip/__init__.py", "clip/model.py", "spacy/__init__.py"]


def test_the_miniature_never_overwrites_and_leaves_no_half_build(tmp_path, monkeypatch):
    (tmp_path / "glove").mkdir()
    (tmp_path / "glove" / "our_vab_data.npy").write_text("real")
    with pytest.raises(FileExistsError, match="never overwrites"):
        mini.glove(str(tmp_path), [])
    assert (tmp_path / "glove" / "our_vab_data.npy").read_text() == "real"

    def broken(top, written):
        mini.stubs(top, written)
        raise RuntimeError("the network would not build")

    monkeypatch.setitem(mini.BUILDERS, "mdm", broken)
    top = tmp_path / "up"
    top.mkdir()
    with pytest.raises(RuntimeError, match="would not build"):
        mini.build("mdm", str(top))
    assert os.listdir(str(top)) == []  # the stand-ins it wrote are gone again


def test_every_miniature_table_exists():
    for name, keys in mini.TABLES.items():
        for key in keys:
            assert tables.TABLES[key].upstream == name


# ------------------------------------------------------------------ end to end, with a checkout


def _patched_copy(src, dst):
    """A sparse copy of the checkout at its commit with both patches applied."""
    subprocess.run(["git", "clone", "-q", "--no-checkout", src, dst], check=True)
    subprocess.run(
        ["git", "-C", dst, "sparse-checkout", "init", "--no-cone"], check=True
    )
    with open(os.path.join(dst, ".git", "info", "sparse-checkout"), "w") as f:
        f.write("/*\n!*.gif\n!*.mp4\n")
    head = subprocess.run(
        ["git", "-C", src, "rev-parse", "HEAD"],
        stdout=subprocess.PIPE,
        universal_newlines=True,
    ).stdout.strip()
    subprocess.run(["git", "-C", dst, "checkout", "-q", head], check=True)
    p = subprocess.run(
        [sys.executable, "-m", "spg_motion.patches", "apply", "mdm", dst, "--compare"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
    )
    assert p.returncode == 0, p.stdout


@pytest.fixture(scope="module")
def mdm_miniature(tmp_path_factory):
    src = os.environ.get("SPG_UPSTREAM_MDM")
    if not src:
        pytest.skip("SPG_UPSTREAM_MDM not set")
    python = os.environ.get("SPG_UPSTREAM_PYTHON") or sys.executable
    need = (
        "import torch, scipy, smplx, sklearn, pandas, joblib, wandb, yaml, matplotlib"
    )
    p = subprocess.run(
        [python, "-c", need], stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    if p.returncode != 0:
        pytest.skip(
            "%s lacks MDM's requirements: %s" % (python, p.stdout.decode()[-200:])
        )
    top = str(tmp_path_factory.mktemp("mini") / "mdm")
    _patched_copy(src, top)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "spg_motion.reproduce",
            "miniature",
            top,
            "--upstream",
            "mdm",
        ]
        + ["--python", python],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
    )
    assert p.returncode == 0, p.stdout
    yield top, python
    shutil.rmtree(top, ignore_errors=True)


@pytest.mark.parametrize(
    "table, row, folder",
    [
        ("mdm-a2m", "spg", "humanact12"),
        ("mdm-humanml3d", "cfg_spg", "humanml_trans_enc_512"),
    ],
)
def test_reproduce_runs_mdm_s_own_scripts_on_the_miniature(
    mdm_miniature, table, row, folder
):
    top, python = mdm_miniature
    argv = [
        sys.executable,
        "-m",
        "spg_motion.reproduce",
        "run",
        table,
        "--upstream",
        top,
    ]
    argv += ["--python", python, "--check", "--rows", row]
    p = subprocess.run(
        argv,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
    )
    assert p.returncode == 0, p.stdout[-3000:]
    work = os.path.join(top, "save", folder, "spg_reproduce")
    state = json.load(open(os.path.join(work, table + "-check.json")))
    assert state["miniature"] is True
    result = state["rows"][row]["result"]
    t = tables.TABLES[table]
    for key, _ in t.metrics:
        if key in ("MultiModality", "multimodality"):
            continue  # the check modes skip MultiModality (T2M) or give nan (A2M's debug)
        assert key in result and np.isfinite(result[key][0]), (key, result)
    md = open(os.path.join(work, table + "-check.md")).read()
    assert md.startswith("MINIATURE RUN")
    assert "| %s |" % tables.ROW_NAMES[row] in md
    # the run's own log, named by the patched script for the row's settings
    log = state["rows"][row]["runs"][0]["output"]
    assert ("spg0.2_k3" if table == "mdm-a2m" else "spg0.3_k5") in log.replace("p", ".")
