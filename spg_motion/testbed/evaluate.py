"""``python -m spg_motion.testbed.evaluate --data DIR``: SPG beside the paper's comparison methods (ICG, SG, SAG's noise, both axes), with and without CFG.

The checkpoint says what data it was trained on; ``--data DIR`` gives that dataset (the
procedural motion needs none). Sampling is ``spg_motion.verify.minidiffusion``'s guided-diffusion
DDPM loop (50 steps) with ``y['mask']`` (clips of up to 3 s, padded), CFG as MDM's wrapper (two calls), SPG and its
deterministic-noise variant switched on by ``spg_motion.adapters.mdm.enable_spg`` (the code users run), and
the other methods (``spg_motion.compare``) wrapped around the (CFG) model. Every method sees the
same seeds, labels (balanced), lengths and noise; each row is the mean over seeds with a 95%
t-interval, and paired differences use the shared seeds. The main table uses the paper's Table 7
MDM action-to-motion settings, fixed before any run; the ``_tuned`` rows take each guidance
method's setting (without CFG) with the lowest FID on the validation split (its own clips and
seeds), then run it on the test split. Writes ``results.json``, ``table.md``, ``fig_sweep.png`` (the paper's Fig. 3:
SPG against its deterministic-noise variant), ``fig_trajectory.png`` (its Fig. 4) and
``motion.gif`` / ``motion_strip.png`` (one action from one seed: the real take, none, SPG, ICG and
SG side by side) to ``--out``.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time
from typing import Dict, List, Optional

import numpy as np
import torch
from tqdm import tqdm

from spg_motion.adapters.mdm import disable_spg, enable_spg
from spg_motion import compare
from spg_motion.testbed import data, features, metrics, text
from spg_motion.testbed.model import load, make_diffusion
from spg_motion.testbed.train import CHECKPOINT, from_model, model_mask
from spg_motion.verify.minidiffusion import CFG

HERE = os.path.dirname(os.path.abspath(__file__))
METRICS = (
    "fid",
    "fid_kinematic",
    "diversity",
    "multimodality",
    "accuracy",
    "skating",
    "speed",
    "accel",
)
LABELS = (
    "FID",
    "kinematic FID",
    "diversity",
    "multimodality",
    "accuracy",
    "foot skating",
    "speed (m/s)",
    "accel (m/s^2)",
)
THREE_DIGITS = ("accuracy", "skating", "r1", "r2", "r3", "matching")  # digits shown
CFG_SCALE = 2.5  # MDM's (the paper's 1.5)
# SG's delta t = 40 of a 1000-step model: the cosine schedule is a function of t / T, so 40 of
# 1000 steps is the same noise-level shift as 2 of the testbed's 50.
SG_SHIFT = {20: 1, 40: 2, 80: 4}

# Run sizes of the default evaluation (sized for 30 minutes on 2 threads).
SEEDS, CLIPS, VAL_SEEDS, VAL_CLIPS = 10, 60, 1, 60

# The paper's Table 7, MDM action-to-motion row (fixed before any testbed run).
SPG = dict(scale=0.2, kernel=3)
MAIN = {
    "none": ("none", {}),
    "spg": ("SPG (s=0.2, k=3)", dict(SPG, method="spg")),
    "spg_posterior_noise": (
        "SPG, SAG's deterministic noise",
        dict(SPG, method="spg_posterior_noise"),
    ),
    "spg_both_axes": (
        "SPG smoothed over time and features",
        dict(SPG, method="spg_both_axes"),
    ),
    "icg": ("ICG (s=0.5)", dict(method="icg", scale=0.5)),
    "sg": ("SG (s=0.3, δt=40)", dict(method="sg", scale=0.3, shift=SG_SHIFT[40])),
    "cfg": ("CFG (w=2.5)", dict(cfg=CFG_SCALE)),
    "cfg_spg": ("CFG + SPG", dict(SPG, method="spg", cfg=CFG_SCALE)),
    "cfg_icg": ("CFG + ICG", dict(method="icg", scale=0.5, cfg=CFG_SCALE)),
    "cfg_sg": (
        "CFG + SG",
        dict(method="sg", scale=0.3, shift=SG_SHIFT[40], cfg=CFG_SCALE),
    ),
    "spg_first_half": (
        "SPG, first 50% of steps",
        dict(SPG, method="spg", stop=0.5),
    ),
}
PAIRS = [  # (baseline, method) of the paired-difference table
    ("none", "spg"),
    ("none", "spg_posterior_noise"),
    ("none", "spg_both_axes"),
    ("none", "icg"),
    ("none", "sg"),
    ("none", "spg_first_half"),
    ("spg", "spg_posterior_noise"),
    ("spg", "spg_both_axes"),
    ("spg", "icg"),
    ("spg", "sg"),
    ("cfg", "cfg_spg"),
    ("cfg", "cfg_icg"),
    ("cfg", "cfg_sg"),
]
SCALES = (0.1, 0.2, 0.5)  # of the three SPG variants (the paper's 0.2 in the middle)
KERNELS = (3, 9)
STOPS = (0.5, 1.0)  # SPG's stop fraction (SPG only)


def grids(quick: bool = False) -> Dict[str, List[dict]]:
    """The validation grid of each tuned method, without CFG (33 points)."""
    scales, kernels = ((0.2, 0.5), (3,)) if quick else (SCALES, KERNELS)
    spg = [dict(kernel=k, scale=s) for k in kernels for s in scales]
    stop = lambda g, v: dict(g, stop=v) if v != 1.0 else g  # noqa: E731
    return {
        "spg": [stop(dict(g, method="spg"), v) for v in STOPS for g in spg],
        "spg_posterior_noise": [dict(g, method="spg_posterior_noise") for g in spg],
        "spg_both_axes": [dict(g, method="spg_both_axes") for g in spg],
        "icg": [
            dict(method="icg", scale=s) for s in ((0.5,) if quick else (0.25, 0.5, 1.0))
        ],
        "sg": [
            dict(method="sg", scale=s, shift=d)
            for d in ((2,) if quick else (1, 2))
            for s in ((0.3,) if quick else (0.1, 0.3, 1.0))
        ],
    }


# ---------------------------------------------------------------- sampling


class Guided(torch.nn.Module):
    """model(x, ts, y) -> x0 followed by a spg_motion.compare method (the testbed does not respace: ts is t)."""

    def __init__(self, model, diffusion, spec: dict, n_classes: int):
        super().__init__()
        if spec.get("method") not in ("icg", "sg", "spg_both_axes"):
            raise ValueError(
                "method must be spg, spg_posterior_noise (the adapter), icg, sg or "
                "spg_both_axes; got method=%r" % (spec.get("method"),)
            )
        self.model, self.spec, self.n_classes = model, spec, n_classes
        self.num_timesteps = diffusion.num_timesteps
        self.abar = torch.from_numpy(diffusion.alphas_cumprod)

    def forward(self, x, ts, y):
        m, s = self.model, self.spec
        x0 = m(x, ts, y)
        if s["method"] == "icg" and compare.find(m, "cond_mode") == "text":
            # MDM's text ICG: the prompt's encoding replaced by noise of its scale
            weak = lambda y_: m(x, ts, y_)  # noqa: E731
            other = lambda: compare.icg_condition(m, y)  # noqa: E731
            return compare.icg(weak, x0, s["scale"], other)
        if s["method"] == "icg":
            weak = lambda c: m(x, ts, dict(y, action=c))  # noqa: E731
            labels = lambda: compare.random_labels(
                self.n_classes, y["action"]
            )  # noqa: E731
            return compare.icg(weak, x0, s["scale"], labels)
        if s["method"] == "sg":
            weak = lambda u: m(x, u, y)  # noqa: E731
            return compare.sg(weak, x0, ts, s["scale"], s["shift"], self.num_timesteps)
        abar = self.abar[ts].float().view(-1, 1, 1, 1)
        return compare.spg_both_axes(
            lambda v: m(v, ts, y), x0, abar, s["scale"], s["kernel"], mask=y["mask"]
        )


def condition(model, src, labels) -> dict:
    """y's condition of clips with these labels: {'action': [N]}, or for a text model (cond_mode
    'text') the prompts' word ids and their encoding {'text': [N, W], 'text_embed': [N, E]}.
    """
    if compare.find(model, "cond_mode") != "text":
        return {"action": torch.as_tensor(labels)}
    vocab = compare.find(model, "config")["vocab"]
    tokens = text.tokenize([src.actions[int(l)] for l in labels], vocab)
    with torch.no_grad():
        return {
            "text": tokens,
            "text_embed": compare.find(model, "encode_text")(tokens),
        }


def sample(model, diffusion, src, labels, lengths, seed: int, spec: dict, mean, std):
    """Decoded joints [N, T, J, 3] of one DDPM run of spec (method, scale, kernel, shift, cfg, start, stop)."""
    method = spec.get("method")
    net = CFG(model) if spec.get("cfg") else model
    if method in ("spg", "spg_posterior_noise"):
        noise = "posterior" if method == "spg_posterior_noise" else "fresh"
        enable_spg(
            diffusion,
            spec["scale"],
            spec["kernel"],
            start=spec.get("start", 0.0),
            stop=spec.get("stop", 1.0),
            noise=noise,
        )
    elif method is not None:
        net = Guided(net, diffusion, spec, len(src.actions))
    n = len(labels)
    y = condition(model, src, labels)
    y.update(
        scale=torch.full((n,), float(spec.get("cfg", 0.0))),
        mask=model_mask(lengths, src.frames),
    )
    shape = (n, src.skeleton.n_features, 1, src.frames)
    torch.manual_seed(seed)
    try:
        with torch.no_grad():
            x = diffusion.p_sample_loop(net, shape, model_kwargs={"y": y})
    finally:
        disable_spg(diffusion)
    return features.decode(from_model(x, mean, std), src.skeleton)


def run(specs: Dict[str, dict], seeds, n, ctx, split: str, ref, desc):
    """{key: {metric: [value per seed]}}; seeds outermost, so every method sees seed s in turn.

    ctx = (model, diffusion, source, mean, std); conditions (labels, lengths) from split.
    """
    model, diffusion, src, mean, std = ctx
    out = {k: {m: [] for m in METRICS} for k in specs}
    jobs = [(s, k) for s in seeds for k in specs]
    for s, k in tqdm(jobs, desc=desc, mininterval=5):
        labels, lengths = src.conditions(split, n, s)
        joints = sample(model, diffusion, src, labels, lengths, s, specs[k], mean, std)
        for m, v in metrics.all_metrics(ref, joints, lengths, labels).items():
            out[k][m].append(v)
    return out


def real_row(src, ref, seeds, n):
    """The metrics of n real training clips per seed against ref: the floor a perfect model would reach."""
    feats, labels, lengths = src.splits["train"]
    out = {m: [] for m in METRICS}
    for s in seeds:
        idx = np.random.RandomState(1000 + s).choice(len(feats), n, replace=False)
        j = features.decode(feats[idx], src.skeleton)
        for m, v in metrics.all_metrics(ref, j, lengths[idx], labels[idx]).items():
            out[m].append(v)
    return out


def tune(val: Dict[str, dict], grid: Dict[str, List[dict]]) -> Dict[str, dict]:
    """{method: {'spec', 'fid'}}: the grid point with the lowest mean validation FID."""
    best = {}
    for key, points in grid.items():
        fids = [float(np.mean(val[spec_name(p)]["fid"])) for p in points]
        i = int(np.argmin(fids))
        best[key] = dict(spec=points[i], fid=fids[i])
    return best


def spec_name(spec: dict) -> str:
    """A readable, unique name of a spec: 'spg k3 s0.2', 'sg d2 s0.3', 'cfg2.5 icg s0.5'."""
    parts = ["cfg%g" % spec["cfg"]] if spec.get("cfg") else []
    parts.append(spec.get("method", "none"))
    if "kernel" in spec:
        parts.append("k%d" % spec["kernel"])
    if "shift" in spec:
        parts.append("d%d" % spec["shift"])
    if "scale" in spec:
        parts.append("s%g" % spec["scale"])
    if spec.get("stop", 1.0) != 1.0:
        parts.append("to%g" % spec["stop"])
    return " ".join(parts)


# ---------------------------------------------------------------- tables


def interval(values: List[float]):
    """(mean, 95% half-width) over seeds (half-width nan for one seed)."""
    v = np.asarray(values, np.float64)
    if len(v) < 2:
        return float(v.mean()), float("nan")
    t = T975.get(len(v), 1.96)
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(len(v)))


# t_{0.975, n-1} for n = 2..10 seeds
T975 = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776, 6: 2.571, 7: 2.447, 8: 2.365}
T975.update({9: 2.306, 10: 2.262, 11: 2.228, 12: 2.201, 13: 2.179, 14: 2.160})
T975.update(
    {15: 2.145, 16: 2.131, 17: 2.120, 18: 2.110, 19: 2.101, 20: 2.093, 21: 2.086}
)


def _markdown(
    first: str,
    rows: Dict[str, dict],
    signed: bool = False,
    metrics_: tuple = METRICS,
    labels: tuple = LABELS,
) -> str:
    """Markdown table: one row per name, mean +- 95% half-width of each metric's per-seed values
    (metrics_: their keys, labels: the column heads)."""
    lines = ["| %s | %s |" % (first, " | ".join(labels))]
    lines.append("|" + " --- |" * (len(labels) + 1))
    for name, r in rows.items():
        cells = []
        for k in metrics_:
            m, h = interval(r[k])
            digits = 3 if k in THREE_DIGITS else 2
            cell = ("%+.*f" if signed else "%.*f") % (digits, m)
            cells.append(cell + ("" if math.isnan(h) else " ± %.*f" % (digits, h)))
        lines.append("| %s | %s |" % (name, " | ".join(cells)))
    return "\n".join(lines)


def table(
    rows: Dict[str, dict], names: Optional[Dict[str, str]] = None, **columns
) -> str:
    """Markdown table: one row per method (names: key -> label; columns: _markdown's metrics_, labels)."""
    names = names or {}
    return _markdown("method", {names.get(k, k): v for k, v in rows.items()}, **columns)


def paired(
    rows: Dict[str, dict], pairs, names: Optional[Dict[str, str]] = None, **columns
) -> str:
    """Markdown table of per-seed differences b - a for each (a, b) of row keys."""
    names = names or {}
    keys = columns.get("metrics_", METRICS)
    diffs = {
        "%s − %s"
        % (names.get(b, b), names.get(a, a)): {
            k: np.subtract(rows[b][k], rows[a][k]).tolist() for k in keys
        }
        for a, b in pairs
        if a in rows and b in rows
    }
    return _markdown("difference (same seeds and noise)", diffs, signed=True, **columns)


# ---------------------------------------------------------------- figures


def _pyplot():
    """matplotlib.pyplot on the Agg backend (imported only for figures)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trajectory_figure(
    model, diffusion, src, mean, std, path, scale, kernel, step_frac=0.5, action=0
):
    """Fig. 4 idea: the left foot's height over time at one step: prediction, smoothed, weak, guided."""
    import spg_core

    plt = _pyplot()
    calls = []

    def recorder(x, ts, y=None):
        out = model(x, ts, y)
        calls.append(out)
        return out

    labels, lengths = [action], [src.frames]
    spec = dict(method="spg", scale=scale, kernel=kernel)
    sample(recorder, diffusion, src, labels, lengths, 0, spec, mean, std)
    i = int(step_frac * diffusion.num_timesteps)  # sampling step i (0 = pure noise)
    x0_hat, weak = calls[2 * i], calls[2 * i + 1]
    parts = {
        "prediction x0_hat": x0_hat,
        "smoothed (k=%d)" % kernel: spg_core.smooth(x0_hat, kernel),
        "weak prediction D(renoise(smoothed))": weak,
        "guided x0_hat + %.2g (x0_hat - weak)"
        % scale: spg_core.guide(x0_hat, weak, scale),
    }
    skel = src.skeleton
    j = skel.feet[0]
    joint = skel.names[j]
    fig, ax = plt.subplots(figsize=(8, 4))
    frames = np.arange(src.frames) / skel.fps
    for (name, x), style in zip(parts.items(), ("-", ":", "--", "-")):
        h = features.decode(from_model(x, mean, std), skel)[0, :, j, 1]
        ax.plot(
            frames, h, style, label=name, lw=2 if name.startswith("guided") else 1.5
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("%s height (m)" % joint)
    ax.set_title(
        "'%s', sampling step %d of %d (t=%d)"
        % (
            src.actions[action],
            i + 1,
            diffusion.num_timesteps,
            diffusion.num_timesteps - 1 - i,
        )
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_figure(val: Dict[str, dict], grid: Dict[str, List[dict]], base: dict, path):
    """Fig. 3: validation FID, kinematic FID (log scales) and acceleration against scale, per kernel:
    SPG solid, SAG's deterministic noise dashed, smoothed over both axes dotted (scale 0 = none).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    styles = {"spg": "-", "spg_posterior_noise": "--", "spg_both_axes": ":"}
    names = {
        "spg": "SPG",
        "spg_posterior_noise": "deterministic noise",
        "spg_both_axes": "both axes",
    }
    kernels = sorted({p["kernel"] for p in grid["spg"]})
    colors = dict(zip(kernels, ("C0", "C1", "C2", "C3", "C4")))
    for ax, k, label in zip(
        axes,
        ("fid", "fid_kinematic", "accel"),
        ("FID", "kinematic FID", "acceleration (m/s^2)"),
    ):
        for method, style in styles.items():
            for kern in kernels:
                pts = [
                    p
                    for p in grid[method]
                    if p["kernel"] == kern and p.get("stop", 1.0) == 1.0
                ]
                xs = [0.0] + [p["scale"] for p in pts]
                ys = [np.mean(base[k])] + [np.mean(val[spec_name(p)][k]) for p in pts]
                ax.plot(
                    xs,
                    ys,
                    style,
                    marker="o",
                    ms=3,
                    color=colors[kern],
                    label="%s, k=%d" % (names[method], kern),
                )
        ax.set_xlabel("scale s")
        ax.set_ylabel(label)
        if k.startswith("fid"):  # both axes' FID is 10-100x SPG's
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6, ncol=1)
    fig.suptitle("validation split, no CFG", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------- the motion picture

PICTURE = (
    "real",
    "none",
    "spg",
    "icg",
    "sg",
)  # the GIF's panels (keys of MAIN, and a real take)


def _project(joints: np.ndarray, root: np.ndarray) -> np.ndarray:
    """[T, J, 3] -> screen [T, J, 2]: an oblique view (45 degrees from the front), following root [T, 3] along the ground."""
    rel = joints - root[:, None] * np.array([1.0, 0.0, 1.0])
    a = np.radians(45.0)
    return np.stack(
        [rel[..., 0] * np.cos(a) - rel[..., 2] * np.sin(a), rel[..., 1]], -1
    )


def motion_clips(model, diffusion, src, mean, std, action: int = 0, seed: int = 0):
    """{panel: joints [T, J, 3]} of PICTURE: the first test clip of action, and samples of that
    action and length with the main table's settings, all from one seed (the same noise).
    """
    test = src.splits["test"]
    i = int(np.nonzero(test.labels == action)[0][0])
    n = int(test.lengths[i])
    out = {"real": features.decode(test.feats[i : i + 1], src.skeleton)[0, :n]}
    for key in PICTURE[1:]:
        spec = MAIN[key][1]
        j = sample(model, diffusion, src, [action], [n], seed, spec, mean, std)
        out[key] = j[0, :n]
    return out


def draw_pose(ax, xy: np.ndarray, root: np.ndarray, top: float, skel, lw: float = 2):
    """One stick figure: screen joints xy [J, 2] (_project), ground marks around root [3] (world)."""
    left = {j for j, n in enumerate(skel.names) if features._side(n) == "l"}
    for g in np.arange(
        -3, 3.01, 0.5
    ):  # ground marks at fixed world x, z: they show speed and skating
        for h in np.arange(-3, 3.01, 0.5):
            rel = np.array([g - (root[0] % 0.5), 0.0, h - (root[2] % 0.5)])
            sx = rel[0] * np.cos(np.radians(45)) - rel[2] * np.sin(np.radians(45))
            if abs(sx) < 0.9:
                ax.plot(sx, -0.02 + 0.02 * rel[2], ".", color="0.8", ms=2)
    for j, p in enumerate(skel.parents):
        if p >= 0:
            color = "C3" if j in left else "C0"
            ax.plot(xy[[p, j], 0], xy[[p, j], 1], "-", color=color, lw=lw)
    ax.set_xlim(-0.9, 0.9)
    ax.set_ylim(-0.1, top)
    ax.set_aspect("equal")
    ax.axis("off")


def motion_picture(clips: Dict[str, np.ndarray], src, gif_path: str, strip_path: str):
    """A stick-figure GIF of the clips side by side (20 fps) and a still strip of 6 frames each."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    plt = _pyplot()
    skel = src.skeleton
    names = {"real": "real take"}
    names.update({k: MAIN[k][0] for k in PICTURE[1:]})
    screens = {k: _project(v, v[:, 0]) for k, v in clips.items()}
    roots = {k: v[:, 0] for k, v in clips.items()}
    top = max(float(v[..., 1].max()) for v in screens.values()) + 0.1

    def draw(ax, key, f):
        xy = screens[key][min(f, len(screens[key]) - 1)]
        r = roots[key][min(f, len(roots[key]) - 1)]
        draw_pose(ax, xy, r, top, skel)

    keys = list(clips)
    frames = max(len(v) for v in clips.values())
    fig, axes = plt.subplots(1, len(keys), figsize=(2.0 * len(keys), 2.4))

    def update(f):
        for ax, key in zip(axes, keys):
            ax.clear()
            draw(ax, key, f)
            ax.set_title(names[key], fontsize=7)
        return []

    anim = FuncAnimation(fig, update, frames=frames)
    anim.save(gif_path, writer=PillowWriter(fps=int(skel.fps)), dpi=55)
    plt.close(fig)

    cols = 6
    fig, axes = plt.subplots(len(keys), cols, figsize=(1.3 * cols, 1.6 * len(keys)))
    for r, key in enumerate(keys):
        n = len(clips[key])
        for c in range(cols):
            f = int(round(c * (n - 1) / (cols - 1)))
            draw(axes[r, c], key, f)
            if r == 0:
                axes[r, c].set_title("%.1f s" % (f / skel.fps), fontsize=7)
        axes[r, 0].text(-0.9, top, names[key], fontsize=7, va="top")
    fig.tight_layout()
    fig.savefig(strip_path, dpi=80)
    plt.close(fig)


# ---------------------------------------------------------------- main


class _Parser(argparse.ArgumentParser):
    """argparse, handing a command line with --prompts to the prompt setting's parser."""

    def parse_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        if "--prompts" not in args:
            return super().parse_args(args, namespace)
        from spg_motion.testbed import prompts

        a = prompts.parser().parse_args([x for x in args if x != "--prompts"])
        a.prompts = True
        return a


def parser() -> argparse.ArgumentParser:
    """The command line of python -m spg_motion.testbed.evaluate (--prompts: prompts.parser's)."""
    p = _Parser(
        prog="python -m spg_motion.testbed.evaluate", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="DIR",
        help="the dataset directory the checkpoint was trained on (none: procedural motion)",
    )
    p.add_argument("--checkpoint", default=CHECKPOINT)
    p.add_argument("--out", default=os.path.join(HERE, "results"))
    p.add_argument(
        "--seeds", type=int, default=SEEDS, help="repetitions of the test tables"
    )
    p.add_argument(
        "-n", type=int, default=CLIPS, help="clips per run (balanced labels)"
    )
    p.add_argument("--val-seeds", type=int, default=VAL_SEEDS)
    p.add_argument(
        "--val-n", type=int, default=VAL_CLIPS, help="clips per validation run"
    )
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="a tiny run, for the tests")
    p.add_argument(
        "--prompts",
        action="store_true",
        help="the prompt setting (Table 2's rows, two model sizes): see --prompts --help",
    )
    p.add_argument("--no-figures", action="store_true")
    return p


def _git(*args: str) -> Optional[str]:
    """stdout of git args in this checkout (None outside one)."""
    try:
        p = subprocess.run(
            ["git"] + list(args),
            cwd=HERE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            universal_newlines=True,
        )
    except OSError:
        return None
    return p.stdout.strip() if p.returncode == 0 else None


def _commit() -> Optional[str]:
    """The project's git commit, '+dirty' if tracked files differ from it (None outside a checkout)."""
    head = _git("rev-parse", "HEAD")
    if not head:
        return None
    return head + (
        "+dirty" if _git("status", "--porcelain", "--untracked-files=no") else ""
    )


def load_source(checkpoint_meta: dict, data_dir: Optional[str]) -> data.Source:
    """The source the checkpoint was trained on (ValueError if data_dir is not that dataset)."""
    trained = checkpoint_meta.get("data", {"name": "procedural"})
    if (data_dir is None) != (trained["name"] == "procedural"):
        raise ValueError(
            "the checkpoint was trained on %s; %s"
            % (
                trained["name"],
                (
                    "pass --data DIR with that dataset"
                    if data_dir is None
                    else "--data %s is not it" % data_dir
                ),
            )
        )
    src = data.source(data_dir, seed=trained.get("split_seed", 0), progress=True)
    mine = {k: src.info.get(k) for k in ("name", "splits", "frames", "joints")}
    theirs = {k: trained.get(k) for k in mine}
    if trained["name"] != "procedural" and mine != theirs:
        raise ValueError(
            "--data %s differs from the data the checkpoint was trained on: %s vs %s"
            % (data_dir, mine, theirs)
        )
    return src


def main(argv: Optional[List[str]] = None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--prompts" in argv:  # the text-to-motion setting: its own command line
        from spg_motion.testbed import prompts

        return prompts.main([x for x in argv if x != "--prompts"])
    p = parser()
    a = p.parse_args(argv)
    if a.quick:
        a.seeds, a.n, a.val_seeds, a.val_n = 2, 12, 1, 12
    if a.seeds < 1 or a.n < 6 or a.val_seeds < 1 or a.val_n < 6:
        p.error(
            "need --seeds >= 1, -n >= 6, --val-seeds >= 1, --val-n >= 6; got %d, %d, %d, %d"
            % (a.seeds, a.n, a.val_seeds, a.val_n)
        )
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    t0, commit = time.perf_counter(), _commit()  # before this run writes its outputs
    model, mean, std, evaluator, meta = load(a.checkpoint)
    try:
        src = load_source(meta, a.data)
    except ValueError as e:
        p.error(str(e))
    diffusion = make_diffusion()
    skel, train = src.skeleton, src.splits["train"]
    scale = (features.decode(train.feats, skel), train.lengths)
    refs = {
        name: metrics.Reference(
            evaluator, skel, features.decode(c.feats, skel), c.lengths, *scale
        )
        for name, c in ((s, src.splits[s]) for s in ("val", "test"))
    }
    ctx = (model, diffusion, src, mean, std)
    seeds = list(range(a.seeds))
    val_seeds = list(range(100, 100 + a.val_seeds))

    # 1. validation: each method's grid, without CFG (the CFG + X rows keep the paper's settings)
    grid = grids(a.quick)
    flat = {spec_name(p): p for points in grid.values() for p in points}
    flat["none"] = {}
    val_rows = run(flat, val_seeds, a.val_n, ctx, "val", refs["val"], "validation")
    best = tune(val_rows, grid)

    # 2. test: the main table (Table 7 settings), then each method at its tuned setting
    rows = {"real": real_row(src, refs["test"], seeds, a.n)}
    specs = {k: spec for k, (_, spec) in MAIN.items()}
    rows.update(run(specs, seeds, a.n, ctx, "test", refs["test"], "test"))
    tuned = {k + "_tuned": b["spec"] for k, b in best.items()}
    same = {
        spec_name(spec): k for k, spec in specs.items()
    }  # a main row already ran it
    todo = {k: v for k, v in tuned.items() if spec_name(v) not in same}
    rows.update(run(todo, seeds, a.n, ctx, "test", refs["test"], "test, tuned"))
    for k, v in tuned.items():
        if k not in todo:  # same spec, seeds, labels and lengths: the same numbers
            rows[k] = {m: list(x) for m, x in rows[same[spec_name(v)]].items()}

    names = {"real": "real clips (train, n=%d)" % a.n}
    names.update({k: label for k, (label, _) in MAIN.items()})
    names.update(
        {
            k + "_tuned": "%s (tuned: %s)" % (names[k], spec_name(b["spec"]))
            for k, b in best.items()
        }
    )
    main_keys = ["real"] + list(MAIN)
    text = "\n\n".join(
        [
            table({k: rows[k] for k in main_keys}, names),
            paired(rows, PAIRS, names),
            "Tuned on the validation split (lowest FID), run on the test split:",
            table({k: rows[k] for k in tuned}, names),
            paired(
                rows,
                [(k, k + "_tuned") for k in best]
                + [("none", k + "_tuned") for k in best]
                + [("spg_tuned", k + "_tuned") for k in best if k != "spg"],
                names,
            ),
        ]
    )
    minutes = (time.perf_counter() - t0) / 60
    header = (
        "%s: %d clips per run, test seeds %s, validation seeds %s (%d clips), 50 DDPM steps, "
        "checkpoint %s; %.1f min on %d threads"
        % (
            src.name,
            a.n,
            "0-%d" % (a.seeds - 1) if a.seeds > 1 else seeds,
            val_seeds,
            a.val_n,
            os.path.basename(a.checkpoint),
            minutes,
            a.threads,
        )
    )
    print(header + "\n\n" + text)
    with open(os.path.join(a.out, "table.md"), "w") as f:
        f.write(header + "\n\n" + text + "\n")
    args = dict(vars(a), checkpoint=os.path.basename(a.checkpoint), out=None, data=None)
    with open(os.path.join(a.out, "results.json"), "w") as f:
        json.dump(
            dict(
                data=src.info,
                rows=rows,
                names=names,
                main_settings={k: spec for k, (_, spec) in MAIN.items()},
                tuned={k: dict(b, name=spec_name(b["spec"])) for k, b in best.items()},
                validation=dict(val_rows, seeds=val_seeds, n=a.val_n),
                args=args,
                commit=commit,
                threads=a.threads,
                minutes=minutes,
                date=time.strftime("%Y-%m-%d"),
                checkpoint_meta=meta,
            ),
            f,
            indent=1,
        )
    if not a.no_figures:
        trajectory_figure(
            model,
            diffusion,
            src,
            mean,
            std,
            os.path.join(a.out, "fig_trajectory.png"),
            SPG["scale"],
            SPG["kernel"],
        )
        sweep_figure(
            val_rows, grid, val_rows["none"], os.path.join(a.out, "fig_sweep.png")
        )
        motion_picture(
            motion_clips(model, diffusion, src, mean, std),
            src,
            os.path.join(a.out, "motion.gif"),
            os.path.join(a.out, "motion_strip.png"),
        )
    return rows, best


if __name__ == "__main__":
    main()
