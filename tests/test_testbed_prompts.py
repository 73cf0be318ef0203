"""The prompt setting: prompts as words, held-out compositions, the text-conditioned model, the
T2M-style evaluator and its metrics, resumable training, and the shipped results.

The tests that need the real dataset run when ``../shared/data/`` has it (CI does) and skip
otherwise; the rest use BVH files the tests write.
"""

import json
import os

import numpy as np
import pytest
import torch

from spg_motion.testbed import data, evaluate, features, prompts, t2m, text, train
from spg_motion.testbed import model as tbmodel
from test_testbed_mocap import (  # noqa: F401 (real_root: a fixture)
    make_dataset,
    motion_values,
    real_root,
    write_bvh,
)

OUT = prompts.OUT


def test_prompts_are_words_of_content_and_style():
    assert text.prompt("walk-turn-left", "elderly") == "walk turn left, elderly"
    ps = ["walk turn left, elderly", "raise up both hands, active"]
    vocab = text.vocabulary(ps)
    assert vocab == tuple(sorted(set("walk turn left elderly raise up both hands active".split())))  # fmt: skip
    tok = text.tokenize(ps, vocab)
    assert tok.shape == (2, text.MAX_WORDS) and (tok[0, 4:] == 0).all()
    assert [vocab[i - 1] for i in tok[1, :5].tolist()] == ["raise", "up", "both", "hands", "active"]  # fmt: skip
    with pytest.raises(ValueError, match="word.*'run'.*outside the vocabulary"):
        text.tokenize(["run, active"], vocab)
    with pytest.raises(ValueError, match="has 0 words"):
        text.tokenize([", "], vocab)


def test_heldout_cells_share_no_content_or_style():
    cells = data.heldout_cells(10, 7, 5, seed=0)
    assert len(cells) == 5 and cells == data.heldout_cells(10, 7, 5, seed=0)
    assert len({c for c, _ in cells}) == 5 and len({s for _, s in cells}) == 5
    assert cells != data.heldout_cells(10, 7, 5, seed=1)
    with pytest.raises(ValueError, match="heldout=8"):
        data.heldout_cells(10, 7, 8)


@pytest.fixture(scope="module")
def prompt_source(tmp_path_factory):
    """The prompt setting of a 3 x 3 dataset the test writes (6 takes a cell)."""
    root = tmp_path_factory.mktemp("ds") / "ds"
    cells = [(c, s) for c in range(3) for s in range(3)]
    make_dataset(root, cells=cells, per_cell=6)
    for name, words in (("content_label.txt", "set_walk\nset_wave\nset_run-fast"), ("style_label.txt", "set_calm\nset_brisk\nset_old")):  # fmt: skip
        open(os.path.join(str(root), "cfg", name), "w").write(words)
    rng = np.random.RandomState(0)  # every cell its own motion, its takes it plus noise
    for c, s in cells:
        for i in range(6):
            path = os.path.join(str(root), "data", "take_%d_%d_%02d.bvh" % (c, s, i))
            values = motion_values(40 + 5 * i, seed=3 * c + s)
            write_bvh(path, values + rng.randn(*values.shape))
    return str(root), data.source(str(root), frames=24, prompts=True)


def test_the_prompt_source_holds_out_compositions_from_every_training_split(
    prompt_source,
):
    root, src = prompt_source
    assert src.actions[0] == "walk, calm" and src.actions[5] == "wave, old"
    assert src.actions[8] == "run fast, old" and len(src.actions) == 9
    held = src.info["heldout"]
    assert len(held) == 2  # min(HELDOUT, min(3, 3) - 1): every content and style stays
    held_labels = {src.actions.index(p) for p in held}
    for s in ("train", "val", "test"):
        assert not held_labels & set(src.splits[s].labels.tolist()), s
    assert not held_labels & set(src.windows.labels.tolist())
    assert set(src.splits["heldout"].labels.tolist()) == held_labels
    assert len(src.splits["heldout"].labels) == 2 * 6  # every take of the held cells
    a2m = data.source(root, frames=24)
    total = sum(len(src.splits[s].labels) for s in ("train", "val", "test", "heldout"))
    assert total == sum(len(c.labels) for c in a2m.splits.values())
    labels, lengths = src.conditions("heldout", 5, seed=0)
    assert set(labels.tolist()) <= held_labels and len(set(labels.tolist())) == 2
    assert "heldout" not in a2m.splits and "prompts" not in a2m.info
    with pytest.raises(ValueError, match="split must be one of"):
        src.conditions("nope", 3, 0)
    with pytest.raises(ValueError, match="needs --data"):
        data.source(None, prompts=True)


VOCAB = ("active", "both", "hands", "run", "walk")


def _text_model():
    torch.manual_seed(0)
    return tbmodel.Denoiser(20, 4, 16, d=32, layers=1, ff=64, vocab=VOCAB).eval()


def test_the_text_model_reads_words_and_drops_them_for_cfg():
    m = _text_model()
    assert m.cond_mode == "text" and m.config["vocab"] == list(VOCAB)
    tok = text.tokenize(["walk, active", "run, active"], VOCAB)
    x, t = torch.randn(2, 20, 1, 16), torch.tensor([3, 9])
    with torch.no_grad():
        out = m(x, t, {"text": tok})
        emb = m.encode_text(tok)
        assert torch.equal(m(x, t, {"text_embed": emb}), out)
        other = m(
            x, t, {"text": text.tokenize(["walk, active", "walk, active"], VOCAB)}
        )
        assert torch.equal(other[0], out[0]) and not torch.allclose(other[1], out[1])
        uncond = m(x, t, {"text": tok, "uncond": True})
        assert torch.equal(uncond, m(x, t, {})) and not torch.allclose(uncond, out)
    n = sum(p.numel() for p in m.parameters())
    assert n > sum(p.numel() for p in tbmodel.Denoiser(20, 4, 16, d=32, layers=1, ff=64).parameters())  # fmt: skip


def test_icg_on_a_text_model_replaces_the_prompt_encoding_with_noise():
    """ICG's weak call sees compare.random_embedding of the prompt's encoding (MDM's text ICG)."""
    m = _text_model()
    seen = []

    def spy(x, ts, y=None):
        seen.append(y.get("text_embed"))
        return m(x, ts, y)

    spy.cond_mode, spy.config, spy.encode_text = "text", m.config, m.encode_text
    tok = text.tokenize(["walk, active"] * 3, VOCAB)
    emb = m.encode_text(tok).detach()
    guided = evaluate.Guided(
        spy, tbmodel.make_diffusion(), dict(method="icg", scale=1.5), 4
    )
    x, t = torch.randn(3, 20, 1, 16), torch.tensor([5, 5, 5])
    torch.manual_seed(1)
    with torch.no_grad():
        out = guided(x, t, {"text": tok, "text_embed": emb})
    assert len(seen) == 2 and torch.equal(seen[0], emb)
    assert not torch.allclose(seen[1], emb)
    assert abs(float(seen[1].std()) - float(emb.std())) < 0.5 * float(emb.std())
    with torch.no_grad():
        plain, weak = m(x, t, {"text_embed": emb}), m(x, t, {"text_embed": seen[1]})
    torch.testing.assert_close(out, plain + 1.5 * (plain - weak))


def _t2m_r_precision(text_feats, motion_feats, k):
    """T2M's R precision, transcribed here: prompt i ranks every clip by distance; hit if clip i is in its first k."""
    hits = np.zeros((len(text_feats), k), bool)
    score = 0.0
    for i, tf in enumerate(text_feats):
        d = [float(np.sqrt(((tf - mf) ** 2).sum())) for mf in motion_feats]
        order = sorted(range(len(d)), key=lambda j: d[j])
        for kk in range(k):
            hits[i, kk] = i in order[: kk + 1]
        score += d[i]
    return hits, score / len(text_feats)


def test_r_precision_and_matching_score_are_t2ms():
    rng = np.random.RandomState(0)
    tf = rng.randn(32, 8)
    mf = tf + rng.randn(32, 8) * 1.2  # a noisy match: some hits, some misses
    hits, own = t2m.r_precision(tf, mf, 3)
    want, score = _t2m_r_precision(tf, mf, 3)
    assert np.array_equal(hits, want) and 0 < hits[:, 0].mean() < hits[:, 2].mean() < 1
    assert own.mean() == pytest.approx(score, rel=1e-9)
    labels = np.arange(32)
    got = t2m.retrieval(tf, mf, labels, [(labels, np.ones(32, bool))])
    assert got["r3"] == pytest.approx(want[:, 2].mean()) and got["matching"] == pytest.approx(score)  # fmt: skip


def test_batches_have_distinct_prompts_and_fill_from_the_pool():
    labels = np.repeat(np.arange(65), 3)  # 195 clips, 3 of each prompt
    groups = t2m.batches(labels, seed=0)
    assert len(groups) == 6  # 192 of 195 clips; incomplete batches dropped
    for idx, keep in groups:
        assert len(idx) == 32 and len(set(labels[idx])) == 32 and keep.all()
    assert len({i for idx, _ in groups for i in idx}) == 192
    held = np.concatenate(
        [labels, np.repeat([70, 71, 72], 4)]
    )  # 12 clips of 3 other prompts
    scored = np.arange(len(held)) >= len(labels)
    groups = t2m.batches(held, seed=0, scored=scored)
    assert len(groups) == 4 and sum(k.sum() for _, k in groups) == 12
    for idx, keep in groups:
        assert len(set(held[idx])) == 32 and keep.sum() == 3 and scored[idx[keep]].all()
    with pytest.raises(ValueError, match="only"):
        t2m.batches(
            np.repeat([0, 1, 2], 2), 0, scored=np.array([1, 1, 0, 0, 0, 0], bool)
        )


def test_multimodality_is_the_mean_distance_between_clips_of_one_prompt():
    feats = np.array([[0.0], [1.0], [3.0], [10.0], [10.0], [5.0]])
    labels = np.array([0, 0, 0, 1, 1, 2])  # prompt 2 has one clip: no pair
    # prompt 0: pairs 1, 3, 2 -> 2; prompt 1: 0
    assert t2m.multimodality(feats, labels) == pytest.approx(1.0)


def test_the_evaluator_trains_and_separates_matched_from_shuffled_pairs(prompt_source):
    """A tiny evaluator on the written dataset (3 prompts a batch) already ranks its own clips first."""
    _, src = prompt_source
    torch.set_num_threads(1)
    ev = t2m.train(src, steps=200, seed=0, batch=3)
    clips = src.splits["train"]
    joints = features.decode(clips.feats, src.skeleton)
    f, tf = ev.embed_motion(joints, clips.lengths), ev.embed_text(src.actions)
    d = t2m.distances(tf[clips.labels], f)
    own = np.diag(d).mean()
    other = d[clips.labels[:, None] != clips.labels[None, :]].mean()
    assert own < 0.5 * other, (own, other)


def _train_args(root, out, *extra):
    args = ["--data", root, "--prompts", "--steps", "6", "--batch", "4", "--d", "16"]
    args += ["--layers", "1", "--ff", "32", "--threads", "1", "--out", out]
    return args + ["--save-every", "2"] + list(extra)


def test_training_resumes_to_the_same_checkpoint_bit_for_bit(prompt_source, tmp_path):
    root, _ = prompt_source
    a, b = str(tmp_path / "a.pt"), str(tmp_path / "b.pt")
    train.main(_train_args(root, a))
    train.main(_train_args(root, b, "--stop-at", "3"))
    assert not os.path.exists(b) and os.path.exists(b + ".state")
    train.main(_train_args(root, b, "--resume"))
    x, y = torch.load(a), torch.load(b)
    assert x["config"] == y["config"] and x["config"]["vocab"]
    assert all(torch.equal(x["state"][k], y["state"][k]) for k in x["state"])
    assert x["meta"]["heldout_loss"] == y["meta"]["heldout_loss"]
    assert y["meta"]["resumed"] and not x["meta"]["resumed"]
    with pytest.raises(
        SystemExit
    ):  # another run's state is refused, naming the argument
        train.main(_train_args(root, b, "--resume", "--lr", "0.01"))


def test_resuming_another_run_names_the_argument(prompt_source, tmp_path, capsys):
    root, _ = prompt_source
    b = str(tmp_path / "b.pt")
    train.main(_train_args(root, b, "--stop-at", "2"))
    with pytest.raises(SystemExit):
        train.main(_train_args(root, b, "--resume", "--ff", "48"))
    assert "--ff 48 (state: 32)" in capsys.readouterr().err


# ---------------------------------------------------------------- the shipped results


def _shipped(size, part):
    path = os.path.join(OUT, "%s_%s.json" % (size, part))
    return json.load(open(path))


def test_shipped_prompt_results_have_both_sizes_every_row_and_no_machine_path():
    for size in prompts.SIZES:
        res = _shipped(size, "main")
        rows = res["result"]["rows"]
        assert set(rows["test"]) == set(prompts.MAIN) | {"real"}
        assert set(rows["heldout"]) == set(prompts.MAIN)
        for split in rows.values():
            for row in split.values():
                assert set(row) == set(t2m.METRICS) and len(row["fid"]) >= 10
        assert res["result"]["settings"] == {k: s for k, (_, s) in prompts.MAIN.items()}
        real = res["result"]["evaluator_real"]
        assert real["test"]["r3"] > 0.9 and real["test"]["shuffled_r3"] < 0.2
        assert res["data"]["name"] == "Bandai-Namco-Research-Motiondataset-2"
        assert (
            res["data"]["license"] == "CC BY-NC 4.0"
            and len(res["data"]["heldout"]) == 5
        )
        assert "diagnostics" in prompts.results(OUT)[size]
    small, large = (_shipped(s, "main")["parameters"] for s in prompts.SIZES)
    assert large >= 4 * small
    assert prompts.MAIN["spg"][1] == dict(method="spg", scale=0.3, kernel=5)
    assert (
        prompts.MAIN["icg"][1]["scale"] == 1.5
        and prompts.MAIN["cfg_icg"][1]["scale"] == 1.0
    )
    assert prompts.MAIN["sg"][1] == dict(method="sg", scale=0.7, shift=1)
    for name in os.listdir(OUT):
        if name.endswith((".json", ".md")):
            text_ = open(os.path.join(OUT, name)).read()
            for prefix in ("/work/", "/tmp/", "/root/", "/home/"):
                assert prefix not in text_, (name, prefix)
    tune = prompts.results(OUT)["small"].get("tune")
    if tune:  # every tuned setting is a grid point, chosen by the lowest validation FID
        for key, t in tune["result"]["tuned"].items():
            names = tune["result"]["grid"][key]
            val = tune["result"]["validation"]
            assert t["name"] in names
            assert t["fid"] == pytest.approx(
                min(np.mean(val[n_]["fid"]) for n_ in names)
            )
    for size, path in train.PROMPT_CHECKPOINTS.items():
        meta = tbmodel.load_weights(path)["meta"]
        assert meta["data"] == _shipped(size, "main")["data"] and meta["size"] == size


def test_the_shipped_evaluator_separates_real_from_shuffled_pairs(
    real_root,
):  # noqa: F811
    ev, meta = t2m.load()
    src = data.source(real_root, prompts=True)
    assert src.info == meta["data"]
    for split in ("test", "heldout"):
        got = t2m.real_retrieval(ev, src, split)
        assert got["r3"] > 0.9 and got["shuffled_r3"] < 0.2, (split, got)
        assert got["matching"] * 3 < got["shuffled_matching"], (split, got)
        for k, v in meta["real"][split].items():
            assert got[k] == pytest.approx(v, abs=1e-6), (split, k)


def test_shipped_checkpoints_reproduce_the_shipped_prompt_rows(real_root):  # noqa: F811
    """Seed 0 of a few rows of each size, from the shipped checkpoints on the real data, equal the results files."""
    ev, meta = t2m.load()
    src = data.source(real_root, prompts=True)
    torch.set_num_threads(1)
    for size, keys in (("small", ["none", "spg", "cfg_spg"]), ("large", ["spg"])):
        shipped = _shipped(size, "main")["result"]
        ctx = prompts.Context(size, train.PROMPT_CHECKPOINTS[size], src, ev)
        specs = {k: shipped["settings"][k] for k in keys}
        got = prompts.run(ctx, specs, [0], shipped["n"], shipped["heldout_n"], "check")
        for split in ("test", "heldout"):
            for k in keys:
                for metric, v in got[split][k].items():
                    want = shipped["rows"][split][k][metric][0]
                    assert v[0] == pytest.approx(want, rel=1e-3, abs=1e-3), (size, split, k, metric)  # fmt: skip
