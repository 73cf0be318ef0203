"""Real motion capture in the Bandai Namco Research datasets' layout: takes, labels, splits, windows.

``load(root)`` reads a directory laid out as Bandai-Namco-Research-Motiondataset-2 is:
``data/NAME.bvh`` beside ``data/NAME.json`` (``{"content": i, "style": j}``), and the label names
in ``cfg/content_label.txt`` and ``cfg/style_label.txt`` (one per line). Nothing about the data is
hard-coded: the labels come from ``cfg/``, the skeleton from the BVH hierarchy (the joints that
most takes share; feet and hips found by their names), the frame rate from each file's
``Frame Time``. Every take becomes joint positions in metres (``UNITS`` per metre in the files:
centimetres), y up, resampled to ``FPS`` (20, HumanML3D's rate) by linear interpolation of the
joint positions at times k / 20 s (from 30 fps: every other output frame is a source frame, the
ones between are the mean of two neighbours). A root joint with one child (the data's
``joint_Root``: at the origin in dataset 2, carrying the translation in some takes of other
datasets of this layout) is dropped, whether or not it moves: positions are global after forward
kinematics, and its child, the pelvis (``Hips``), becomes the root. A skeleton that cannot be used
(no hips or feet found by name) is one ValueError naming the reason and a file.

Files that cannot be used are skipped, each with its reason, never half-loaded: a json without
its BVH or the reverse, a json that is not ``{"content": int, "style": int}`` in range, a BVH that
``bvh.read`` refuses (channel counts, truncated MOTION, non-finite values), a hierarchy unlike the
others', a take shorter than ``MIN_FRAMES`` after resampling.

``split(takes, seed)`` cuts the takes into train / val / test, stratified by content x style;
``windows`` cuts takes into clips of at most the model's length (``eval_windows``: fixed ones).
"""

import collections
import glob
import hashlib
import json
import os
from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from spg_motion.testbed import bvh
from spg_motion.testbed.features import Skeleton, skeleton

FPS = 20
UNITS = 100.0  # BVH units per metre (the data is in centimetres)
MIN_FRAMES = 16  # shortest usable take after resampling (0.8 s)
SPLIT = (0.8, 0.1, 0.1)  # train, val, test shares of every content x style cell
NAME = "Bandai-Namco-Research-Motiondataset-2"
SOURCE = "BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset"
LICENSE = "CC BY-NC 4.0"
CITATION = (
    "Kobayashi, Liao, Inoue, Yojima and Takahashi, 'Motion Capture Dataset for Practical "
    "Use of AI-based Motion Editing and Stylization', arXiv 2306.08861, 2023"
)
FLOOR_PERCENTILE = 1.0  # a foot joint's floor height: this percentile of its height
CACHE_VERSION = "1"


class Take(NamedTuple):
    """One take: its file stem, labels and joint positions [F, J, 3] float32 (metres, FPS)."""

    name: str
    content: int
    style: int
    joints: np.ndarray


class Dataset(NamedTuple):
    """What load() found: takes, label names, skeleton, the skipped files and why, the source rate."""

    takes: List[Take]
    contents: Tuple[str, ...]
    styles: Tuple[str, ...]
    skeleton: Skeleton
    skipped: List[Tuple[str, str]]  # (file name, reason)
    source_fps: Tuple[float, ...]  # the distinct frame rates of the files


def read_labels(path: str) -> Tuple[str, ...]:
    """The non-empty lines of a label file (ValueError naming it if it is missing or empty)."""
    try:
        with open(path) as f:
            names = tuple(l.strip() for l in f.read().splitlines() if l.strip())
    except OSError as e:
        raise ValueError("cannot read label file %s: %s" % (path, e))
    if not names:
        raise ValueError("label file %s has no labels" % path)
    return names


def display_names(labels: Sequence[str]) -> Tuple[str, ...]:
    """Labels without the prefix that all of them share up to an '_' ('dataset-2_walk' -> 'walk')."""
    prefix = os.path.commonprefix(list(labels))
    prefix = prefix[: prefix.rfind("_") + 1] if len(labels) > 1 else ""
    return tuple(l[len(prefix) :] or l for l in labels)


def resample(joints: np.ndarray, fps: float, target: float = FPS) -> np.ndarray:
    """Positions [F, J, 3] at fps -> [F', J, 3] at target, linear in time, F' = floor((F-1) target/fps) + 1."""
    f = len(joints)
    if abs(fps - target) < 1e-6 * target:
        return joints
    t = np.arange(int(np.floor((f - 1) * target / fps + 1e-9)) + 1) * (fps / target)
    i = np.minimum(np.floor(t).astype(int), f - 1)
    j = np.minimum(i + 1, f - 1)
    w = (t - i)[:, None, None]
    return joints[i] * (1 - w) + joints[j] * w


def _labels_of(path: str, n_contents: int, n_styles: int) -> Tuple[int, int]:
    """(content, style) of a json label file, or ValueError saying what is wrong."""
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError("unreadable json: %s" % e)
    if not isinstance(d, dict):
        raise ValueError("json is not an object")
    out = []
    for key, n in (("content", n_contents), ("style", n_styles)):
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < n:
            raise ValueError("%s must be an int in [0, %d), got %r" % (key, n, v))
        out.append(v)
    return out[0], out[1]


def _cache_key(files: Sequence[str]) -> str:
    h = hashlib.sha1(CACHE_VERSION.encode())
    for f in files:
        st = os.stat(f)
        h.update(
            ("%s %d %d\n" % (os.path.basename(f), st.st_size, st.st_mtime)).encode()
        )
    return h.hexdigest()[:16]


def default_cache() -> str:
    """Where load() keeps the positions it computed (outside any repository)."""
    return os.path.join(os.path.expanduser("~"), ".cache", "spg-motion")


def load(root: str, cache: Optional[str] = None, progress: bool = False) -> Dataset:
    """Every usable take of the dataset directory root (layout in the module docstring).

    cache: a directory for the computed positions (default ``default_cache()``; "" = none),
    keyed by the files' names, sizes and times, so a second load skips the parsing.
    """
    data_dir, cfg = os.path.join(root, "data"), os.path.join(root, "cfg")
    if not os.path.isdir(data_dir):
        raise ValueError(
            "%s has no data/ directory (expected data/NAME.bvh and data/NAME.json)"
            % root
        )
    contents = read_labels(os.path.join(cfg, "content_label.txt"))
    styles = read_labels(os.path.join(cfg, "style_label.txt"))
    stems = collections.defaultdict(set)
    for path in glob.glob(os.path.join(data_dir, "*")):
        stem, ext = os.path.splitext(os.path.basename(path))
        if ext.lower() in (".bvh", ".json"):
            stems[stem].add(ext.lower())
    skipped = []
    pairs = []
    for stem in sorted(stems):
        exts = stems[stem]
        if exts != {".bvh", ".json"}:
            have, miss = sorted(exts)[0], ({".bvh", ".json"} - exts).pop()
            skipped.append((stem + have, "no %s beside it" % (stem + miss)))
            continue
        try:
            labels = _labels_of(
                os.path.join(data_dir, stem + ".json"), len(contents), len(styles)
            )
        except ValueError as e:
            skipped.append((stem + ".json", str(e)))
            continue
        pairs.append((stem, labels))
    if not pairs:
        raise ValueError("%s: no take with both a .bvh and a valid .json" % data_dir)

    files = [os.path.join(data_dir, s + ".bvh") for s, _ in pairs]
    cache = default_cache() if cache is None else cache
    key = _cache_key(files + [os.path.join(cfg, "content_label.txt")])
    cached = os.path.join(cache, "mocap-%s.npz" % key) if cache else None
    if cached and os.path.exists(cached):
        z = np.load(cached, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        arrays = np.split(z["joints"], np.cumsum(z["frames"])[:-1])
        motions = dict(zip(meta["names"], arrays))
        skipped += [tuple(s) for s in meta["skipped"]]
        skel = Skeleton(
            **{
                k: tuple(v) if isinstance(v, list) else v
                for k, v in meta["skeleton"].items()
            }
        )
        fps_seen = tuple(meta["source_fps"])
    else:
        motions, skel, more, fps_seen = _parse(files, progress)
        skipped += more
        if cached:
            os.makedirs(cache, exist_ok=True)
            names = sorted(motions)
            tmp = cached + ".tmp.npz"
            np.savez(
                tmp,
                joints=np.concatenate([motions[n] for n in names]).astype(np.float32),
                frames=np.array([len(motions[n]) for n in names]),
                meta=json.dumps(
                    dict(
                        names=names,
                        skipped=more,
                        skeleton=skel._asdict(),
                        source_fps=list(fps_seen),
                    )
                ),
            )
            os.replace(tmp, cached)
    takes = [
        Take(stem, c, s, motions[stem].astype(np.float32))
        for stem, (c, s) in pairs
        if stem in motions
    ]
    skipped.sort()
    return Dataset(takes, contents, styles, skel, skipped, fps_seen)


def _parse(files: Sequence[str], progress: bool):
    """Parse and resample every BVH: ({stem: positions}, skeleton, skipped, source rates)."""
    parsed, skipped = {}, []
    it = files
    if progress:
        from tqdm import tqdm

        it = tqdm(files, desc="reading BVH", mininterval=2)
    for path in it:
        stem = os.path.splitext(os.path.basename(path))[0]
        try:
            m = bvh.read(path)
        except bvh.BvhError as e:
            skipped.append((os.path.basename(path), str(e).split(": ", 1)[-1]))
            continue
        parsed[stem] = (m, bvh.positions(m) / UNITS)
    if not parsed:
        raise ValueError("no BVH file could be read (%d skipped)" % len(skipped))
    # The hierarchy most takes share is the skeleton; the others are skipped.
    shapes = collections.Counter((m.names, m.parents) for m, _ in parsed.values())
    (names, parents), _ = shapes.most_common(1)[0]
    # A root with one child is no body joint (the data's joint_Root): drop it, whether it stays
    # at the origin or carries the translation in some takes (positions are global after
    # forward kinematics, so nothing is lost), and its child (Hips) is the root.
    drop = int(len(names) > 1 and parents.count(0) == 1)
    try:
        skel = skeleton(names[drop:], [max(p - drop, -1) for p in parents[drop:]], FPS)
    except ValueError as e:
        example = next(s for s, (m, _) in parsed.items() if m.names == names)
        raise ValueError(
            "the skeleton of %d takes (e.g. %s.bvh) cannot be used: %s"
            % (shapes[(names, parents)], example, e)
        )
    out, rates = {}, set()
    for stem, (m, p) in parsed.items():
        if (m.names, m.parents) != (names, parents):
            skipped.append(
                (
                    stem + ".bvh",
                    "its hierarchy differs from the other takes' (%d joints)"
                    % len(m.names),
                )
            )
            continue
        fps = 1.0 / m.frame_time
        rates.add(round(fps, 3))
        p = resample(p[:, drop:], fps)
        if len(p) < MIN_FRAMES:
            skipped.append(
                (
                    stem + ".bvh",
                    "%d frames at %d fps, fewer than %d" % (len(p), FPS, MIN_FRAMES),
                )
            )
            continue
        out[stem] = p.astype(np.float32)
    if out:  # the feet's heights on the ground: their 1st percentile over every frame
        heights = np.concatenate([p[:, list(skel.feet), 1] for p in out.values()])
        floor = np.round(np.percentile(heights, FLOOR_PERCENTILE, axis=0), 3)
        skel = skel._replace(floor=tuple(float(h) for h in floor))
    return out, skel, skipped, tuple(sorted(rates))
