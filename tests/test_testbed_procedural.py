"""spg_motion.testbed.procedural and its features: shapes, determinism, the round trip, known encodings, contacts, realism."""

import time

import numpy as np
import pytest

from spg_motion.testbed import features as F
from spg_motion.testbed import procedural as D

SK = D.SKELETON

N_PER = 40  # clips per action in the shared sample


@pytest.fixture(scope="module")
def sample():
    """(joints [240, 60, J, 3], labels [240]) with 40 clips of each action."""
    return D.generate(len(D.ACTIONS) * N_PER, seed=7)


def rest_pose() -> np.ndarray:
    """The skeleton at zero angles, pelvis at the origin: [J, 3]."""
    pos = np.zeros((D.J, 3))
    for j in range(1, D.J):
        pos[j] = pos[D.PARENTS[j]] + D.OFFSETS[j]
    return pos


def yaw(theta, v):
    """Rotate v [..., 3] by theta about +y (+z turns towards +x)."""
    c, s = np.cos(theta), np.sin(theta)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([c * x + s * z, y + 0 * c, -s * x + c * z], axis=-1)


def rigid_clip(frames, speed, omega, height=0.95):
    """A rigid rest-pose skeleton moving `speed` m/frame along its heading, turning `omega`
    rad/frame: joints [1, frames, J, 3] and the headings [frames]."""
    theta = omega * np.arange(frames)
    step = yaw(theta, np.array([0.0, 0.0, speed]))
    root = np.concatenate([np.zeros((1, 3)), np.cumsum(step[:-1], axis=0)])
    body = rest_pose() + [0.0, height, 0.0]
    joints = yaw(theta[:, None], body[None]) + root[:, None]
    return joints[None].astype(np.float32), theta


def test_constants():
    assert D.J == len(D.JOINTS) == len(D.PARENTS) == 18
    assert D.N_FEATURES == 113
    assert [D.JOINTS[i] for i in D.FEET] == ["l_ankle", "l_toe", "r_ankle", "r_toe"]
    assert D.PARENTS[0] == -1 and all(0 <= p < j for j, p in enumerate(D.PARENTS) if j)


def test_shapes_and_dtypes(sample):
    joints, labels = sample
    assert joints.shape == (240, D.FRAMES, D.J, 3) and joints.dtype == np.float32
    assert labels.shape == (240,) and labels.dtype == np.int64
    feats = F.encode(joints, SK)
    assert feats.shape == (240, D.FRAMES, D.N_FEATURES) and feats.dtype == np.float32
    assert F.decode(feats, SK).dtype == np.float32
    assert F.contacts(joints, SK).shape == (240, D.FRAMES, 4)
    j2, _ = D.generate(3, seed=0, frames=25)
    assert j2.shape == (3, 25, D.J, 3)


def test_determinism():
    a, la = D.generate(30, seed=3)
    b, lb = D.generate(30, seed=3)
    c, lc = D.generate(30, seed=4)
    assert a.tobytes() == b.tobytes() and la.tobytes() == lb.tobytes()
    assert not np.array_equal(a, c) and not np.array_equal(la, lc)


def test_labels_balanced_and_shuffled(sample):
    _, labels = sample
    assert np.bincount(labels, minlength=6).tolist() == [N_PER] * 6
    _, odd = D.generate(100, seed=2)
    assert sorted(np.bincount(odd, minlength=6).tolist()) == [16, 16, 17, 17, 17, 17]
    assert not np.array_equal(odd, np.arange(100) % 6)


def test_canonical_first_frame(sample):
    joints, _ = sample
    np.testing.assert_allclose(joints[:, 0, 0, [0, 2]], 0.0, atol=1e-6)
    np.testing.assert_allclose(F.heading(joints, SK)[:, 0], 0.0, atol=1e-5)


def test_round_trip_generated(sample):
    joints, labels = sample
    err = np.abs(F.decode(F.encode(joints, SK), SK) - joints).max(axis=(1, 2, 3))
    for a in range(len(D.ACTIONS)):
        assert err[labels == a].max() < 1e-4, D.ACTIONS[a]


def test_round_trip_hand_built_turn():
    joints, theta = rigid_clip(
        40, speed=0.05, omega=0.2
    )  # 8 rad in total: wraps past +-pi
    assert np.abs(F.decode(F.encode(joints, SK), SK) - joints).max() < 1e-4
    np.testing.assert_allclose(np.unwrap(F.heading(joints, SK)[0]), theta, atol=1e-5)


@pytest.mark.parametrize("omega", [0.0, 0.1, -0.3, 3.0])
def test_encode_known_motion(omega):
    speed, height = 0.07, 0.95
    joints, _ = rigid_clip(12, speed=speed, omega=omega, height=height)
    f = F.encode(joints, SK)[0]
    # 3.0 rad/frame stays 3.0 after wrapping to (-pi, pi]
    np.testing.assert_allclose(f[:, 0], omega, atol=1e-5)
    np.testing.assert_allclose(f[:, 1], 0.0, atol=1e-5)
    np.testing.assert_allclose(f[:, 2], speed, atol=1e-5)
    np.testing.assert_allclose(f[:, 3], height, atol=1e-6)
    local = (rest_pose()[1:] + [0.0, height, 0.0]).reshape(-1)
    np.testing.assert_allclose(f[:, 4:55], np.broadcast_to(local, (12, 51)), atol=1e-5)
    vel = f[:, 55:109].reshape(12, D.J, 3)
    if (
        omega == 0.0
    ):  # pure translation: every joint moves (0, 0, speed) in the heading frame
        np.testing.assert_allclose(
            vel, np.broadcast_to([0.0, 0.0, speed], vel.shape), atol=1e-5
        )
    np.testing.assert_allclose(
        f[:, 109:], 0.0
    )  # feet hang at height - 0.94 m, not on the ground


def test_encode_wraps_angular_velocity():
    joints, _ = rigid_clip(
        5, speed=0.0, omega=-3.5
    )  # -3.5 rad/frame == +2.78 rad/frame
    np.testing.assert_allclose(
        F.encode(joints, SK)[0, :, 0], 2 * np.pi - 3.5, atol=1e-5
    )


def test_contacts_planted_swinging_airborne():
    t = 10
    joints = np.broadcast_to(rest_pose() + [0.0, 0.94, 0.0], (1, t, D.J, 3)).copy()
    for k in D.FEET[2:]:  # the right foot slides at 1 m/s
        joints[0, :, k, 2] += 0.05 * np.arange(t)
    c = F.contacts(joints, SK)[0]
    assert joints[0, :, D.FEET, 1].min() > -1e-6  # the toes touch y = 0
    np.testing.assert_array_equal(c[:, :2], 1.0)  # left ankle and toe planted
    np.testing.assert_array_equal(c[:, 2:], 0.0)  # right foot sliding on the ground
    joints[0, :, list(D.FEET[:2]), 1] += 0.3  # left foot in the air, still
    np.testing.assert_array_equal(F.contacts(joints, SK)[0, :, :2], 0.0)


def test_real_contacts_exist_in_stance(sample):
    joints, labels = sample
    c = F.contacts(joints, SK)
    for a, name in enumerate(D.ACTIONS):
        frac = c[labels == a][..., [1, 3]].max(axis=-1).mean()  # either toe planted
        assert frac > (0.9 if name in ("walk", "wave", "turn", "kick") else 0.3), (
            name,
            frac,
        )


def pelvis_speed(joints):
    """Mean horizontal pelvis speed per clip (m/s)."""
    step = np.diff(joints[:, :, 0, [0, 2]], axis=1)
    return np.linalg.norm(step, axis=-1).mean(axis=1) * D.FPS


def test_pelvis_speeds_plausible(sample):
    joints, labels = sample
    speed = pelvis_speed(joints)
    mean = {name: speed[labels == a].mean() for a, name in enumerate(D.ACTIONS)}
    assert 0.8 < mean["walk"] < 1.8
    assert mean["run"] > 1.8 * mean["walk"] and mean["run"] < 5.0
    for name in ("wave", "kick"):
        assert mean[name] < 0.25, (name, mean[name])
    assert mean["jump"] < 0.6 and mean["turn"] < 0.4
    for a in range(len(D.ACTIONS)):
        assert speed[labels == a].std() > 0.01  # clips vary


def test_turn_turns_and_walk_goes_straight(sample):
    joints, labels = sample
    total = np.abs(np.unwrap(F.heading(joints, SK), axis=1)[:, -1])
    assert total[labels == 4].min() > 1.0  # turn: more than ~57 degrees in 3 s
    assert np.median(total[labels == 0]) < 1.0


def test_feet_on_and_above_ground(sample):
    joints, labels = sample
    feet_y = joints[:, :, D.FEET, 1]
    assert feet_y.min() > -0.01
    lowest = feet_y.min(axis=2)
    standing = np.isin(labels, [0, 3, 4, 5])  # always some foot on the ground
    assert np.abs(lowest[standing]).max() < 1e-3
    assert lowest[labels == 2].max() > 0.08  # jumps leave the ground
    assert lowest[labels == 1].max() > 0.005  # runs have flight phases


def test_low_foot_skating(sample):
    """Skating ratio (features.skating): ankle or toe below 5 cm (the ground is at 0) in two frames, moving > 0.2 m/s."""
    joints, labels = sample
    ratio = F.skating(joints, SK)
    for a, name in enumerate(D.ACTIONS):
        assert ratio[labels == a].mean() < 0.06, (name, ratio[labels == a].mean())
    assert ratio.mean() < 0.03
    slid = joints.copy()  # the metric does see skating: drag everything 1 m/s forward
    slid[..., 2] += 0.05 * np.arange(D.FRAMES)[None, :, None]
    assert F.skating(slid, SK)[np.isin(labels, [3, 5])].mean() > 0.5


def test_bone_lengths_constant(sample):
    joints, _ = sample
    child = np.arange(1, D.J)
    bones = np.linalg.norm(
        joints[:, :, child] - joints[:, :, list(D.PARENTS[1:])], axis=-1
    )
    assert np.abs(bones - bones[:, :1]).max() < 1e-4
    scale = bones[:, 0, 10] / np.linalg.norm(D.OFFSETS[11])  # thigh length / default
    assert 0.9 < scale.min() < 0.95 and 1.05 < scale.max() < 1.1


def test_smooth_in_time(sample):
    """Joint paths are low-frequency: the 2nd difference is small against the 1st (white noise
    gives sqrt(3) ~ 1.7), and a 5-frame box filter moves joints by only a few millimetres.
    """
    joints, _ = sample
    d1 = np.abs(np.diff(joints, axis=1)).mean()
    d2 = np.abs(np.diff(joints, n=2, axis=1)).mean()
    assert d2 / d1 < 0.5, d2 / d1
    kernel = np.ones(5) / 5
    box = np.apply_along_axis(
        lambda x: np.convolve(x, kernel, mode="valid"), 1, joints[:40]
    )
    assert np.abs(box - joints[:40, 2:-2]).mean() < 0.01


def test_generation_speed():
    start = time.perf_counter()
    joints, _ = D.generate(6000, seed=0)
    assert time.perf_counter() - start < 10.0
    assert joints.shape[0] == 6000


def test_stats():
    feats = F.encode(D.generate(60, seed=5)[0], SK)
    mean, std = F.stats(feats)
    assert mean.shape == std.shape == (D.N_FEATURES,) and std.dtype == np.float32
    assert std.min() > 0
    z = (feats - mean) / std
    np.testing.assert_allclose(z.reshape(-1, D.N_FEATURES).mean(axis=0), 0.0, atol=1e-3)
    const = feats.copy()
    const[..., 5] = 0.3
    assert F.stats(const)[1][5] >= 1e-2 * std.mean() * 0.99


def test_dataset_splits_have_variable_lengths_and_zero_padding():
    feats, labels, lengths = D.dataset("test")
    assert feats.shape == (1200, D.FRAMES, D.N_FEATURES) and labels.shape == (1200,)
    assert lengths.min() == D.MIN_FRAMES == 30 and lengths.max() == D.FRAMES == 60
    joints, want = D.generate(1200, seed=1)
    np.testing.assert_array_equal(labels, want)
    np.testing.assert_array_equal(lengths, D.clip_lengths(1200, 1))
    real = F.frame_mask(lengths, D.FRAMES)
    assert not feats[~real].any()  # padding frames are zero
    for i in (0, 1, 2):  # each clip is encoded on its own frames: its last real frame
        n = lengths[i]  # repeats the velocities before it, not the uncut clip's
        np.testing.assert_array_equal(
            feats[i, :n], F.encode(joints[i : i + 1, :n], SK)[0]
        )
        err = np.abs(F.decode(feats[i : i + 1], SK)[0, :n] - joints[i, :n]).max()
        assert err < 1e-5
    val = D.dataset("val")
    assert val[0].shape == feats.shape and not np.array_equal(val[0], feats)
    assert set(D.SPLITS) == {"train", "val", "test"}


def test_stats_use_real_frames_only():
    feats, _, lengths = D.dataset("val")
    mean, std = F.stats(feats, lengths)
    real = feats[F.frame_mask(lengths, D.FRAMES)]
    np.testing.assert_allclose(mean, real.mean(0), rtol=1e-4, atol=1e-5)
    assert not np.allclose(mean, F.stats(feats)[0], atol=1e-3)  # padding would bias it


def test_skating_counts_real_frame_steps_only():
    joints = np.zeros((2, 10, D.J, 3))
    joints[:, 6:, :, 2] = 0.05 * np.arange(4)[None, :, None]  # slides from frame 6 on
    assert F.skating(joints, SK, [6, 10]).tolist() == pytest.approx([0.0, 3 / 9])
    with pytest.raises(ValueError, match="lengths"):
        F.skating(joints, SK, [1, 10])


def test_errors():
    with pytest.raises(ValueError, match="split"):
        D.dataset("validation")
    with pytest.raises(ValueError, match="lengths"):
        F.frame_mask([0, 3], 5)
    with pytest.raises(ValueError, match="lengths"):
        F.frame_mask([6], 5)
    with pytest.raises(ValueError, match="n"):
        D.generate(0, seed=0)
    with pytest.raises(ValueError, match="frames"):
        D.generate(2, seed=0, frames=1)
    with pytest.raises(ValueError, match="joints"):
        F.encode(np.zeros((2, 10, 17, 3)), SK)
    with pytest.raises(ValueError, match="joints"):
        F.contacts(np.zeros((10, D.J, 3)), SK)
    with pytest.raises(ValueError, match="feats"):
        F.decode(np.zeros((2, 10, D.N_FEATURES - 1)), SK)
    with pytest.raises(ValueError, match="feats"):
        F.stats(np.zeros((10, D.N_FEATURES)))
