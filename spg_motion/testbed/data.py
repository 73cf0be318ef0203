"""Where the testbed's clips come from: real motion capture (``--data DIR``) or procedural motion.

``source(data_dir)`` returns a ``Source``: the skeleton, the action names, the model's length
``frames`` (60 at 20 fps, 3 s, as MDM's action-to-motion models), the fixed evaluation clips of
each split, random training windows, the conditions of generated clips and an ``info`` block
for results.json. With ``data_dir`` a directory in the Bandai Namco Research layout
(``spg_motion.testbed.mocap``), the takes are split by take, stratified by content x style,
seeded (``mocap.SPLIT``: 80 / 10 / 10 %), and cut into windows of at most ``frames`` frames:

- **training**: a window of ``frames`` frames at a uniformly random start in every take that is
  longer (the whole take otherwise), drawn afresh for every batch;
- **evaluation** (``splits``, fixed): one window per take, the centred ``frames`` frames (frame
  ``(L - frames) // 2`` on) of a take of ``L > frames`` frames, the whole take otherwise.

Features are those of ``spg_motion.testbed.features``, computed on each whole take; they do not
depend on where a window starts, so a window is a slice. Without ``data_dir`` the source is
``spg_motion.testbed.procedural`` (download-free, for ``--quick`` runs and the tests).

With ``prompts=True`` (the text-to-motion setting) a clip's label is its (content, style) prompt
(``text.prompt``: "walk turn left, elderly"; label ``content * styles + style``, ``actions`` the
prompts), and ``HELDOUT`` (content, style) cells, no two sharing a content or a style
(``heldout_cells``, seeded), are held out: every take of them is a fourth split, ``heldout``, and
train / val / test (and the training windows) hold none of them.

``python -m spg_motion.testbed.data --data DIR`` prints what a directory holds: takes, frames,
seconds, every label with its count, the split sizes, and every file skipped with its reason.
"""

import argparse
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import torch

from spg_motion.testbed import features, mocap, procedural, text
from spg_motion.testbed.features import Skeleton

FRAMES = 60  # the model's length: 3 s at 20 fps
SPLITS = ("train", "val", "test")
HELDOUT = 5  # (content, style) compositions held out of the prompt setting's training


class Clips(NamedTuple):
    """Clips of one split: features float32 [n, frames, F] (zero after each length), labels, lengths [n]."""

    feats: np.ndarray
    labels: np.ndarray
    lengths: np.ndarray


class Source(NamedTuple):
    """A data source: what train.py and evaluate.py need, whatever the data."""

    name: str
    skeleton: Skeleton
    actions: Tuple[str, ...]
    frames: int
    splits: Dict[
        str, Clips
    ]  # the fixed evaluation clips of train, val, test (and heldout)
    windows: "Windows"  # random training windows
    info: dict  # the results' data block (no machine paths)

    def conditions(
        self, split: str, n: int, seed: int
    ) -> Tuple[np.ndarray, np.ndarray]:
        """(labels, lengths) of n generated clips: balanced labels, each with the length of a
        random clip of that label in split (seeded; procedural: lengths drawn as its data's).
        """
        if self.name == "procedural":
            labels = np.arange(n) % len(self.actions)
            return labels, procedural.clip_lengths(n, 10_000 + seed)
        if split not in self.splits:
            raise ValueError(
                "split must be one of %s, got %r" % (sorted(self.splits), split)
            )
        clips = self.splits[split]
        present = np.unique(
            clips.labels
        )  # the prompt setting's splits hold some prompts
        labels = present[np.arange(n) % len(present)]
        rng = np.random.RandomState([seed, 11])
        lengths = np.array(
            [rng.choice(clips.lengths[clips.labels == a]) for a in labels], np.int64
        )
        return labels, lengths


class Windows:
    """Random training windows of at most frames frames, cut from per-take features [L, F]."""

    def __init__(self, takes: Sequence[np.ndarray], labels: Sequence[int], frames: int):
        self.frames = frames
        self.labels = torch.as_tensor(np.asarray(labels, np.int64))
        self.lengths = torch.as_tensor([len(t) for t in takes])
        self.takes = list(takes)

    def __len__(self) -> int:
        return len(self.takes)

    def sample(self, n: int, generator: torch.Generator) -> Clips:
        """n windows: takes uniformly at random, starts uniform in [0, L - frames] (seeded by generator)."""
        idx = torch.randint(0, len(self.takes), (n,), generator=generator)
        return self.cut(idx, generator)

    def cut(self, idx: torch.Tensor, generator: torch.Generator) -> Clips:
        """Windows of the takes idx [n] (long), starts uniform in [0, L - frames] (seeded by generator)."""
        n = len(idx)
        span = (self.lengths[idx] - self.frames + 1).clamp(min=1)
        start = (torch.rand(n, generator=generator) * span).long()
        out = np.zeros((n, self.frames, self.takes[0].shape[1]), np.float32)
        lengths = np.minimum(self.lengths[idx].numpy(), self.frames)
        for k, (i, s, m) in enumerate(zip(idx.tolist(), start.tolist(), lengths)):
            out[k, :m] = self.takes[i][s : s + m]
        return Clips(out, self.labels[idx].numpy(), lengths.astype(np.int64))


def centred_window(length: int, frames: int) -> Tuple[int, int]:
    """(start, length) of the evaluation window of a take of length frames: the centred frames, or all of it."""
    if length <= frames:
        return 0, length
    return (length - frames) // 2, frames


def split(takes: Sequence[mocap.Take], seed: int = 0) -> Dict[str, List[int]]:
    """Take indices of train / val / test: every content x style cell shuffled (seeded) and cut by mocap.SPLIT."""
    cells: Dict[Tuple[int, int], List[int]] = {}
    for i, t in enumerate(takes):
        cells.setdefault((t.content, t.style), []).append(i)
    out: Dict[str, List[int]] = {s: [] for s in SPLITS}
    rng = np.random.RandomState(seed)
    for key in sorted(cells):
        idx = list(rng.permutation(cells[key]))
        n_val = int(round(mocap.SPLIT[1] * len(idx)))
        n_test = int(round(mocap.SPLIT[2] * len(idx)))
        out["val"] += idx[:n_val]
        out["test"] += idx[n_val : n_val + n_test]
        out["train"] += idx[n_val + n_test :]
    return {s: sorted(v) for s, v in out.items()}


def _procedural(frames: int) -> Source:
    skel = procedural.SKELETON
    splits = {s: Clips(*procedural.dataset(s)) for s in SPLITS}
    train = splits["train"]
    takes = [f[:n] for f, n in zip(train.feats, train.lengths)]
    info = dict(
        name="procedural",
        description="spg_motion.testbed.procedural: an 18-joint skeleton, six actions",
        fps=skel.fps,
        frames=frames,
        joints=skel.n_joints,
        actions=list(procedural.ACTIONS),
        splits={
            s: dict(clips=len(c.labels), frames=int(c.lengths.sum()))
            for s, c in splits.items()
        },
    )
    return Source(
        "procedural",
        skel,
        tuple(procedural.ACTIONS),
        frames,
        splits,
        Windows(takes, train.labels, frames),
        info,
    )


def heldout_cells(
    n_contents: int, n_styles: int, k: int = HELDOUT, seed: int = 0
) -> List[Tuple[int, int]]:
    """k (content, style) cells, no two sharing a content or a style (seeded), sorted."""
    if not 1 <= k <= min(n_contents, n_styles):
        raise ValueError(
            "need 1 <= heldout <= min(contents, styles) = %d, got heldout=%d"
            % (min(n_contents, n_styles), k)
        )
    rng = np.random.RandomState([seed, 25])
    contents, styles = rng.permutation(n_contents)[:k], rng.permutation(n_styles)[:k]
    return sorted((int(c), int(s)) for c, s in zip(contents, styles))


def prompt_parts(
    takes: Sequence[mocap.Take], parts: Dict[str, List[int]], held
) -> Dict[str, List[int]]:
    """The prompt setting's take indices: train / val / test without the held cells, and 'heldout':
    every take of the held (content, style) cells, which no training sees."""
    cell = lambda i: (takes[i].content, takes[i].style)  # noqa: E731
    out = {s: [i for i in idx if cell(i) not in held] for s, idx in parts.items()}
    out["heldout"] = sorted(i for i in range(len(takes)) if cell(i) in held)
    return out


def _mocap(
    root: str, frames: int, seed: int, progress: bool, prompts: bool = False
) -> Source:
    ds = mocap.load(root, progress=progress)
    skel = ds.skeleton
    parts = split(ds.takes, seed)
    names = mocap.display_names(ds.contents)
    styles = mocap.display_names(ds.styles)
    if prompts:  # every content and style stays in training: at most min(...) - 1 cells
        k = min(HELDOUT, min(len(ds.contents), len(ds.styles)) - 1)
        held = heldout_cells(len(ds.contents), len(ds.styles), k, seed)
        parts = prompt_parts(ds.takes, parts, set(held))
        label = lambda t: t.content * len(styles) + t.style  # noqa: E731
    else:
        label = lambda t: t.content  # noqa: E731
    feats = [features.encode(t.joints[None], skel)[0] for t in ds.takes]
    splits = {}
    for s, idx in parts.items():
        clips = np.zeros((len(idx), frames, skel.n_features), np.float32)
        lengths = np.zeros(len(idx), np.int64)
        for k, i in enumerate(idx):
            a, m = centred_window(len(feats[i]), frames)
            clips[k, :m], lengths[k] = feats[i][a : a + m], m
        labels = np.array([label(ds.takes[i]) for i in idx], np.int64)
        splits[s] = Clips(clips, labels, lengths)
    train = parts["train"]
    windows = Windows(
        [feats[i] for i in train], [label(ds.takes[i]) for i in train], frames
    )
    info = dict(
        name=mocap.NAME,
        source=mocap.SOURCE,
        license=mocap.LICENSE,
        citation=mocap.CITATION,
        fps=skel.fps,
        source_fps=list(ds.source_fps),
        frames=frames,
        joints=skel.n_joints,
        skeleton=list(skel.names),
        actions=list(names),
        styles=list(styles),
        split_seed=seed,
        split_rule="by take, every content x style cell shuffled and cut %d/%d/%d %%"
        % tuple(round(100 * v) for v in mocap.SPLIT),
        windows="training: a random %d-frame window of each longer take; evaluation: "
        "the centred %d frames of each longer take; shorter takes whole"
        % (frames, frames),
        splits={
            s: dict(
                takes=len(idx),
                frames=int(sum(len(ds.takes[i].joints) for i in idx)),
                window_frames=int(splits[s].lengths.sum()),
            )
            for s, idx in parts.items()
        },
        skipped=len(ds.skipped),
    )
    if not prompts:
        return Source(mocap.NAME, skel, names, frames, splits, windows, info)
    texts = tuple(text.prompt(c, s) for c in names for s in styles)
    info.update(
        setting="prompts",
        prompts=list(texts),
        heldout=[texts[c * len(styles) + s] for c, s in held],
        heldout_rule="%d (content, style) cells, no two sharing a content or a style "
        "(seed %d): every take of them is the heldout split, and no training sees them"
        % (len(held), seed),
    )
    return Source(mocap.NAME, skel, texts, frames, splits, windows, info)


def source(
    data_dir: Optional[str] = None,
    frames: int = FRAMES,
    seed: int = 0,
    progress: bool = False,
    prompts: bool = False,
) -> Source:
    """The mocap source of data_dir (a Bandai Namco Research layout), or the procedural one if None.

    prompts: the text-to-motion setting: labels are (content, style) prompts
    (``text.prompt``, index content * styles + style), and a fourth split 'heldout' holds the
    HELDOUT compositions that the train / val / test splits leave out.
    """
    if data_dir is None:
        if prompts:
            raise ValueError(
                "the prompt setting needs --data DIR (real motion capture)"
            )
        return _procedural(frames)
    return _mocap(data_dir, frames, seed, progress, prompts)


def summary(root: str) -> str:
    """What python -m spg_motion.testbed.data prints for a dataset directory."""
    ds = mocap.load(root, progress=True)
    frames = sum(len(t.joints) for t in ds.takes)
    names = mocap.display_names(ds.contents)
    styles = mocap.display_names(ds.styles)
    lines = [
        "%s: %d takes, %d frames at %g fps (%.1f min; source %s fps), %d joints: %s"
        % (
            root,
            len(ds.takes),
            frames,
            ds.skeleton.fps,
            frames / ds.skeleton.fps / 60,
            "/".join("%g" % f for f in ds.source_fps),
            ds.skeleton.n_joints,
            ", ".join(ds.skeleton.names),
        ),
        "feet %s, hips %s, floor heights %s m"
        % (
            [ds.skeleton.names[j] for j in ds.skeleton.feet],
            [ds.skeleton.names[j] for j in ds.skeleton.hips],
            [round(h, 3) for h in ds.skeleton.floor],
        ),
        "contents (%d):" % len(names),
    ]
    for c, name in enumerate(names):
        takes = [t for t in ds.takes if t.content == c]
        n = sum(len(t.joints) for t in takes)
        lines.append(
            "  %d %-22s %4d takes %6d frames %6.1f s"
            % (c, name, len(takes), n, n / ds.skeleton.fps)
        )
    lines.append(
        "styles (%d): %s"
        % (
            len(styles),
            ", ".join(
                "%s %d" % (s, sum(t.style == k for t in ds.takes))
                for k, s in enumerate(styles)
            ),
        )
    )
    parts = split(ds.takes)
    lines.append(
        "splits (seed 0): "
        + ", ".join("%s %d takes" % (s, len(parts[s])) for s in SPLITS)
    )
    lines.append("skipped %d file(s)%s" % (len(ds.skipped), ":" if ds.skipped else ""))
    lines += ["  %s: %s" % s for s in ds.skipped]
    return "\n".join(lines)


def prompt_summary(root: str) -> str:
    """What python -m spg_motion.testbed.data --prompts prints: prompts, held-out ones, splits."""
    src = source(root, prompts=True)
    held = set(src.info["heldout"])
    lines = ["%d prompts (words: %s)" % (len(src.actions), " ".join(text.vocabulary(src.actions)))]  # fmt: skip
    lines.append("held out of every training split: %s" % "; ".join(sorted(held)))
    lines.append(
        "splits: "
        + ", ".join(
            "%s %d takes (%d prompts)" % (s, len(c.labels), len(set(c.labels.tolist())))
            for s, c in src.splits.items()
        )
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.testbed.data", description=__doc__.split("\n")[0]
    )
    p.add_argument("--data", required=True, help="a dataset directory (data/, cfg/)")
    p.add_argument(
        "--prompts",
        action="store_true",
        help="also the prompt setting's prompts and splits",
    )
    a = p.parse_args(argv)
    try:
        print(summary(a.data))
        if a.prompts:
            print(prompt_summary(a.data))
    except ValueError as e:
        print("error: %s" % e)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
