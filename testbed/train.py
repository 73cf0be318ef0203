"""``python -m testbed.train``: fit the evaluator and the denoiser on the procedural data, seeded.

The denoiser learns x0 from x_t (MSE, MDM's objective) at uniform timesteps of the 50-step
cosine schedule, on normalised features ``[B, F, 1, T]``, with 10% action dropout. A fixed
number of steps (not a time budget) keeps the result reproducible; the default (3000 steps of
64, Adam 1e-3 with warm-up and cosine decay, weights averaged with EMA 0.995) takes about 10
minutes on 2 CPU cores. Writes one checkpoint (denoiser, feature statistics, evaluator).
"""

import argparse
import os
import time

import numpy as np
import torch
from tqdm import tqdm

import spg_core

from testbed import data, metrics
from testbed.model import Denoiser, make_diffusion, save

CHECKPOINT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "checkpoint.pt")


def to_model(feats: np.ndarray, mean: np.ndarray, std: np.ndarray) -> torch.Tensor:
    """Features [N, T, F] -> normalised model layout [N, F, 1, T]."""
    return torch.as_tensor((feats - mean) / std, dtype=torch.float32).permute(0, 2, 1)[
        :, :, None
    ]


def from_model(x: torch.Tensor, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Model layout [N, F, 1, T] -> features [N, T, F] (denormalised, float32 numpy)."""
    return x[:, :, 0].permute(0, 2, 1).detach().cpu().numpy() * std + mean


def heldout_loss(
    model, diffusion, x: torch.Tensor, labels: torch.Tensor, seed: int = 0
) -> float:
    """x0 MSE on x [N, F, 1, T] at fixed random timesteps and noise (a quality number to compare runs)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, diffusion.num_timesteps, (len(x),), generator=g)
    noise = torch.randn(x.shape, generator=g)
    abar = torch.from_numpy(diffusion.alphas_cumprod).float()[t].view(-1, 1, 1, 1)
    with torch.no_grad():
        out = model(spg_core.renoise(x, abar, noise), t, {"action": labels})
    return float(((out - x) ** 2).mean())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=CHECKPOINT)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--ema", type=float, default=0.995, help="weight EMA decay (0 = off)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--evaluator-epochs", type=int, default=10)
    a = p.parse_args(argv)
    if a.steps < 1 or a.batch < 1:
        p.error("--steps and --batch must be >= 1, got %d and %d" % (a.steps, a.batch))
    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    feats, labels = data.dataset("train")
    test_feats, test_labels = data.dataset("test")
    mean, std = data.stats(feats)

    print("evaluator: %d epochs on %d real clips" % (a.evaluator_epochs, len(feats)))
    evaluator = metrics.train_evaluator(
        data.decode(feats), labels, a.evaluator_epochs, a.seed
    )
    _, logits = metrics.embed(evaluator, data.decode(test_feats))
    eval_acc = metrics.accuracy(logits, test_labels)
    print("evaluator test accuracy %.3f" % eval_acc)

    torch.manual_seed(a.seed)
    diffusion = make_diffusion()
    abar = torch.from_numpy(diffusion.alphas_cumprod).float()
    model = Denoiser(data.N_FEATURES, len(data.ACTIONS), data.FRAMES)
    opt = torch.optim.AdamW(model.parameters(), a.lr, weight_decay=0.0)
    warm = min(200, a.steps // 10 + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + np.cos(np.pi * s / a.steps)),
    )
    ema = [p.detach().clone() for p in model.parameters()]
    x_all, y_all = to_model(feats, mean, std), torch.as_tensor(labels)
    x_test, y_test = to_model(test_feats, mean, std), torch.as_tensor(test_labels)
    g = torch.Generator().manual_seed(a.seed)
    bar = tqdm(range(a.steps), desc="denoiser", mininterval=5)
    for step in bar:
        idx = torch.randint(0, len(x_all), (a.batch,), generator=g)
        x0, y = x_all[idx], {"action": y_all[idx]}
        t = torch.randint(0, diffusion.num_timesteps, (a.batch,), generator=g)
        ab = abar[t].view(-1, 1, 1, 1)
        x_t = spg_core.renoise(x0, ab, torch.randn(x0.shape, generator=g))
        loss = ((model.train()(x_t, t, y) - x0) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            for e, w in zip(ema, model.parameters()):
                e.mul_(a.ema).add_(w.detach(), alpha=1 - a.ema)
        if step % 100 == 0:
            bar.set_postfix(loss="%.4f" % loss.item())
    with torch.no_grad():  # sample with the averaged weights
        for e, w in zip(ema, model.parameters()):
            w.copy_(e)
    model.eval()
    test = heldout_loss(model, diffusion, x_test, y_test)
    minutes = (time.perf_counter() - t0) / 60
    save(
        a.out,
        model,
        mean,
        std,
        evaluator,
        steps=a.steps,
        batch=a.batch,
        lr=a.lr,
        ema=a.ema,
        seed=a.seed,
        threads=a.threads,
        heldout_loss=test,
        evaluator_accuracy=eval_acc,
        minutes=minutes,
    )
    print(
        "held-out x0 MSE %.4f; %.1f min; wrote %s (%.1f MB)"
        % (test, minutes, a.out, os.path.getsize(a.out) / 2**20)
    )


if __name__ == "__main__":
    main()
