"""``python -m testbed.evaluate``: none / SPG / CFG / CFG+SPG and a kernel x scale sweep on the testbed.

Sampling is ``verify.minidiffusion``'s guided-diffusion DDPM loop (50 steps), with CFG as
MDM's wrapper (two calls) and SPG switched on by ``adapters.mdm.enable_spg``: the code users
run. Every method sees the same seeds, labels (balanced) and noise. Metrics are those of
``testbed.metrics`` against the held-out real clips; each row is the mean over seeds with a
95% t-interval. Writes ``results.json``, ``table.md``, ``fig_trajectory.png`` (the paper's
Fig. 4 idea) and ``fig_sweep.png`` (its Fig. 3 idea) to ``--out``.
"""

import argparse
import json
import math
import os
import time
from typing import Dict, List, Optional

import numpy as np
import torch
from tqdm import tqdm

import spg_core
from adapters.mdm import disable_spg, enable_spg
from testbed import data, metrics
from testbed.model import load, make_diffusion
from testbed.train import CHECKPOINT, from_model
from verify.minidiffusion import CFG

HERE = os.path.dirname(os.path.abspath(__file__))
METRICS = ("fid", "diversity", "accuracy", "skating", "speed", "accel")
# t_{0.975, n-1} for n = 2..10 seeds
T975 = {
    2: 12.706,
    3: 4.303,
    4: 3.182,
    5: 2.776,
    6: 2.571,
    7: 2.447,
    8: 2.365,
    9: 2.306,
    10: 2.262,
}


def interval(values: List[float]):
    """(mean, 95% half-width) over seeds (half-width nan for one seed)."""
    v = np.asarray(values, np.float64)
    if len(v) < 2:
        return float(v.mean()), float("nan")
    t = T975.get(len(v), 1.96)
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(len(v)))


def sample(
    model, diffusion, labels, seed, cfg=0.0, spg=(0.0, 5), stop=1.0, mean=None, std=None
):
    """Decoded joints [N, T, J, 3] of one DDPM run: CFG scale cfg (0 = off), SPG (scale, kernel) up to stop."""
    enable_spg(diffusion, spg[0], spg[1], stop=stop)  # replaces any earlier SPG state
    n = len(labels)
    y = {"action": torch.as_tensor(labels), "scale": torch.full((n,), float(cfg))}
    torch.manual_seed(seed)
    with torch.no_grad():
        x = diffusion.p_sample_loop(
            CFG(model) if cfg else model,
            (n, data.N_FEATURES, 1, data.FRAMES),
            model_kwargs={"y": y},
        )
    disable_spg(diffusion)
    return data.decode(from_model(x, mean, std))


def run(
    methods: Dict[str, dict],
    seeds: List[int],
    n: int,
    model,
    diffusion,
    evaluator,
    real,
    mean,
    std,
    desc: str,
) -> Dict[str, dict]:
    """{method: {metric: [value per seed]}}; seeds outermost, so every method sees seed s in turn."""
    labels = np.arange(n) % len(data.ACTIONS)
    out = {m: {k: [] for k in METRICS} for m in methods}
    jobs = [(s, m) for s in seeds for m in methods]
    for s, m in tqdm(jobs, desc=desc, mininterval=5):
        joints = sample(model, diffusion, labels, s, mean=mean, std=std, **methods[m])
        for k, v in metrics.all_metrics(evaluator, joints, labels, real).items():
            out[m][k].append(v)
    return out


def real_row(train_feats, train_labels, evaluator, real, seeds, n):
    """The metrics of n real training clips per seed: the floor a perfect model would reach."""
    out = {k: [] for k in METRICS}
    for s in seeds:
        idx = np.random.RandomState(1000 + s).choice(len(train_feats), n, replace=False)
        j = data.decode(train_feats[idx])
        for k, v in metrics.all_metrics(evaluator, j, train_labels[idx], real).items():
            out[k].append(v)
    return out


LABELS = (
    "FID",
    "diversity",
    "accuracy",
    "foot skating",
    "speed (m/s)",
    "accel (m/s^2)",
)


def _markdown(first: str, rows: Dict[str, dict], signed: bool = False) -> str:
    """Markdown table: one row per name, mean +- 95% half-width of each metric's per-seed values."""
    lines = ["| %s | %s |" % (first, " | ".join(LABELS)), "|" + " --- |" * 7]
    for name, r in rows.items():
        cells = []
        for k in METRICS:
            m, h = interval(r[k])
            digits = 3 if k in ("accuracy", "skating") else 2
            cell = ("%+.*f" if signed else "%.*f") % (digits, m)
            cells.append(cell + ("" if math.isnan(h) else " ± %.*f" % (digits, h)))
        lines.append("| %s | %s |" % (name, " | ".join(cells)))
    return "\n".join(lines)


def table(rows: Dict[str, dict]) -> str:
    """Markdown table: one row per method."""
    return _markdown("method", rows)


def paired(rows: Dict[str, dict], pairs) -> str:
    """Markdown table of per-seed differences b - a for each (a, b) of method names."""
    diffs = {
        "%s − %s"
        % (b, a): {k: np.subtract(rows[b][k], rows[a][k]).tolist() for k in METRICS}
        for a, b in pairs
    }
    return _markdown("difference (same seeds and noise)", diffs, signed=True)


def _pyplot():
    """matplotlib.pyplot on the Agg backend (imported only for figures)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trajectory_figure(
    model,
    diffusion,
    mean,
    std,
    path,
    scale,
    kernel,
    step_frac=0.5,
    action="walk",
    joint="l_ankle",
):
    """Fig. 4 idea: one joint's height over time at one step: prediction, smoothed, weak, guided."""
    plt = _pyplot()
    calls = []

    def recorder(x, ts, y=None):
        out = model(x, ts, y)
        calls.append(out)
        return out

    label = data.ACTIONS.index(action)
    sample(recorder, diffusion, [label], 0, spg=(scale, kernel), mean=mean, std=std)
    i = int(
        step_frac * diffusion.num_timesteps
    )  # sampling step i (0 = first, pure noise)
    x0_hat, weak = calls[2 * i], calls[2 * i + 1]
    parts = {
        "prediction x0_hat": x0_hat,
        "smoothed (k=%d)" % kernel: spg_core.smooth(x0_hat, kernel),
        "weak prediction D(renoise(smoothed))": weak,
        "guided x0_hat + %.2g (x0_hat - weak)"
        % scale: spg_core.guide(x0_hat, weak, scale),
    }
    j = data.JOINTS.index(joint)
    fig, ax = plt.subplots(figsize=(8, 4))
    frames = np.arange(data.FRAMES) / data.FPS
    for (name, x), style in zip(parts.items(), ("-", ":", "--", "-")):
        h = data.decode(from_model(x, mean, std))[0, :, j, 1]
        ax.plot(
            frames, h, style, label=name, lw=2 if name.startswith("guided") else 1.5
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("%s height (m)" % joint)
    ax.set_title(
        "'%s', sampling step %d of %d (t=%d)"
        % (action, i + 1, diffusion.num_timesteps, diffusion.num_timesteps - 1 - i)
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_figure(
    sweep: Dict[str, dict],
    kernels,
    scales,
    base: dict,
    path: str,
    real: Optional[dict] = None,
):
    """Fig. 3 idea: FID and acceleration against SPG scale, one line per kernel (scale 0 = none)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, k, label in zip(
        axes,
        ("fid", "accuracy", "accel"),
        ("FID", "action accuracy", "acceleration (m/s^2)"),
    ):
        for kern in kernels:
            ys = [interval(base[k])[0]] + [
                interval(sweep["k%d s%g" % (kern, s)][k])[0] for s in scales
            ]
            ax.plot([0.0] + list(scales), ys, "o-", label="k=%d" % kern)
        if real:
            ax.axhline(
                interval(real[k])[0], color="k", ls=":", lw=1, label="real clips"
            )
        ax.set_xlabel("SPG scale s")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Optional[List[str]] = None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default=CHECKPOINT)
    p.add_argument("--out", default=os.path.join(HERE, "results"))
    p.add_argument("--seeds", type=int, default=5, help="seeds of the main table")
    p.add_argument("--sweep-seeds", type=int, default=2)
    p.add_argument("--sweep-n", type=int, default=90, help="clips per sweep run")
    p.add_argument("-n", type=int, default=180, help="clips per run (balanced labels)")
    p.add_argument("--cfg", type=float, default=2.5)
    p.add_argument("--spg_scale", type=float, default=None)
    p.add_argument("--spg_kernel", type=int, default=None)
    p.add_argument("--spg_preset", default="mdm-a2m")
    p.add_argument(
        "--spg_stop",
        type=float,
        default=0.5,
        help="the interval row guides steps [0, stop)",
    )
    p.add_argument("--kernels", type=int, nargs="+", default=[3, 7, 15])
    p.add_argument("--scales", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.4])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-figures", action="store_true")
    a = p.parse_args(argv)
    scale, kernel = spg_core.resolve(a.spg_preset, a.spg_scale, a.spg_kernel)
    spg_core.check(scale, kernel, 0.0, a.spg_stop, prefix="--spg_")
    for s in a.scales:
        spg_core.check_scale(s, "--scales")
    for k in a.kernels:
        spg_core.check_kernel(k, "--kernels")
    if a.seeds < 1 or a.n < 2 or a.sweep_seeds < 0 or a.sweep_n < 2:
        p.error(
            "need --seeds >= 1, -n >= 2, --sweep-seeds >= 0, --sweep-n >= 2; got %d, %d, %d, %d"
            % (a.seeds, a.n, a.sweep_seeds, a.sweep_n)
        )
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    model, mean, std, evaluator, meta = load(a.checkpoint)
    diffusion = make_diffusion()
    train_feats, train_labels = data.dataset("train")
    test_feats, _ = data.dataset("test")
    real, _ = metrics.embed(evaluator, data.decode(test_feats))
    ctx = (model, diffusion, evaluator, real, mean, std)

    spg = dict(spg=(scale, kernel))
    methods = {
        "none": {},
        "SPG (s=%g, k=%d)" % (scale, kernel): spg,
        "SPG, first %g%% of steps"
        % (100 * a.spg_stop): dict(spg=(scale, kernel), stop=a.spg_stop),
        "CFG (w=%g)" % a.cfg: dict(cfg=a.cfg),
        "CFG + SPG": dict(cfg=a.cfg, **spg),
    }
    seeds = list(range(a.seeds))
    real_name = "real clips (train, n=%d)" % a.n
    rows = {
        real_name: real_row(
            train_feats,
            train_labels,
            evaluator,
            real,
            seeds,
            a.n,
        )
    }
    rows.update(run(methods, seeds, a.n, *ctx, desc="main table"))
    sweep, base = {}, {}
    if a.sweep_seeds:
        grid = {"none": {}}
        grid.update(
            {"k%d s%g" % (k, s): dict(spg=(s, k)) for k in a.kernels for s in a.scales}
        )
        sweep = run(
            grid, list(range(a.sweep_seeds)), a.sweep_n, *ctx, desc="k x s sweep"
        )
        base = sweep.pop("none")
    names = list(methods)
    text = (
        table(rows)
        + "\n\n"
        + paired(
            rows, [(names[0], names[1]), (names[0], names[2]), (names[3], names[4])]
        )
    )
    if sweep:
        text += "\n\nSweep (no CFG; %d clips per run, seeds %s):\n\n" % (
            a.sweep_n,
            list(range(a.sweep_seeds)),
        )
        text += table(dict({"none": base}, **{"SPG " + k: v for k, v in sweep.items()}))
    minutes = (time.perf_counter() - t0) / 60
    header = (
        "%d clips per run, seeds %s, 50 DDPM steps, checkpoint %s; %.1f min on %d threads"
        % (a.n, seeds, os.path.basename(a.checkpoint), minutes, a.threads)
    )
    print(header + "\n\n" + text)
    with open(os.path.join(a.out, "table.md"), "w") as f:
        f.write(header + "\n\n" + text + "\n")
    with open(os.path.join(a.out, "results.json"), "w") as f:
        json.dump(
            dict(
                rows=rows,
                sweep=dict(sweep, none=base),
                args=vars(a),
                checkpoint_meta=meta,
            ),
            f,
            indent=1,
        )
    if not a.no_figures:
        trajectory_figure(
            model,
            diffusion,
            mean,
            std,
            os.path.join(a.out, "fig_trajectory.png"),
            scale if scale else 0.5,
            kernel,
        )
        if sweep:
            sweep_figure(
                sweep,
                a.kernels,
                a.scales,
                base,
                os.path.join(a.out, "fig_sweep.png"),
                rows[real_name],
            )
    return rows, sweep


if __name__ == "__main__":
    main()
