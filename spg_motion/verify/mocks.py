"""Deterministic mock denoisers (guided-diffusion / MDM call signature) and mask helpers for the verify checks.

`MockDenoiser(x, timesteps, y)` is nonlinear, mixes neighbouring frames along time, depends on the
timestep and on a condition, and never touches the global random generator: its weights come from
a private generator seeded at construction.
"""

import math
import zlib
from typing import Any, Dict, Optional, Sequence, Union

import torch
import torch.nn as nn
import torch.nn.functional as F

_WIDTH = 5  # depthwise time-conv width (frames mixed on each side: 2)
_TEMB = 16  # sinusoidal timestep-embedding size
_TABLE = 64  # rows of the class / text embedding table


def _no_rot2xyz(*args: Any, **kwargs: Any) -> Any:
    """Stand-in for MDM's Rotation2xyz: the mock has no skeleton."""
    raise NotImplementedError("MockDenoiser has no rot2xyz")


class MockDenoiser(nn.Module):
    """Mock MDM-like denoiser: x [B, C, F, T] ('bcft', C*F == nfeats) or [B, T, nfeats] ('btc'), timesteps [B], y dict -> same shape/dtype as x."""

    def __init__(
        self,
        nfeats: int = 263,
        pred: str = "x0",
        layout: str = "bcft",
        seed: int = 0,
        cond_dim: int = 8,
    ) -> None:
        super().__init__()
        if pred not in ("x0", "eps"):
            raise ValueError("pred must be 'x0' or 'eps', got %r" % (pred,))
        if layout not in ("bcft", "btc"):
            raise ValueError("layout must be 'bcft' or 'btc', got %r" % (layout,))
        self.channels = int(nfeats)
        self.pred = pred
        self.layout = layout
        self.seed = int(seed)
        self.cond_dim = int(cond_dim)
        self.calls = 0
        # attributes MDM's ClassifierFreeSampleModel reads (MDM: njoints=263, nfeats=1 for HumanML3D)
        self.cond_mask_prob = 0.1
        self.cond_mode = "action"
        self.num_actions = 12  # as HumanAct12 (ICG draws its random labels from these)
        self.data_rep = "hml_vec"
        self.translation = True
        self.njoints = self.channels
        self.nfeats = 1
        self.rot2xyz = _no_rot2xyz

        g = torch.Generator()
        g.manual_seed(self.seed)
        C = self.channels

        def w(*size: int, std: float) -> nn.Parameter:
            data = torch.randn(size, generator=g, dtype=torch.float64) * std
            return nn.Parameter(data.to(torch.float32), requires_grad=False)

        # parameters (not buffers): guided-diffusion reads next(model.parameters()).device
        self.time_conv = w(C, 1, _WIDTH, std=0.6)  # depthwise, along time
        self.mix = w(C, C, std=1.0 / math.sqrt(C))  # channel mix
        self.bias = w(C, std=0.1)
        self.t_proj = w(C, _TEMB, std=0.5)
        self.table = w(_TABLE, C, std=0.5)  # action classes / hashed texts
        self.c_proj = w(C, self.cond_dim, std=0.5 / math.sqrt(max(1, self.cond_dim)))
        self.out_mix = w(C, C, std=0.5 / math.sqrt(C))

    # -- helpers ---------------------------------------------------------------

    def encode_text(self, raw_text: Sequence[str]) -> torch.Tensor:
        """Deterministic text code: one table row per string (by CRC32), [B, C] in the default dtype."""
        idx = [zlib.crc32(str(s).encode("utf-8")) % _TABLE for s in raw_text]
        # in the default dtype: float64 inside the harness's float64 runs, as the sample
        table = self.table.detach().to(torch.get_default_dtype())
        return table[torch.tensor(idx, dtype=torch.long)]

    def _time_embedding(
        self, timesteps: torch.Tensor, B: int, dtype: torch.dtype
    ) -> torch.Tensor:
        """Sinusoidal embedding of timesteps (long or float, [B] or scalar) -> [B, _TEMB]."""
        ts = torch.as_tensor(timesteps).detach().reshape(-1).to(torch.float64)
        if ts.numel() == 1:
            ts = ts.expand(B)
        half = _TEMB // 2
        freqs = torch.exp(
            -math.log(1000.0) * torch.arange(half, dtype=torch.float64) / half
        ).to(ts.device)
        ang = ts[:, None] * freqs[None, :]
        return torch.cat([torch.cos(ang), torch.sin(ang)], dim=1).to(dtype)

    def _condition(
        self,
        y: Optional[Dict[str, Any]],
        B: int,
        dtype: torch.dtype,
        device: torch.device,
    ) -> torch.Tensor:
        """Condition vector [B, C]: y['action'] (long [B] or [B,1]), y['cond'] ([B, cond_dim]), y['text_embed']
        ([B, C] or [1, B, C], as encode_text gives it; MDM's cache) or y['text']; zero if y['uncond'].
        """
        C = self.channels
        zero = torch.zeros(B, C, dtype=dtype, device=device)
        if not y or y.get("uncond", False) is True:
            return zero
        if y.get("action") is not None:
            a = (
                torch.as_tensor(y["action"])
                .reshape(-1)
                .to(device=device, dtype=torch.long)
            )
            return self.table.to(device=device, dtype=dtype)[a % _TABLE]
        if y.get("cond") is not None:
            c = torch.as_tensor(y["cond"]).to(device=device, dtype=dtype).reshape(B, -1)
            return c @ self.c_proj.to(device=device, dtype=dtype).t()
        if y.get("text_embed") is not None:
            e = torch.as_tensor(y["text_embed"]).to(device=device, dtype=dtype)
            return e.reshape(B, C)
        if y.get("text") is not None:
            return self.encode_text(y["text"]).to(device=device, dtype=dtype)
        return zero

    # -- forward -----------------------------------------------------------------

    def forward(
        self,
        x: torch.Tensor,
        timesteps: torch.Tensor,
        y: Optional[Dict[str, Any]] = None,
    ) -> torch.Tensor:
        """Prediction (x0 or eps, per self.pred) with x's shape, dtype and layout, contiguous."""
        self.calls += 1
        in_dtype = x.dtype
        # float16/bfloat16: compute in float32 (CPU half conv is missing in torch 1.7)
        dt = in_dtype if in_dtype in (torch.float32, torch.float64) else torch.float32
        xc = x.to(dt)
        if self.layout == "bcft":
            if x.dim() != 4 or x.shape[1] * x.shape[2] != self.channels:
                raise ValueError(
                    "expected [B, C, F, T] with C*F=%d, got %s"
                    % (self.channels, tuple(x.shape))
                )
            B, T = x.shape[0], x.shape[3]
            h = xc.reshape(B, self.channels, T)
        else:
            if x.dim() != 3 or x.shape[2] != self.channels:
                raise ValueError(
                    "expected [B, T, %d], got %s" % (self.channels, tuple(x.shape))
                )
            B, T = x.shape[0], x.shape[1]
            h = xc.transpose(1, 2)
        h = h.contiguous()  # results independent of the input's memory layout
        dev = x.device

        def p(t: torch.Tensor) -> torch.Tensor:
            return t.to(device=dev, dtype=dt)

        temb = self._time_embedding(timesteps, B, dt).to(dev)  # [B, E]
        cond = self._condition(y, B, dt, dev)  # [B, C]
        shift = temb @ p(self.t_proj).t() + cond  # [B, C]
        local = F.conv1d(
            h, p(self.time_conv), padding=_WIDTH // 2, groups=self.channels
        )
        mixed = torch.einsum("oc,bct->bot", p(self.mix), h)
        pre = local + mixed + p(self.bias)[None, :, None] + shift[:, :, None]
        act = torch.tanh(pre)
        out = act + torch.einsum(
            "oc,bct->bot", p(self.out_mix), act * h
        )  # O(1), nonlinear
        if self.pred == "eps":
            # eps-like: mostly the input (eps ~ x_t at high noise) plus a bounded correction
            out = 0.8 * h + 0.6 * out
        if self.layout == "bcft":
            out = out.reshape(x.shape)
        else:
            out = out.transpose(1, 2)
        return out.to(in_dtype).contiguous()


def _lengths(lengths: Union[Sequence[int], torch.Tensor]) -> torch.Tensor:
    """Lengths as a long tensor [B]."""
    return torch.as_tensor(lengths).reshape(-1).to(torch.long)


def make_mask(lengths: Union[Sequence[int], torch.Tensor], T: int) -> torch.Tensor:
    """MDM's y['mask']: bool [B, 1, 1, T], True for frames j < lengths[b]."""
    n = _lengths(lengths)
    m = torch.arange(T, device=n.device)[None, :] < n[:, None]
    return m.reshape(n.shape[0], 1, 1, T)


def make_mask_btc(lengths: Union[Sequence[int], torch.Tensor], T: int) -> torch.Tensor:
    """Mask for [B, T, C] layouts: bool [B, T, 1], True for frames j < lengths[b]."""
    n = _lengths(lengths)
    m = torch.arange(T, device=n.device)[None, :] < n[:, None]
    return m.reshape(n.shape[0], T, 1)
