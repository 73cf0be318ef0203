"""The BVH reader, the dataset loader, the splits and windows, on BVH files these tests write.

Forward kinematics is checked against bvhio (a maintained BVH library, PyGLM float32) and against
hand-computed poses; every kind of bad input is an error or a skip that names the file. The tests
that read the real dataset run when ``../shared/data/`` has it (CI does) and skip otherwise.
"""

import json
import math
import os
import tarfile

import numpy as np
import pytest

from spg_motion.testbed import bvh, data, features, mocap

HERE = os.path.dirname(os.path.abspath(__file__))
ARCHIVE = (
    os.environ.get(  # a worktree elsewhere names the archive in SPG_TESTBED_ARCHIVE
        "SPG_TESTBED_ARCHIVE",
        os.path.join(
            os.path.dirname(os.path.dirname(HERE)),
            "shared",
            "data",
            "bandai-namco-motiondataset-2.tar.xz",
        ),
    )
)
SUBDIR = os.path.join("dataset", "Bandai-Namco-Research-Motiondataset-2")

# A small skeleton in the data's style: a root that never moves, a pelvis with the translation,
# legs with feet and toes, one arm; every joint with 6 channels (position, then Z X Y rotation),
# except the toes, which list their rotations in another order (each joint's own line counts).
JOINTS = [
    (
        "joint_Root",
        -1,
        (0, 0, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Hips",
        0,
        (0, 90, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Spine",
        1,
        (0, 20, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Shoulder_L",
        2,
        (15, 25, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Hand_L",
        3,
        (30, 0, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "UpperLeg_L",
        1,
        (10, -5, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Foot_L",
        5,
        (0, -75, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Toes_L",
        6,
        (0, -8, 12),
        "Xposition Yposition Zposition Yrotation Xrotation Zrotation",
    ),
    (
        "UpperLeg_R",
        1,
        (-10, -5, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Foot_R",
        8,
        (0, -75, 0),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
    (
        "Toes_R",
        9,
        (0, -8, 12),
        "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ),
]


def hierarchy() -> str:
    """The HIERARCHY text of JOINTS (End Sites under the leaves)."""
    kids = {}
    for j, (_, p, _, _) in enumerate(JOINTS):
        kids.setdefault(p, []).append(j)
    out = ["HIERARCHY"]

    def emit(j, depth):
        name, p, off, ch = JOINTS[j]
        tab = "\t" * depth
        out.append("%s%s %s" % (tab, "ROOT" if p < 0 else "JOINT", name))
        out.append(tab + "{")
        out.append("%s\tOFFSET %g %g %g" % ((tab,) + tuple(off)))
        out.append("%s\tCHANNELS 6 %s" % (tab, ch))
        for c in kids.get(j, []):
            emit(c, depth + 1)
        if not kids.get(j):
            out.extend(
                [
                    tab + "\tEnd Site",
                    tab + "\t{",
                    tab + "\t\tOFFSET 0 0 0",
                    tab + "\t}",
                ]
            )
        out.append(tab + "}")

    emit(0, 0)
    return "\n".join(out)


def motion_values(frames: int, seed: int = 0) -> np.ndarray:
    """[frames, 6 J] channel values: positions = OFFSETs (Hips: a walk forward), smooth random angles."""
    rng = np.random.RandomState(seed)
    t = np.arange(frames) / 30.0
    vals = []
    for j, (name, _, off, _) in enumerate(JOINTS):
        pos = np.tile(np.array(off, float), (frames, 1))
        if name == "Hips":
            pos[:, 2] += 120 * t  # 1.2 m/s along +z
        ang = 40 * np.sin(
            2 * np.pi * rng.uniform(0.3, 1.5, 3) * t[:, None] + rng.uniform(0, 6, 3)
        )
        if name == "joint_Root":
            ang[:] = 0
        vals.append(np.concatenate([pos, ang], axis=1))
    return np.concatenate(vals, axis=1)


def write_bvh(path, values=None, frames=40, frame_time=1 / 30.0, rows=None) -> None:
    """A BVH of JOINTS with these channel values (default motion_values(frames)); rows: raw MOTION lines."""
    if values is None:
        values = motion_values(frames)
    body = (
        rows if rows is not None else [" ".join("%.6f" % v for v in r) for r in values]
    )
    text = hierarchy() + "\nMOTION\nFrames: %d\nFrame Time: %.7f\n" % (
        len(values) if rows is None else frames,
        frame_time,
    )
    with open(str(path), "w") as f:
        f.write(text + "\n".join(body) + "\n")


def _axis(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def fk_by_hand(values: np.ndarray) -> np.ndarray:
    """World positions [F, J, 3], one frame and joint at a time with 4x4 matrices (independent of bvh.py)."""
    out = np.zeros((len(values), len(JOINTS), 3))
    for f, row in enumerate(values):
        world = {}
        for j, (_, p, _, ch) in enumerate(JOINTS):
            v = row[6 * j : 6 * j + 6]
            m = np.eye(4)
            rot = np.eye(3)
            for name, value in zip(ch.split(), v):
                if name.endswith("position"):
                    m[" XYZ".index(name[0]) - 1, 3] = value
                else:
                    rot = rot @ _axis(name[0], value)
            m[:3, :3] = rot
            world[j] = m if p < 0 else world[p] @ m
            out[f, j] = world[j][:3, 3]
    return out


def test_forward_kinematics_matches_a_hand_computation_and_bvhio(tmp_path):
    path = tmp_path / "take.bvh"
    values = motion_values(25, seed=3)
    write_bvh(path, values)
    m = bvh.read(str(path))
    assert m.names == tuple(n for n, _, _, _ in JOINTS)
    assert m.channels[7] == (
        "Xposition",
        "Yposition",
        "Zposition",
        "Yrotation",
        "Xrotation",
        "Zrotation",
    )
    p = bvh.positions(m)
    np.testing.assert_allclose(m.values, values, atol=1e-6)  # written with 6 decimals
    np.testing.assert_allclose(p, fk_by_hand(m.values), atol=1e-9)
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    for f in range(len(values)):
        root.loadPose(f)
        for k, (name, _, _, _) in enumerate(JOINTS):
            w = joints[name].PositionWorld
            np.testing.assert_allclose([w.x, w.y, w.z], p[f, k], atol=2e-3)  # float32


def test_known_pose():
    # Hips turned 90 degrees about y: the left leg's +x offset points to -z.
    values = motion_values(1)
    values[:, 6 + 3 : 6 + 6] = [0, 0, 90]  # Hips: Z, X, Y rotation
    for j in range(2, len(JOINTS)):  # every joint below the hips straight
        values[:, 6 * j + 3 : 6 * j + 6] = 0
    m = bvh.Motion(
        tuple(n for n, _, _, _ in JOINTS),
        tuple(p for _, p, _, _ in JOINTS),
        np.array([o for _, _, o, _ in JOINTS], float),
        tuple(tuple(c.split()) for _, _, _, c in JOINTS),
        1 / 30.0,
        values,
    )
    p = bvh.positions(m)
    np.testing.assert_allclose(p[0, 5], [0, 85, -10], atol=1e-9)  # UpperLeg_L
    np.testing.assert_allclose(p[0, 6], [0, 10, -10], atol=1e-9)  # Foot_L


@pytest.mark.parametrize(
    "edit, why",
    [
        (
            lambda t: t.replace(
                "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                "CHANNELS 5 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                1,
            ),
            "declares 5 channels but names 6",
        ),
        (
            lambda t: t.replace("Frames: 40", "Frames: 45"),
            "truncated MOTION block: 40 of 45 frames",
        ),
        (lambda t: t[: t.index("MOTION")], "no MOTION block"),
        (lambda t: _nan(t), "non-finite value in frame 3"),
        (lambda t: _short_row(t), "frame 5 has 63 values, the channels need 66"),
        (lambda t: t.replace("Frame Time", "Frame Tim"), "Frame Time"),
    ],
)
def test_bad_files_are_errors_naming_the_file(tmp_path, edit, why):
    path = tmp_path / "bad.bvh"
    write_bvh(path)
    text = open(str(path)).read()
    with open(str(path), "w") as f:
        f.write(edit(text))
    with pytest.raises(bvh.BvhError) as e:
        bvh.read(str(path))
    assert str(path) in str(e.value) and why in str(e.value), str(e.value)


def _motion_rows(text):
    head, rows = text.split("Frame Time: ", 1)
    first, rest = rows.split("\n", 1)
    return head + "Frame Time: " + first + "\n", rest.splitlines()


def _nan(text):
    head, rows = _motion_rows(text)
    words = rows[3].split()
    words[10] = "nan"
    rows[3] = " ".join(words)
    return head + "\n".join(rows) + "\n"


def _short_row(text):
    head, rows = _motion_rows(text)
    rows[5] = " ".join(rows[5].split()[:-3])
    return head + "\n".join(rows) + "\n"


def make_dataset(root, cells=((0, 0), (0, 1), (1, 0), (1, 1)), per_cell=10, extra=()):
    """A dataset directory in the Bandai Namco layout: per_cell takes of each (content, style)."""
    os.makedirs(os.path.join(str(root), "data"))
    os.makedirs(os.path.join(str(root), "cfg"))
    with open(os.path.join(str(root), "cfg", "content_label.txt"), "w") as f:
        f.write("set_walk\nset_wave")  # no newline at the end, as the data's files
    with open(os.path.join(str(root), "cfg", "style_label.txt"), "w") as f:
        f.write("set_calm\nset_brisk\n")
    k = 0
    for c, s in cells:
        for i in range(per_cell):
            name = os.path.join(str(root), "data", "take_%d_%d_%02d" % (c, s, i))
            write_bvh(name + ".bvh", motion_values(30 + 7 * i, seed=k))
            with open(name + ".json", "w") as f:
                json.dump({"content": c, "style": s}, f)
            k += 1
    for name, content in extra:
        with open(os.path.join(str(root), "data", name), "w") as f:
            f.write(content)


def test_loader_reads_labels_resamples_and_skips_with_reasons(tmp_path):
    root = tmp_path / "ds"
    extra = [
        ("lonely.json", '{"content": 0, "style": 0}'),
        ("orphan.bvh", "HIERARCHY\n"),
        ("badlabel.json", '{"content": 7, "style": 0}'),
        ("badlabel.bvh", "x"),
    ]
    make_dataset(root, extra=extra)
    write_bvh(str(root / "data" / "short.bvh"), frames=10)
    with open(str(root / "data" / "short.json"), "w") as f:
        f.write('{"content": 1, "style": 1}')
    with open(str(root / "data" / "broken.json"), "w") as f:
        f.write('{"content": 1, "style": 0}')
    write_bvh(str(root / "data" / "broken.bvh"))
    text = (
        open(str(root / "data" / "broken.bvh"))
        .read()
        .replace("Frames: 40", "Frames: 41")
    )
    open(str(root / "data" / "broken.bvh"), "w").write(text)
    ds = mocap.load(str(root), cache="")
    assert ds.contents == ("set_walk", "set_wave") and ds.styles == (
        "set_calm",
        "set_brisk",
    )
    assert mocap.display_names(ds.contents) == ("walk", "wave")
    assert len(ds.takes) == 40
    reasons = dict(ds.skipped)
    assert reasons["lonely.json"] == "no lonely.bvh beside it"
    assert reasons["orphan.bvh"] == "no orphan.json beside it"
    assert "content must be an int in [0, 2), got 7" in reasons["badlabel.json"]
    assert "truncated MOTION block: 40 of 41 frames" in reasons["broken.bvh"]
    assert "fewer than %d" % mocap.MIN_FRAMES in reasons["short.bvh"]
    skel = ds.skeleton
    assert skel.names[0] == "Hips" and skel.n_joints == len(JOINTS) - 1  # root dropped
    assert [skel.names[j] for j in skel.feet] == [
        "Foot_L",
        "Toes_L",
        "Foot_R",
        "Toes_R",
    ]
    assert [skel.names[j] for j in skel.hips] == ["UpperLeg_L", "UpperLeg_R"]
    take = next(t for t in ds.takes if t.name == "take_0_0_03")
    raw = bvh.positions(bvh.read(str(root / "data" / "take_0_0_03.bvh")))[:, 1:] / 100
    assert len(take.joints) == (len(raw) - 1) * 2 // 3 + 1  # 30 -> 20 fps
    # every other frame is a source frame, the others the mean of two (0.1 mm: the file's
    # Frame Time 0.0333333 is 30.00003 fps, and float32 storage)
    np.testing.assert_allclose(take.joints[::2], raw[::3], atol=1e-4)
    np.testing.assert_allclose(take.joints[1], (raw[1] + raw[2]) / 2, atol=1e-4)
    assert ds.source_fps == (30.0,)


def _root_carries_the_translation(values: np.ndarray) -> np.ndarray:
    """The same global motion with the translation moved from Hips to joint_Root (no rotation there)."""
    v = values.copy()
    hips = np.array(JOINTS[1][2], float)
    moved = v[:, 6:9] - hips
    v[:, 0:3] += moved
    v[:, 6:9] -= moved
    return v


@pytest.mark.parametrize("which", ["some", "all"])
def test_loader_reads_takes_whose_root_joint_moves(tmp_path, which):
    """joint_Root carries the translation in some (or all) takes: every take loads, Hips is the
    root, and the positions are those of the same motion with the translation on Hips.
    """
    plain, moving = tmp_path / "plain", tmp_path / "moving"
    make_dataset(plain, per_cell=3)
    make_dataset(moving, per_cell=3)
    names = sorted(f for f in os.listdir(str(moving / "data")) if f.endswith(".bvh"))
    changed = names if which == "all" else names[::3]
    for name in changed:
        path = str(moving / "data" / name)
        values = _root_carries_the_translation(bvh.read(path).values)
        write_bvh(path, values)
        root_path = bvh.positions(bvh.read(path))[:, 0]
        assert np.ptp(root_path[:, 2]) > 10  # joint_Root really moves (cm)
    a, b = mocap.load(str(plain), cache=""), mocap.load(str(moving), cache="")
    assert len(b.takes) == len(a.takes) == 12 and not b.skipped
    assert b.skeleton == a.skeleton and b.skeleton.names[0] == "Hips"
    assert b.skeleton.n_joints == len(JOINTS) - 1
    for x, y in zip(a.takes, b.takes):
        assert x.name == y.name
        np.testing.assert_allclose(y.joints, x.joints, atol=1e-5)


def test_a_skeleton_that_cannot_be_used_is_one_error_naming_a_file(tmp_path):
    root = tmp_path / "ds"
    make_dataset(root, per_cell=2)
    for name in os.listdir(str(root / "data")):
        if name.endswith(".bvh"):
            path = str(root / "data" / name)
            text = open(path).read().replace("UpperLeg_L", "UpperLeg")
            open(path, "w").write(text)
    with pytest.raises(ValueError) as e:
        mocap.load(str(root), cache="")
    msg = str(e.value)
    assert "cannot be used" in msg and "need one l-side child of the root Hips" in msg
    assert "take_0_0_00.bvh" in msg and "8 takes" in msg, msg


def test_loader_cache_gives_the_same_takes(tmp_path):
    root = tmp_path / "ds"
    make_dataset(root, per_cell=3)
    cache = str(tmp_path / "cache")
    a = mocap.load(str(root), cache=cache)
    assert len(os.listdir(cache)) == 1
    b = mocap.load(str(root), cache=cache)
    assert [t.name for t in a.takes] == [t.name for t in b.takes]
    assert all(np.array_equal(x.joints, y.joints) for x, y in zip(a.takes, b.takes))
    assert a.skeleton == b.skeleton and a.skipped == b.skipped


def test_encode_then_decode_reproduces_the_joints(tmp_path):
    root = tmp_path / "ds"
    make_dataset(root, per_cell=2)
    ds = mocap.load(str(root), cache="")
    for take in ds.takes:
        p = take.joints[None].astype(np.float64)
        back = features.decode(features.encode(p, ds.skeleton), ds.skeleton)
        np.testing.assert_allclose(back, features.canonical(p, ds.skeleton), atol=2e-5)


def test_splits_are_stratified_seeded_and_disjoint(tmp_path):
    root = tmp_path / "ds"
    make_dataset(root, per_cell=10)
    ds = mocap.load(str(root), cache="")
    parts = data.split(ds.takes, seed=0)
    assert parts == data.split(ds.takes, seed=0) and parts != data.split(
        ds.takes, seed=1
    )
    every = sorted(sum(parts.values(), []))
    assert every == list(range(len(ds.takes)))
    for s, n in (("train", 8), ("val", 1), ("test", 1)):
        cells = [(ds.takes[i].content, ds.takes[i].style) for i in parts[s]]
        assert sorted(cells) == sorted([(c, t) for c in (0, 1) for t in (0, 1)] * n), s


def test_windows(tmp_path):
    assert data.centred_window(100, 60) == (20, 60) and data.centred_window(45, 60) == (
        0,
        45,
    )
    root = tmp_path / "ds"
    make_dataset(root, per_cell=10)
    src = data.source(str(root), frames=24)
    test = src.splits["test"]
    assert test.feats.shape[1:] == (24, src.skeleton.n_features)
    assert (test.lengths <= 24).all() and (
        test.feats[np.arange(24)[None] >= test.lengths[:, None]] == 0
    ).all()
    import torch

    g = torch.Generator().manual_seed(0)
    w = src.windows.sample(16, g)
    assert w.feats.shape == (16, 24, src.skeleton.n_features)
    assert (w.lengths <= 24).all() and (w.lengths == 24).any()  # shorter takes whole
    assert not w.feats[np.arange(24)[None] >= w.lengths[:, None]].any()
    g2 = torch.Generator().manual_seed(0)
    assert np.array_equal(src.windows.sample(16, g2).feats, w.feats)
    assert src.info["splits"]["train"]["takes"] == len(
        data.split(mocap.load(str(root), cache="").takes)["train"]
    )
    labels, lengths = src.conditions("test", 10, seed=0)
    assert list(labels) == [0, 1] * 5
    for a, n in zip(labels, lengths):
        assert n in test.lengths[test.labels == a]


def test_the_data_command_prints_labels_splits_and_skips(tmp_path, capsys):
    root = tmp_path / "ds"
    make_dataset(root, per_cell=10, extra=[("lonely.json", "{}")])
    assert data.main(["--data", str(root)]) == 0
    out = capsys.readouterr().out
    assert "40 takes" in out and "walk" in out and "wave" in out
    assert "train 32 takes, val 4 takes, test 4 takes" in out
    assert "lonely.json: no lonely.bvh beside it" in out


def test_a_directory_without_data_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no data/ directory"):
        mocap.load(str(tmp_path), cache="")


@pytest.fixture(scope="module")
def real_root(tmp_path_factory):
    if not os.path.exists(ARCHIVE):
        pytest.skip("the real dataset is not at %s" % ARCHIVE)
    out = tmp_path_factory.mktemp("bandai")
    with tarfile.open(ARCHIVE) as tar:
        tar.extractall(str(out))
    return os.path.join(str(out), SUBDIR)


def test_the_real_dataset_loads_as_documented(real_root):
    ds = mocap.load(real_root)
    assert (
        len(ds.takes) == 2901 and len(ds.skipped) == 1
    )  # one take has 12 frames at 20 fps
    assert mocap.display_names(ds.contents)[:4] == (
        "walk",
        "walk-turn-left",
        "walk-turn-right",
        "run",
    )
    assert ds.skeleton.n_joints == 21 and ds.source_fps == (30.0,)
    walk = [t for t in ds.takes if t.content == 0]
    feats = features.encode(walk[0].joints[None], ds.skeleton)
    assert 0.8 < feats[0, :, 2].mean() * 20 < 1.6  # forward, about 1.1 m/s
