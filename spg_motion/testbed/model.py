"""A small MDM-style denoiser and its diffusion: x0 prediction, cosine schedule, 50 steps.

Denoiser contract (MDM's): ``model(x, timesteps, y) -> x0`` with ``x`` ``[B, F, 1, T]``
(normalised features, time last), ``timesteps`` ``[B]`` long, and ``y`` a dict with the
condition, optionally ``'mask'`` ``[B, 1, 1, T]`` bool (True on real frames;
MDM's ``src_key_padding_mask``, so real frames never attend to padding), ``'uncond'`` (True:
the condition is dropped, as for classifier-free guidance) and ``'scale'`` ``[B]`` (read by
``spg_motion.verify.minidiffusion.CFG``). The condition is ``'action'`` ``[B]`` long
(``cond_mode`` 'action'), or for a model built with a ``vocab`` (``cond_mode`` 'text', MDM's
text-to-motion) the prompt's word ids ``'text'`` ``[B, W]`` (``text.tokenize``) or their
encoding ``'text_embed'`` ``[B, TEXT_WIDTH]`` (``encode_text``; MDM's CLIP feature, which ICG
replaces with noise): a small text encoder trained with the denoiser, no pretrained weights.
"""

import math
import os
import pickle
import warnings
from typing import Optional

import numpy as np
import torch
from torch import nn

from spg_motion.verify.minidiffusion import MiniDiffusion

STEPS = 50
TEXT_WIDTH = 64  # the text encoder's width (both model sizes)


def cosine_betas(steps: int = STEPS, max_beta: float = 0.999) -> np.ndarray:
    """guided-diffusion's cosine schedule (Nichol & Dhariwal): betas float64 [steps]."""
    f = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    return np.array(
        [min(1 - f((i + 1) / steps) / f(i / steps), max_beta) for i in range(steps)]
    )


def make_diffusion(steps: int = STEPS) -> MiniDiffusion:
    """DDPM with x0 prediction and fixed small variances, as MDM samples."""
    return MiniDiffusion(
        cosine_betas(steps), mean_type="START_X", var_type="FIXED_SMALL"
    )


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of timesteps [B] -> [B, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TextEncoder(nn.Module):
    """Word ids [B, W] (0 = padding) -> [B, width]: word and position embeddings, one transformer
    layer, the mean over the real words."""

    def __init__(self, n_words: int, width: int = TEXT_WIDTH, max_words: int = 8):
        super().__init__()
        self.words = nn.Embedding(n_words + 1, width, padding_idx=0)
        self.pos = nn.Parameter(torch.randn(max_words, width) * 0.02)
        layer = nn.TransformerEncoderLayer(
            width, 2, 2 * width, 0.0, activation="gelu", batch_first=True
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            self.layer = nn.TransformerEncoder(layer, 1, enable_nested_tensor=False)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens long [B, W] -> features [B, width]."""
        real = tokens > 0
        h = self.words(tokens) + self.pos[: tokens.shape[1]]
        h = self.layer(h, src_key_padding_mask=~real)
        m = real[..., None].to(h.dtype)
        return (h * m).sum(1) / m.sum(1).clamp(min=1.0)


class Denoiser(nn.Module):
    """MDM's trans_enc in small: [cond token; frames] through a seq-first TransformerEncoder, x0 out."""

    def __init__(
        self,
        n_feats: int,
        n_actions: int,
        frames: int,
        d: int = 128,
        layers: int = 3,
        heads: int = 4,
        ff: int = 256,
        dropout: float = 0.1,
        cond_drop: float = 0.1,
        vocab: Optional[list] = None,
    ):
        super().__init__()
        self.config = dict(
            n_feats=n_feats,
            n_actions=n_actions,
            frames=frames,
            d=d,
            layers=layers,
            heads=heads,
            ff=ff,
            dropout=dropout,
            cond_drop=cond_drop,
        )
        if vocab is not None:
            self.config["vocab"] = list(vocab)
        self.cond_mode = "text" if vocab is not None else "action"
        self.d, self.cond_drop = d, cond_drop
        self.inp = nn.Linear(n_feats, d)
        self.out = nn.Linear(d, n_feats)
        self.time = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        if vocab is None:
            self.action = nn.Parameter(torch.randn(n_actions, d) * 0.02)
        else:
            self.text = TextEncoder(len(vocab))
            self.embed_text = nn.Linear(TEXT_WIDTH, d)
        self.pos = nn.Parameter(torch.randn(frames + 1, 1, d) * 0.02)
        layer = nn.TransformerEncoderLayer(d, heads, ff, dropout, activation="gelu")
        with warnings.catch_warnings():  # torch 2's nested-tensor note for seq-first layers
            warnings.simplefilter("ignore", UserWarning)
            # no nested tensors: padding outputs stay defined (the padding mask still applies)
            self.encoder = nn.TransformerEncoder(
                layer, layers, enable_nested_tensor=False
            )

    def forward(
        self, x: torch.Tensor, timesteps: torch.Tensor, y: Optional[dict] = None
    ) -> torch.Tensor:
        """x [B, F, 1, T], timesteps [B], y['mask'] [B, 1, 1, T] (optional) -> x0 [B, F, 1, T]."""
        y = y or {}
        b, _, _, frames = x.shape
        cond = self.time(timestep_embedding(timesteps, self.d))
        if self.cond_mode == "text":
            cond = cond + self._text(y, b, x.device)
        elif "action" in y and not y.get("uncond", False):
            keep = torch.ones(b, 1, device=x.device)
            if self.training and self.cond_drop > 0:
                keep = (torch.rand(b, 1, device=x.device) >= self.cond_drop).float()
            cond = cond + keep * self.action[y["action"]]
        pad = None
        if y.get("mask") is not None:  # MDM: the condition token is never padding
            real = y["mask"].reshape(b, frames)
            pad = torch.cat([torch.zeros_like(real[:, :1]), ~real], dim=1)
        h = self.inp(x[:, :, 0].permute(2, 0, 1))  # [T, B, d]
        h = torch.cat([cond[None], h], dim=0) + self.pos[: frames + 1]
        h = self.encoder(h, src_key_padding_mask=pad)[1:]
        out = self.out(h).permute(1, 2, 0)[:, :, None]
        # The text model samples (eval mode) with x0 contiguous: the sampler's randn_like then
        # takes torch's fast path (5x). Training, and the action model, keep the layout (on
        # which randn_like's numbers and the loss's summation order depend), so that the
        # shipped checkpoints and results stay as they are.
        text = self.cond_mode == "text" and not self.training
        return out.contiguous() if text else out

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        """Word ids [B, W] -> the prompt's encoding [B, TEXT_WIDTH] (y['text_embed'])."""
        return self.text(tokens)

    def _text(self, y: dict, b: int, device) -> torch.Tensor:
        """The text part of the condition token [B, d]: embed_text of the prompt's encoding, zeroed
        (MDM's mask_cond) when y has no prompt, for y['uncond'] and for cond_drop of training.
        """
        emb = y.get("text_embed")
        if emb is None and y.get("text") is not None:
            emb = self.encode_text(y["text"])
        if emb is None or y.get("uncond", False):
            emb = torch.zeros(b, TEXT_WIDTH, device=device)
        elif self.training and self.cond_drop > 0:
            emb = emb * (torch.rand(b, 1, device=device) >= self.cond_drop).float()
        return self.embed_text(emb)


def save(path: str, model: Denoiser, mean, std, evaluator: Optional[nn.Module], **meta):
    """One checkpoint: denoiser config and float16 weights, feature mean / std, float32 evaluator
    (None for the prompt setting, whose evaluator is its own file), metadata."""
    half = lambda m: {k: v.half() for k, v in m.state_dict().items()}  # noqa: E731
    ck = dict(
        config=model.config,
        state=half(model),
        mean=torch.as_tensor(mean),
        std=torch.as_tensor(std),
        evaluator=None if evaluator is None else evaluator.state_dict(),
        meta=meta,
    )
    tmp = path + ".tmp"
    torch.save(ck, tmp)
    os.replace(tmp, path)


def load_weights(path: str) -> dict:
    """torch.load(path) with weights_only=True: tensors and plain containers only, no code runs.

    A checkpoint that holds any other object is refused with a ValueError; torch < 1.13 (no
    weights_only) raises a RuntimeError rather than fall back to unpickling arbitrary objects.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except TypeError as e:
        if "weights_only" not in str(e):
            raise
        raise RuntimeError(
            "testbed checkpoints load with torch.load(weights_only=True), which needs "
            "torch >= 1.13; this is torch %s" % torch.__version__
        )
    except pickle.UnpicklingError as e:
        why = [l.strip() for l in str(e).splitlines() if "Unsupported" in l]
        raise ValueError(
            "checkpoint %s holds objects other than tensors and plain containers; "
            "refused to unpickle it (torch.load weights_only=True)%s"
            % (path, (": " + why[0].split(". ")[0]) if why else "")
        )


def load(path: str):
    """(denoiser in eval mode, mean [F], std [F], evaluator in eval mode or None, meta) from save(), all float32."""
    from spg_motion.testbed.metrics import Evaluator

    ck = load_weights(path)
    model = Denoiser(**ck["config"])
    model.load_state_dict({k: v.float() for k, v in ck["state"].items()})
    ev, evaluator = ck["evaluator"], None
    if ev is not None:
        n = ev["head.1.weight"].shape[0]
        evaluator = Evaluator(ev["mean"], ev["std"], n_actions=n)
        evaluator.load_state_dict(ev)
        evaluator.eval()
    return (model.eval(), ck["mean"].numpy(), ck["std"].numpy(), evaluator, ck["meta"])
