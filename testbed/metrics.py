"""Metrics on decoded joint positions ``[N, T, J, 3]`` (metres, y up, 20 fps), as in the paper's tables.

- ``frechet``: Fréchet distance between two feature sets (the evaluator's, FID-style);
- ``diversity``: mean distance between random pairs of feature vectors (MDM's);
- ``accuracy``: the evaluator's action accuracy against the conditioning labels;
- ``foot_skating``: the share of frame steps in which a foot on the ground skids (``data.skating``);
- ``speed_accel``: mean joint speed (m/s) and acceleration (m/s^2), the paper's Fig. 5 side effect.

``Evaluator`` is a small 1D-conv action classifier trained here on the real training clips;
its penultimate layer (``FEATURES`` wide, scaled so that real training clips have mean per-dimension
variance 1) is the feature space of ``frechet`` and ``diversity``.
"""

from typing import Tuple

import numpy as np
import torch
from torch import nn

from testbed import data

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
    """Mean L2 distance between `pairs` random pairs of distinct rows of feats [N, D]."""
    f = np.asarray(feats, np.float64)
    if f.ndim != 2 or len(f) < 2:
        raise ValueError("feats must be [N>=2, D], got shape %s" % (f.shape,))
    rng = np.random.RandomState(seed)
    i = rng.randint(0, len(f), pairs)
    j = (i + rng.randint(1, len(f), pairs)) % len(f)
    return float(np.linalg.norm(f[i] - f[j], axis=1).mean())


def accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """Fraction of rows of logits [N, C] whose argmax is labels [N]."""
    logits, labels = np.asarray(logits), np.asarray(labels)
    if logits.ndim != 2 or labels.shape != (len(logits),):
        raise ValueError(
            "logits [N, C] and labels [N], got %s and %s" % (logits.shape, labels.shape)
        )
    return float((logits.argmax(1) == labels).mean())


def foot_skating(joints) -> float:
    """Mean of ``data.skating``: (frame step, foot) pairs with ankle or toe on the ground (< 5 cm) moving > 0.2 m/s."""
    return float(data.skating(joints).mean())


def speed_accel(joints, fps: float = data.FPS) -> Tuple[float, float]:
    """(mean joint speed m/s, mean joint acceleration magnitude m/s^2) of joints [N, T, J, 3]."""
    j = data.check_joints(joints, 3)
    v = np.diff(j, axis=1) * fps
    a = np.diff(v, axis=1) * fps
    return float(np.linalg.norm(v, axis=-1).mean()), float(
        np.linalg.norm(a, axis=-1).mean()
    )


class Evaluator(nn.Module):
    """Action classifier on joints [N, T, J, 3] -> (features [N, FEATURES], logits [N, C])."""

    def __init__(
        self,
        mean: np.ndarray,
        std: np.ndarray,
        n_actions: int = len(data.ACTIONS),
        width: int = 128,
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

    def forward(self, joints: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        x = evaluator_input(joints)
        x = ((x - self.mean) / self.std).transpose(1, 2)
        f = self.feat(self.body(x).mean(-1))
        return f * self.unit, self.head(f)


def evaluator_input(joints: torch.Tensor) -> torch.Tensor:
    """Joints [N, T, J, 3] -> [N, T, 2*J*3]: positions and per-frame velocities (last repeated), so jitter is visible."""
    x = joints.flatten(2)
    v = x[:, 1:] - x[:, :-1]
    return torch.cat([x, torch.cat([v, v[:, -1:]], 1)], -1)


def joint_stats(joints: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Per-channel (mean, std) [2*J*3] of evaluator_input(joints), its input normalisation."""
    x = (
        evaluator_input(torch.as_tensor(data.check_joints(joints, 3)))
        .flatten(0, 1)
        .numpy()
    )
    return x.mean(0).astype(np.float32), np.maximum(x.std(0), 1e-3).astype(np.float32)


def train_evaluator(
    joints: np.ndarray, labels: np.ndarray, epochs: int = 15, seed: int = 0
) -> Evaluator:
    """Fit an Evaluator on real clips (cross-entropy, Adam, batch 128); returns it in eval mode."""
    torch.manual_seed(seed)
    model = Evaluator(*joint_stats(joints))
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    x, y = torch.as_tensor(joints, dtype=torch.float32), torch.as_tensor(labels)
    g = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(x), generator=g).split(128):
            loss = nn.functional.cross_entropy(model(x[idx])[1], y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.eval()
    with torch.no_grad():
        f = torch.cat([model(part)[0] for part in x.split(512)])
        model.unit.fill_(1 / f.var(0).mean().sqrt().item())
    return model


@torch.no_grad()
def embed(model: Evaluator, joints, batch: int = 512) -> Tuple[np.ndarray, np.ndarray]:
    """(features [N, FEATURES], logits [N, C]) as float64 numpy."""
    x = torch.as_tensor(np.asarray(joints), dtype=torch.float32)
    out = [model(part) for part in x.split(batch)]
    return (
        torch.cat([o[0] for o in out]).double().numpy(),
        torch.cat([o[1] for o in out]).double().numpy(),
    )


def all_metrics(model: Evaluator, joints, labels, real_feats: np.ndarray) -> dict:
    """Every metric of generated joints [N, T, J, 3] with conditioning labels [N] against real features."""
    feats, logits = embed(model, joints)
    speed, accel = speed_accel(joints)
    return dict(
        fid=frechet(feats, real_feats),
        diversity=diversity(feats),
        accuracy=accuracy(logits, labels),
        skating=foot_skating(joints),
        speed=speed,
        accel=accel,
    )
