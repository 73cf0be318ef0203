"""The README's usage example runs as written and guides with one extra call per step."""

import os
import re

import torch

import spg_core

README = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md"
)


def test_readme_example_runs_and_guides():
    text = open(README).read()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(code, "README.md", "exec"), ns)
    abar = torch.linspace(0.99, 0.01, 10)
    calls = []

    def model(x, ts, cond):
        calls.append(1)
        return torch.tanh(x.roll(1, -1) + cond)

    def step(x, x0, t):
        return (
            x0
            if t == 0
            else abar[t - 1].sqrt() * x0
            + (1 - abar[t - 1]).sqrt() * torch.randn(x.shape)
        )

    mask = torch.ones(2, 1, 1, 16, dtype=torch.bool)
    mask[1, ..., 9:] = False
    torch.manual_seed(0)
    off = ns["sample"](model, (2, 3, 1, 16), abar, step, 0.5, mask, scale=0.0)
    assert len(calls) == 10
    torch.manual_seed(0)
    on = ns["sample"](model, (2, 3, 1, 16), abar, step, 0.5, mask)
    assert len(calls) == 10 + 20
    assert on.shape == off.shape and not torch.equal(on, off)
    assert spg_core.PRESETS["mdm-humanml3d"]["scale"] == 0.3
