"""Testbed model, checkpoint and sampling through the project's adapter; the shipped results reproduce."""

import json
import os

import numpy as np
import pytest
import torch

from spg_motion.testbed import data, evaluate, features, model as tbmodel
from spg_motion.testbed import procedural as P
from spg_motion.testbed.train import CHECKPOINT, from_model, to_model

from test_testbed_mocap import (
    real_root,
)  # noqa: F401 (a fixture: the real data, or a skip)

RESULTS = os.path.join(os.path.dirname(evaluate.__file__), "results", "results.json")
SRC = data.source()  # the procedural source: the download-free path of these tests


def small():
    torch.manual_seed(0)
    return tbmodel.Denoiser(
        P.N_FEATURES, len(P.ACTIONS), P.FRAMES, d=32, layers=1, ff=64
    ).eval()


def _mask(lengths, frames=P.FRAMES):
    return torch.as_tensor(features.frame_mask(np.asarray(lengths), frames))[
        :, None, None
    ]


def test_cosine_schedule():
    betas = tbmodel.cosine_betas(50)
    abar = np.cumprod(1 - betas)
    assert betas.shape == (50,) and np.all(np.diff(abar) < 0)
    f = lambda t: np.cos((t + 0.008) / 1.008 * np.pi / 2) ** 2  # noqa: E731
    assert abar[24] == pytest.approx(f(25 / 50) / f(0), rel=1e-12)


def test_model_layout_and_condition():
    m = small()
    x = torch.randn(3, P.N_FEATURES, 1, P.FRAMES)
    t = torch.tensor([0, 10, 49])
    out = m(x, t, {"action": torch.tensor([0, 1, 2])})
    assert out.shape == x.shape
    other = m(x, t, {"action": torch.tensor([3, 4, 5])})
    assert not torch.allclose(out, other)  # the action matters
    drop = m(x, t, {"action": torch.tensor([0, 1, 2]), "uncond": True})
    assert torch.equal(
        drop, m(x, t, {"action": torch.tensor([3, 4, 5]), "uncond": True})
    )
    assert torch.equal(drop, m(x, t, {}))


def test_real_frames_do_not_see_padding():
    m = small()
    x = torch.randn(2, P.N_FEATURES, 1, P.FRAMES)
    y = {"action": torch.tensor([0, 1]), "mask": _mask([60, 37])}
    t = torch.tensor([3, 30])
    other = x.clone()
    other[1, ..., 37:] = 1e3 * torch.randn(P.N_FEATURES, 1, P.FRAMES - 37)
    with torch.no_grad():
        a, b = m(x, t, y), m(other, t, y)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1, ..., :37], b[1, ..., :37])
    with torch.no_grad():  # without the mask the padding does leak
        assert not torch.equal(m(x, t, {})[1, ..., :37], m(other, t, {})[1, ..., :37])


def test_features_model_layout_round_trip():
    feats, _, lengths = P.dataset("test")
    mean, std = features.stats(feats, lengths)
    x = to_model(feats[:4], mean, std, lengths[:4])
    assert x.shape == (4, P.N_FEATURES, 1, P.FRAMES)
    real = features.frame_mask(lengths[:4], P.FRAMES)
    np.testing.assert_allclose(
        from_model(x, mean, std)[real], feats[:4][real], atol=1e-5
    )
    assert not x[~torch.as_tensor(real)[:, None, None, :].expand_as(x)].any()


def test_checkpoint_round_trip(tmp_path):
    from spg_motion.testbed.metrics import Evaluator

    m = small()
    ev = Evaluator(np.zeros(2 * P.J * 3), np.ones(2 * P.J * 3), n_actions=6)
    path = str(tmp_path / "ck.pt")
    tbmodel.save(path, m, np.zeros(P.N_FEATURES), np.ones(P.N_FEATURES), ev, steps=1)
    m2, mean, std, ev2, meta = tbmodel.load(path)
    x, t = torch.randn(2, P.N_FEATURES, 1, P.FRAMES), torch.tensor([5, 5])
    with torch.no_grad():
        err = (m2(x, t, {}) - m(x, t, {})).abs().max().item()
    assert err < 1e-2  # float16 weights
    assert m2.config == m.config
    assert meta == {"steps": 1} and mean.shape == (P.N_FEATURES,)
    assert torch.equal(
        ev2.feat.weight, ev.feat.weight
    )  # the evaluator is stored in float32


MEAN, STD = np.zeros(P.N_FEATURES), np.ones(P.N_FEATURES)


def _sample(model, spec, labels=(0, 3), lengths=(60, 41), seed=0):
    return evaluate.sample(
        model,
        tbmodel.make_diffusion(),
        SRC,
        np.array(labels),
        np.array(lengths),
        seed,
        spec,
        MEAN,
        STD,
    )


def test_sampling_spg_off_is_bitwise_and_each_method_adds_one_call_per_step():
    m = small()
    calls = []

    def counted(x, ts, y=None):
        calls.append(1)
        return m(x, ts, y)

    plain = _sample(counted, {})
    assert len(calls) == 50
    off = _sample(counted, dict(method="spg", scale=0.0, kernel=5))
    assert np.array_equal(plain, off) and len(calls) == 100
    for method, extra in [
        ("spg", dict(kernel=5)),
        ("spg_posterior_noise", dict(kernel=5)),
        ("spg_both_axes", dict(kernel=3)),
        ("icg", {}),
        ("sg", dict(shift=2)),
    ]:
        del calls[:]
        on = _sample(counted, dict(extra, method=method, scale=0.5))
        assert len(calls) == 100, method
        assert not np.allclose(on, plain), method
        del calls[:]
        cfg = _sample(counted, dict(extra, method=method, scale=0.5, cfg=2.5))
        assert len(calls) == 200, method  # the weak call goes through the CFG wrapper
        assert not np.allclose(cfg, on), method
    del calls[:]
    half = _sample(counted, dict(method="spg", scale=0.5, kernel=5, stop=0.5))
    assert len(calls) == 75
    assert not np.allclose(half, plain)
    again = _sample(counted, {})
    assert np.array_equal(again, plain)
    with pytest.raises(ValueError, match="method=.spg_both."):
        _sample(counted, dict(method="spg_both", scale=0.5, kernel=3))


def test_with_spg_real_frames_do_not_depend_on_the_padding():
    """SPG on, with and without CFG: what the padding frames hold never reaches a real frame."""
    m = small()
    for spec in (
        dict(method="spg", scale=0.5, kernel=5),
        dict(method="spg", scale=0.5, kernel=5, cfg=2.5),
    ):
        outs = []
        for fill in (0.0, 1e3):

            def noisy_padding(x, ts, y=None, fill=fill):
                # both runs overwrite the padding, so the output's memory layout (which decides
                # how randn_like(x) fills the next step's noise on CPU) is the same in both
                pad = ~y["mask"].expand_as(x)
                return m(x.masked_fill(pad, fill), ts, y).masked_fill(pad, -fill)

            joints = _sample(noisy_padding, spec)
            outs.append(joints)
        assert np.array_equal(outs[0][0], outs[1][0])  # a clip without padding
        assert np.array_equal(outs[0][1, :41], outs[1][1, :41])  # the real frames
        assert not np.array_equal(outs[0][1, 41:], outs[1][1, 41:])


def test_posterior_noise_through_the_adapter_equals_the_compare_function():
    """The deterministic-noise rows run spg_motion.adapters.mdm.enable_spg(noise='posterior'): the same
    numbers as spg_motion.compare.spg_posterior_noise (checked against the reference by verify).
    """
    from spg_motion import compare as guidance

    m, diffusion = small(), tbmodel.make_diffusion()
    abar = torch.from_numpy(diffusion.alphas_cumprod)

    def wrapped(x, ts, y):
        x0 = m(x, ts, y)
        a = abar[ts].float().view(-1, 1, 1, 1)
        return guidance.spg_posterior_noise(
            lambda v: m(v, ts, y), x0, x, a, 0.5, 5, mask=y["mask"]
        )

    via_adapter = _sample(m, dict(method="spg_posterior_noise", scale=0.5, kernel=5))
    direct = _sample(wrapped, {})
    np.testing.assert_allclose(via_adapter, direct, atol=1e-5)


def test_interval():
    m, h = evaluate.interval([1.0, 2.0, 3.0])
    assert m == 2.0 and h == pytest.approx(4.303 * 1.0 / np.sqrt(3))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A tiny procedural checkpoint (seconds to train): the --quick evaluation's download-free path."""
    from spg_motion.testbed import train

    path = str(tmp_path_factory.mktemp("ck") / "checkpoint.pt")
    train.main(
        ["--steps", "30", "--batch", "16", "--d", "32", "--layers", "1", "--ff", "64"]
        + ["--evaluator-epochs", "2", "--threads", "1", "--out", path]
    )
    return path


def test_shipped_checkpoint_reproduces_the_shipped_table(real_root):  # noqa: F811
    """Seed 0 of 'none', SPG and CFG + ICG from the shipped checkpoint and the real data equal the shipped results."""
    shipped = json.load(open(RESULTS))
    n = shipped["args"]["n"]
    m, mean, std, ev, meta = tbmodel.load(CHECKPOINT)
    src = evaluate.load_source(meta, real_root)
    assert src.info == shipped["data"]
    skel, train, test = src.skeleton, src.splits["train"], src.splits["test"]
    ref = evaluate.metrics.Reference(
        ev,
        skel,
        features.decode(test.feats, skel),
        test.lengths,
        features.decode(train.feats, skel),
        train.lengths,
    )
    keys = ["none", "spg", "cfg_icg"]
    specs = {k: shipped["main_settings"][k] for k in keys}
    ctx = (m, tbmodel.make_diffusion(), src, mean, std)
    got = evaluate.run(specs, [0], n, ctx, "test", ref, "check")
    for k in keys:
        for metric, v in got[k].items():
            assert v[0] == pytest.approx(
                shipped["rows"][k][metric][0], rel=1e-3, abs=1e-3
            ), (k, metric)


def test_shipped_results_have_every_row_the_data_block_and_no_machine_path():
    shipped = json.load(open(RESULTS))
    keys = ["real", "none", "spg", "spg_posterior_noise", "spg_both_axes", "icg", "sg"]
    keys += ["cfg", "cfg_spg", "cfg_icg", "cfg_sg", "spg_first_half"]
    tuned = ["spg", "spg_posterior_noise", "spg_both_axes", "icg", "sg"]
    assert set(shipped["rows"]) == set(keys) | {k + "_tuned" for k in tuned}
    for row in shipped["rows"].values():
        assert set(row) == set(evaluate.METRICS)
        assert len({len(v) for v in row.values()}) == 1 and len(row["fid"]) >= 10
    text = open(RESULTS).read()
    for prefix in ("/work/", "/tmp/", "/root/", "/home/"):
        assert prefix not in text
    block = shipped["data"]
    assert block["name"] == "Bandai-Namco-Research-Motiondataset-2"
    assert block["license"] == "CC BY-NC 4.0" and "Bandai" in block["source"]
    assert set(block["splits"]) == {"train", "val", "test"}
    for split in block["splits"].values():
        assert split["takes"] > 0 and split["frames"] > split["takes"]
    assert shipped["main_settings"]["spg"] == dict(method="spg", scale=0.2, kernel=3)
    assert shipped["main_settings"]["icg"]["scale"] == 0.5
    assert shipped["main_settings"]["sg"] == dict(method="sg", scale=0.3, shift=2)
    stops = {p.get("stop", 1.0) for p in evaluate.grids()["spg"]}
    assert {0.5, 1.0} <= stops
    meta = tbmodel.load_weights(CHECKPOINT)["meta"]
    assert meta["data"] == block  # the checkpoint says what it was trained on
    notice = os.path.join(os.path.dirname(CHECKPOINT), "NOTICE")
    assert "CC BY-NC 4.0" in open(notice).read()


def test_quick_evaluate_writes_every_output(tmp_path, tiny_checkpoint):
    pytest.importorskip("matplotlib")
    argv = ["--quick", "--threads", "1", "--out", str(tmp_path)]
    rows, best = evaluate.main(argv + ["--checkpoint", tiny_checkpoint])
    assert {"none", "spg", "cfg_sg", "spg_tuned", "icg_tuned", "sg_tuned"} <= set(rows)
    res = json.load(open(str(tmp_path / "results.json")))
    assert res["args"]["out"] is None and res["args"]["checkpoint"] == "checkpoint.pt"
    assert res["data"]["name"] == "procedural"
    for name in ("table.md", "fig_sweep.png", "fig_trajectory.png", "motion.gif"):
        assert os.path.getsize(str(tmp_path / name)) > 100, name
    assert os.path.getsize(str(tmp_path / "motion_strip.png")) > 100
    for key, b in best.items():  # the tuned setting is the validation grid's best
        fids = [
            np.mean(res["validation"][evaluate.spec_name(p)]["fid"])
            for p in (evaluate.grids(True).get(key) or [])
        ]
        assert not fids or b["fid"] == pytest.approx(min(fids))


def test_evaluate_refuses_data_the_checkpoint_was_not_trained_on(
    tiny_checkpoint, tmp_path
):
    with pytest.raises(SystemExit):
        evaluate.main(
            ["--quick", "--checkpoint", tiny_checkpoint, "--data", str(tmp_path)]
        )
    meta = dict(data=dict(name="Bandai-Namco-Research-Motiondataset-2"))
    with pytest.raises(ValueError, match="pass --data DIR"):
        evaluate.load_source(meta, None)


def test_training_is_deterministic(tmp_path):
    """Two seeded runs of the training script give the same checkpoint, bit for bit."""
    from spg_motion.testbed import train

    paths = [str(tmp_path / ("ck%d.pt" % i)) for i in range(2)]
    for p in paths:
        train.main(
            [
                "--steps",
                "4",
                "--batch",
                "8",
                "--evaluator-epochs",
                "0",
                "--threads",
                "1",
                "--vel",
                "1",
                "--fc",
                "1",
                "--out",
                p,
            ]
        )
    a, b = (torch.load(p) for p in paths)
    assert all(torch.equal(a["state"][k], b["state"][k]) for k in a["state"])
    assert all(
        torch.equal(a["evaluator"][k], b["evaluator"][k]) for k in a["evaluator"]
    )
    assert a["meta"]["heldout_loss"] == b["meta"]["heldout_loss"]


def test_tables():
    rows = {
        "a": {k: [1.0, 2.0, 3.0] for k in evaluate.METRICS},
        "b": {k: [2.0, 2.0, 5.0] for k in evaluate.METRICS},
    }
    t = evaluate.table(rows, {"a": "A"}).splitlines()
    assert t[0].startswith("| method | FID | kinematic FID |") and len(t) == 4
    assert t[2].startswith("| A | 2.00 ± %.2f |" % (4.303 / np.sqrt(3)))
    d = evaluate.paired(rows, [("a", "b")]).splitlines()
    assert d[2].startswith("| b − a | +1.00 ± %.2f |" % (4.303 * 1.0 / np.sqrt(3)))


class _Payload:
    """Unpickling this would run code: it creates the file named in its argument."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_loading_a_checkpoint_runs_no_code(tmp_path):
    ran = tmp_path / "payload-ran"
    ck = dict(config={}, state={}, meta={"note": _Payload(str(ran))})
    path = str(tmp_path / "evil.pt")
    torch.save(ck, path)
    with pytest.raises(ValueError, match="holds objects other than tensors"):
        tbmodel.load(path)
    assert not ran.exists()
    assert tbmodel.load_weights(CHECKPOINT)["config"]  # the shipped one loads


def test_testbed_declares_the_torch_floor_of_safe_loading():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    text = open(os.path.join(root, "pyproject.toml")).read()
    extra = text.split("\ntestbed = [", 1)[1].split("]", 1)[0]
    assert '"torch>=1.13' in extra
