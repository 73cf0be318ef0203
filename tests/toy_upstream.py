"""A toy upstream for the harness contract's own test: spg_motion.verify.minidiffusion as the "tree".

Its "patch" is the runtime adapter switched on by the diffusion's settings (``diffusion``), so a
correct toy passes every shared row; ``make(..., broken=NAME)`` plants one defect that a row must
catch: ``off`` (SPG off changes the bits), ``interval`` (the patch ignores ``spg_stop``), ``args``
(the args builder reads ``spg_start`` unguarded, the PriorMDM defect of issue 23), ``grad`` (the
weak call runs with grad).
"""

import argparse
from typing import Any, Dict, Optional

import torch

from spg_motion.adapters.guided_diffusion import enable_spg
from spg_motion.verify import minidiffusion, reference as ref
from spg_motion.verify.mocks import make_mask
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, contract, methods

B, C, T, STEPS = 3, 6, 24, 12
LENGTHS = [24, 15, 9]
CASES = [
    contract.spg("ddpm", 0.3, 5),
    contract.spg("ddim interval", 0.5, 3, 0.25, 0.75, extra=dict(loop="ddim")),
    contract.spg("ddim with grad", 0.3, 5, grad=True, extra=dict(loop="ddim")),
]
COMPARE = [
    methods.Case(
        "spg posterior ddpm",
        "spg_posterior",
        dict(spg_scale=0.3, spg_noise="posterior"),
    )
]


def _diffusion(case, settings: Optional[Dict[str, Any]], broken: str = ""):
    d = minidiffusion.MiniDiffusion(ref.betas_for("cosine", STEPS))
    d.spg_scale, d.spg_kernel, d.spg_start, d.spg_stop = 0.0, 5, 0.0, 1.0
    if broken == "off" and settings is None:
        d.betas = d.betas * 1.001
        return minidiffusion.MiniDiffusion(d.betas)
    if settings and settings.get("spg_scale"):
        s = dict(
            dict(spg_kernel=5, spg_start=0.0, spg_stop=1.0, spg_noise="fresh"),
            **settings,
        )
        stop = 1.0 if broken == "interval" else s["spg_stop"]
        scale, kernel, start = s["spg_scale"], s["spg_kernel"], s["spg_start"]
        d = enable_spg(d, scale, kernel, start, stop, noise=s["spg_noise"])
        d.spg_scale, d.spg_kernel, d.spg_start, d.spg_stop = scale, kernel, start, stop
    return d


class Model(common.LoggingMock):
    """The logging mock; with broken='grad' its weak calls (2nd of a step) report grad on."""

    broken = ""

    def forward(self, x, timesteps, y=None):
        out = super().forward(x, timesteps, y)
        if self.broken == "grad" and len(self.log) % 2 == 0:
            self.log[-1] = (self.log[-1][0], True)
        return out


def _sample(d, case, seed: int, broken: str = ""):
    mock = Model(C, pred="x0", layout="bcft", seed=3)
    mock.broken = broken
    loop = d.ddim_sample_loop if case.extra.get("loop") == "ddim" else d.p_sample_loop
    y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
    torch.manual_seed(seed)
    with torch.enable_grad() if case.grad else torch.no_grad():
        out = loop(mock, (B, C, 1, T), model_kwargs=dict(y=y))
    return out.detach().clone(), mock.log


def _reference(case, seed: int):
    mock = Model(C, pred="x0", layout="bcft", seed=3)
    s = dict(dict(spg_kernel=5, spg_start=0.0, spg_stop=1.0), **case.settings)
    spg = dict(
        scale=s["spg_scale"], kernel=s["spg_kernel"], dim=-1, mask=make_mask(LENGTHS, T)
    )
    if case.method == "spg":
        spg.update(start=s["spg_start"], stop=s["spg_stop"])
    else:
        spg["noise"] = "posterior"
    y = dict(mask=make_mask(LENGTHS, T), lengths=torch.tensor(LENGTHS))
    torch.manual_seed(seed)
    return ref.sample(
        mock,
        (B, C, 1, T),
        ref.betas_for("cosine", STEPS),
        method=case.extra.get("loop", "ddpm"),
        model_kwargs=dict(y=y),
        spg=spg,
    )


def _from_args(overrides: Dict[str, Any], broken: str = ""):
    """The toy's create_gaussian_diffusion(args): SPG's settings read with getattr defaults."""
    args = argparse.Namespace(**overrides)
    if broken == "args":
        print(args.spg_start, args.spg_stop)  # the PriorMDM defect: unguarded reads
    keys = dict(spg_kernel=5, spg_start=0.0, spg_stop=1.0)
    s = {k: getattr(args, k, v) for k, v in dict(keys, spg_scale=0.0).items()}
    return _diffusion(CASES[0], s)


def make(tree: str, work: str, role: str, broken: str = "") -> contract.Upstream:
    """The toy for the shared rows (tree: a folder holding a copy of spg_compare.py, for role compare)."""
    return contract.Upstream(
        name="toy",
        cases=CASES,
        compare=COMPARE,
        diffusion=lambda case, s: _diffusion(case, s, broken if role != "base" else ""),
        adapter=lambda d, case: _diffusion(case, case.settings),
        sample=lambda d, case, seed: _sample(d, case, seed, broken),
        reference=_reference,
        float64=None,
        calls_per_step=lambda case: 1,
        steps=lambda d: (d.timestep_map[::-1], d.num_timesteps),
        groups=lambda case: (None, "toy", 1e-4),
        compare_tol=1e-4,
        vendored=lambda: Row(
            "patched tree imports its spg_core.py == project's", 1, 0.0, 0.0
        ),
        from_args=lambda o: _from_args(o, broken),
        cli=lambda: [],
        compare_cli=lambda: [],
    )
