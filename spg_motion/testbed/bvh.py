"""Read a BVH file and compute its joints' world positions, vectorised over frames (numpy).

``read(path) -> Motion``: the hierarchy (joint names, parents, offsets, each joint's own CHANNELS
line) and the MOTION block ``[frames, channels]`` float64; ``positions(motion) -> [F, J, 3]`` in the
file's units. Rotation channels compose in the order the joint lists them, as BVH defines it
(``Zrotation Xrotation Yrotation`` is ``Rz @ Rx @ Ry``, degrees, column vectors); a joint's position
channels, where it has them, are its translation from its parent in the parent's frame (they
replace its OFFSET, which is the rest translation), otherwise OFFSET is.

Every problem is a ``BvhError`` naming the file (and the line where there is one): a malformed
hierarchy, a CHANNELS line whose count does not match its names, a MOTION block that is truncated
or whose rows do not have one value per channel, and a non-finite value. Nothing is half-loaded.
"""

import math
from typing import List, NamedTuple, Tuple

import numpy as np

AXES = {"X": 0, "Y": 1, "Z": 2}
CHANNELS = {a + kind for a in AXES for kind in ("position", "rotation")}


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file."""


class Motion(NamedTuple):
    """One BVH take: joints in file order (parents before children), and the MOTION block."""

    names: Tuple[str, ...]
    parents: Tuple[int, ...]  # -1 for the root
    offsets: np.ndarray  # [J, 3] float64
    channels: Tuple[Tuple[str, ...], ...]  # each joint's CHANNELS names, in order
    frame_time: float  # seconds
    values: np.ndarray  # [F, sum of channel counts] float64


def _fail(path: str, line: int, why: str) -> BvhError:
    where = "%s:%d" % (path, line) if line else path
    return BvhError("%s: %s" % (where, why))


def _hierarchy(path: str, lines: List[str]):
    """Parse HIERARCHY up to MOTION: (names, parents, offsets, channels, index of the MOTION line)."""
    names, parents, offsets, channels = [], [], [], []
    stack = []  # joint index, or -1 for an End Site
    pending = None
    for i, raw in enumerate(lines):
        words = raw.split()
        if not words:
            continue
        key, n = words[0], i + 1
        if key == "HIERARCHY" and i == 0:
            continue
        if key == "MOTION":
            if stack:
                raise _fail(path, n, "MOTION before the hierarchy's braces close")
            if not names:
                raise _fail(path, n, "no ROOT joint before MOTION")
            return names, parents, offsets, channels, i
        if key in ("ROOT", "JOINT"):
            if len(words) != 2:
                raise _fail(path, n, "%s needs one name, got %r" % (key, raw.strip()))
            if (key == "ROOT") != (not stack) or (stack and stack[-1] < 0):
                raise _fail(path, n, "%s %s in the wrong place" % (key, words[1]))
            names.append(words[1])
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append(None)
            pending = len(names) - 1
        elif key == "End":
            if not stack or stack[-1] < 0:
                raise _fail(path, n, "End Site outside a joint")
            pending = -1
        elif key == "{":
            if pending is None:
                raise _fail(path, n, "'{' without a joint")
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                raise _fail(path, n, "unbalanced '}'")
            j = stack.pop()
            if j >= 0 and (offsets[j] is None or channels[j] is None):
                raise _fail(path, n, "joint %s lacks OFFSET or CHANNELS" % names[j])
        elif key == "OFFSET":
            if len(words) != 4 or not stack:
                raise _fail(path, n, "OFFSET needs 3 numbers, got %r" % raw.strip())
            try:
                off = [float(v) for v in words[1:]]
            except ValueError:
                raise _fail(path, n, "OFFSET values are not numbers: %r" % raw.strip())
            if not all(math.isfinite(v) for v in off):
                raise _fail(path, n, "non-finite OFFSET %r" % raw.strip())
            if stack[-1] >= 0:
                offsets[stack[-1]] = off
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise _fail(path, n, "CHANNELS outside a joint")
            try:
                count = int(words[1])
            except (IndexError, ValueError):
                raise _fail(path, n, "CHANNELS needs a count, got %r" % raw.strip())
            got = tuple(words[2:])
            if count != len(got):
                raise _fail(
                    path,
                    n,
                    "joint %s declares %d channels but names %d: %r"
                    % (names[stack[-1]], count, len(got), raw.strip()),
                )
            bad = [c for c in got if c not in CHANNELS]
            if bad:
                raise _fail(path, n, "unknown channel %s" % bad[0])
            channels[stack[-1]] = got
        else:
            raise _fail(path, n, "unexpected %r in the hierarchy" % key)
    raise _fail(path, 0, "no MOTION block")


def read(path: str) -> Motion:
    """The take at path (BvhError naming the file on any problem)."""
    try:
        with open(path) as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise BvhError("%s: cannot read: %s" % (path, e))
    lines = text.splitlines()
    names, parents, offsets, channels, m = _hierarchy(path, lines)
    head = [l.strip() for l in lines[m + 1 : m + 3]]
    try:
        if not (head[0].startswith("Frames:") and head[1].startswith("Frame Time:")):
            raise ValueError
        frames = int(head[0].split(":", 1)[1])
        frame_time = float(head[1].split(":", 1)[1])
    except (IndexError, ValueError):
        raise _fail(path, m + 2, "MOTION needs 'Frames: N' and 'Frame Time: T' lines")
    if frames < 1 or not (frame_time > 0 and math.isfinite(frame_time)):
        raise _fail(path, m + 2, "Frames %d / Frame Time %r" % (frames, frame_time))
    rows = [l for l in lines[m + 3 :] if l.strip()]
    if len(rows) < frames:
        raise _fail(
            path, 0, "truncated MOTION block: %d of %d frames" % (len(rows), frames)
        )
    if len(rows) > frames:
        raise _fail(path, 0, "MOTION has %d rows for Frames: %d" % (len(rows), frames))
    width = sum(len(c) for c in channels)
    try:
        values = np.array([r.split() for r in rows], dtype=np.float64)
    except ValueError:  # ragged rows, or a word that is not a number
        for i, r in enumerate(rows):
            words = r.split()
            try:
                [float(w) for w in words]
            except ValueError:
                raise _fail(
                    path, m + 4 + i, "frame %d has a value that is not a number" % i
                )
            if len(words) != width:
                break
        else:
            raise _fail(path, 0, "unreadable MOTION block")
        raise _fail(
            path,
            m + 4 + i,
            "frame %d has %d values, the channels need %d" % (i, len(words), width),
        )
    if values.ndim != 2 or values.shape[1] != width:
        got = values.shape[1] if values.ndim == 2 else 0
        raise _fail(
            path, 0, "frames have %d values, the channels need %d" % (got, width)
        )
    bad = ~np.isfinite(values)
    if bad.any():
        i, c = np.argwhere(bad)[0]
        raise _fail(
            path, m + 4 + int(i), "non-finite value in frame %d, channel %d" % (i, c)
        )
    return Motion(
        tuple(names),
        tuple(parents),
        np.array(offsets, dtype=np.float64),
        tuple(channels),
        frame_time,
        values,
    )


def _axis_rotation(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices [F, 3, 3] by degrees [F] about axis 0/1/2 (x/y/z), right-handed."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i, j = [k for k in range(3) if k != axis]
    r[:, axis, axis] = 1.0
    r[:, i, i], r[:, j, j] = c, c
    r[:, i, j], r[:, j, i] = -s, s
    if axis == 1:  # y: z -> x is the positive turn, so the signs swap
        r[:, i, j], r[:, j, i] = s, -s
    return r


def local_transforms(motion: Motion) -> Tuple[np.ndarray, np.ndarray]:
    """(rotations [F, J, 3, 3], translations [F, J, 3]) of each joint in its parent's frame."""
    f, j = len(motion.values), len(motion.names)
    rot = np.broadcast_to(np.eye(3), (f, j, 3, 3)).copy()
    trans = np.broadcast_to(motion.offsets, (f, j, 3)).copy()
    col = 0
    for k, chans in enumerate(motion.channels):
        for name in chans:
            v = motion.values[:, col]
            col += 1
            axis = AXES[name[0]]
            if name.endswith("position"):
                trans[:, k, axis] = v
            else:
                rot[:, k] = rot[:, k] @ _axis_rotation(axis, v)
    return rot, trans


def positions(motion: Motion) -> np.ndarray:
    """World positions [F, J, 3] of every joint (the file's units), by forward kinematics."""
    rot, trans = local_transforms(motion)
    world_r = np.empty_like(rot)
    world_p = np.empty_like(trans)
    for k, p in enumerate(motion.parents):
        if p < 0:
            world_r[:, k], world_p[:, k] = rot[:, k], trans[:, k]
        else:
            world_r[:, k] = world_r[:, p] @ rot[:, k]
            world_p[:, k] = world_p[:, p] + np.einsum(
                "fab,fb->fa", world_r[:, p], trans[:, k]
            )
    return world_p
