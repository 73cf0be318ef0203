"""The checks of `python -m spg_motion.verify` that need no upstream checkout: core and adapter vs the float64 reference."""

import random
from typing import List

import numpy as np
import torch

import spg_core as core
from spg_motion.adapters.guided_diffusion import disable_spg, enable_spg
from spg_motion.verify import reference as ref
from spg_motion.verify.minidiffusion import CFG, MiniDiffusion
from spg_motion.verify.mocks import MockDenoiser
from spg_motion.verify.table import Row

# Largest error allowed in units of max(1, |reference|, max |input|), per input dtype
# (float32: a window of up to 81 float32 terms; fp16/bf16: the output rounding).
TOL = {torch.float64: 1e-12, torch.float32: 1e-5, torch.float16: 2e-3}
if hasattr(torch, "bfloat16"):
    TOL[torch.bfloat16] = 2.0**-8  # bf16's own rounding unit: 8 significant bits
LOOP_TOL = 2e-4  # a float32 sampling loop vs the float64 reference after all steps


def _err(y: torch.Tensor, want: torch.Tensor, data: torch.Tensor = None) -> float:
    """max |y - want| / max(1, |want|, max |data|): the error in units of the data (NaN if shapes differ)."""
    if tuple(y.shape) != tuple(want.shape):
        return float("nan")
    if not y.numel():
        return 0.0
    y, want = y.double(), want.double()
    unit = want.abs().clamp(min=1.0)
    if data is not None and data.numel():
        unit = unit.clamp(min=float(data.double().abs().max()))
    return float(((y - want).abs() / unit).max())


def _case(rng: random.Random):
    """A random input: x [shape], time dim, odd kernel, mask (None, bool or 0/1, broadcastable)."""
    ndim = rng.randint(1, 4)
    shape = [rng.randint(1, 5) for _ in range(ndim)]
    dim = rng.randrange(-ndim, ndim)
    shape[dim] = rng.randint(1, 40)
    kernel = rng.choice([1, 3, 5, 7, 9, 11, 31, 2 * shape[dim] + 1])
    mask = None
    if rng.random() < 0.7:
        mshape = [n if rng.random() < 0.5 else 1 for n in shape]
        mshape[dim] = shape[dim] if rng.random() < 0.9 else 1
        mshape = mshape[rng.randint(0, ndim - 1) :] if rng.random() < 0.3 else mshape
        mask = torch.rand(mshape) < 0.7
        if rng.random() < 0.3:
            mask = mask.float()
    return torch.randn(shape) * rng.choice([1.0, 10.0, 1e3]), dim, kernel, mask


def core_vs_reference(cases: int = 400, seed: int = 0) -> List[Row]:
    """smooth, renoise, guide, posterior_noise and spg against the reference, per dtype."""
    rng, rows = random.Random(seed), []
    torch.manual_seed(seed)
    dtypes = [d for d in TOL if d != torch.bfloat16 or hasattr(torch, "bfloat16")]
    for dtype in dtypes:
        worst = 0.0
        for _ in range(cases):
            x, dim, k, mask = _case(rng)
            x = x.to(dtype)
            worst = max(
                worst,
                _err(
                    core.smooth(x, k, dim, mask),
                    ref.smooth(x.double(), k, dim, mask),
                    x,
                ),
            )
        rows.append(Row("smooth %s" % str(dtype)[6:], cases, worst, TOL[dtype]))
    worst = 0.0
    for _ in range(cases // 4):
        x, dim, k, mask = _case(rng)
        a, s = rng.uniform(0.01, 0.99), rng.uniform(-1, 3)
        abar = torch.rand(x.shape[:1] + (1,) * (x.dim() - 1)) * 0.98 + 0.01
        n, w = torch.randn(x.shape), torch.randn(x.shape)
        xd, nd, wd = x.double(), n.double(), w.double()
        worst = max(
            worst,
            _err(core.renoise(x, a, n), ref.renoise(xd, a, nd)),
            _err(core.renoise(x, abar, n), ref.renoise(xd, abar.double(), nd)),
            _err(core.guide(x, w, s), ref.guide(xd, wd, s)),
            _err(core.posterior_noise(x, w, a), ref.posterior_noise(xd, wd, a)),
            _err(
                core.posterior_noise(x, w, abar),
                ref.posterior_noise(xd, wd, abar.double()),
            ),
        )
    rows.append(
        Row(
            "renoise, guide, posterior_noise",
            5 * (cases // 4),
            worst,
            TOL[torch.float32],
        )
    )
    rows.append(_spg_vs_reference(rng, 30))
    rows.append(_interval_vs_reference())
    return rows


def _spg_vs_reference(rng: random.Random, cases: int) -> Row:
    """core.spg with a nonlinear, frame-mixing mock denoiser, noise drawn by each side from one seed."""
    worst = 0.0
    for i in range(cases):
        model = MockDenoiser(nfeats=6, pred="x0", layout="bcft", seed=i)
        t_len = rng.randint(1, 30)
        x0 = torch.randn(3, 6, 1, t_len)
        lengths = [t_len, max(1, t_len // 2), 1]
        mask = torch.arange(t_len)[None, :] < torch.tensor(lengths)[:, None]
        mask = mask[:, None, None, :]
        abar = torch.rand(3, 1, 1, 1) * 0.98 + 0.01
        k, s = rng.choice([1, 3, 5, 9]), rng.choice([0.0, 0.1, 0.3, 1.5])
        ts = torch.full((3,), rng.randrange(1000), dtype=torch.long)
        y = {"action": torch.tensor([0, 1, 2])}
        torch.manual_seed(i)
        got = core.spg(lambda v: model(v, ts, y=y), x0, abar, s, k, mask=mask)
        torch.manual_seed(i)
        want = ref.spg(
            lambda v: model(v, ts, y=y), x0.double(), abar.double(), s, k, mask=mask
        )
        worst = max(worst, _err(got, want))
    return Row("spg (mock denoiser, seeded noise)", cases, worst, 1e-5)


def comparison_methods(seed: int = 0, cases: int = 30) -> List[Row]:
    """spg_motion.compare (ICG with labels and with embeddings, SG, SPG with SAG's noise, SPG on both axes) vs their reference transcriptions."""
    from spg_motion import compare

    rng, worst, calls = random.Random(seed), {}, 0
    for i in range(cases):
        model = MockDenoiser(nfeats=6, pred="x0", layout="bcft", seed=100 + i)
        t_len = rng.randint(2, 30)
        x_t, x0 = torch.randn(3, 6, 1, t_len), torch.randn(3, 6, 1, t_len)
        lengths = torch.tensor([t_len, max(1, t_len // 2), 1])
        mask = (torch.arange(t_len)[None, :] < lengths[:, None])[:, None, None, :]
        abar = torch.rand(3, 1, 1, 1) * 0.98 + 0.01
        k, s = rng.choice([1, 3, 5, 9]), rng.choice([0.0, 0.1, 0.5, 1.5])
        ts = torch.tensor([rng.randrange(50) for _ in range(3)])
        y = {"action": torch.tensor([0, 1, 2])}
        emb = torch.randn(3, model.cond_dim) * rng.choice([0.1, 1.0, 30.0])
        shift = rng.choice([1, 2, 4])

        def count(fn):
            def wrapped(*a):
                nonlocal calls
                calls += 1
                return fn(*a)

            return wrapped

        at = lambda v: model(v, ts, y=y)  # noqa: E731
        pairs = {
            "ICG (random label)": (
                lambda m: m.icg(
                    count(lambda c: model(x_t, ts, y={"action": c})),
                    x0,
                    s,
                    lambda: m.random_labels(6, y["action"]),
                ),
                lambda: ref.icg(lambda c: model(x_t, ts, y={"action": c}), x0, s, 6),
            ),
            "ICG (random embedding)": (
                lambda m: m.icg(
                    count(lambda c: model(x_t, ts, y={"cond": c})),
                    x0,
                    s,
                    lambda: m.random_embedding(emb),
                ),
                lambda: ref.icg_embedding(
                    lambda c: model(x_t, ts, y={"cond": c.float()}), x0, s, emb
                ),
            ),
            "SG (shifted timestep)": (
                lambda m: m.sg(
                    count(lambda u: model(x_t, u, y=y)), x0, ts, s, shift, 50
                ),
                lambda: ref.sg(lambda u: model(x_t, u, y=y), x0, ts, s, shift, 50),
            ),
            "SPG, SAG's deterministic noise": (
                lambda m: m.spg_posterior_noise(
                    count(at), x0, x_t, abar, s, k, mask=mask
                ),
                lambda: ref.spg_posterior_noise(at, x0, x_t, abar, s, k, -1, mask),
            ),
            "SPG smoothed over time and features": (
                lambda m: m.spg_both_axes(count(at), x0, abar, s, k, mask=mask),
                lambda: ref.spg_both_axes(at, x0, abar, s, k, -1, 1, mask),
            ),
        }
        for name, (got, want) in pairs.items():
            before = calls
            torch.manual_seed(i)
            g = got(compare)
            calls_made = calls - before
            torch.manual_seed(i)
            w = want()
            err = _err(g, w)
            if calls_made != int(s != 0):  # one extra call, none at scale 0
                err = float("inf")
            worst[name] = max(worst.get(name, 0.0), err)
    return [
        Row(
            "compare: %s vs reference" % name,
            cases,
            err,
            TOL[torch.float32],
        )
        for name, err in worst.items()
    ]


def _interval_vs_reference() -> Row:
    """guided_step against the reference over n = 1..50, 100, 196 and decimal start/stop."""
    fracs = [0.0, 0.1, 0.25, 0.29, 0.5, 0.57, 0.7, 0.9, 1.0]
    bad = cases = 0
    for n in list(range(1, 51)) + [100, 196]:
        for start in fracs:
            for stop in [f for f in fracs if f >= start]:
                for i in range(n):
                    cases += 1
                    bad += core.guided_step(i, n, start, stop) != ref.guided_step(
                        i, n, start, stop
                    )
    return Row("guided_step interval (mismatches)", cases, float(bad), 0.0)


def _loop_configs():
    """(pred, method, var, cfg, start, stop, spaced, noise) for the loop checks.

    x0 runs on MDM's 50-step cosine schedule. eps runs on 1000 linear steps respaced to 25:
    at the cosine schedule's last step (abar = 1e-6) converting eps to x0 multiplies float32
    rounding by 1/sqrt(abar) = 1000, and the float32 loop drifts from float64 by 4e-3 with
    SPG off already, which would hide the comparison.
    """
    for pred in ("x0", "eps"):
        for method, var in (("ddpm", "small"), ("ddpm", "large"), ("ddim", "small")):
            for cfg in (False, True):
                yield pred, method, var, cfg, 0.0, 1.0, pred == "eps", "fresh"
        yield pred, "ddpm", "small", True, 0.2, 0.6, True, "fresh"
        yield pred, "ddim", "small", False, 0.5, 1.0, pred == "eps", "fresh"
        # the deterministic-noise ablation (the paper's Fig. 3): SAG's noise, no draw
        yield pred, "ddpm", "small", True, 0.0, 1.0, pred == "eps", "posterior"
        yield pred, "ddim", "small", False, 0.2, 0.6, pred == "eps", "posterior"


def adapter_loops(seed: int = 0) -> List[Row]:
    """Whole sampling loops: adapter on MiniDiffusion vs reference.sample; SPG off = same bits, same calls."""
    b, c, t_len, lengths = 4, 8, 40, [40, 31, 17, 5]
    mask = (torch.arange(t_len)[None, :] < torch.tensor(lengths)[:, None])[
        :, None, None, :
    ]
    y = {
        "mask": mask,
        "action": torch.tensor([0, 1, 2, 3]),
        "scale": torch.tensor([2.5, 1.0, 2.5, 0.0]),
    }
    spec = dict(scale=0.3, kernel=5, dim=-1, mask=mask)
    on_err, off_err, call_err, n_on = {"fresh": 0.0, "posterior": 0.0}, 0.0, 0, {}
    for pred, method, var, cfg, start, stop, spaced, noise in _loop_configs():
        if spaced:  # 1000 linear steps respaced to 25, as SpacedDiffusion does
            betas, tmap = ref.respace(ref.betas_for("linear", 1000), range(0, 1000, 40))
        else:  # MDM's released 50-step cosine models
            betas, tmap = ref.betas_for("cosine", 50), list(range(50))
        betas = np.asarray(betas, dtype=np.float64)
        mean_type = "START_X" if pred == "x0" else "EPSILON"
        d = MiniDiffusion(
            betas, tmap, mean_type, "FIXED_SMALL" if var == "small" else "FIXED_LARGE"
        )
        mock = MockDenoiser(nfeats=c, pred=pred, layout="bcft", seed=3)
        model = CFG(mock) if cfg else mock
        loop = d.p_sample_loop if method == "ddpm" else d.ddim_sample_loop
        shape, kw = (b, c, 1, t_len), {"y": y}
        n = d.num_timesteps

        def run():
            mock.calls = 0
            torch.manual_seed(seed)
            return loop(model, shape, model_kwargs=kw), mock.calls

        plain, plain_calls = run()
        enable_spg(d, 0.0, 5)  # scale 0 = off: the object is left as it was
        zero, calls = run()
        off_err = max(off_err, float((zero - plain).abs().max()))
        call_err = max(call_err, abs(calls - plain_calls))
        enable_spg(d, spec["scale"], spec["kernel"], start, stop, noise=noise)
        got, calls = run()
        guided = sum(core.guided_step(i, n, start, stop) for i in range(n))
        call_err = max(call_err, abs(calls - plain_calls - guided * plain_calls // n))
        disable_spg(d)
        again, calls = run()
        off_err = max(off_err, float((again - plain).abs().max()))
        call_err = max(call_err, abs(calls - plain_calls))

        torch.manual_seed(seed)
        want = ref.sample(
            model,
            shape,
            betas,
            tmap,
            method=method,
            var=var,
            pred=pred,
            model_kwargs=kw,
            spg=dict(spec, start=start, stop=stop, noise=noise),
        )
        on_err[noise] = max(on_err[noise], float((got.double() - want).abs().max()))
        n_on[noise] = n_on.get(noise, 0) + 1
    n = sum(n_on.values())
    return [
        Row(
            "adapter loop vs reference (SPG on)",
            n_on["fresh"],
            on_err["fresh"],
            LOOP_TOL,
        ),
        Row(
            "adapter loop vs reference (noise='posterior', Fig. 3 ablation)",
            n_on["posterior"],
            on_err["posterior"],
            LOOP_TOL,
        ),
        Row("adapter off = unguided bits", 2 * n, off_err, 0.0),
        Row("model calls: +1 per guided step", 3 * n, float(call_err), 0.0),
    ]


def run(seed: int = 0) -> List[Row]:
    """Every check that needs no upstream checkout."""
    return (
        core_vs_reference(seed=seed)
        + adapter_loops(seed=seed)
        + comparison_methods(seed=seed)
    )
