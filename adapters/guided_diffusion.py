"""SPG on an unpatched guided-diffusion object (MDM, GMD, OmniControl) at run time.

``enable_spg(diffusion, 0.3, 5)`` wraps the model that this instance's ``p_mean_variance``
receives, so every sampler that goes through it (ancestral, DDIM, PLMS, the ``_with_grad``
variants) is guided right after the model call and before anything that overwrites the
prediction (inpainting), exactly where ``patches/*.patch`` hook it. Inside
``p_mean_variance``, ``t`` is the spaced index: the wrapper takes the noise level from it,
and sits inside ``SpacedDiffusion``'s ``_WrappedModel``, so the model itself still sees the
original timesteps. ``disable_spg(diffusion)`` restores the object.
"""

from typing import Optional

import numpy as np
import torch

import spg_core

_STATE = "_spg_adapter"


def enable_spg(
    diffusion,
    scale: Optional[float] = None,
    kernel: Optional[int] = None,
    start: float = 0.0,
    stop: float = 1.0,
    *,
    preset: Optional[str] = None,
    dim: int = -1,
    mask_key: str = "mask",
):
    """Guide every sampling step of diffusion (between start and stop) with SPG; returns diffusion."""
    scale, kernel = spg_core.resolve(preset, scale, kernel)
    spg_core.check(scale, kernel, start, stop)
    if getattr(diffusion, "spg_scale", 0):
        raise ValueError(
            "diffusion is already patched with spg_scale=%r; use the patch or the adapter, not both"
            % diffusion.spg_scale
        )
    mean_type = diffusion.model_mean_type.name
    if mean_type not in ("START_X", "EPSILON"):
        raise ValueError(
            "model_mean_type must be START_X or EPSILON, got %s" % mean_type
        )
    if diffusion.model_var_type.name.startswith("LEARNED"):
        raise ValueError(
            "learned variances are not supported, got %s"
            % diffusion.model_var_type.name
        )
    disable_spg(diffusion)
    if scale == 0:  # off: nothing installed, so the object computes exactly what it did
        return diffusion
    state = dict(
        scale=scale, kernel=kernel, start=start, stop=stop, dim=dim, mask_key=mask_key
    )
    state["abar"] = torch.from_numpy(
        np.asarray(diffusion.alphas_cumprod, dtype=np.float64)
    )
    inner = diffusion.p_mean_variance

    def p_mean_variance(model, x, t, *args, **kwargs):
        return inner(_SPGModel(model, diffusion, t), x, t, *args, **kwargs)

    setattr(diffusion, _STATE, state)
    diffusion.p_mean_variance = p_mean_variance
    return diffusion


def enable_from_args(diffusion, args, prefix: str = "spg_"):
    """enable_spg from CLI args: PREFIX{scale,kernel,preset}, spg_start, spg_stop (absent = off)."""
    return enable_spg(
        diffusion,
        getattr(args, prefix + "scale", None),
        getattr(args, prefix + "kernel", None),
        getattr(args, "spg_start", 0.0),
        getattr(args, "spg_stop", 1.0),
        preset=getattr(args, prefix + "preset", None),
    )


def disable_spg(diffusion):
    """Undo enable_spg (no-op if it is off); returns diffusion."""
    if hasattr(diffusion, _STATE):
        delattr(diffusion, _STATE)
        del (
            diffusion.p_mean_variance
        )  # the instance attribute; the class method shows again
    return diffusion


class _SPGModel:
    """The model, followed by SPG at the spaced step t: model(x, ts, **kw) -> guided output."""

    def __init__(self, model, diffusion, t: torch.Tensor):
        self.model, self.diffusion, self.t = model, diffusion, t

    def __getattr__(self, name):
        return getattr(self.model, name)

    def __call__(self, x: torch.Tensor, ts: torch.Tensor, **kwargs) -> torch.Tensor:
        out = self.model(x, ts, **kwargs)
        d, t, s = self.diffusion, self.t, getattr(self.diffusion, _STATE)
        n = d.num_timesteps
        # The only host read of t, and only when an interval is set.
        if (s["start"], s["stop"]) != (0.0, 1.0):
            if not spg_core.guided_step(n - 1 - int(t[0]), n, s["start"], s["stop"]):
                return out
        eps = d.model_mean_type.name == "EPSILON"

        def to_x0(x_t, o):
            if isinstance(o, tuple):  # a two-head model (GMD): the first head predicts
                o = o[0]
            return d._predict_xstart_from_eps(x_t, t, o) if eps else o

        def denoise(x_t):
            x_t = x_t.to(x.dtype)  # the weak call gets the main call's input dtype
            with torch.no_grad():
                return to_x0(x_t, self.model(x_t, ts, **kwargs))

        abar = s["abar"].to(t.device)[t].float().view((-1,) + (1,) * (x.dim() - 1))
        y = kwargs.get("y")
        mask = y.get(s["mask_key"]) if isinstance(y, dict) else None
        x0 = spg_core.spg(
            denoise,
            to_x0(x, out),
            abar,
            s["scale"],
            s["kernel"],
            dim=s["dim"],
            mask=mask,
        )
        guided = d._predict_eps_from_xstart(x, t, x0) if eps else x0
        return (guided,) + tuple(out[1:]) if isinstance(out, tuple) else guided
