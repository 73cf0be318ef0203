"""Testbed model, checkpoint and sampling through the project's adapter; the shipped results reproduce."""

import json
import os

import numpy as np
import pytest
import torch

from testbed import data, evaluate, model as tbmodel
from testbed.train import CHECKPOINT, from_model, to_model

RESULTS = os.path.join(os.path.dirname(evaluate.__file__), "results", "results.json")


def small():
    torch.manual_seed(0)
    return tbmodel.Denoiser(
        data.N_FEATURES, len(data.ACTIONS), data.FRAMES, d=32, layers=1, ff=64
    ).eval()


def test_cosine_schedule():
    betas = tbmodel.cosine_betas(50)
    abar = np.cumprod(1 - betas)
    assert betas.shape == (50,) and np.all(np.diff(abar) < 0)
    f = lambda t: np.cos((t + 0.008) / 1.008 * np.pi / 2) ** 2  # noqa: E731
    assert abar[24] == pytest.approx(f(25 / 50) / f(0), rel=1e-12)


def test_model_layout_and_condition():
    m = small()
    x = torch.randn(3, data.N_FEATURES, 1, data.FRAMES)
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


def test_features_model_layout_round_trip():
    feats, _ = data.dataset("test")
    mean, std = data.stats(feats)
    x = to_model(feats[:4], mean, std)
    assert x.shape == (4, data.N_FEATURES, 1, data.FRAMES)
    assert np.allclose(from_model(x, mean, std), feats[:4], atol=1e-5)


def test_checkpoint_round_trip(tmp_path):
    from testbed.metrics import Evaluator

    m = small()
    ev = Evaluator(np.zeros(2 * data.J * 3), np.ones(2 * data.J * 3))
    path = str(tmp_path / "ck.pt")
    tbmodel.save(
        path, m, np.zeros(data.N_FEATURES), np.ones(data.N_FEATURES), ev, steps=1
    )
    m2, mean, std, ev2, meta = tbmodel.load(path)
    x, t = torch.randn(2, data.N_FEATURES, 1, data.FRAMES), torch.tensor([5, 5])
    with torch.no_grad():
        err = (m2(x, t, {}) - m(x, t, {})).abs().max().item()
    assert err < 1e-2  # float16 weights
    assert meta == {"steps": 1} and mean.shape == (data.N_FEATURES,)
    assert torch.equal(
        ev2.feat.weight, ev.feat.weight
    )  # the evaluator is stored in float32


def test_sampling_spg_off_is_bitwise_and_on_adds_one_call_per_step():
    m, diffusion = small(), tbmodel.make_diffusion()
    calls = []

    def counted(x, ts, y=None):
        calls.append(1)
        return m(x, ts, y)

    labels = np.array([0, 3])
    mean, std = np.zeros(data.N_FEATURES), np.ones(data.N_FEATURES)
    plain = evaluate.sample(counted, diffusion, labels, 0, mean=mean, std=std)
    assert len(calls) == 50
    off = evaluate.sample(
        counted, diffusion, labels, 0, spg=(0.0, 5), mean=mean, std=std
    )
    assert np.array_equal(plain, off) and len(calls) == 100
    on = evaluate.sample(
        counted, diffusion, labels, 0, spg=(0.5, 5), mean=mean, std=std
    )
    assert len(calls) == 200 and not np.allclose(on, plain)
    again = evaluate.sample(counted, diffusion, labels, 0, mean=mean, std=std)
    assert np.array_equal(again, plain)


def test_interval():
    m, h = evaluate.interval([1.0, 2.0, 3.0])
    assert m == 2.0 and h == pytest.approx(4.303 * 1.0 / np.sqrt(3))


@pytest.mark.skipif(not os.path.exists(RESULTS), reason="no shipped results")
def test_shipped_checkpoint_reproduces_the_shipped_table():
    """Seed 0 of 'none' and of the SPG row, from the shipped checkpoint, equal the shipped results."""
    shipped = json.load(open(RESULTS))
    args = shipped["args"]
    m, mean, std, ev, _ = tbmodel.load(CHECKPOINT)
    test_feats, _ = data.dataset("test")
    real, _ = evaluate.metrics.embed(ev, data.decode(test_feats))
    names = [k for k in shipped["rows"] if k == "none" or k.startswith("SPG (")]
    scale, kernel = evaluate.spg_core.resolve(
        args["spg_preset"], args["spg_scale"], args["spg_kernel"]
    )
    methods = {names[0]: {}, names[1]: dict(spg=(scale, kernel))}
    got = evaluate.run(
        methods,
        [0],
        args["n"],
        m,
        tbmodel.make_diffusion(),
        ev,
        real,
        mean,
        std,
        "check",
    )
    for name in names:
        for k, v in got[name].items():
            assert v[0] == pytest.approx(
                shipped["rows"][name][k][0], rel=1e-3, abs=1e-3
            ), (name, k)


def test_figures(tmp_path):
    pytest.importorskip("matplotlib")
    m, diffusion = small(), tbmodel.make_diffusion()
    mean, std = np.zeros(data.N_FEATURES), np.ones(data.N_FEATURES)
    path = str(tmp_path / "traj.png")
    evaluate.trajectory_figure(m, diffusion, mean, std, path, 0.5, 5)
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    fake = {k: [1.0] for k in evaluate.METRICS}
    sweep = {"k%d s%g" % (k, s): fake for k in (3, 5) for s in (0.1, 0.2)}
    path = str(tmp_path / "sweep.png")
    evaluate.sweep_figure(sweep, (3, 5), (0.1, 0.2), fake, path)
    assert os.path.getsize(path) > 1000


def test_training_is_deterministic(tmp_path):
    """Two seeded runs of the training script give the same checkpoint, bit for bit."""
    from testbed import train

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
    t = evaluate.table(rows).splitlines()
    assert t[0].startswith("| method | FID |") and len(t) == 4
    assert t[2].startswith("| a | 2.00 ± %.2f |" % (4.303 / np.sqrt(3)))
    d = evaluate.paired(rows, [("a", "b")]).splitlines()
    assert d[2].startswith("| b − a | +1.00 ± %.2f |" % (4.303 * 1.0 / np.sqrt(3)))
