"""``python -m spg_motion.testbed.train --data DIR``: fit the evaluator and the denoiser on real motion capture, seeded.

``--prompts`` trains the text-to-motion setting instead: the denoiser conditioned on the take's
content and style in words (``spg_motion.testbed.text``) through a small text encoder trained
with it, 10% of the prompts dropped (MDM's unconditional mode, so CFG applies), on the training
takes without the held-out compositions; its evaluator is ``spg_motion.testbed.t2m``'s, trained on
its own (``python -m spg_motion.testbed.t2m``). ``--size small|large`` picks the width (small:
today's model; large: more than 4x its parameters).

The data come from ``spg_motion.testbed.data.source`` (``--data DIR``: a Bandai Namco Research
dataset directory; without it, the procedural motion). The action recogniser (the evaluator) is
fitted first on the training takes, a fresh random window of each per epoch. The denoiser learns x0
from x_t (MSE on the real frames, MDM's masked objective) at uniform timesteps of the 50-step
cosine schedule, on normalised features ``[B, F, 1, T]`` of random training windows of up to 3 s
(``y['mask']``), with 10% action dropout so that CFG works; ``--vel`` and ``--fc`` add MDM's
geometric losses on the decoded joints (joint velocities, feet in ground contact; off by default,
see docs/testbed.md). A fixed number of steps (not a time budget) keeps the result reproducible:
the same data, seed and thread count give the same checkpoint bit for bit. Writes one checkpoint
(denoiser, feature statistics, evaluator, and what data it was trained on).

Training resumes: every ``--save-every`` steps the whole state (weights, their average, the
optimiser, the learning-rate schedule, both random generators, the step) goes to ``--state``
(default: the checkpoint's path + ``.state``); ``--resume`` continues from it, and the
checkpoint it writes is bit for bit the one an uninterrupted run writes (same thread count).
"""

import argparse
import os
import time

import numpy as np
import torch
from tqdm import tqdm

import spg_core

from spg_motion.testbed import data, features, metrics, text
from spg_motion.testbed.model import Denoiser, make_diffusion, save

HERE = os.path.dirname(os.path.abspath(__file__))
CHECKPOINT = os.path.join(HERE, "checkpoint.pt")
# The prompt setting's two model sizes: (width, layers, feed-forward); heads 4, text encoder 64 wide.
SIZES = {"small": (128, 3, 256), "large": (256, 3, 768)}
PROMPT_CHECKPOINTS = {
    "small": os.path.join(HERE, "prompts_small_516k.pt"),
    "large": os.path.join(HERE, "prompts_large_2242k.pt"),
}
# What a resumed run must share with the run it continues (argument names).
RUN_KEYS = (
    "data_name", "prompts", "steps", "batch", "lr", "ema", "d", "layers", "ff",
    "vel", "fc", "seed", "evaluator_epochs", "split_seed",
)  # fmt: skip


def to_model(feats: np.ndarray, mean: np.ndarray, std: np.ndarray, lengths=None):
    """Features [N, T, F] -> normalised model layout [N, F, 1, T] (padding frames, if lengths, zero)."""
    x = (feats - mean) / std
    if lengths is not None:
        x = x * features.frame_mask(lengths, feats.shape[1])[..., None]
    return torch.as_tensor(x, dtype=torch.float32).permute(0, 2, 1)[:, :, None]


def from_model(x: torch.Tensor, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Model layout [N, F, 1, T] -> features [N, T, F] (denormalised, float32 numpy)."""
    return x[:, :, 0].permute(0, 2, 1).detach().cpu().numpy() * std + mean


def model_mask(lengths, frames: int) -> torch.Tensor:
    """y['mask'] of clips with these lengths: bool [N, 1, 1, frames], True on real frames."""
    return torch.as_tensor(features.frame_mask(lengths, frames))[:, None, None, :]


def masked_mse(out: torch.Tensor, x0: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the real frames (MDM's masked_l2): out, x0 [B, F, 1, T], mask [B, 1, 1, T]."""
    m = mask.to(out.dtype)
    return ((out - x0) ** 2 * m).sum() / (m.sum() * out.shape[1])


def loss_fn(out, x0, mask, geo=None) -> torch.Tensor:
    """The x0 MSE on real frames, plus MDM's geometric losses on the decoded joints
    (geo = (mean, std, vel, fc, skeleton)): vel times the MSE of joint velocities (m/s) and fc
    times the squared velocity of feet in ground contact (the ground truth's contact labels).
    """
    loss = masked_mse(out, x0, mask)
    if geo is not None and (geo[2] or geo[3]):
        mean, std, vel, fc, skel = geo
        feats = lambda v: v[:, :, 0].permute(0, 2, 1) * std + mean  # noqa: E731
        f_gt = feats(x0)
        v_out = torch.diff(features.decode_torch(feats(out), skel), dim=1) * skel.fps
        v_gt = torch.diff(features.decode_torch(f_gt, skel), dim=1) * skel.fps
        step = (mask[:, 0, 0, 1:] & mask[:, 0, 0, :-1]).to(out.dtype)  # [B, T-1]
        err = ((v_out - v_gt) ** 2).sum(-1).mean(-1)
        loss = loss + vel * (err * step).sum() / step.sum()
        contact = f_gt[:, :-1, -len(skel.feet) :] * step[..., None]  # [B, T-1, 4]
        slide = (v_out[:, :, list(skel.feet)] ** 2).sum(-1)
        loss = loss + fc * (slide * contact).sum() / contact.sum().clamp(min=1.0)
    return loss


def heldout_loss(
    model, diffusion, x: torch.Tensor, cond: dict, mask: torch.Tensor, seed: int = 0
) -> float:
    """x0 MSE on the real frames of x [N, F, 1, T] at fixed random timesteps and noise (to compare
    runs); cond: the condition part of y ({'action': [N]} or {'text': [N, W]})."""
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, diffusion.num_timesteps, (len(x),), generator=g)
    noise = torch.randn(x.shape, generator=g)
    abar = torch.from_numpy(diffusion.alphas_cumprod).float()[t].view(-1, 1, 1, 1)
    y = dict(cond, mask=mask)
    with torch.no_grad():
        out = model(spg_core.renoise(x, abar, noise), t, y)
    return float(masked_mse(out, x, mask))


def parser() -> argparse.ArgumentParser:
    """The command line of python -m spg_motion.testbed.train."""
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.testbed.train", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="DIR",
        help="a Bandai Namco Research dataset directory (data/, cfg/); default: procedural motion",
    )
    p.add_argument(
        "--prompts",
        action="store_true",
        help="the text-to-motion setting: prompts of content and style (needs --data)",
    )
    p.add_argument(
        "--size",
        choices=sorted(SIZES),
        default="small",
        help="width, layers and feed-forward of %s (explicit flags win)" % SIZES,
    )
    p.add_argument("--out", default=None, help="the checkpoint (default: shipped path)")
    p.add_argument("--steps", type=int, default=None, help="12000; 4000 with --prompts")
    p.add_argument("--batch", type=int, default=None, help="64; 32 with --prompts")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--ema", type=float, default=0.995, help="weight EMA decay (0 = off)"
    )
    p.add_argument("--d", type=int, default=None, help="transformer width")
    p.add_argument("--layers", type=int, default=None)
    p.add_argument("--ff", type=int, default=None, help="feed-forward width")
    p.add_argument(
        "--vel", type=float, default=0.0, help="MDM's joint velocity loss weight"
    )
    p.add_argument(
        "--fc", type=float, default=0.0, help="MDM's foot contact loss weight"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--evaluator-epochs", type=int, default=30)
    p.add_argument("--split-seed", type=int, default=0, help="seed of the take split")
    p.add_argument("--state", default=None, help="the training state (OUT.state)")
    p.add_argument("--save-every", type=int, default=500, help="steps between states")
    p.add_argument(
        "--resume", action="store_true", help="continue from --state if it exists"
    )
    p.add_argument(
        "--stop-at",
        type=int,
        default=None,
        metavar="STEP",
        help="save the state after STEP steps and stop (an interruption, for tests)",
    )
    return p


def evaluator_windows(src: data.Source, seed: int):
    """resample(epoch) for metrics.train_evaluator: a fresh random window of every training take, decoded."""

    def resample(epoch: int):
        g = torch.Generator().manual_seed(1000 * seed + epoch)
        w = src.windows.sample(len(src.windows), g)
        return features.decode(w.feats, src.skeleton), w.labels, w.lengths

    return resample


def settle(p: argparse.ArgumentParser, a: argparse.Namespace) -> argparse.Namespace:
    """Fill the defaults that depend on --size, --prompts and --out; p.error on bad values."""
    if a.prompts and a.data is None:
        p.error(
            "--prompts needs --data DIR (the prompt setting is real motion capture)"
        )
    d, layers, ff = SIZES[a.size]
    a.d, a.layers, a.ff = a.d or d, a.layers or layers, a.ff or ff
    if a.batch is None:
        a.batch = 32 if a.prompts else 64
    if a.steps is None:
        a.steps = 4000 if a.prompts else 12000
    if a.out is None:
        a.out = PROMPT_CHECKPOINTS[a.size] if a.prompts else CHECKPOINT
    a.state = a.state or a.out + ".state"
    if a.steps < 1 or a.batch < 1 or a.save_every < 1:
        p.error(
            "--steps, --batch and --save-every must be >= 1, got %d, %d and %d"
            % (a.steps, a.batch, a.save_every)
        )
    if a.stop_at is not None and not 1 <= a.stop_at < a.steps:
        p.error("--stop-at must be in [1, --steps), got %d" % a.stop_at)
    return a


def run_config(a: argparse.Namespace, src: data.Source) -> dict:
    """What a resumed run must share with the run it continues (RUN_KEYS)."""
    return {k: src.name if k == "data_name" else getattr(a, k) for k in RUN_KEYS}


def save_state(path: str, step: int, model, opt, sched, ema, g, extra: dict) -> None:
    """The whole training state after `step` steps, written atomically (tmp file, then rename)."""
    state = dict(
        step=step,
        model=model.state_dict(),
        opt=opt.state_dict(),
        sched=sched.state_dict(),
        ema=ema,
        generator=g.get_state(),
        torch_rng=torch.get_rng_state(),
        **extra,
    )
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_state(path: str, config: dict) -> dict:
    """The state save_state wrote, or ValueError naming the file and each argument that differs."""
    from spg_motion.testbed.model import load_weights

    state = load_weights(path)
    old = state.get("config", {})
    bad = []
    for k in config:
        if old.get(k) != config[k]:
            bad.append(
                "--%s %r (state: %r)" % (k.replace("_", "-"), config[k], old.get(k))
            )
    if bad:
        raise ValueError(
            "cannot resume from %s: it is another run: %s" % (path, ", ".join(bad))
        )
    return state


def main(argv=None):
    p = parser()
    a = settle(p, p.parse_args(argv))
    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    src = data.source(a.data, seed=a.split_seed, progress=True, prompts=a.prompts)
    skel, frames = src.skeleton, src.frames
    train, test = src.splits["train"], src.splits["test"]
    mean, std = features.stats(train.feats, train.lengths)
    config = run_config(a, src)
    state = None
    if a.resume and os.path.exists(a.state):
        try:
            state = load_state(a.state, config)
        except ValueError as e:
            p.error(str(e))
        print("resuming from %s at step %d" % (a.state, state["step"]))

    evaluator, eval_acc = None, None
    if a.prompts:
        vocab = text.vocabulary(src.actions)
        tokens = text.tokenize(src.actions, vocab)  # [prompts, words]
    elif state is not None:  # the recogniser trained before the interruption
        ev = state["evaluator_model"]
        evaluator = metrics.Evaluator(
            ev["mean"], ev["std"], n_actions=ev["head.1.weight"].shape[0]
        )
        evaluator.load_state_dict(ev)
        evaluator.eval()
        eval_acc = state["evaluator_accuracy"]
    else:
        print(
            "evaluator: %d epochs on %d real %s clips"
            % (a.evaluator_epochs, len(train.labels), src.name)
        )
        evaluator = metrics.train_evaluator(
            features.decode(train.feats, skel),
            train.labels,
            train.lengths,
            len(src.actions),
            a.evaluator_epochs,
            a.seed,
            resample=evaluator_windows(src, a.seed) if a.data else None,
        )
        _, logits = metrics.embed(
            evaluator, features.decode(test.feats, skel), test.lengths
        )
        eval_acc = metrics.accuracy(logits, test.labels)
        print("evaluator test accuracy %.3f" % eval_acc)

    torch.manual_seed(a.seed)
    diffusion = make_diffusion()
    abar = torch.from_numpy(diffusion.alphas_cumprod).float()
    geo = (torch.as_tensor(mean), torch.as_tensor(std), a.vel, a.fc, skel)
    model = Denoiser(
        skel.n_features,
        len(src.actions),
        frames,
        d=a.d,
        layers=a.layers,
        ff=a.ff,
        vocab=vocab if a.prompts else None,
    )
    opt = torch.optim.AdamW(model.parameters(), a.lr, weight_decay=0.0)
    warm = min(200, a.steps // 10 + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda s: float(
            min(1.0, (s + 1) / warm) * 0.5 * (1 + np.cos(np.pi * s / a.steps))
        ),  # a Python float: the state then loads with weights_only
    )
    ema = [p.detach().clone() for p in model.parameters()]
    x_test = to_model(test.feats, mean, std, test.lengths)
    g = torch.Generator().manual_seed(a.seed)
    first, minutes_before = 0, 0.0
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        ema = state["ema"]
        g.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        first, minutes_before = state["step"], state["minutes"]
    extra = lambda: dict(  # noqa: E731
        config=config,
        minutes=minutes_before + (time.perf_counter() - t0) / 60,
        evaluator_model=None if evaluator is None else evaluator.state_dict(),
        evaluator_accuracy=eval_acc,
    )
    n_params = sum(p_.numel() for p_ in model.parameters())
    print("denoiser: %d parameters, steps %d to %d" % (n_params, first, a.steps))
    bar = tqdm(range(first, a.steps), desc="denoiser", mininterval=5)
    for step in bar:
        w = src.windows.sample(a.batch, g)
        x0, mask = to_model(w.feats, mean, std, w.lengths), model_mask(
            w.lengths, frames
        )
        if a.prompts:
            y = {"text": tokens[torch.as_tensor(w.labels)], "mask": mask}
        else:
            y = {"action": torch.as_tensor(w.labels), "mask": mask}
        t = torch.randint(0, diffusion.num_timesteps, (a.batch,), generator=g)
        ab = abar[t].view(-1, 1, 1, 1)
        x_t = spg_core.renoise(x0, ab, torch.randn(x0.shape, generator=g))
        loss = loss_fn(model.train()(x_t, t, y), x0, mask, geo)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            for e, w_ in zip(ema, model.parameters()):
                e.mul_(a.ema).add_(w_.detach(), alpha=1 - a.ema)
        if step % 100 == 0:
            bar.set_postfix(loss="%.4f" % loss.item())
        done = step + 1
        if done == a.stop_at or (done % a.save_every == 0 and done < a.steps):
            save_state(a.state, done, model, opt, sched, ema, g, extra())
            if done == a.stop_at:
                print("stopped after step %d; state in %s" % (done, a.state))
                return
    with torch.no_grad():  # sample with the averaged weights
        for e, w_ in zip(ema, model.parameters()):
            w_.copy_(e)
    model.eval()
    if a.prompts:
        y_test = {"text": tokens[torch.as_tensor(test.labels)]}
    else:
        y_test = {"action": torch.as_tensor(test.labels)}
    test_loss = heldout_loss(
        model, diffusion, x_test, y_test, model_mask(test.lengths, frames)
    )
    minutes = extra()["minutes"]
    meta = dict(
        data=src.info,
        skeleton=skel._asdict(),
        steps=a.steps,
        batch=a.batch,
        lr=a.lr,
        ema=a.ema,
        vel=a.vel,
        fc=a.fc,
        seed=a.seed,
        threads=a.threads,
        heldout_loss=test_loss,
        evaluator_accuracy=eval_acc,
        minutes=minutes,
    )
    if a.prompts:
        del meta["evaluator_accuracy"]
        meta.update(size=a.size, parameters=n_params, resumed=state is not None)
    save(a.out, model, mean, std, evaluator, **meta)
    print(
        "held-out x0 MSE %.4f; %.1f min; wrote %s (%.1f MB)"
        % (test_loss, minutes, a.out, os.path.getsize(a.out) / 2**20)
    )


if __name__ == "__main__":
    main()
