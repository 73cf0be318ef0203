"""Testbed metrics on inputs with known answers."""

import numpy as np
import pytest

from spg_motion.testbed import metrics
from spg_motion.testbed import procedural as data

SK = data.SKELETON
J = len(data.JOINTS)


def still(n=2, t=20, height=0.0):
    """Joints [n, t, J, 3] standing still, every joint at the given height."""
    j = np.zeros((n, t, J, 3))
    j[..., 1] = height
    return j


def test_frechet_exact_cases():
    rng = np.random.RandomState(0)
    a = rng.randn(500, 6) @ rng.randn(6, 6) + rng.randn(6)
    assert metrics.frechet(a, a) == pytest.approx(0, abs=1e-8)
    shift = np.arange(6.0)
    assert metrics.frechet(a, a + shift) == pytest.approx(shift @ shift, rel=1e-9)
    # b = 2a: |m|^2 + tr(C) + 4 tr(C) - 2 tr(2C) = |m|^2 + tr(C)
    m, c = a.mean(0), np.cov(a, rowvar=False)
    assert metrics.frechet(a, 2 * a) == pytest.approx(m @ m + np.trace(c), rel=1e-8)
    assert metrics.frechet(a, 2 * a) == pytest.approx(
        metrics.frechet(2 * a, a), rel=1e-8
    )


def test_diversity_multimodality_and_accuracy():
    # MDM's diversity: both indices of a pair drawn uniformly, so a pair may repeat a row
    two = np.array([[0.0, 0.0], [3.0, 4.0]])
    rng = np.random.RandomState(0)
    i, j = rng.randint(0, 2, 200), rng.randint(0, 2, 200)
    assert metrics.diversity(two) == pytest.approx(5.0 * (i != j).mean())
    # multimodality: same-label pairs only; a label with one row contributes zeros
    f = np.array([[0.0], [2.0], [100.0], [0.0], [2.0]])
    labels = np.array([0, 0, 1, 2, 2])
    mm = metrics.multimodality(f, labels, 4, times=2000)
    assert mm == pytest.approx(
        (1.0 + 0.0 + 1.0) / 4, rel=0.1
    )  # E|a-b| = 1 per 2-row label
    with pytest.raises(ValueError, match="labels"):
        metrics.multimodality(f, labels[:3], 4)
    assert metrics.diversity(np.ones((50, 3))) == 0
    logits = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 1.0], [0.0, 5.0]])
    assert metrics.accuracy(logits, np.array([0, 1, 1, 0])) == 0.5


def test_foot_skating():
    j = still()
    assert metrics.foot_skating(j, SK) == 0
    moving = j.copy()
    moving[..., 0] = np.arange(20)[None, :, None] * 0.03  # 0.6 m/s on the ground: skids
    assert metrics.foot_skating(moving, SK) == 1
    slow = j.copy()
    slow[..., 2] = (
        np.arange(20)[None, :, None] * 0.005
    )  # 0.1 m/s: below the 0.2 m/s threshold
    assert metrics.foot_skating(slow, SK) == 0
    lifted = moving.copy()
    lifted[..., 1] = 0.2  # the same motion in the air is no skid
    assert metrics.foot_skating(lifted, SK) == 0
    half = moving.copy()
    half[:, 10:, :, 0] = half[
        :, 10:11, :, 0
    ]  # skids for 10 of 19 frame steps, then stands
    assert metrics.foot_skating(half, SK) == pytest.approx(10 / 19)
    one_foot = j.copy()
    one_foot[:, :, data.FEET[0], 0] = (
        np.arange(20) * 0.03
    )  # the left ankle alone: one foot of two
    assert metrics.foot_skating(one_foot, SK) == 0.5


def test_speed_accel():
    j = still(t=30)
    j[..., 0] = (np.arange(30) / data.FPS)[None, :, None]  # 1 m/s along x
    speed, accel = metrics.speed_accel(j, SK)
    assert speed == pytest.approx(1.0) and accel == pytest.approx(0, abs=1e-9)
    tt = np.arange(30) / data.FPS
    j[..., 0] = (0.5 * 2.0 * tt**2)[None, :, None]  # 2 m/s^2
    assert metrics.speed_accel(j, SK)[1] == pytest.approx(2.0)


def test_bad_input_named():
    with pytest.raises(ValueError, match="joints"):
        metrics.foot_skating(np.zeros((2, 20, J)), SK)
    with pytest.raises(ValueError, match="feats"):
        metrics.diversity(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="a, b"):
        metrics.frechet(np.zeros((5, 2)), np.zeros((5, 3)))


def test_speed_accel_real_frames_only():
    j = still(t=30)
    j[:, :20, :, 0] = (np.arange(20) / data.FPS)[None, :, None]  # 1 m/s, then garbage
    j[:, 20:, :, 0] = np.random.RandomState(0).randn(2, 10, J)
    speed, accel = metrics.speed_accel(j, SK, [20, 20])
    assert speed == pytest.approx(1.0) and accel == pytest.approx(0, abs=1e-9)


def test_kinematic_features_see_jitter_and_ignore_padding():
    j, _ = data.generate(12, seed=4)
    lengths = np.array([60, 45, 30] * 4)
    k = metrics.kinematic_features(j, SK, lengths)
    assert k.shape == (12, 3 * len(SK.groups()))
    garbage = j.copy()
    for i, n in enumerate(lengths):
        garbage[i, n:] += 5.0
    np.testing.assert_array_equal(metrics.kinematic_features(garbage, SK, lengths), k)
    jitter = j + 0.01 * np.random.RandomState(0).randn(*j.shape)  # 1 cm per frame
    kj = metrics.kinematic_features(jitter, SK, lengths)
    accel, high = slice(1, None, 3), slice(2, None, 3)
    assert (kj[:, accel] > k[:, accel]).all()  # log acceleration
    assert (kj[:, accel] - k[:, accel]).mean() > 0.5
    assert (kj[:, high] > k[:, high]).all()  # share of velocity energy above 4 Hz


def test_evaluator_learns_the_actions_and_ignores_padding():
    j, y = data.generate(600, seed=3)
    lengths = data.clip_lengths(600, 3)
    model = metrics.train_evaluator(j[:480], y[:480], lengths[:480], 6, epochs=8)
    feats, logits = metrics.embed(model, j[480:], lengths[480:])
    assert feats.shape == (120, metrics.FEATURES)
    assert metrics.accuracy(logits, y[480:]) > 0.9
    garbage = j[480:].copy()
    for i, n in enumerate(lengths[480:]):
        garbage[i, n:] = 100.0
    np.testing.assert_allclose(
        metrics.embed(model, garbage, lengths[480:])[0], feats, atol=1e-5
    )


def test_all_metrics_against_a_reference():
    j, y = data.generate(120, seed=6)
    lengths = data.clip_lengths(120, 6)
    ev = metrics.train_evaluator(j, y, lengths, 6, epochs=1)
    ref = metrics.Reference(ev, SK, j[:60], lengths[:60], j, lengths)
    m = metrics.all_metrics(ref, j[60:], lengths[60:], y[60:])
    assert set(m) == {
        "fid",
        "fid_kinematic",
        "diversity",
        "multimodality",
        "accuracy",
        "skating",
        "speed",
        "accel",
    }
    jitter = j[60:] + 0.01 * np.random.RandomState(1).randn(60, 60, J, 3)
    worse = metrics.all_metrics(ref, jitter, lengths[60:], y[60:])
    assert worse["fid_kinematic"] > 10 * max(m["fid_kinematic"], 0.1)
