"""``python -m spg_motion.testbed.evaluate --prompts --data DIR``: the paper's Table 2 rows in the prompt setting, at two model sizes.

The text-to-motion setting of the testbed (``data.source(prompts=True)``): a take's content and
style in words ("walk turn left, elderly"), two denoisers trained on them with an unconditional
mode (``train --prompts --size small|large``) and a T2M-style evaluator (``spg_motion.testbed.t2m``).
Sampling, CFG, SPG (``spg_motion.adapters.mdm.enable_spg``) and ICG / SG (``spg_motion.compare``)
are ``evaluate.sample``'s. For each model size (``--size``), the parts (``--parts``):

- ``main``: Table 2's rows at Table 7's MDM HumanML3D settings (``MAIN``, fixed before any run),
  each over ``--seeds`` seeds; every run samples the test split's prompts (balanced, each clip
  the length of a random test take of its prompt) and the held-out compositions' together, with
  the same seeds, conditions and noise for every row, scored apart (``t2m.all_metrics``; the
  held-out clips' R precision batches are filled with the run's test clips). The ``real`` row is
  as many real training takes of the same prompts against the same test takes;
- ``tune`` (the small model): every method on its grid (``GRID``) on the validation split (its
  own takes as the reference, its own seeds), the lowest FID chosen (as the paper chose), then
  that setting on the test split with the main rows' seeds (a setting that is the main one reuses
  its numbers);
- ``diagnostics``: the paper's Fig. 2 (the mean ``||eps(x_t, c)||`` of the conditional
  prediction at every step of each main row's sampling) and Table 1 (the weak terms alone at the
  second step, t = 48 of 49..0, on the state the unguided sampler reached: SPG's, ICG's, CFG's
  unconditional one, and the conditional prediction itself, decoded and scored as samples).

Each part writes ``OUT/SIZE_PART.json`` (no machine paths; commit, threads and minutes); then
``table.md`` and the figures (``fig_eps.png``, ``motion.gif``, ``motion_strip_1.png`` ...) are made from
every part file present.
"""

import argparse
import glob
import json
import math
import os
import time
from typing import Dict, List, Optional

import numpy as np
import torch
from tqdm import tqdm

import spg_core

from spg_motion import compare
from spg_motion.reproduce import paper
from spg_motion.testbed import data, evaluate, features, t2m
from spg_motion.testbed.model import load, make_diffusion
from spg_motion.testbed.train import PROMPT_CHECKPOINTS, from_model, model_mask

OUT = os.path.join(evaluate.HERE, "results", "prompts")
SIZES = ("small", "large")
PARTS = ("main", "tune", "tuned", "diagnostics")
CFG = evaluate.CFG_SCALE  # MDM's guidance_param 2.5 = the paper's CFG s 1.5
SG20 = evaluate.SG_SHIFT[20]  # delta t = 20 of 1000 steps: 1 of the testbed's 50

# The paper's Table 7, MDM HumanML3D row (fixed before any run).
SPG = dict(method="spg", scale=0.3, kernel=5)
MAIN = {
    "none": ("X (none)", {}),
    "icg": ("ICG (s=1.5)", dict(method="icg", scale=1.5)),
    "sg": ("SG (s=0.7, δt=20)", dict(method="sg", scale=0.7, shift=SG20)),
    "spg": ("SPG (s=0.3, k=5)", dict(SPG)),
    "cfg": ("CFG (s=1.5: w=2.5)", dict(cfg=CFG)),
    "cfg_icg": ("CFG + ICG (s=1.0)", dict(method="icg", scale=1.0, cfg=CFG)),
    "cfg_sg": ("CFG + SG (s=1.0, δt=20)", dict(method="sg", scale=1.0, shift=SG20, cfg=CFG)),
    "cfg_spg": ("CFG + SPG (s=0.3, k=5)", dict(SPG, cfg=CFG)),
}  # fmt: skip
# The paper's Table 2, MDM on HumanML3D (reproduce.paper's transcription, 'gt' as 'real'): FID,
# matching score, R precision (top 3), diversity, multimodality (None: not printed).
PAPER = {
    ("real" if row == "gt" else row): tuple(cols.get(c) for c in paper.T2M)
    for row, cols in paper.PAPER["mdm-humanml3d"].items()
}
PAPER_COLUMNS = ("fid", "matching", "r3", "diversity", "multimodality")
# The paper's Table 1 (MDM, HumanML3D, 5 repetitions): FID, matching score, R precision.
PAPER_WEAK = {"uncond": (3.127, 4.699, 0.552), "icg": (3.791, 4.061, 0.645)}
PAPER_WEAK["spg"] = (3.235, 3.833, 0.677)
PAIRS = [
    ("none", "icg"), ("none", "sg"), ("none", "spg"), ("none", "cfg"),
    ("icg", "spg"), ("sg", "spg"),
    ("cfg", "cfg_icg"), ("cfg", "cfg_sg"), ("cfg", "cfg_spg"),
    ("cfg_icg", "cfg_spg"), ("cfg_sg", "cfg_spg"), ("spg", "cfg_spg"),
]  # fmt: skip
LABELS = (
    "FID", "matching", "R top 1", "R top 2", "R top 3", "diversity", "multimodality",
    "kinematic FID", "foot skating", "speed (m/s)", "accel (m/s^2)",
)  # fmt: skip
COLUMNS = dict(metrics_=t2m.METRICS, labels=LABELS)

# Run sizes per model size: seeds, test clips (the 65 test prompts, 35 of them twice) and
# held-out clips (4 of each of the 5) per run; one size for both models, so that their FIDs
# share the bias of n; sized for the time two shared CPU threads have (the large model's step
# costs ~4x the small one's, and the machine's other work took most of both cores).
RUNS = {"small": (10, 100, 20), "large": (10, 100, 20)}
VAL = (1, 100)  # validation seeds, clips (the small model's tuning)
WEAK_STEP = 48  # Table 1's early step: the second of 49..0


GRID = {  # each method's validation grid (Table 7's point included); small, for two shared threads
    "spg": [dict(SPG, kernel=k, scale=x) for k in (3, 9) for x in (0.1, 0.6)]
    + [dict(SPG), dict(SPG, stop=0.5), dict(SPG, start=0.5)],
    "icg": [dict(method="icg", scale=x) for x in (0.5, 1.5, 2.5)],
    "sg": [dict(method="sg", scale=x, shift=evaluate.SG_SHIFT[d])
           for x, d in ((0.3, 20), (0.7, 20), (1.5, 20), (0.7, 40))],
    "cfg": [dict(cfg=w) for w in (1.5, 2.5, 3.5)],
    "cfg_icg": [dict(method="icg", scale=x, cfg=CFG) for x in (0.5, 1.0, 1.5)],
    "cfg_sg": [dict(method="sg", scale=x, shift=evaluate.SG_SHIFT[d], cfg=CFG)
               for x, d in ((0.3, 20), (1.0, 20), (1.0, 40))],
    "cfg_spg": [dict(SPG, kernel=k, scale=x, cfg=CFG) for k, x in ((3, 0.1), (9, 0.1), (5, 0.6))]
    + [dict(SPG, cfg=CFG), dict(SPG, stop=0.5, cfg=CFG)],
}  # fmt: skip


def spec_name(spec: dict) -> str:
    """evaluate.spec_name, with SPG's start ('cfg1.5' for CFG alone)."""
    name = evaluate.spec_name(spec).replace(" none", "")
    return name + (" from%g" % spec["start"] if spec.get("start", 0.0) else "")


# ---------------------------------------------------------------- sampling and scoring


class Context:
    """One model size: the denoiser, its diffusion, the data, the evaluator and the references."""

    def __init__(self, size: str, checkpoint: str, src: data.Source, ev: t2m.Evaluator):
        self.size, self.checkpoint = size, checkpoint
        self.model, self.mean, self.std, _, self.meta = load(checkpoint)
        self.diffusion, self.src, self.ev = make_diffusion(), src, ev
        skel, train = src.skeleton, src.splits["train"]
        scale = (features.decode(train.feats, skel), train.lengths)
        self.refs = {
            s: t2m.Reference(
                ev, skel, src.actions, features.decode(c.feats, skel), c.lengths, *scale
            )
            for s, c in src.splits.items()
            if s != "train"
        }

    def sample(self, labels, lengths, seed: int, spec: dict) -> np.ndarray:
        """Decoded joints [N, T, J, 3] of one run of spec."""
        return evaluate.sample(
            self.model, self.diffusion, self.src, labels, lengths, seed, spec, self.mean, self.std
        )  # fmt: skip


def conditions(src: data.Source, seed: int, n: int, n_held: int = 0):
    """(labels, lengths, held bool [n + n_held]): n clips of the test prompts, then n_held of the held-out ones."""
    labels, lengths = src.conditions("test", n, seed)
    if n_held:
        hl, hn = src.conditions("heldout", n_held, seed)
        labels, lengths = np.concatenate([labels, hl]), np.concatenate([lengths, hn])
    return labels, lengths, np.arange(len(labels)) >= n


def score(ctx: Context, joints, labels, lengths, held, seed: int) -> Dict[str, dict]:
    """{'test': metrics, 'heldout': metrics} of one run (heldout only if the run has held-out clips)."""
    feats = ctx.ev.embed_motion(joints, lengths)
    test = ~held
    out = {
        "test": t2m.all_metrics(
            ctx.refs["test"], joints[test], lengths[test], labels[test], seed,
            motion_feats=feats[test],
        )
    }  # fmt: skip
    if held.any():
        out["heldout"] = t2m.all_metrics(
            ctx.refs["heldout"], joints, lengths, labels, seed, scored=held,
            motion_feats=feats,
        )  # fmt: skip
    return out


def run(ctx: Context, specs: Dict[str, dict], seeds, n: int, n_held: int, desc: str):
    """{split: {key: {metric: [value per seed]}}}; seeds outermost (every row sees seed s in turn)."""
    out: Dict[str, dict] = {}
    jobs = [(s, k) for s in seeds for k in specs]
    for s, k in tqdm(jobs, desc="%s %s" % (ctx.size, desc), mininterval=10):
        labels, lengths, held = conditions(ctx.src, s, n, n_held)
        joints = ctx.sample(labels, lengths, s, specs[k])
        for split, m in score(ctx, joints, labels, lengths, held, s).items():
            row = out.setdefault(split, {}).setdefault(k, {x: [] for x in t2m.METRICS})
            for x, v in m.items():
                row[x].append(v)
    return out


def real_row(ctx: Context, seeds, n: int) -> dict:
    """The metrics of real training takes of the same prompts as each seed's clips, against the test takes."""
    src, train = ctx.src, ctx.src.splits["train"]
    out = {x: [] for x in t2m.METRICS}
    for s in seeds:
        labels, _, _ = conditions(src, s, n)
        rng = np.random.RandomState([s, 7])
        idx = np.array([rng.choice(np.nonzero(train.labels == l)[0]) for l in labels])
        joints = features.decode(train.feats[idx], src.skeleton)
        m = t2m.all_metrics(ctx.refs["test"], joints, train.lengths[idx], labels, s)
        for x, v in m.items():
            out[x].append(v)
    return out


def validation(ctx: Context, specs: Dict[str, dict], seeds, n: int) -> dict:
    """{key: {metric: [per seed]}} on the validation split (its prompts, its takes as the reference)."""
    out = {k: {x: [] for x in t2m.METRICS} for k in specs}
    jobs = [(s, k) for s in seeds for k in specs]
    for s, k in tqdm(jobs, desc="%s validation" % ctx.size, mininterval=10):
        labels, lengths = ctx.src.conditions("val", n, s)
        joints = ctx.sample(labels, lengths, s, specs[k])
        for x, v in t2m.all_metrics(
            ctx.refs["val"], joints, lengths, labels, s
        ).items():
            out[k][x].append(v)
    return out


# ---------------------------------------------------------------- diagnostics


class EpsNorms(torch.nn.Module):
    """The denoiser, recording at every timestep the first (conditional, at x_t) call's mean
    ||eps(x_t, c)|| per entry: sqrt(mean over real frames and features of eps^2), over the batch.
    """

    def __init__(self, model, diffusion):
        super().__init__()
        self.model, self.norms = model, {}
        self.abar = torch.from_numpy(diffusion.alphas_cumprod)

    def forward(self, x, ts, y):
        out = self.model(x, ts, y)
        t = int(ts[0])
        if t not in self.norms and not y.get("uncond", False):
            a = self.abar[t].float()
            eps = (x - a.sqrt() * out) / (1 - a).sqrt()
            m = y["mask"].to(eps.dtype).expand_as(eps)
            per = ((eps**2 * m).sum((1, 2, 3)) / m.sum((1, 2, 3))).sqrt()
            self.norms[t] = float(per.mean())
        return out


def eps_norms(ctx: Context, seed: int, n: int) -> Dict[str, List[float]]:
    """{main row: [mean ||eps(x_t, c)|| per entry at sampling step 0 .. 49]} of one run of n test clips."""
    out = {}
    labels, lengths, _ = conditions(ctx.src, seed, n)
    for k, (_, spec) in tqdm(MAIN.items(), desc="%s eps norms" % ctx.size):
        rec = EpsNorms(ctx.model, ctx.diffusion)
        evaluate.sample(
            rec, ctx.diffusion, ctx.src, labels, lengths, seed, spec, ctx.mean, ctx.std
        )
        steps = ctx.diffusion.num_timesteps
        out[k] = [rec.norms[steps - 1 - i] for i in range(steps)]
    return out


def weak_terms(ctx: Context, seed: int, n: int) -> Dict[str, np.ndarray]:
    """{term: decoded joints}: the x0 predictions at step WEAK_STEP on the state x_t the unguided
    sampler reached: 'cond' g(x_t, c), 'uncond' g(x_t, 0) (CFG's), 'icg' g(x_t, c~) (ICG's, the
    prompt's encoding replaced by noise), 'spg' g(x~_t, c) (SPG's, k = 5, fresh noise).
    """
    model, diffusion, src = ctx.model, ctx.diffusion, ctx.src
    labels, lengths, _ = conditions(src, seed, n)
    y = evaluate.condition(model, src, labels)
    y["mask"] = model_mask(lengths, src.frames)
    torch.manual_seed(seed)
    x = torch.randn(len(labels), src.skeleton.n_features, 1, src.frames)
    with torch.no_grad():
        for t in range(diffusion.num_timesteps - 1, WEAK_STEP, -1):
            ts = torch.full((len(labels),), t, dtype=torch.long)
            out = diffusion.p_mean_variance(model, x, ts, model_kwargs={"y": y})
            x = out["mean"] + torch.exp(0.5 * out["log_variance"]) * torch.randn_like(x)
        ts = torch.full((len(labels),), WEAK_STEP, dtype=torch.long)
        cond = model(x, ts, y)
        abar = float(diffusion.alphas_cumprod[WEAK_STEP])
        smooth = spg_core.smooth(cond, SPG["kernel"], mask=y["mask"])
        noisy = spg_core.renoise(smooth, abar, torch.randn(cond.shape))
        terms = {
            "cond": cond,
            "uncond": model(x, ts, dict(y, uncond=True)),
            "icg": model(x, ts, compare.icg_condition(model, y)),
            "spg": model(noisy, ts, y),
        }
    return {
        k: features.decode(from_model(v, ctx.mean, ctx.std), src.skeleton)
        for k, v in terms.items()
    }


def weak_table(ctx: Context, seeds, n: int) -> Dict[str, dict]:
    """{term: {metric: [per seed]}}: weak_terms scored as samples on the test split."""
    out: Dict[str, dict] = {}
    for s in tqdm(seeds, desc="%s weak terms" % ctx.size):
        labels, lengths, _ = conditions(ctx.src, s, n)
        for k, joints in weak_terms(ctx, s, n).items():
            m = t2m.all_metrics(ctx.refs["test"], joints, lengths, labels, s)
            row = out.setdefault(k, {x: [] for x in t2m.METRICS})
            for x, v in m.items():
                row[x].append(v)
    return out


# ---------------------------------------------------------------- parts


def part_main(ctx: Context, seeds, n: int, n_held: int) -> dict:
    """The main rows on the test and held-out splits, and the real row."""
    specs = {k: spec for k, (_, spec) in MAIN.items()}
    rows = run(ctx, specs, seeds, n, n_held, "main rows")
    rows["test"]["real"] = real_row(ctx, seeds, n)
    return dict(rows=rows, settings=specs, seeds=list(seeds), n=n, heldout_n=n_held)


def part_tune(ctx: Context, val_seeds, val_n: int) -> dict:
    """GRID on the validation split, and each method's setting with the lowest FID there."""
    flat = {spec_name(p): p for points in GRID.values() for p in points}
    flat["none"] = {}
    val = validation(ctx, flat, val_seeds, val_n)
    mains = {spec_name(spec): k for k, (_, spec) in MAIN.items()}
    tuned = {}
    for key, points in GRID.items():
        fids = [float(np.mean(val[spec_name(p)]["fid"])) for p in points]
        best = points[int(np.argmin(fids))]
        name = spec_name(best)
        tuned[key] = dict(spec=best, name=name, fid=min(fids), main=mains.get(name))
    return dict(
        validation=dict(val, seeds=list(val_seeds), n=val_n),
        grid={k: [spec_name(p) for p in v] for k, v in GRID.items()},
        tuned=tuned,
    )


def part_tuned(ctx: Context, tuned: dict, seeds, n: int, n_held: int) -> dict:
    """The tuned settings (part_tune's) on the test split, those that are not a main setting
    (a main one is that row's run: the same seeds, conditions and noise)."""
    todo = {k + "_tuned": t["spec"] for k, t in tuned.items() if t["main"] is None}
    rows = run(ctx, todo, seeds, n, n_held, "tuned rows") if todo else {}
    return dict(rows=rows, tuned=tuned, seeds=list(seeds), n=n, heldout_n=n_held)


def part_diagnostics(ctx: Context, seeds, n: int) -> dict:
    """Fig. 2 (eps norms of one run of 64 test clips, seed 0) and Table 1 (weak terms, every seed)."""
    return dict(
        eps_norms=eps_norms(ctx, 0, 64),
        eps_clips=64,
        weak=weak_table(ctx, seeds, n),
        weak_step=WEAK_STEP,
        seeds=list(seeds),
        n=n,
    )


def write(path: str, ctx: Context, part: str, result: dict, a, t0: float, commit):
    """One part's results file (no machine paths)."""
    meta = dict(ctx.meta)
    out = dict(
        setting="prompts",
        size=ctx.size,
        part=part,
        checkpoint=os.path.basename(ctx.checkpoint),
        parameters=sum(p.numel() for p in ctx.model.parameters()),
        result=result,
        data=ctx.src.info,
        evaluator=dict(file=os.path.basename(a.evaluator), meta=ctx.ev_meta),
        commit=commit,
        threads=a.threads,
        minutes=(time.perf_counter() - t0) / 60,
        date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        checkpoint_meta=meta,
    )
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, path)


def _merge(chunks: List[dict]) -> dict:
    """One results file from the --seed-range chunks of a part (seeds in order, 0 to N - 1)."""
    chunks = sorted(chunks, key=lambda c: c["result"]["seeds"][0])
    seeds = [x for c in chunks for x in c["result"]["seeds"]]
    if seeds != list(range(len(seeds))):
        raise ValueError("the chunks cover seeds %s, not 0 to N - 1" % seeds)
    out = json.loads(json.dumps(chunks[0]))
    for c in chunks[1:]:
        same = {k: v for k, v in c["result"].items() if k not in ("rows", "seeds")}
        first = {k: v for k, v in out["result"].items() if k not in ("rows", "seeds")}
        if same != first or c["checkpoint_meta"] != out["checkpoint_meta"]:
            raise ValueError("chunks of %s_%s differ in more than their seeds" % (c["size"], c["part"]))  # fmt: skip
        for split, rows in c["result"]["rows"].items():
            for key, row in rows.items():
                for metric, values in row.items():
                    out["result"]["rows"][split][key][metric] += values
    out["result"]["seeds"] = seeds
    out["minutes"] = sum(c["minutes"] for c in chunks)
    out["commit"] = " ".join(sorted({c["commit"] or "none" for c in chunks}))
    out["chunks"] = [dict(seeds=c["result"]["seeds"], minutes=c["minutes"], date=c["date"]) for c in chunks]  # fmt: skip
    return out


def results(out_dir: str, merge: bool = False) -> Dict[str, Dict[str, dict]]:
    """{size: {part: results file}} of the part files in out_dir; a part run in --seed-range
    chunks (SIZE_PART@A-B.json) and not yet merged is merged (merge: and written as SIZE_PART.json).
    """
    found: Dict[str, Dict[str, dict]] = {}
    for size in SIZES:
        for part in PARTS:
            path = os.path.join(out_dir, "%s_%s.json" % (size, part))
            chunks = sorted(
                glob.glob(os.path.join(out_dir, "%s_%s@*.json" % (size, part)))
            )
            if os.path.exists(path):
                with open(path) as f:
                    found.setdefault(size, {})[part] = json.load(f)
            elif chunks:
                res = _merge([json.load(open(c)) for c in chunks])
                found.setdefault(size, {})[part] = res
                if merge:
                    with open(path, "w") as f:
                        json.dump(res, f, indent=1)
    return found


# ---------------------------------------------------------------- tables


def names() -> Dict[str, str]:
    """Row key -> label."""
    out = {"real": "real takes (train, same prompts)"}
    out.update({k: label for k, (label, _) in MAIN.items()})
    return out


def _cell(values, digits: int = 3) -> str:
    m, _ = evaluate.interval(values)
    return "%.*f" % (digits, m)


def beside_paper(found: Dict[str, Dict[str, dict]]) -> str:
    """Table 2's HumanML3D rows beside the measured test rows: each cell 'paper · small · large'."""
    sizes = [s for s in SIZES if "main" in found.get(s, {})]
    heads = ["FID", "matching", "R precision (top 3)", "diversity", "multimodality"]
    lines = [
        "| method | %s |"
        % " | ".join("%s (paper · %s)" % (h, " · ".join(sizes)) for h in heads),
        "|" + " --- |" * (len(heads) + 1),
    ]
    for key, printed in PAPER.items():
        cells = []
        for c, (metric, value) in enumerate(zip(PAPER_COLUMNS, printed)):
            ours = []
            for s in sizes:
                row = found[s]["main"]["result"]["rows"]["test"].get(key)
                ours.append(_cell(row[metric]) if row else "-")
            cells.append(" · ".join(["-" if value is None else "%g" % value] + ours))
        lines.append("| %s | %s |" % (names()[key], " | ".join(cells)))
    return "\n".join(lines)


def size_tables(size: str, parts: Dict[str, dict]) -> List[str]:
    """The markdown blocks of one model size: main rows (test, held-out), paired differences, tuned rows, diagnostics."""
    out, label = [], names()
    main = parts.get("main")
    if main:
        r = main["result"]
        head = "%s model (%d parameters, %s): %d seeds of %d test clips and %d held-out clips" % (
            size, main["parameters"], main["checkpoint"], len(r["seeds"]), r["n"], r["heldout_n"])  # fmt: skip
        test, held = r["rows"]["test"], r["rows"].get("heldout", {})
        out += [
            "### " + head,
            "Test split (%d prompts):" % len(set(main["data"]["prompts"]) - set(main["data"]["heldout"])),
            evaluate.table({k: test[k] for k in ["real"] + list(MAIN)}, label, **COLUMNS),
            "Paired differences, test split:",
            evaluate.paired(test, PAIRS, label, **COLUMNS),
        ]  # fmt: skip
        if held:
            out += [
                "Held-out compositions (%s), never in training:" % ", ".join(main["data"]["heldout"]),
                evaluate.table({k: held[k] for k in MAIN}, label, **COLUMNS),
                "Paired differences, held-out compositions:",
                evaluate.paired(held, PAIRS, label, **COLUMNS),
            ]  # fmt: skip
    tune, tested = parts.get("tune"), parts.get("tuned")
    if tune and tested and main:
        r = tune["result"]
        n_t = len(
            tested["result"]["seeds"]
        )  # the main rows' first n_t seeds are the same runs
        rows = {k: {m: v[:n_t] for m, v in row.items()} for k, row in main["result"]["rows"]["test"].items()}  # fmt: skip
        rows.update(tested["result"]["rows"].get("test", {}))
        tuned_names = dict(label)
        for key, t in r["tuned"].items():
            if t["main"]:  # the main row's run: the same seeds, conditions and noise
                rows[key + "_tuned"] = rows[t["main"]]
            tuned_names[key + "_tuned"] = "%s, tuned: %s (validation FID %.3f)" % (
                label[key], t["name"], t["fid"])  # fmt: skip
        keys = [k + "_tuned" for k in r["tuned"]]
        val = r["validation"]
        out += [
            "Tuned on validation (%d seed(s) of %d clips; `none` there: FID %.3f), on the test split (seeds 0 to %d, paired with the main rows' runs of those seeds):"
            % (
                len(val["seeds"]),
                val["n"],
                float(np.mean(val["none"]["fid"])),
                n_t - 1,
            ),
            evaluate.table({k: rows[k] for k in keys}, tuned_names, **COLUMNS),
            evaluate.paired(
                rows,
                [("none", k) for k in keys]
                + [(k[:-6], k) for k in keys if k != "none_tuned"],
                tuned_names,
                **COLUMNS,
            ),
        ]
    elif tune:  # the validation choice alone (its test rows not run)
        r, val = tune["result"], tune["result"]["validation"]
        lines = ["| method | tuned setting | validation FID | at Table 7's setting |",
                 "| --- | --- | --- | --- |"]  # fmt: skip
        for key, t in r["tuned"].items():
            main_name = spec_name(MAIN[key][1])
            at = float(np.mean(val[main_name]["fid"])) if main_name in val else None
            lines.append("| %s | %s | %.3f | %s |" % (
                label[key], t["name"], t["fid"], "-" if at is None else "%.3f" % at))  # fmt: skip
        out += [
            "Tuned on validation (%d seed(s) of %d clips; `none` there: FID %.3f); the tuned settings' test rows were not run:"
            % (len(val["seeds"]), val["n"], float(np.mean(val["none"]["fid"]))),
            "\n".join(lines),
        ]  # fmt: skip
    diag = parts.get("diagnostics")
    if diag:
        r = diag["result"]
        weak = r["weak"]
        wl = {
            "cond": "conditional prediction g(x_t, c)",
            "uncond": "CFG's weak term g(x_t, ∅)",
            "icg": "ICG's weak term g(x_t, c~)",
            "spg": "SPG's weak term g(x~_t, c), k=5",
        }
        paper = [
            "| weak term | FID | matching | R precision |",
            "| --- | --- | --- | --- |",
        ]
        paper += [
            "| %s | %g | %g | %g |" % ((wl[k],) + v) for k, v in PAPER_WEAK.items()
        ]
        out += [
            "The paper's Table 1 (MDM, HumanML3D, 5 repetitions):",
            "\n".join(paper),
            "Table 1: the weak terms alone at step t=%d (the second of 49..0), %d seeds of %d test clips:"
            % (r["weak_step"], len(r["seeds"]), r["n"]),
            evaluate.table(weak, wl, **COLUMNS),
            evaluate.paired(weak, [("uncond", "spg"), ("icg", "spg"), ("cond", "spg")], wl, **COLUMNS),
        ]  # fmt: skip
        eps = r["eps_norms"]
        lines = ["| method | mean over 50 steps | steps 1-10 | steps 41-50 | vs X (50 steps) |",
                 "| --- | --- | --- | --- | --- |"]  # fmt: skip
        base = np.mean(eps["none"])
        for k, v in eps.items():
            lines.append("| %s | %.4f | %.4f | %.4f | %+.2f%% |" % (
                label[k], np.mean(v), np.mean(v[:10]), np.mean(v[-10:]), 100 * (np.mean(v) / base - 1)))  # fmt: skip
        out += [
            "Fig. 2: mean ||eps(x_t, c)|| per entry along each row's sampling (seed 0, %d test clips):"
            % r["eps_clips"],
            "\n".join(lines),
        ]
    return out


def evaluator_block(found) -> str:
    """The evaluator's R precision and matching score on the real takes, own prompts vs shuffled."""
    for parts in found.values():
        for res in parts.values():
            real = res["result"].get("evaluator_real")
            if real:
                lines = ["| real takes | clips | R top 1 | R top 2 | R top 3 | matching | shuffled: R top 1 | R top 3 | matching |",
                         "| --- |" + " --- |" * 8]  # fmt: skip
                for split, c in real.items():
                    lines.append("| %s | %d | %.3f | %.3f | %.3f | %.3f | %.3f | %.3f | %.3f |" % (
                        split, c["clips"], c["r1"], c["r2"], c["r3"], c["matching"],
                        c["shuffled_r1"], c["shuffled_r3"], c["shuffled_matching"]))  # fmt: skip
                return "\n".join(lines)
    return ""


def render(out_dir: str) -> str:
    """table.md from every part file in out_dir."""
    found = results(out_dir)
    blocks = ["# The prompt setting: Table 2's rows at two model sizes",
              "The evaluator (%s) on the real takes, with their own prompts and with the prompts shuffled:" % os.path.basename(t2m.EVALUATOR),
              evaluator_block(found),
              "The paper's Table 2 (MDM, HumanML3D) beside the measured test rows (means; intervals below):",
              beside_paper(found)]  # fmt: skip
    for size in SIZES:
        if size in found:
            blocks += size_tables(size, found[size])
    for size, parts in found.items():
        for part, res in parts.items():
            blocks.append(
                "`%s_%s.json`: commit %s, %d threads, %.1f min, %s"
                % (
                    size,
                    part,
                    res["commit"],
                    res["threads"],
                    res["minutes"],
                    res["date"],
                )
            )
    text = "\n\n".join(b for b in blocks if b) + "\n"
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write(text)
    return text


# ---------------------------------------------------------------- figures

PICTURE = ("real", "none", "spg", "cfg", "cfg_spg")  # the panels of every prompt
# two test prompts and a held-out composition (its real take from the heldout split)
PICTURE_PROMPTS = (
    "run, active",
    "raise up both hands, feminine",
    "walk turn left, elderly",
)


def eps_figure(found, path: str) -> None:
    """Fig. 2: the mean ||eps(x_t, c)|| per entry at every sampling step, one panel per model size,
    and below each its ratio to X's."""
    plt = evaluate._pyplot()
    sizes = [s for s in SIZES if "diagnostics" in found.get(s, {})]
    if not sizes:
        return
    fig, axes = plt.subplots(
        2, len(sizes), figsize=(6.5 * len(sizes), 7.5), squeeze=False
    )
    label = names()
    for c, size in enumerate(sizes):
        eps = found[size]["diagnostics"]["result"]["eps_norms"]
        steps = np.arange(1, len(eps["none"]) + 1)
        for i, (k, v) in enumerate(eps.items()):
            style = "-" if "spg" in k else "--"
            axes[0, c].plot(steps, v, style, color="C%d" % i, label=label[k], lw=1.6)
            axes[1, c].plot(
                steps, np.divide(v, eps["none"]), style, color="C%d" % i, lw=1.6
            )
        axes[0, c].set_title("%s model: ||eps(x_t, c)|| per entry" % size, fontsize=12)
        axes[1, c].set_title("ratio to X (none)", fontsize=11)
        for ax in axes[:, c]:
            ax.set_xlabel("sampling step (1 = pure noise)", fontsize=10)
            ax.grid(alpha=0.3)
        axes[0, c].legend(fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def picture_clips(ctx: Context, seed: int = 0) -> Dict[str, Dict[str, np.ndarray]]:
    """{prompt: {panel: joints [T, J, 3]}}: the first test (or held-out) take of each PICTURE_PROMPTS prompt and
    samples of that prompt and length, every row from the same seed (the same noise)."""
    src, out = ctx.src, {}
    for p in PICTURE_PROMPTS:
        label = src.actions.index(p)
        test = src.splits["heldout" if p in src.info["heldout"] else "test"]
        i = int(np.nonzero(test.labels == label)[0][0])
        n = int(test.lengths[i])
        clips = {"real": features.decode(test.feats[i : i + 1], src.skeleton)[0, :n]}
        for key in PICTURE[1:]:
            clips[key] = ctx.sample([label], [n], seed, MAIN[key][1])[0, :n]
        out[p] = clips
    return out


def pictures(
    prompts_clips, skel, gif_path: str, strip_path: str, size: str, heldout=()
) -> None:
    """motion.gif (a row per prompt, a panel per PICTURE row, 10 fps) and a strip per prompt
    (strip_path % 1, 2, ...: a row per PICTURE row, 5 frames)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    plt = evaluate._pyplot()
    label = dict(names(), real="real take")
    screens = {p: {k: evaluate._project(v, v[:, 0]) for k, v in c.items()} for p, c in prompts_clips.items()}  # fmt: skip
    top = (
        max(float(s[..., 1].max()) for c in screens.values() for s in c.values()) + 0.1
    )
    prompts_, keys = list(prompts_clips), list(PICTURE)
    frames = max(len(v) for c in prompts_clips.values() for v in c.values())

    def draw(ax, p, k, f):
        f = min(f, len(screens[p][k]) - 1)
        evaluate.draw_pose(
            ax, screens[p][k][f], prompts_clips[p][k][f, 0], top, skel, lw=2.5
        )

    fig, axes = plt.subplots(len(prompts_), len(keys), figsize=(2.4 * len(keys), 2.9 * len(prompts_)), squeeze=False)  # fmt: skip

    def update(f):
        for r, p in enumerate(prompts_):
            for c, k in enumerate(keys):
                ax = axes[r, c]
                ax.clear()
                draw(ax, p, k, 2 * f)
                ax.set_title(
                    ("'%s'\n" % p if c == 0 else "\n") + label[k].split(" (")[0],
                    fontsize=11,
                )
        fig.suptitle("%s model, %.1f s" % (size, 2 * f / skel.fps), fontsize=12)
        return []

    anim = FuncAnimation(fig, update, frames=(frames + 1) // 2)
    anim.save(gif_path, writer=PillowWriter(fps=int(skel.fps) // 2), dpi=70)
    plt.close(fig)

    cols = 5
    for g, p in enumerate(prompts_):
        fig, axes = plt.subplots(len(keys), cols, figsize=(1.75 * cols, 1.95 * len(keys)), squeeze=False)  # fmt: skip
        for r, k in enumerate(keys):
            n = len(prompts_clips[p][k])
            for c in range(cols):
                f = int(round(c * (n - 1) / (cols - 1)))
                draw(axes[r, c], p, k, f)
                axes[r, c].set_title("%.1f s" % (f / skel.fps), fontsize=10)
            axes[r, 0].text(-0.9, top, label[k].split(" (")[0], fontsize=12, va="top")
        held = " (a held-out composition)" if p in heldout else ""
        fig.suptitle("'%s'%s, %s model: the same seed and noise in every row" % (p, held, size), fontsize=12)  # fmt: skip
        fig.tight_layout()
        fig.savefig(strip_path % (g + 1), dpi=90)
        plt.close(fig)


# ---------------------------------------------------------------- main


def parser() -> argparse.ArgumentParser:
    """The command line of python -m spg_motion.testbed.evaluate --prompts."""
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.testbed.evaluate --prompts",
        description=__doc__.split("\n")[0],
    )
    p.add_argument("--data", required=True, metavar="DIR", help="the dataset directory")
    p.add_argument("--size", choices=SIZES + ("both",), default="both")
    p.add_argument(
        "--parts",
        default=",".join(PARTS),
        help="comma-separated among %s (tune and tuned: the small model only)"
        % (PARTS,),
    )
    p.add_argument("--seeds", type=int, default=None, help="test repetitions (10)")
    p.add_argument("-n", type=int, default=None, help="test clips per run (RUNS)")
    p.add_argument("--heldout-n", type=int, default=None, help="held-out clips per run")
    p.add_argument("--val-seeds", type=int, default=VAL[0])
    p.add_argument("--val-n", type=int, default=VAL[1])
    p.add_argument("--checkpoint-small", default=PROMPT_CHECKPOINTS["small"])
    p.add_argument("--checkpoint-large", default=PROMPT_CHECKPOINTS["large"])
    p.add_argument("--evaluator", default=t2m.EVALUATOR)
    p.add_argument("--out", default=OUT)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-figures", action="store_true")
    p.add_argument(
        "--seed-range",
        default=None,
        metavar="A:B",
        help="only test seeds A to B - 1 of main and tuned (a chunk: SIZE_PART@A-B.json, merged by --render)",
    )
    p.add_argument(
        "--render",
        action="store_true",
        help="only merge the chunks and make table.md and the figures, from the part files",
    )
    return p


def main(argv=None):
    p = parser()
    a = p.parse_args(argv)
    if a.seed_range:
        try:
            a.seed_range = tuple(int(v) for v in a.seed_range.split(":"))
            assert len(a.seed_range) == 2 and 0 <= a.seed_range[0] < a.seed_range[1]
        except (ValueError, AssertionError):
            p.error("--seed-range must be A:B with 0 <= A < B, got %r" % a.seed_range)
    parts = [x for x in a.parts.split(",") if x]
    bad = [x for x in parts if x not in PARTS]
    if bad:
        p.error("--parts: unknown part(s) %s; choose among %s" % (bad, PARTS))
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    commit = evaluate._commit()
    ev, ev_meta = t2m.load(a.evaluator)
    src = data.source(a.data, seed=ev_meta["data"].get("split_seed", 0), progress=True, prompts=True)  # fmt: skip
    if src.info != ev_meta["data"]:
        p.error("--data %s is not the data the evaluator was trained on" % a.data)
    sizes = list(SIZES) if a.size == "both" else [a.size]
    checkpoints = {"small": a.checkpoint_small, "large": a.checkpoint_large}
    contexts = {}
    for size in sizes:
        ctx = Context(size, checkpoints[size], src, ev)
        if ctx.meta.get("data") != src.info:
            p.error("%s was not trained on --data %s" % (checkpoints[size], a.data))
        ctx.ev_meta = ev_meta
        contexts[size] = ctx
        if a.render:
            continue
        seeds_n, n, n_held = RUNS[size]
        seeds = list(range(a.seeds or seeds_n))
        if a.seed_range:
            seeds = seeds[a.seed_range[0] : a.seed_range[1]]
        n, n_held = a.n or n, n_held if a.heldout_n is None else a.heldout_n
        for part in parts:
            if part in ("tune", "tuned") and size != "small":
                continue  # tuning: the small model only (the time two shared threads have)
            t0 = time.perf_counter()
            if part == "main":
                result = part_main(ctx, seeds, n, n_held)
                result["evaluator_real"] = {s: t2m.real_retrieval(ev, src, s) for s in ("val", "test", "heldout")}  # fmt: skip
            elif part == "tune":
                val_seeds = list(range(100, 100 + a.val_seeds))
                result = part_tune(ctx, val_seeds, a.val_n)
            elif part == "tuned":
                path = os.path.join(a.out, "%s_tune.json" % size)
                if not os.path.exists(
                    path
                ):  # only this file: other parts may be chunks in progress
                    p.error("--parts tuned needs %s_tune.json in %s (run --parts tune)" % (size, a.out))  # fmt: skip
                with open(path) as f:
                    tune = json.load(f)
                result = part_tuned(ctx, tune["result"]["tuned"], seeds, n, n_held)
            else:
                result = part_diagnostics(ctx, seeds, n)
            chunk = "@%d-%d" % (seeds[0], seeds[-1] + 1) if a.seed_range and part in ("main", "tuned") else ""  # fmt: skip
            write(os.path.join(a.out, "%s_%s%s.json" % (size, part, chunk)), ctx, part, result, a, t0, commit)  # fmt: skip
    if a.seed_range or (not a.render and set(parts) != set(PARTS)):
        return None  # a chunk or some parts: merged and rendered by --render
    results(a.out, merge=True)
    text = render(a.out)
    print(text)
    if not a.no_figures:
        found = results(a.out)
        eps_figure(found, os.path.join(a.out, "fig_eps.png"))
        size = "large" if "large" in contexts else sizes[0]
        pictures(
            picture_clips(contexts[size]),
            src.skeleton,
            os.path.join(a.out, "motion.gif"),
            os.path.join(a.out, "motion_strip_%d.png"),
            size,
            heldout=src.info["heldout"],
        )
    return results(a.out)
