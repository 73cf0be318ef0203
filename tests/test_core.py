"""spg_core against the float64 reference, its invariants, and its errors on bad input."""

import pytest
import torch

import spg_core as core
from spg_motion.verify import reference as ref

try:
    from hypothesis import given, settings, strategies as st
except ImportError:  # the Python 3.7 CI job may run without hypothesis
    given = None

LOW = [torch.float16] + ([torch.bfloat16] if hasattr(torch, "bfloat16") else [])
# fp16 stores 11 significant bits (half an ulp = 2**-11 relative), bf16 only 8 (2**-8 = 3.9e-3):
# 2e-3 is met by fp16 with float32 accumulation; for bf16 the bound is its own rounding unit.
LOW_TOL = {torch.float16: 2e-3, getattr(torch, "bfloat16", None): 2.0**-8}


def rel_err(y, want):
    y, want = y.double(), want.double()
    return float(((y - want).abs() / want.abs().clamp(min=1.0)).max())


def lengths_mask(lengths, t):
    """bool [B, 1, 1, T], True on the first lengths[b] frames."""
    return (torch.arange(t)[None, :] < torch.tensor(lengths)[:, None])[:, None, None, :]


@pytest.mark.parametrize("kernel", [1, 3, 5, 7, 31])
@pytest.mark.parametrize("dim", [-1, 1, 0])
@pytest.mark.parametrize("masked", [False, True])
def test_smooth_matches_reference(kernel, dim, masked):
    torch.manual_seed(kernel)
    x = torch.randn(3, 7, 2, 19)
    mask = None
    if masked:
        shape = [1] * 4
        shape[dim] = x.shape[dim]
        shape[0] = 3
        mask = torch.rand(shape) < 0.6
    got = core.smooth(x, kernel, dim, mask)
    assert rel_err(got, ref.smooth(x.double(), kernel, dim, mask)) < 2e-6
    assert got.dtype == x.dtype and got.shape == x.shape


def test_smooth_known_values():
    x = torch.tensor([1.0, 2.0, 4.0, 8.0, 16.0])
    want = [1.5, 7 / 3, 14 / 3, 28 / 3, 12.0]
    assert core.smooth(x, 3).tolist() == pytest.approx(want, rel=1e-6)
    valid = torch.tensor([True, True, True, False, False])  # the last two are padding
    assert core.smooth(x, 3, mask=valid).tolist() == pytest.approx(
        [1.5, 7 / 3, 3.0, 8.0, 16.0]
    )
    assert core.smooth(
        x, 5, mask=torch.tensor([1, 0, 1, 0, 1])
    ).tolist() == pytest.approx([2.5, 2.0, 7.0, 8.0, 10.0])


@pytest.mark.parametrize("c", [0.0, -3.5, 1e4, 123456.0])
def test_constants_preserved(c):
    x = torch.full((2, 5, 1, 196), c)
    mask = lengths_mask([196, 60], 196)
    for k in (3, 5, 31, 393):
        assert torch.allclose(core.smooth(x, k, mask=mask), x, rtol=1e-6, atol=0)


def test_linearity():
    torch.manual_seed(1)
    a, b = torch.randn(2, 4, 3, 1, 50, dtype=torch.float64).unbind(0)
    mask = lengths_mask([50, 33, 12, 1], 50)
    lhs = core.smooth(2.5 * a - 0.5 * b, 7, mask=mask)
    rhs = 2.5 * core.smooth(a, 7, mask=mask) - 0.5 * core.smooth(b, 7, mask=mask)
    assert torch.allclose(lhs, rhs, rtol=0, atol=1e-12)


def test_kernel_one_is_identity():
    x = torch.randn(2, 3, 1, 9)
    assert core.smooth(x, 1) is x
    assert core.smooth(x, 1, mask=lengths_mask([9, 2], 9)) is x


def test_padding_never_leaks_into_real_frames():
    torch.manual_seed(2)
    x = torch.randn(3, 5, 1, 40)
    mask = lengths_mask([40, 25, 3], 40)
    junk = x.clone()
    junk[~mask.expand_as(x)] = float("nan")  # even NaN or huge padding must not leak
    junk[1, :, :, 30:] = 1e30
    for k in (3, 9, 81):
        y, yj = core.smooth(x, k, mask=mask), core.smooth(junk, k, mask=mask)
        real = mask.expand_as(x)
        assert torch.equal(y[real], yj[real])
        assert torch.equal(y[~real], x[~real])  # invalid frames pass through
        assert torch.equal(yj[1, :, :, 30:], junk[1, :, :, 30:])


@pytest.mark.parametrize("dtype", LOW)
def test_low_precision_within_2e3_of_float64(dtype):
    torch.manual_seed(3)
    x = (torch.randn(4, 263, 1, 196) * 3).to(dtype)
    mask = lengths_mask([196, 120, 61, 40], 196)
    want = ref.smooth(x.double(), 9, -1, mask)
    got = core.smooth(x, 9, mask=mask)
    assert got.dtype == dtype
    assert rel_err(got, want) <= LOW_TOL[dtype]
    abar = torch.full((4, 1, 1, 1), 0.7)
    noise = torch.randn(x.shape).to(dtype)
    g = core.spg(
        lambda v: torch.tanh(v.float()).to(v.dtype),
        x,
        abar,
        0.3,
        9,
        mask=mask,
        noise=noise,
    )
    w = ref.spg(
        lambda v: torch.tanh(v),
        x.double(),
        abar.double(),
        0.3,
        9,
        mask=mask,
        noise=noise.double(),
    )
    # the weak call's input is itself rounded to dtype, so spg may add (1 + s) such roundings
    assert g.dtype == dtype and rel_err(g, w) <= 2.5 * LOW_TOL[dtype]


def test_spg_matches_reference_with_drawn_noise():
    x0 = torch.randn(2, 6, 1, 30)
    mask = lengths_mask([30, 17], 30)
    abar = torch.tensor([0.3, 0.9]).view(2, 1, 1, 1)
    den = lambda v: torch.sin(v) + 0.5 * v.roll(
        1, -1
    )  # noqa: E731  nonlinear, mixes frames
    torch.manual_seed(7)
    got = core.spg(den, x0, abar, 0.7, 5, mask=mask)
    torch.manual_seed(7)
    want = ref.spg(den, x0.double(), abar.double(), 0.7, 5, mask=mask)
    assert rel_err(got, want) < 1e-5


def test_scale_zero_makes_no_call_and_no_draw():
    x0 = torch.randn(2, 3, 1, 8)
    state = torch.get_rng_state()

    def den(v):
        raise AssertionError("denoise called with scale 0")

    assert core.spg(den, x0, 0.5, 0, 5) is x0
    assert core.spg(den, x0, 0.5, 0.0, 5, mask=lengths_mask([8, 3], 8)) is x0
    assert torch.equal(torch.get_rng_state(), state)


def test_noise_drawn_by_shape_before_the_weak_call():
    base = torch.randn(2, 8, 1, 3)
    x0 = base.transpose(
        1, 3
    )  # non-contiguous [2, 3, 1, 8]: randn_like would follow the layout
    seen = {}

    def den(v):
        seen["state"] = torch.get_rng_state()
        seen["input"] = v
        return torch.zeros_like(v)

    torch.manual_seed(11)
    core.spg(den, x0, 0.64, 1.0, 3)
    torch.manual_seed(11)
    noise = torch.randn(tuple(x0.shape))
    after = torch.get_rng_state()
    assert torch.equal(seen["state"], after)  # drawn once, before the weak call
    want = 0.8 * core.smooth(x0, 3) + 0.6 * noise
    assert torch.allclose(seen["input"], want, atol=1e-6)


def test_guide_renoise_posterior_noise():
    x, w = torch.randn(2, 4), torch.randn(2, 4)
    assert torch.allclose(core.guide(x, w, 0.3), x + 0.3 * (x - w))
    n = torch.randn(2, 4)
    xt = core.renoise(x, 0.36, n)
    assert torch.allclose(xt, 0.6 * x + 0.8 * n)
    assert torch.allclose(core.posterior_noise(xt, x, 0.36), n, atol=1e-6)
    a = torch.tensor([[0.36], [0.64]])
    assert torch.allclose(
        core.posterior_noise(core.renoise(x, a, n), x, a), n, atol=1e-6
    )


@pytest.mark.parametrize("kernel", [4, 0, -1, -3, 3.0, True, "5", None])
def test_bad_kernel(kernel):
    with pytest.raises(
        ValueError, match=r"kernel.*%s" % repr(kernel).replace("'", ".")
    ):
        core.smooth(torch.zeros(3, 5), kernel)
    with pytest.raises(ValueError, match="kernel"):
        core.spg(lambda v: v, torch.zeros(3, 5), 0.5, 0.3, kernel)


@pytest.mark.parametrize("dim", [2, 5, -3])
def test_bad_dim(dim):
    with pytest.raises(ValueError, match=r"dim.*%d" % dim):
        core.smooth(torch.zeros(3, 5), 3, dim)


@pytest.mark.parametrize("shape", [(3, 4), (2, 5), (1, 1, 5, 1), (3, 5, 1)])
def test_bad_mask(shape):
    with pytest.raises(ValueError, match=r"mask.*%s" % shape[0]):
        core.smooth(torch.zeros(3, 5), 3, mask=torch.ones(shape, dtype=torch.bool))


def test_mask_must_be_a_tensor():
    with pytest.raises(ValueError, match="mask.*list"):
        core.smooth(torch.zeros(3, 5), 3, mask=[1, 0, 1, 1, 1])


@pytest.mark.parametrize(
    "scale", [float("nan"), float("inf"), -float("inf"), "0.3", None, True]
)
def test_bad_scale(scale):
    with pytest.raises(ValueError, match="scale.*%s" % repr(scale).replace("'", ".")):
        core.spg(lambda v: v, torch.zeros(3, 5), 0.5, scale, 3)


@pytest.mark.parametrize(
    "start,stop,name",
    [(-0.1, 1, "start"), (0, 1.5, "stop"), (0.6, 0.4, "start"), (0, -0.5, "stop")],
)
def test_bad_interval(start, stop, name):
    with pytest.raises(
        ValueError, match="--spg_%s.*%s" % (name, start if name == "start" else stop)
    ):
        core.check(0.3, 5, start, stop, prefix="--spg_")


def test_interval_boundaries():
    assert [core.guided_step(i, 10) for i in range(10)] == [True] * 10
    assert [i for i in range(50) if core.guided_step(i, 50, 0.2, 0.6)] == list(
        range(10, 30)
    )
    assert [i for i in range(100) if core.guided_step(i, 100, 0.29, 0.57)] == list(
        range(29, 57)
    )
    assert not any(core.guided_step(i, 7, 0.5, 0.5) for i in range(7))
    assert [i for i in range(7) if core.guided_step(i, 7, 0.0, 0.5)] == [
        0,
        1,
        2,
    ]  # int(3.5) = 3
    assert [i for i in range(7) if core.guided_step(i, 7, 0.5, 1.0)] == [3, 4, 5, 6]
    for n in range(1, 60):
        for a, b in [(0.0, 0.25), (0.1, 0.9), (0.75, 1.0)]:
            assert all(
                core.guided_step(i, n, a, b) == ref.guided_step(i, n, a, b)
                for i in range(n)
            )


def test_presets_and_resolve():
    assert core.PRESETS["mdm-humanml3d"] == {"scale": 0.3, "kernel": 5}
    assert core.PRESETS["motionclr"] == {"scale": 0.1, "kernel": 11}
    assert len(core.PRESETS) == 10
    for p in core.PRESETS.values():
        core.check(p["scale"], p["kernel"])
    assert core.resolve() == (0.0, 5)
    assert core.resolve("gmd-cfg") == (0.25, 3)
    assert core.resolve("gmd-cfg", kernel=7) == (0.25, 7)
    assert core.resolve("gmd-cfg", scale=0) == (0, 3)
    with pytest.raises(ValueError, match="preset.*'mdm'"):
        core.resolve("mdm")


def test_no_host_read_on_the_step_path(monkeypatch):
    x0 = torch.randn(2, 3, 1, 12)
    mask, abar = lengths_mask([12, 5], 12), torch.tensor([0.2, 0.8]).view(2, 1, 1, 1)

    def forbidden(*a, **k):
        raise AssertionError("host read on the per-step path")

    for name in ("item", "tolist", "__bool__", "__float__", "__int__", "numpy", "cpu"):
        monkeypatch.setattr(torch.Tensor, name, forbidden)
    core.spg(lambda v: v * 0.5, x0, abar, 0.3, 5, mask=mask)
    core.spg(lambda v: v * 0.5, x0, 0.5, 0.3, 5, mask=mask.float())


def test_dtype_and_device_preserved():
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for dev in devices:
        for dtype in [torch.float32, torch.float64] + LOW:
            x = torch.randn(2, 3, 1, 10).to(dev, dtype)
            assert (
                core.smooth(x, 3, mask=lengths_mask([10, 4], 10).to(dev)).dtype == dtype
            )
            out = core.guide(x, x * 0.5, 0.3)
            assert out.dtype == dtype and out.device == x.device
            out = core.renoise(x, torch.tensor(0.5, device=dev), x)
            assert out.dtype == dtype and out.device == x.device


def test_integer_input_is_refused():
    with pytest.raises(
        ValueError, match="x must be a floating point tensor, got torch.int64"
    ):
        core.smooth(torch.arange(10), 3)


if given is not None:

    @settings(max_examples=150, deadline=None)
    @given(
        t=st.integers(1, 30),
        b=st.integers(1, 3),
        k=st.integers(0, 20).map(lambda i: 2 * i + 1),
        lengths=st.lists(st.integers(0, 30), min_size=3, max_size=3),
        seed=st.integers(0, 2**16),
    )
    def test_property_smooth_matches_reference(t, b, k, lengths, seed):
        torch.manual_seed(seed)
        x = torch.randn(b, 4, 1, t)
        mask = lengths_mask([min(n, t) for n in lengths[:b]], t)
        assert (
            rel_err(core.smooth(x, k, mask=mask), ref.smooth(x.double(), k, -1, mask))
            < 2e-6
        )
