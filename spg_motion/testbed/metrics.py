"""Metrics on decoded joint positions ``[N, T, J, 3]`` (metres, y up, the skeleton's frame rate) of
clips with ``lengths`` ``[N]`` (real frames ``t < length``; ``None`` = all frames), as in the
paper's tables; every function takes the ``features.Skeleton`` of the joints.

- ``frechet``: Fréchet distance between two feature sets (the evaluator's, FID-style);
- ``kinematic_features``: per-clip joint speed, acceleration and velocity spectrum statistics,
  whose Fréchet distance (``fid_kinematic``) sees jitter that the classifier features miss;
- ``diversity``, ``multimodality``: MDM's action-to-motion definitions (mean feature distance of
  200 random pairs; of 20 random same-action pairs per action);
- ``accuracy``: the evaluator's action accuracy against the conditioning labels;
- ``foot_skating``: the share of frame steps in which a foot on the ground skids (``features.skating``);
- ``speed_accel``: mean joint speed (m/s) and acceleration (m/s^2), the paper's Fig. 5 side effect.

``Evaluator`` is a small 1D-conv action classifier trained here on the real training clips (as
MDM's action-to-motion evaluation uses a pretrained recogniser);
its penultimate layer (``FEATURES`` wide, scaled so that real training clips have mean per-dimension
variance 1) is the feature space of ``frechet`` and ``diversity``.
"""

from typing import Callable, Optional, Tuple

import numpy as np
import torch
from torch import nn

from spg_motion.testbed import features
from spg_motion.testbed.features import Skeleton

FEATURES = 32


def frechet(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to features a [N, D] and b [M, D] (float64)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if (
        a.ndim != 2
        or b.ndim != 2
        or a.shape[1] != b.shape[1]
        or min(len(a), len(b)) < 2
    ):
        raise ValueError(
            "a, b must be [N>=2, D] with one D, got %s and %s" % (a.shape, b.shape)
        )
    mu = a.mean(0) - b.mean(0)
    s1, s2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    w, v = np.linalg.eigh(s1)
    r1 = (v * np.sqrt(np.clip(w, 0, None))) @ v.T  # s1^(1/2)
    cross = np.sqrt(np.clip(np.linalg.eigvalsh(r1 @ s2 @ r1), 0, None)).sum()
    return float(mu @ mu + np.trace(s1) + np.trace(s2) - 2 * cross)


def diversity(feats: np.ndarray, pairs: int = 200, seed: int = 0) -> float:
    """MDM's diversity: mean L2 distance of `pairs` pairs of rows of feats [N, D], both drawn uniformly."""
    f = np.asarray(feats, np.float64)
    if f.ndim != 2 or len(f) < 2:
        raise ValueError("feats must be [N>=2, D], got shape %s" % (f.shape,))
    rng = np.random.RandomState(seed)
    i, j = rng.randint(0, len(f), pairs), rng.randint(0, len(f), pairs)
    return float(np.linalg.norm(f[i] - f[j], axis=1).mean())


def multimodality(
    feats: np.ndarray, labels: np.ndarray, n_labels: int, times: int = 20, seed: int = 0
) -> float:
    """MDM's multimodality: for every label present, `times` pairs of its rows of feats [N, D] drawn
    uniformly; the summed L2 distances over times * n_labels (a label with no row adds none).
    """
    f, labels = np.asarray(feats, np.float64), np.asarray(labels)
    if f.ndim != 2 or labels.shape != (len(f),):
        raise ValueError(
            "feats [N, D] and labels [N], got %s and %s" % (f.shape, labels.shape)
        )
    rng = np.random.RandomState(seed)
    total = 0.0
    for a in range(n_labels):
        rows = np.nonzero(labels == a)[0]
        if len(rows):
            i, j = rng.choice(rows, times), rng.choice(rows, times)
            total += np.linalg.norm(f[i] - f[j], axis=1).sum()
    return float(total / (times * n_labels))


def accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """Fraction of rows of logits [N, C] whose argmax is labels [N]."""
    logits, labels = np.asarray(logits), np.asarray(labels)
    if logits.ndim != 2 or labels.shape != (len(logits),):
        raise ValueError(
            "logits [N, C] and labels [N], got %s and %s" % (logits.shape, labels.shape)
        )
    return float((logits.argmax(1) == labels).mean())


def foot_skating(joints, skel: Skeleton, lengths=None) -> float:
    """Mean of ``features.skating``: (frame step, foot) pairs with foot or toe on the ground (within 5 cm of its floor height) moving > 0.2 m/s."""
    return float(features.skating(joints, skel, lengths).mean())


def _lengths(joints: np.ndarray, lengths, min_frames: int) -> np.ndarray:
    """lengths as int [N] (all frames if None), each >= min_frames, or ValueError."""
    n, t = joints.shape[:2]
    lengths = np.full(n, t) if lengths is None else np.asarray(lengths)
    features.frame_mask(lengths, t)
    if (lengths < min_frames).any():
        raise ValueError(
            "need lengths >= %d, got lengths=%r" % (min_frames, lengths.tolist())
        )
    return lengths


def speed_accel(joints, skel: Skeleton, lengths=None) -> Tuple[float, float]:
    """(mean joint speed m/s, mean joint acceleration magnitude m/s^2) over the real frames of joints [N, T, J, 3]."""
    j = features.check_joints(joints, 3, skel)
    lengths = _lengths(j, lengths, 3)
    fps = skel.fps
    v = np.linalg.norm(np.diff(j, axis=1), axis=-1) * fps
    a = np.linalg.norm(np.diff(j, 2, axis=1), axis=-1) * fps * fps
    mv = features.frame_mask(lengths - 1, v.shape[1])[..., None] * np.ones(v.shape)
    ma = features.frame_mask(lengths - 2, a.shape[1])[..., None] * np.ones(a.shape)
    return float((v * mv).sum() / mv.sum()), float((a * ma).sum() / ma.sum())


HIGH_HZ = (
    4.0  # the velocity spectrum's "high" band starts here (Nyquist at 20 fps: 10 Hz)
)


def kinematic_features(joints, skel: Skeleton, lengths=None) -> np.ndarray:
    """Per clip [N, 15]: for each joint group of skel.groups() (root, torso, arms, legs, feet), log
    mean speed, log mean acceleration and the share of velocity energy above HIGH_HZ (float64).
    """
    j = features.check_joints(joints, 4, skel)
    lengths = _lengths(j, lengths, 4)
    fps, groups = skel.fps, skel.groups()
    out = np.zeros((len(j), 3 * len(groups)))
    for n in np.unique(lengths):
        idx = np.nonzero(lengths == n)[0]
        v = np.diff(j[idx, :n], axis=1) * fps  # [m, n-1, J, 3]
        a = np.diff(v, axis=1) * fps
        spec = np.abs(np.fft.rfft(v - v.mean(1, keepdims=True), axis=1)) ** 2
        freqs = np.fft.rfftfreq(n - 1, 1.0 / fps)
        for g, joints_g in enumerate(groups):
            jg = list(joints_g)
            speed = np.linalg.norm(v[:, :, jg], axis=-1).mean(axis=(1, 2))
            accel = np.linalg.norm(a[:, :, jg], axis=-1).mean(axis=(1, 2))
            e = spec[:, :, jg].sum(axis=(2, 3))
            high = e[:, freqs >= HIGH_HZ].sum(1) / np.maximum(e.sum(1), 1e-12)
            out[idx, 3 * g : 3 * g + 3] = np.stack(
                [np.log(speed + 1e-6), np.log(accel + 1e-6), high], axis=1
            )
    return out


class Evaluator(nn.Module):
    """Action classifier on joints [N, T, J, 3] -> (features [N, FEATURES], logits [N, C])."""

    def __init__(
        self, mean: np.ndarray, std: np.ndarray, n_actions: int, width: int = 128
    ):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        self.register_buffer(
            "unit", torch.ones(())
        )  # feature scale: real features get unit variance
        c = self.mean.numel()
        self.body = nn.Sequential(
            nn.Conv1d(c, width, 5, padding=2),
            nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.GELU(),
        )
        self.feat = nn.Linear(width, FEATURES)
        self.head = nn.Sequential(nn.GELU(), nn.Linear(FEATURES, n_actions))

    def forward(
        self, joints: torch.Tensor, lengths: Optional[torch.Tensor] = None
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """joints [N, T, J, 3], lengths [N] (None: all real) -> (features, logits); padding never counts."""
        n, t = joints.shape[:2]
        if lengths is None:
            lengths = torch.full((n,), t, dtype=torch.long)
        valid = torch.arange(t)[None, :] < lengths[:, None]  # [N, T]
        x = evaluator_input(joints, lengths)
        x = ((x - self.mean) / self.std).masked_fill(~valid[..., None], 0.0)
        h = self.body(x.transpose(1, 2))  # [N, width, ceil(ceil(T/2)/2)]
        keep = valid[:, ::2][:, ::2][
            :, None
        ].float()  # the positions centred on real frames
        f = self.feat((h * keep).sum(-1) / keep.sum(-1))
        return f * self.unit, self.head(f)


def evaluator_input(joints: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Joints [N, T, J, 3] -> [N, T, 2*J*3]: positions and per-frame velocities (the last real
    frame repeats the one before it), so jitter is visible."""
    x = joints.flatten(2)
    v = x[:, 1:] - x[:, :-1]
    last = torch.min(torch.arange(x.shape[1])[None, :], (lengths - 2)[:, None])
    v = v.gather(1, last.clamp(min=0)[..., None].expand(-1, -1, x.shape[2]))
    return torch.cat([x, v], -1)


def _tensors(joints, lengths) -> Tuple[torch.Tensor, torch.Tensor]:
    """joints, lengths (None = all frames) as float32 [N, T, J, 3] and long [N] tensors (validated)."""
    j = np.asarray(joints, np.float64)
    if j.ndim != 4 or j.shape[-1] != 3 or j.shape[1] < 3:
        raise ValueError(
            "joints must have shape [n, T>=3, J, 3], got joints.shape=%s" % (j.shape,)
        )
    return torch.as_tensor(j, dtype=torch.float32), torch.as_tensor(
        _lengths(j, lengths, 3), dtype=torch.long
    )


def joint_stats(joints: np.ndarray, lengths=None) -> Tuple[np.ndarray, np.ndarray]:
    """Per-channel (mean, std) [2*J*3] of evaluator_input over real frames, its input normalisation."""
    j, n = _tensors(joints, lengths)
    valid = torch.arange(j.shape[1])[None, :] < n[:, None]
    x = evaluator_input(j, n)[valid].numpy()
    return x.mean(0).astype(np.float32), np.maximum(x.std(0), 1e-3).astype(np.float32)


def train_evaluator(
    joints: np.ndarray,
    labels: np.ndarray,
    lengths,
    n_actions: int,
    epochs: int = 15,
    seed: int = 0,
    resample: Optional[
        Callable[[int], Tuple[np.ndarray, np.ndarray, np.ndarray]]
    ] = None,
) -> Evaluator:
    """Fit an Evaluator on real clips (cross-entropy, Adam, batch 128); returns it in eval mode.

    resample(epoch) -> (joints, labels, lengths): fresh clips for every epoch after the first
    (random windows of the training takes); the input normalisation comes from the first clips.
    """
    torch.manual_seed(seed)
    model = Evaluator(*joint_stats(joints, lengths), n_actions=n_actions)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    x, n = _tensors(joints, lengths)
    y = torch.as_tensor(labels)
    g = torch.Generator().manual_seed(seed)
    for epoch in range(epochs):
        if resample is not None and epoch > 0:
            j2, l2, n2 = resample(epoch)
            (x, n), y = _tensors(j2, n2), torch.as_tensor(l2)
        for idx in torch.randperm(len(x), generator=g).split(128):
            loss = nn.functional.cross_entropy(model(x[idx], n[idx])[1], y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.eval()
    with torch.no_grad():
        f = torch.cat([model(a, b)[0] for a, b in zip(x.split(512), n.split(512))])
        model.unit.fill_(1 / f.var(0).mean().sqrt().item())
    return model


@torch.no_grad()
def embed(
    model: Evaluator, joints, lengths=None, batch: int = 512
) -> Tuple[np.ndarray, np.ndarray]:
    """(features [N, FEATURES], logits [N, C]) as float64 numpy."""
    x, n = _tensors(joints, lengths)
    out = [model(a, b) for a, b in zip(x.split(batch), n.split(batch))]
    return (
        torch.cat([o[0] for o in out]).double().numpy(),
        torch.cat([o[1] for o in out]).double().numpy(),
    )


class Reference:
    """The real clips metrics compare against: evaluator features and standardised kinematic features.

    ``scale_joints``/``scale_lengths`` (the training clips) fix the standardisation of the
    kinematic features, so that distances to different reference sets share one unit.
    """

    def __init__(
        self, evaluator, skel: Skeleton, joints, lengths, scale_joints, scale_lengths
    ):
        self.evaluator, self.skel = evaluator, skel
        k = kinematic_features(scale_joints, skel, scale_lengths)
        self.kin_mean, self.kin_std = k.mean(0), np.maximum(k.std(0), 1e-6)
        self.feats = embed(evaluator, joints, lengths)[0]
        self.kin = self.kinematic(joints, lengths)

    def kinematic(self, joints, lengths) -> np.ndarray:
        """kinematic_features in units of the training clips' spread."""
        return (
            kinematic_features(joints, self.skel, lengths) - self.kin_mean
        ) / self.kin_std


def all_metrics(ref: Reference, joints, lengths, labels) -> dict:
    """Every metric of generated joints [N, T, J, 3] (lengths [N], conditioning labels [N]) against ref."""
    feats, logits = embed(ref.evaluator, joints, lengths)
    speed, accel = speed_accel(joints, ref.skel, lengths)
    return dict(
        fid=frechet(feats, ref.feats),
        fid_kinematic=frechet(ref.kinematic(joints, lengths), ref.kin),
        diversity=diversity(feats),
        multimodality=multimodality(feats, labels, logits.shape[1]),
        accuracy=accuracy(logits, labels),
        skating=foot_skating(joints, ref.skel, lengths),
        speed=speed,
        accel=accel,
    )
