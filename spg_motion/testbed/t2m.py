"""``python -m spg_motion.testbed.t2m --data DIR``: the prompt setting's T2M-style evaluator, trained here.

As the evaluator behind HumanML3D's numbers (Guo et al. 2022, "Generating Diverse and Natural 3D
Human Motions from Text"), a motion encoder and a prompt encoder map a clip and a prompt to one
space (``WIDTH`` wide), trained together on the training takes with its contrastive loss: matching
pairs pulled together (squared distance), mismatched ones pushed to ``MARGIN`` apart. Every
training batch holds ``BATCH`` distinct prompts (a random window of a random take of each), so no
negative pair shares a prompt. The metrics, on the motion encoder's features of decoded joints
``[N, T, J, 3]`` (``lengths`` ``[N]``), are T2M's:

- ``r_precision``: in a batch of 32 (prompt, clip) pairs with distinct prompts, the distances
  between every prompt's and every clip's features; for each prompt the share of batches in
  which its own clip is among the k nearest clips (k = 1, 2, 3): T2M's ``calculate_R_precision``
  (rows prompts, ``argsort`` along the clips). ``batches`` builds the batches; a split with fewer
  than 32 prompts (the held-out compositions) fills each batch with clips of other prompts from
  a pool, and only its own rows count;
- ``matching``: the mean distance between a clip's and its prompt's features (the same batches);
- ``fid``, ``diversity``: Fréchet distance to the real clips' features, and the mean distance of
  300 random pairs (T2M's ``diversity_times``; ``metrics.frechet``, ``metrics.diversity``);
- ``multimodality``: for each prompt, the mean distance between its clips in one run (up to
  ``MM_PAIRS`` distinct pairs, T2M's ``mm_num_times``), averaged over the prompts.

``python -m spg_motion.testbed.t2m --data DIR`` trains it (seeded) on the prompt setting's training
takes (``data.source(prompts=True)``: the held-out compositions never), writes ``EVALUATOR`` and
prints its R precision and matching score on the real takes of each split, and on the same takes
with their prompts shuffled (the check that it separates real from mismatched pairs).
"""

import argparse
import os
import time
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from spg_motion.testbed import data, features, metrics, text

HERE = os.path.dirname(os.path.abspath(__file__))
EVALUATOR = os.path.join(HERE, "t2m_evaluator.pt")
WIDTH = 32  # the shared feature space
MARGIN = 10.0  # T2M's contrastive margin
BATCH = 32  # R precision's batch (and training's)
TOP_K = 3
MM_PAIRS = 10
DIVERSITY_PAIRS = 300


class MotionEncoder(nn.Module):
    """Joints [N, T, J, 3], lengths [N] -> features [N, WIDTH]: positions and velocities
    (``metrics.evaluator_input``, normalised), three 1D convolutions, the mean over real frames.
    """

    def __init__(self, mean: np.ndarray, std: np.ndarray, width: int = 128):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        c = self.mean.numel()
        self.body = nn.Sequential(
            nn.Conv1d(c, width, 5, padding=2),
            nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.GELU(),
        )
        self.out = nn.Sequential(
            nn.Linear(width, width), nn.GELU(), nn.Linear(width, WIDTH)
        )

    def forward(self, joints: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """joints [N, T, J, 3], lengths [N] -> [N, WIDTH]; padding frames never count."""
        t = joints.shape[1]
        valid = torch.arange(t)[None, :] < lengths[:, None]
        x = metrics.evaluator_input(joints, lengths)
        x = ((x - self.mean) / self.std).masked_fill(~valid[..., None], 0.0)
        h = self.body(x.transpose(1, 2))
        keep = valid[:, ::2][:, ::2][:, None].float()
        return self.out((h * keep).sum(-1) / keep.sum(-1))


class TextEncoder(nn.Module):
    """Word ids [N, W] (0 = padding) -> features [N, WIDTH]: word embeddings, a bidirectional GRU
    (as T2M's text encoder), its two final states."""

    def __init__(self, n_words: int, width: int = 64):
        super().__init__()
        self.words = nn.Embedding(n_words + 1, width, padding_idx=0)
        self.gru = nn.GRU(width, width, batch_first=True, bidirectional=True)
        self.out = nn.Sequential(
            nn.Linear(2 * width, width), nn.GELU(), nn.Linear(width, WIDTH)
        )

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens long [N, W] -> [N, WIDTH]."""
        n_words = (tokens > 0).sum(1).clamp(min=1)
        packed = nn.utils.rnn.pack_padded_sequence(
            self.words(tokens), n_words, batch_first=True, enforce_sorted=False
        )
        _, h = self.gru(packed)  # [2, N, width]
        return self.out(torch.cat([h[0], h[1]], dim=1))


class Evaluator(nn.Module):
    """The two encoders and the vocabulary they read (config: vocab, joint statistics)."""

    def __init__(self, vocab: Sequence[str], mean: np.ndarray, std: np.ndarray):
        super().__init__()
        self.vocab = tuple(vocab)
        self.motion = MotionEncoder(mean, std)
        self.text = TextEncoder(len(self.vocab))

    @torch.no_grad()
    def embed_motion(self, joints, lengths, batch: int = 512) -> np.ndarray:
        """Motion features float64 [N, WIDTH] of joints [N, T, J, 3] with lengths [N]."""
        x, n = metrics._tensors(joints, lengths)
        out = [self.motion(a, b) for a, b in zip(x.split(batch), n.split(batch))]
        return torch.cat(out).double().numpy()

    @torch.no_grad()
    def embed_text(self, prompts: Sequence[str]) -> np.ndarray:
        """Prompt features float64 [P, WIDTH]."""
        return self.text(text.tokenize(prompts, self.vocab)).double().numpy()


def save(path: str, ev: Evaluator, **meta) -> None:
    """The evaluator's weights (float16, as the checkpoints; the joint statistics float32),
    vocabulary and metadata (plain containers and tensors). The evaluator in use is the stored one.
    """
    state = {
        k: v if k.endswith(("mean", "std")) else v.half()
        for k, v in ev.state_dict().items()
    }
    ck = dict(vocab=list(ev.vocab), state=state, meta=meta)
    tmp = path + ".tmp"
    torch.save(ck, tmp)
    os.replace(tmp, path)


def load(path: str = EVALUATOR) -> Tuple[Evaluator, dict]:
    """(evaluator in eval mode, meta) from save()."""
    from spg_motion.testbed.model import load_weights

    ck = load_weights(path)
    s = {k: v.float() for k, v in ck["state"].items()}
    ev = Evaluator(ck["vocab"], s["motion.mean"].numpy(), s["motion.std"].numpy())
    ev.load_state_dict(s)
    return ev.eval(), ck["meta"]


# ---------------------------------------------------------------- metrics


def distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances [N, M] between the rows of a [N, D] and b [M, D] (T2M's euclidean_distance_matrix)."""
    d = (a**2).sum(1)[:, None] - 2 * a @ b.T + (b**2).sum(1)[None, :]
    return np.sqrt(np.maximum(d, 0.0))


def r_precision(text_feats: np.ndarray, motion_feats: np.ndarray, top_k: int = TOP_K):
    """(hits [N, top_k] bool, distances to the own clip [N]) of one batch: row i is prompt i, and
    hits[i, k-1] says that clip i is among the k nearest clips to it (T2M's calculate_R_precision).
    """
    dist = distances(text_feats, motion_feats)
    order = np.argsort(dist, axis=1)
    own = order == np.arange(len(dist))[:, None]
    return np.cumsum(own[:, :top_k], axis=1) > 0, np.diag(dist)


def batches(
    labels: np.ndarray,
    seed: int,
    scored: Optional[np.ndarray] = None,
    size: int = BATCH,
) -> List[Tuple[np.ndarray, np.ndarray]]:
    """[(row indices [size], scored [size] bool)]: batches of distinct labels (seeded).

    Every batch takes one row of each of the `size` labels with the most rows left (ties in a
    random order), so as many full batches form as can; without scored, every row is scored and
    the rows left over (fewer than `size` labels) are dropped, as T2M drops its last batch. With
    scored (bool [N]), the scored rows form the batches (as many labels as they have, up to
    `size`), each filled with unscored rows of labels it does not have (drawn at random), and
    only the scored rows count.
    """
    labels = np.asarray(labels)
    rng = np.random.RandomState([seed, 32])
    scored = np.ones(len(labels), bool) if scored is None else np.asarray(scored)
    left: dict = {}
    for i in rng.permutation(np.nonzero(scored)[0]):
        left.setdefault(int(labels[i]), []).append(int(i))
    out = []
    while True:
        avail = [l for l in left if left[l]]
        if not avail or (scored.all() and len(avail) < size):
            break
        tie = dict(zip(avail, rng.permutation(len(avail))))
        pick = sorted(avail, key=lambda l: (-len(left[l]), tie[l]))[:size]
        out.append([left[l].pop() for l in pick])
    if scored.all():
        return [(np.array(b), np.ones(size, bool)) for b in out]
    pool = np.nonzero(~scored)[0]
    for b in out:
        have = {labels[j] for j in b}
        for j in rng.permutation(pool):
            if len(b) == size:
                break
            if labels[j] not in have:
                b.append(int(j))
                have.add(labels[j])
        if len(b) < size:
            raise ValueError(
                "cannot fill a batch of %d distinct labels: only %d labels"
                % (size, len(have))
            )
    return [(np.array(b), scored[np.array(b)]) for b in out]


def retrieval(
    text_feats: np.ndarray, motion_feats: np.ndarray, labels: np.ndarray, groups
) -> dict:
    """R precision top 1..TOP_K and matching score over batches (rows: clips; text_feats of each
    clip's prompt); groups from batches()."""
    hits, dists = [], []
    for idx, keep in groups:
        h, d = r_precision(text_feats[idx], motion_feats[idx])
        hits.append(h[keep])
        dists.append(d[keep])
    if not hits:
        raise ValueError("no batch of %d distinct prompts: too few clips" % BATCH)
    h, d = np.concatenate(hits), np.concatenate(dists)
    out = {"r%d" % (k + 1): float(h[:, k].mean()) for k in range(TOP_K)}
    out["matching"] = float(d.mean())
    return out


def multimodality(
    feats: np.ndarray, labels: np.ndarray, pairs: int = MM_PAIRS, seed: int = 0
) -> float:
    """Mean over the labels with >= 2 rows of the mean distance between its rows' features
    [N, D]: every distinct pair, or `pairs` of them drawn at random when there are more.
    """
    rng = np.random.RandomState([seed, 10])
    per = []
    for a in np.unique(labels):
        rows = np.nonzero(labels == a)[0]
        if len(rows) < 2:
            continue
        i, j = np.triu_indices(len(rows), 1)
        if len(i) > pairs:
            pick = rng.choice(len(i), pairs, replace=False)
            i, j = i[pick], j[pick]
        per.append(np.linalg.norm(feats[rows[i]] - feats[rows[j]], axis=1).mean())
    if not per:
        raise ValueError("multimodality needs a label with >= 2 rows")
    return float(np.mean(per))


class Reference(metrics.Reference):
    """The real clips of one split the metrics compare against: motion features, kinematic
    features (standardised by the training clips, as metrics.Reference) and the prompts' features.
    """

    def __init__(
        self, ev: Evaluator, skel, prompts, joints, lengths, scale_joints, scale_lengths
    ):
        self.ev, self.skel = ev, skel
        self.text = ev.embed_text(prompts)  # [P, WIDTH], row = label
        self.feats = ev.embed_motion(joints, lengths)
        k = metrics.kinematic_features(scale_joints, skel, scale_lengths)
        self.kin_mean, self.kin_std = k.mean(0), np.maximum(k.std(0), 1e-6)
        self.kin = self.kinematic(joints, lengths)


METRICS = (
    "fid", "matching", "r1", "r2", "r3", "diversity", "multimodality",
    "fid_kinematic", "skating", "speed", "accel",
)  # fmt: skip


def all_metrics(
    ref: Reference, joints, lengths, labels, seed: int, scored=None, motion_feats=None
) -> dict:
    """Every metric (METRICS) of joints [N, T, J, 3] conditioned on prompt labels [N] against ref.

    scored (bool [N]): only those rows are this split's clips (the others fill R precision's
    batches); motion_feats: their features if already computed.
    """
    labels = np.asarray(labels)
    scored = np.ones(len(labels), bool) if scored is None else np.asarray(scored)
    feats = (
        ref.ev.embed_motion(joints, lengths) if motion_feats is None else motion_feats
    )
    out = retrieval(ref.text[labels], feats, labels, batches(labels, seed, scored))
    f, j, n, l = (
        feats[scored],
        joints[scored],
        np.asarray(lengths)[scored],
        labels[scored],
    )
    speed, accel = metrics.speed_accel(j, ref.skel, n)
    out.update(
        fid=metrics.frechet(f, ref.feats),
        diversity=metrics.diversity(f, DIVERSITY_PAIRS, seed),
        multimodality=multimodality(f, l, MM_PAIRS, seed),
        fid_kinematic=metrics.frechet(ref.kinematic(j, n), ref.kin),
        skating=metrics.foot_skating(j, ref.skel, n),
        speed=speed,
        accel=accel,
    )
    return {k: out[k] for k in METRICS}


# ---------------------------------------------------------------- training


def train(
    src: data.Source, steps: int, seed: int = 0, lr: float = 1e-3, batch: int = BATCH
) -> Evaluator:
    """An Evaluator fitted on src's training windows: every batch `batch` distinct prompts, a random
    window of a random take of each; T2M's contrastive loss over all pairs of the batch.
    """
    torch.manual_seed(seed)
    skel, clips = src.skeleton, src.splits["train"]
    ev = Evaluator(
        text.vocabulary(src.actions),
        *metrics.joint_stats(features.decode(clips.feats, skel), clips.lengths),
    )
    tokens = text.tokenize(src.actions, ev.vocab)
    labels = src.windows.labels.numpy()
    present = np.unique(labels)
    if len(present) < batch:
        raise ValueError(
            "the training takes have %d prompts, a batch needs %d"
            % (len(present), batch)
        )
    takes = {p: np.nonzero(labels == p)[0] for p in present}
    rng, g = np.random.RandomState([seed, 2]), torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(ev.parameters(), lr)
    off = ~torch.eye(batch, dtype=torch.bool)
    ev.train()
    bar = tqdm(range(steps), desc="t2m evaluator", mininterval=5)
    for step in bar:
        prompts = rng.choice(present, batch, replace=False)
        idx = torch.as_tensor([rng.choice(takes[p]) for p in prompts])
        w = src.windows.cut(idx, g)
        x, n = metrics._tensors(features.decode(w.feats, skel), w.lengths)
        d = torch.cdist(ev.text(tokens[torch.as_tensor(prompts)]), ev.motion(x, n))
        loss = d.diag().pow(2).mean() + (MARGIN - d[off]).clamp(min=0).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 100 == 0:
            bar.set_postfix(loss="%.3f" % loss.item())
    return ev.eval()


def real_retrieval(ev: Evaluator, src: data.Source, split: str, seed: int = 0) -> dict:
    """R precision and matching score of the real clips of split with their own prompts and with
    the prompts shuffled among them ('shuffled_*'); the heldout split's batches are filled with
    test clips."""
    skel = src.skeleton
    parts = [split] if split != "heldout" else ["heldout", "test"]
    clips = [src.splits[s] for s in parts]
    joints = features.decode(np.concatenate([c.feats for c in clips]), skel)
    lengths = np.concatenate([c.lengths for c in clips])
    labels = np.concatenate([c.labels for c in clips])
    scored = np.arange(len(labels)) < len(clips[0].labels)
    feats = ev.embed_motion(joints, lengths)
    prompts = ev.embed_text(src.actions)
    out = retrieval(prompts[labels], feats, labels, batches(labels, seed, scored))
    rng = np.random.RandomState([seed, 3])
    mixed = labels.copy()
    mixed[scored] = rng.permutation(labels[scored])
    if split == "heldout":  # a held-out clip's prompt from the other clips of all parts
        mixed[scored] = rng.choice(labels[~scored], scored.sum())
        feats = np.concatenate([feats[scored], feats[~scored]])
    shuffled = retrieval(prompts[mixed], feats, mixed, batches(mixed, seed, scored))
    out.update({"shuffled_" + k: v for k, v in shuffled.items()})
    out["clips"] = int(scored.sum())
    return out


def parser() -> argparse.ArgumentParser:
    """The command line of python -m spg_motion.testbed.t2m."""
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.testbed.t2m", description=__doc__.split("\n")[0]
    )
    p.add_argument("--data", required=True, metavar="DIR", help="the dataset directory")
    p.add_argument("--out", default=EVALUATOR)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--split-seed", type=int, default=0, help="seed of the take split")
    return p


def main(argv=None):
    p = parser()
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error("--steps must be >= 1, got %d" % a.steps)
    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    src = data.source(a.data, seed=a.split_seed, progress=True, prompts=True)
    ev = train(src, a.steps, a.seed)
    save(a.out, ev)  # the stored (float16) evaluator is the one measured and used
    ev, _ = load(a.out)
    checks = {s: real_retrieval(ev, src, s) for s in ("val", "test", "heldout")}
    for s, c in checks.items():
        print(
            "%-8s %3d real clips: R precision %.3f / %.3f / %.3f, matching %.3f; "
            "prompts shuffled: %.3f / %.3f / %.3f, matching %.3f"
            % ((s, c["clips"]) + tuple(c[k] for k in ("r1", "r2", "r3", "matching")) +
               tuple(c["shuffled_" + k] for k in ("r1", "r2", "r3", "matching")))
        )  # fmt: skip
    minutes = (time.perf_counter() - t0) / 60
    save(
        a.out,
        ev,
        data=src.info,
        steps=a.steps,
        seed=a.seed,
        threads=a.threads,
        real=checks,
        minutes=minutes,
    )
    print("%.1f min; wrote %s" % (minutes, a.out))


if __name__ == "__main__":
    main()
