"""SPG on an unpatched MDM diffusion at run time: ``enable_spg(diffusion, preset="mdm-humanml3d")``.

MDM predicts x0 with layout ``[B, 263, 1, T]`` (time last) and passes ``y['mask']``
(bool ``[B, 1, 1, T]``, True on real frames) to the model, which the smoothing honours.
"""

from adapters.guided_diffusion import disable_spg, enable_spg

__all__ = ["enable_spg", "disable_spg", "enable_from_args"]


def enable_from_args(diffusion, args):
    """enable_spg with MDM-style args (spg_scale, spg_kernel, spg_start, spg_stop, spg_preset; absent = off)."""
    return enable_spg(
        diffusion,
        getattr(args, "spg_scale", None),
        getattr(args, "spg_kernel", None),
        getattr(args, "spg_start", 0.0),
        getattr(args, "spg_stop", 1.0),
        preset=getattr(args, "spg_preset", None),
    )
