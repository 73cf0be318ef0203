"""Skeletons and the HumanML3D-like feature encoding of joint positions, for any skeleton.

A ``Skeleton`` names its joints (root first, parents before children), its feet (left foot,
left toe, right foot, right toe) and hips (left, right: the heading is ``(left - right) x up``),
the height of each foot joint when it stands on the ground (``floor``) and the frame rate.
``skeleton(names, parents, fps)`` finds feet and hips by their names.

Feature layout per frame, ``n_features = 4 + 3 (J - 1) + 3 J + 4`` for J joints:
    [0]             root angular velocity about y (rad/frame, wrapped to (-pi, pi])
    [1:3]           root linear velocity x, z in the heading frame (m/frame)
    [3]             root height y (m)
    [4:3J+1]        joints 1..J-1: x, z relative to the root in the heading frame, y absolute (m)
    [3J+1:6J+1]     velocities of all J joints in the heading frame (m/frame)
    [6J+1:6J+5]     foot contacts of the feet (0 or 1)
Velocity-type entries at the last frame repeat the previous frame's value. The features do not
depend on where a clip starts or which way it faces; ``decode`` integrates the root from frame 0
at the origin facing +z (HumanML3D's ``recover_from_ric``), so ``decode(encode(p)) == canonical(p)``.

Clips of variable length are padded: ``frame_mask(lengths)`` is True on real frames, and every
statistic here looks at real frames only. All arrays are numpy; outputs are float32.
"""

import re
from typing import NamedTuple, Optional, Sequence, Tuple

import numpy as np
import torch

CONTACT_MARGIN = (
    0.05  # m above the floor height of a foot joint: in contact, if also slow
)
CONTACT_SPEED = 0.25  # m/s, horizontal
SKATE_MARGIN = (
    0.05  # m above the ground (the lowest floor height): on the ground, for skating
)
SKATE_SPEED = 0.2  # m/s, horizontal


class Skeleton(NamedTuple):
    """Joints (root first), feet, hips, the feet's floor heights (m) and the frame rate."""

    names: Tuple[str, ...]
    parents: Tuple[int, ...]
    feet: Tuple[int, ...]  # left foot, left toe, right foot, right toe
    hips: Tuple[int, ...]  # left, right
    floor: Tuple[float, ...]  # height of each feet joint on flat ground (m)
    fps: float

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_features(self) -> int:
        return 4 + (self.n_joints - 1) * 3 + self.n_joints * 3 + len(self.feet)

    def groups(self) -> Tuple[Tuple[int, ...], ...]:
        """Joint groups of the kinematic statistics: root, torso and head, arms, legs, feet."""
        kids = {}
        for j, p in enumerate(self.parents):
            kids.setdefault(p, []).append(j)

        def below(j):
            out = [j]
            for c in kids.get(j, []):
                out += below(c)
            return out

        legs = set(below(self.hips[0]) + below(self.hips[1]))
        arms = set()
        for j in range(1, self.n_joints):
            if j not in legs and _side(self.names[j]) and not arms & set(below(j)):
                arms |= set(below(j))
        torso = [j for j in range(1, self.n_joints) if j not in legs | arms]
        feet = tuple(self.feet)
        return (
            (0,),
            tuple(torso),
            tuple(sorted(arms)),
            tuple(sorted(legs - set(feet))),
            feet,
        )


def _side(name: str) -> str:
    """'l', 'r' or '' from a joint name (Foot_L, l_ankle, LeftFoot, RightUpLeg, ...)."""
    n = name.lower()
    for side, word in (("l", "left"), ("r", "right")):
        if n.startswith(word) or re.search(r"(^|[_\W])%s($|[_\W])" % side, n):
            return side
        if re.search(r"(^|[_\W])%s" % word, n):
            return side
    return ""


def skeleton(
    names: Sequence[str],
    parents: Sequence[int],
    fps: float,
    floor: Optional[Sequence[float]] = None,
) -> Skeleton:
    """A Skeleton whose feet (foot/ankle and toe joints) and hips (the root's sided children) are
    found by name; ValueError naming the joints when they cannot be."""
    names, parents = tuple(names), tuple(int(p) for p in parents)
    if len(names) != len(parents) or parents[0] != -1:
        raise ValueError("parents must be one per joint, root first: %r" % (parents,))
    if any(not 0 <= p < j for j, p in enumerate(parents) if j):
        raise ValueError("every parent must come before its child: %r" % (parents,))
    feet = []
    for side in ("l", "r"):
        for kind in (r"foot|ankle", r"toe"):
            hits = [
                j
                for j, n in enumerate(names)
                if re.search(kind, n.lower()) and _side(n) == side
            ]
            if len(hits) != 1:
                raise ValueError(
                    "need one %s-side joint named like %r, found %s among %s"
                    % (side, kind, [names[j] for j in hits], list(names))
                )
            feet.append(hits[0])
    hips = []
    for side in ("l", "r"):
        hits = [j for j, p in enumerate(parents) if p == 0 and _side(names[j]) == side]
        if len(hits) != 1:
            raise ValueError(
                "need one %s-side child of the root %s (a hip), found %s"
                % (side, names[0], [names[j] for j in hits])
            )
        hips.append(hits[0])
    floor = (0.0,) * 4 if floor is None else tuple(float(v) for v in floor)
    return Skeleton(names, parents, tuple(feet), tuple(hips), floor, float(fps))


def check_joints(joints: np.ndarray, min_frames: int, skel: Skeleton) -> np.ndarray:
    """joints as float64 [n, T, J, 3], or ValueError naming the argument."""
    joints = np.asarray(joints)
    j = skel.n_joints
    if joints.ndim != 4 or joints.shape[2:] != (j, 3) or joints.shape[1] < min_frames:
        raise ValueError(
            "joints must have shape [n, T>=%d, %d, 3], got joints.shape=%s"
            % (min_frames, j, joints.shape)
        )
    return joints.astype(np.float64)


def check_feats(feats: np.ndarray, skel: Skeleton) -> np.ndarray:
    """feats as float64 [n, T, n_features], or ValueError naming the argument."""
    feats = np.asarray(feats)
    if feats.ndim != 3 or feats.shape[2] != skel.n_features or feats.shape[1] < 1:
        raise ValueError(
            "feats must have shape [n, T, %d], got feats.shape=%s"
            % (skel.n_features, feats.shape)
        )
    return feats.astype(np.float64)


def _diff(x: np.ndarray) -> np.ndarray:
    """x[:, t+1] - x[:, t] along axis 1: T-1 frames."""
    return x[:, 1:] - x[:, :-1]


def _pad_last(x: np.ndarray) -> np.ndarray:
    """Append a copy of the last frame along axis 1: T-1 frames -> T."""
    return np.concatenate([x, x[:, -1:]], axis=1)


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return a - 2 * np.pi * np.ceil((a - np.pi) / (2 * np.pi))


def yaw(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v [..., 3] by heading theta [...] about +y (theta > 0 turns +z towards +x)."""
    c, s = np.cos(theta), np.sin(theta)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


def heading(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Heading [n, T] (rad about +y, 0 = facing +z) from the hips: forward = (left - right) x up."""
    joints = check_joints(joints, 1, skel)
    across = joints[:, :, skel.hips[0]] - joints[:, :, skel.hips[1]]
    return np.arctan2(-across[..., 2], across[..., 0])


def canonical(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """joints [n, T, J, 3] moved so that frame 0 has the root at x = z = 0 and faces +z (float64)."""
    p = check_joints(joints, 1, skel)
    theta = heading(p[:, :1], skel)[:, 0]
    root = p[:, :1, :1] * np.array([1.0, 0.0, 1.0])
    return yaw(-theta[:, None, None], p - root)


def contacts(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Foot contact labels float32 [n, T, 4]: height below floor + CONTACT_MARGIN and horizontal
    speed (to the next frame; the last frame repeats) below CONTACT_SPEED."""
    feet = check_joints(joints, 2, skel)[:, :, list(skel.feet)]
    speed = _pad_last(np.linalg.norm(_diff(feet)[..., [0, 2]], axis=-1)) * skel.fps
    low = feet[..., 1] < np.array(skel.floor) + CONTACT_MARGIN
    return (low & (speed < CONTACT_SPEED)).astype(np.float32)


def encode(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Joint positions [n, T, J, 3] -> features float32 [n, T, n_features] (layout above)."""
    p = check_joints(joints, 2, skel)
    n, t = p.shape[:2]
    theta = heading(p, skel)
    root = p[:, :, 0]
    rvel = _pad_last(_wrap(_diff(theta)))
    lin = _pad_last(yaw(-theta[:, :-1], _diff(root))[..., [0, 2]])
    rel = p[:, :, 1:] - root[:, :, None] * np.array([1.0, 0.0, 1.0])
    local = yaw(-theta[:, :, None], rel).reshape(n, t, -1)
    vel = _pad_last(yaw(-theta[:, :-1, None], _diff(p))).reshape(n, t, -1)
    parts = [rvel[..., None], lin, root[..., 1:2], local, vel, contacts(p, skel)]
    return np.concatenate(parts, axis=2).astype(np.float32)


def decode(feats: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Features [n, T, n_features] -> joint positions float32 [n, T, J, 3]; the root path is
    integrated from frame 0 at the origin facing +z (like HumanML3D's recover_from_ric).
    """
    f = torch.from_numpy(check_feats(feats, skel))
    return decode_torch(f, skel).numpy().astype(np.float32)


def decode_torch(f: "torch.Tensor", skel: Skeleton) -> "torch.Tensor":
    """decode on a tensor [n, T, n_features] -> [n, T, J, 3], differentiable (geometric losses)."""
    n, t = f.shape[:2]
    j = skel.n_joints
    theta = torch.cat([f.new_zeros(n, 1), torch.cumsum(f[:, :-1, 0], dim=1)], dim=1)
    c, s = torch.cos(theta), torch.sin(theta)
    vx, vz = f[..., 1], f[..., 2]
    step = torch.stack([c * vx + s * vz, torch.zeros_like(vx), -s * vx + c * vz], -1)
    root = torch.cat([f.new_zeros(n, 1, 3), torch.cumsum(step[:, :-1], dim=1)], dim=1)
    local = f[:, :, 4 : 4 + (j - 1) * 3].reshape(n, t, j - 1, 3)
    c, s = c[..., None], s[..., None]
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    rest = torch.stack([c * x + s * z, y, -s * x + c * z], -1) + root[:, :, None]
    root = torch.stack([root[..., 0], f[:, :, 3], root[..., 2]], -1)
    return torch.cat([root[:, :, None], rest], dim=2)


def frame_mask(lengths, frames: int) -> np.ndarray:
    """Bool [n, frames]: True on the real frames (t < length) of each clip."""
    lengths = np.asarray(lengths)
    if lengths.ndim != 1 or (lengths < 1).any() or (lengths > frames).any():
        raise ValueError(
            "lengths must be [n] in [1, %d], got lengths=%r" % (frames, lengths)
        )
    return np.arange(frames)[None, :] < lengths[:, None]


def encode_padded(joints: np.ndarray, lengths, skel: Skeleton) -> np.ndarray:
    """Joints [n, T, J, 3] and lengths [n] -> features [n, T, F]: each clip encoded on its first
    length frames (so its last real frame repeats the velocities before it), zeros after.
    """
    p = check_joints(joints, 2, skel)
    lengths = np.asarray(lengths)
    frame_mask(lengths, p.shape[1])
    out = np.zeros(p.shape[:2] + (skel.n_features,), np.float32)
    for n in np.unique(lengths):
        idx = np.nonzero(lengths == n)[0]
        out[idx, :n] = encode(p[idx, :n], skel)
    return out


def stats(feats: np.ndarray, lengths=None) -> Tuple[np.ndarray, np.ndarray]:
    """Per-feature (mean, std) float32 [F] over the real frames of [n, T, F]; std floored at 1e-2
    of the mean std (and 1e-6), so normalising never divides by ~0 (e.g. for rare contacts).
    """
    f = np.asarray(feats, np.float64)
    if f.ndim != 3:
        raise ValueError("feats must be [n, T, F], got feats.shape=%s" % (f.shape,))
    if lengths is not None:
        f = f[frame_mask(lengths, f.shape[1])][None]
    mean, std = f.mean(axis=(0, 1)), f.std(axis=(0, 1))
    std = np.maximum(std, max(1e-2 * std.mean(), 1e-6))
    return mean.astype(np.float32), std.astype(np.float32)


def skating(joints: np.ndarray, skel: Skeleton, lengths=None) -> np.ndarray:
    """Foot-skating ratio per clip float32 [n]: the share of (frame step t -> t+1 within the clip's
    length, foot) pairs in which a joint of that foot (foot or toe) is below the ground + SKATE_MARGIN
    at both t and t+1 while moving horizontally faster than SKATE_SPEED (m/s). The ground is the
    lowest floor height of the feet joints (the toes'), so a planted toe counts and an ankle only
    when it is as low: an absolute 5 cm on a skeleton whose toes stand at 0, as GMD's metric.
    """
    feet = check_joints(joints, 2, skel)[:, :, list(skel.feet)]
    n, t = feet.shape[:2]
    steps = frame_mask(np.full(n, t) if lengths is None else lengths, t)[:, 1:]
    if (steps.sum(1) < 1).any():
        raise ValueError(
            "every clip needs >= 2 real frames, got lengths=%r" % (lengths,)
        )
    high = min(skel.floor) + SKATE_MARGIN
    low = (feet[:, :-1, :, 1] < high) & (feet[:, 1:, :, 1] < high)
    speed = np.linalg.norm(_diff(feet)[..., [0, 2]], axis=-1) * skel.fps
    skid = low & (speed > SKATE_SPEED)
    per_foot = (
        skid[:, :, 0::2] | skid[:, :, 1::2]
    )  # [n, T-1, 2]: foot or toe of each side
    per_step = per_foot.mean(axis=2) * steps
    return (per_step.sum(1) / steps.sum(1)).astype(np.float32)
