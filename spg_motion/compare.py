"""The paper's comparison methods beside SPG, each shaped like ``spg_core.spg``: the prediction in, the guided one out.

Each makes one extra model call (``denoise``) and returns ``pred + scale * (pred - weak)``
(``spg_core.guide``); ``scale == 0`` returns ``pred`` with no call and no random draw. Random
draws use the global generator, as ``spg_core.spg`` does. The weak term of each:

- ``icg`` (Independent Condition Guidance, Sadat et al. 2024, arXiv 2407.02687): the model at the
  same ``x_t`` and timestep with a condition drawn independently of the sample, ``condition()``:
  ``random_labels`` for class labels (uniform over all classes, as the ICG paper's class-conditional
  models), ``random_embedding`` for a text embedding (Gaussian noise scaled to the real
  embedding's standard deviation, the ICG paper's Section 4 option that its own MDM row uses);
- ``sg`` (Self-Guidance, Li et al. 2024, arXiv 2412.05827; its official code's ``"sg"`` type):
  the model at the same ``x_t`` and condition told a noise level ``shift`` steps higher,
  ``min(t + shift, num_timesteps - 1)``; ``sg_steps`` maps a shift given in 1000-step units (the
  paper's Table 7) onto a model trained with fewer steps;
- ``spg_posterior_noise``: SPG re-noised with SAG's deterministic noise (``spg_core.posterior_noise``)
  instead of fresh noise (the paper's Fig. 3 dashed lines);
- ``spg_both_axes``: SPG whose box filter also runs along the features (the paper's Fig. 6), width
  ``kernel`` on both axes.

ICG and SG query the model at the same ``x_t`` as the main call, so they guide in the model's own
output (x0 or epsilon, the same combination either way); the SPG variants guide in x0 space, as
``spg_core.spg``. ``check`` validates the settings (``resolve``: presets) and enforces one weak-model
guidance at a time; ``suffix`` names them in output files; ``unspaced`` gives a guided-diffusion
model at its original timesteps (SG's shift is in those). This module needs only torch and
``spg_core``; the comparison patches vendor it byte for byte as ``spg_compare.py``.
"""

from typing import Callable, Optional, Sequence, Tuple, Union

import torch

import spg_core

__all__ = [
    "icg",
    "random_labels",
    "random_embedding",
    "sg",
    "sg_steps",
    "spg_posterior_noise",
    "spg_both_axes",
    "check_one",
    "check",
    "resolve",
    "suffix",
    "unspaced",
    "find",
    "icg_condition",
    "guided_diffusion",
    "PRESETS",
    "NOISES",
]

Tensor = torch.Tensor

# The paper's Table 7 (supplementary 7.1) settings of the comparison methods, by the name of the
# model and dataset as spg_core.PRESETS names SPG's; "-cfg" is the "CFG + X" column where it differs.
# shift is SG's delta t in 1000-step units. An unconstrained model has no ICG (no condition).
PRESETS = {
    "mdm-humanml3d": {"icg_scale": 1.5, "sg_scale": 0.7, "sg_shift": 20},
    "mdm-humanml3d-cfg": {"icg_scale": 1.0, "sg_scale": 1.0, "sg_shift": 20},
    "mdm-kit": {"icg_scale": 1.2, "sg_scale": 0.5, "sg_shift": 20},
    "mdm-kit-cfg": {"icg_scale": 0.5, "sg_scale": 0.1, "sg_shift": 40},
    "mdm-a2m": {"icg_scale": 0.5, "sg_scale": 0.3, "sg_shift": 40},
    "mdm-unconstrained": {"sg_scale": 0.7, "sg_shift": 20},
    "motionclr": {"icg_scale": 0.3, "sg_scale": 0.1, "sg_shift": 40},
    "motionclr-cfg": {"icg_scale": 0.3, "sg_scale": 0.1, "sg_shift": 40},
    "gmd": {"icg_scale": 0.5, "sg_scale": 0.5, "sg_shift": 40},
    "gmd-cfg": {"icg_scale": 0.5, "sg_scale": 0.75, "sg_shift": 40},
    "omnicontrol-spatial": {"icg_scale": 0.5, "sg_scale": 0.3, "sg_shift": 20},
    "omnicontrol-spatial-prompt": {"icg_scale": 0.7, "sg_scale": 1.0, "sg_shift": 20},
}


def _count(value: int, name: str) -> int:
    """value if it is an int >= 1 (not a bool), else ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError("%s must be an int >= 1, got %r" % (name, value))
    return value


def icg(
    denoise: Callable[[object], Tensor],
    pred: Tensor,
    scale: float,
    condition: Callable[[], object],
) -> Tensor:
    """ICG: pred + s (pred - denoise(c~)), c~ = condition() drawn here (after the scale-0 check); denoise(c) -> output at x_t."""
    spg_core.check_scale(scale)
    if scale == 0:
        return pred
    return spg_core.guide(pred, denoise(condition()), scale)


def random_labels(n_classes: int, like: Tensor) -> Tensor:
    """Class labels uniform in [0, n_classes), with like's shape, dtype and device (ICG's class condition)."""
    _count(n_classes, "n_classes")
    return torch.randint(
        n_classes, tuple(like.shape), dtype=like.dtype, device=like.device
    )


def random_embedding(emb: Tensor) -> Tensor:
    """Gaussian noise with emb's shape, dtype and device, scaled by the std of all of emb (ICG's text condition).

    float16/bfloat16 embeddings (MotionCLR's fp16 model) are drawn and scaled in float32, then cast.
    """
    low = spg_core._low(emb.detach())
    noise = torch.randn(tuple(emb.shape), dtype=low.dtype, device=emb.device)
    return (noise * low.std()).to(emb.dtype)


def sg(
    denoise: Callable[[Tensor], Tensor],
    pred: Tensor,
    t: Tensor,
    scale: float,
    shift: int,
    num_timesteps: int,
) -> Tensor:
    """SG: pred + s (pred - denoise(min(t + shift, num_timesteps - 1))), t [B] the model's timesteps; denoise(ts) -> output at x_t."""
    spg_core.check_scale(scale)
    _count(shift, "shift")
    _count(num_timesteps, "num_timesteps")
    if scale == 0:
        return pred
    return spg_core.guide(
        pred, denoise((t + shift).clamp(max=num_timesteps - 1)), scale
    )


def sg_steps(delta_t: int, num_timesteps: int, reference: int = 1000) -> int:
    """SG's shift in a model's own steps for delta_t given in `reference`-step units: round(delta_t * T / reference), >= 1.

    The noise level of guided-diffusion's schedules is a function of t / T, so 40 of 1000 steps is 2
    of a 50-step model's; a model trained with 1000 steps and sampled with fewer (respaced) still
    sees its original timesteps, so there the shift stays delta_t.
    """
    _count(delta_t, "delta_t")
    _count(num_timesteps, "num_timesteps")
    return max(1, int(round(delta_t * num_timesteps / float(reference))))


def spg_posterior_noise(
    denoise: Callable[[Tensor], Tensor],
    x0_hat: Tensor,
    x_t: Tensor,
    alpha_bar: Union[float, Tensor],
    scale: float,
    kernel: int,
    *,
    dim: int = -1,
    mask: Optional[Tensor] = None,
) -> Tensor:
    """SPG with SAG's deterministic noise: spg_core.spg(..., noise=posterior_noise(x_t, x0_hat, abar)); no draw."""
    spg_core.check_scale(scale)
    if scale == 0:
        return x0_hat
    noise = spg_core.posterior_noise(x_t, x0_hat, alpha_bar)
    return spg_core.spg(
        denoise, x0_hat, alpha_bar, scale, kernel, dim=dim, mask=mask, noise=noise
    )


def spg_both_axes(
    denoise: Callable[[Tensor], Tensor],
    x0_hat: Tensor,
    alpha_bar: Union[float, Tensor],
    scale: float,
    kernel: int,
    *,
    dim: int = -1,
    feature_dim: int = 1,
    mask: Optional[Tensor] = None,
    noise: Optional[Tensor] = None,
) -> Tensor:
    """SPG smoothed along time (dim, within mask) and along features (feature_dim), width kernel on both."""
    spg_core.check_scale(scale)
    spg_core.check_kernel(kernel)
    if scale == 0:
        return x0_hat
    if noise is None:
        noise = torch.randn(x0_hat.shape, dtype=x0_hat.dtype, device=x0_hat.device)
    # The mask is constant along features, so padding frames pass through both filters.
    smoothed = spg_core.smooth(x0_hat, kernel, dim, mask)
    smoothed = spg_core.smooth(smoothed, kernel, feature_dim, mask)
    x_t = spg_core.renoise(smoothed, alpha_bar, noise)
    del noise, smoothed
    return spg_core.guide(x0_hat, denoise(x_t), scale)


NOISES = (
    "fresh",
    "posterior",
)  # SPG's noise: fresh (the paper's SPG) or SAG's deterministic noise


def resolve(
    icg_preset: Optional[str] = None,
    sg_preset: Optional[str] = None,
    icg_scale: Optional[float] = None,
    sg_scale: Optional[float] = None,
    sg_shift: Optional[int] = None,
) -> Tuple[float, float, Optional[int]]:
    """(icg_scale, sg_scale, sg_shift) from PRESETS names, explicit values winning; defaults (0, 0, None) = off."""
    out = {"icg_scale": 0.0, "sg_scale": 0.0, "sg_shift": None}
    for preset, keys in (
        (icg_preset, ("icg_scale",)),
        (sg_preset, ("sg_scale", "sg_shift")),
    ):
        if preset:
            if preset not in PRESETS:
                raise ValueError(
                    "preset must be one of %s, got %r" % (sorted(PRESETS), preset)
                )
            if keys[0] not in PRESETS[preset]:
                raise ValueError(
                    "preset %r has no %s (the paper's Table 7 gives none)"
                    % (preset, keys[0][:-6].upper())
                )
            out.update({k: PRESETS[preset][k] for k in keys})
    for k, v in (
        ("icg_scale", icg_scale),
        ("sg_scale", sg_scale),
        ("sg_shift", sg_shift),
    ):
        if v is not None:
            out[k] = v
    return out["icg_scale"], out["sg_scale"], out["sg_shift"]


def check(
    spg_scale: float,
    icg_scale: float,
    sg_scale: float,
    sg_shift: Optional[int],
    spg_noise: str = "fresh",
    prefix: str = "",
) -> None:
    """Validate the comparison settings beside SPG's; prefix="--" makes errors name the CLI flags."""
    spg_core.check_scale(icg_scale, prefix + "icg_scale")
    spg_core.check_scale(sg_scale, prefix + "sg_scale")
    if sg_scale != 0 or sg_shift is not None:
        if sg_shift is None:
            raise ValueError("%ssg_shift is needed with %ssg_scale" % (prefix, prefix))
        _count(sg_shift, prefix + "sg_shift")
    if spg_noise not in NOISES:
        raise ValueError(
            "%sspg_noise must be one of %s, got %r" % (prefix, NOISES, spg_noise)
        )
    names = [prefix + n for n in ("spg_scale", "icg_scale", "sg_scale")]
    check_one(list(zip(names, (spg_scale, icg_scale, sg_scale))))


def suffix(args) -> str:
    """The file-name part of args' comparison settings ('' when all are off): _icg0.5, _sg0.3_dt40, _posterior (SPG)."""
    out = ""
    if getattr(args, "icg_scale", 0):
        out += "_icg%s" % args.icg_scale
    if getattr(args, "sg_scale", 0):
        out += "_sg%s_dt%s" % (args.sg_scale, args.sg_shift)
    if getattr(args, "spg_scale", 0) and getattr(args, "spg_noise", "fresh") != "fresh":
        out += "_" + args.spg_noise
    return out


def unspaced(model, t: Tensor, num_timesteps: int):
    """(call(x, ts, **kw), ts, steps): a guided-diffusion p_mean_variance model at its original timesteps.

    SpacedDiffusion's _WrappedModel maps the spaced t through timestep_map to the steps the model
    was trained with (original_num_steps); SG shifts those, so call its inner model. Any other model
    sees t itself, one of num_timesteps.
    """
    tmap = getattr(
        model, "timestep_map", None
    )  # MDM's wrapped_getattr gives None when absent
    if tmap is None:
        return model, t, num_timesteps
    ts = torch.as_tensor(tmap, device=t.device, dtype=t.dtype)[t]
    steps, inner = int(model.original_num_steps), model.model
    if getattr(model, "rescale_timesteps", False):
        scale = 1000.0 / steps
        return (lambda x, u, **kw: inner(x, u.float() * scale, **kw)), ts, steps
    return inner, ts, steps


def find(model, name: str):
    """model's attribute name, or that of the model it wraps (guided-diffusion's _WrappedModel, a CFG
    wrapper: their .model; PriorMDM's ModelBlender: its first .models), nearest first; None if none has it.
    """
    for _ in range(8):
        if model is None:
            return None
        # (MDM's wrappers answer None for what they lack)
        value = getattr(model, name, None)
        if value is not None:
            return value
        inner = getattr(model, "model", None)
        if inner is None and isinstance(getattr(model, "models", None), (list, tuple)):
            inner = model.models[0]
        model = inner
    return None


def icg_condition(model, y: dict) -> dict:
    """y with a condition drawn independently of the sample, for a network that reads y['action']
    (a uniformly random class, of find(model, 'num_actions')) or y['text_embed'] (random_embedding
    of the real text embedding: y's own or find(model, 'encode_text')(y['text']); a DistilBERT
    (tokens, mask) pair keeps its mask). y itself is not changed."""
    y, mode = dict(y), find(model, "cond_mode") or "text"
    if "action" in mode:
        y["action"] = random_labels(find(model, "num_actions"), y["action"])
    elif "text" in mode:
        emb = (
            y["text_embed"]
            if "text_embed" in y
            else find(model, "encode_text")(y["text"])
        )
        if isinstance(emb, tuple):
            y["text_embed"] = (random_embedding(emb[0]),) + tuple(emb[1:])
        else:
            y["text_embed"] = random_embedding(emb)
    else:
        raise ValueError("ICG needs a conditional model, got cond_mode %r" % (mode,))
    return y


def guided_diffusion(
    model,
    x: Tensor,
    t: Tensor,
    output,
    kwargs: dict,
    num_timesteps: int,
    icg_scale: float,
    sg_scale: float,
    sg_shift: Optional[int],
    *,
    ts: Optional[Tensor] = None,
    call: Optional[Callable] = None,
    condition: Optional[Callable] = None,
):
    """ICG or SG in guided-diffusion's p_mean_variance, right after its call output = model(x, ts, **kwargs).

    t: the (spaced) step, ts: what the model was told (default t). ICG calls the model at x, ts with
    condition(model, kwargs), the kwargs with an independent condition (default: y =
    icg_condition(model, kwargs['y'])); SG calls it at its original timestep + sg_steps(sg_shift)
    (unspaced). call(model, x, ts, kwargs) makes a call (default model(x, ts, **kwargs)); the weak
    call runs without grad. Returns the guided output, in the model's own parameterization (output
    itself, with no call, when both scales are 0).
    """
    if icg_scale == 0 and sg_scale == 0:
        return output
    call = call or (lambda m, x_, u, kw: m(x_, u, **kw))
    if icg_scale != 0:

        def independent(kw):
            with torch.no_grad():
                return call(model, x, t if ts is None else ts, kw)

        if condition is None:
            draw = lambda: dict(
                kwargs, y=icg_condition(model, kwargs["y"])
            )  # noqa: E731
        else:
            draw = lambda: condition(model, kwargs)  # noqa: E731
        return icg(independent, output, icg_scale, draw)
    inner, original, steps = unspaced(model, t, num_timesteps)

    def shifted(u):
        with torch.no_grad():
            return call(inner, x, u, kwargs)

    return sg(shifted, output, original, sg_scale, sg_steps(sg_shift, steps), steps)


def check_one(scales: Sequence[Tuple[str, float]]) -> Optional[str]:
    """The name of the one weak-model guidance switched on among (name, scale) pairs, None if none;
    ValueError naming every one that is on when there are two or more."""
    on = [name for name, scale in scales if scale]
    if len(on) > 1:
        raise ValueError(
            "%s: only one weak-model guidance at a time, got %s on"
            % (" and ".join(on), len(on))
        )
    return on[0] if on else None
