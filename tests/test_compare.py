"""spg_motion.compare: the comparison methods' weak terms, their off switch and their bad input.

Their values against the float64 transcriptions in spg_motion/verify/reference.py are the rows
``compare: ... vs reference`` of ``spg-verify`` (tested in test_verify.py);
here: what each weak call receives, scale 0 = no call and no draw, errors that name the argument.
"""

import pytest
import torch

import spg_core
from spg_motion import compare
from spg_motion.verify import checks


def _recorder(out):
    seen = []

    def denoise(arg):
        seen.append(arg)
        return out

    return denoise, seen


def test_icg_weak_call_gets_uniform_random_labels_drawn_from_the_global_generator():
    x0, weak = torch.randn(500, 3, 1, 8), torch.randn(500, 3, 1, 8)
    denoise, seen = _recorder(weak)
    torch.manual_seed(0)
    labels = torch.zeros(500, dtype=torch.long)
    got = compare.icg(denoise, x0, 0.5, lambda: compare.random_labels(6, labels))
    torch.manual_seed(0)
    want_labels = torch.randint(6, (500,))
    assert torch.equal(seen[0], want_labels)
    assert set(seen[0].tolist()) == set(range(6))
    assert torch.allclose(got, x0 + 0.5 * (x0 - weak))


def test_sg_weak_call_is_told_a_higher_noise_level_clipped_to_the_last():
    x0, weak = torch.randn(3, 2, 1, 5), torch.randn(3, 2, 1, 5)
    denoise, seen = _recorder(weak)
    got = compare.sg(denoise, x0, torch.tensor([0, 30, 48]), 0.3, 2, 50)
    assert seen[0].tolist() == [2, 32, 49]
    assert torch.allclose(got, x0 + 0.3 * (x0 - weak))


def test_spg_posterior_noise_renoises_with_the_prediction_s_own_noise():
    x_t, x0 = torch.randn(2, 3, 1, 9), torch.randn(2, 3, 1, 9)
    denoise, seen = _recorder(torch.zeros_like(x0))
    before = torch.get_rng_state()
    compare.spg_posterior_noise(denoise, x0, x_t, 0.6, 0.2, 3)
    assert torch.equal(torch.get_rng_state(), before)  # deterministic: no draw
    # sqrt(abar) smooth(x0) + sqrt(1 - abar) eps(x_t, x0) = x_t - sqrt(abar) (x0 - smooth(x0))
    want = x_t - 0.6**0.5 * (x0 - spg_core.smooth(x0, 3))
    assert torch.allclose(seen[0], want, atol=1e-5)


def test_spg_both_axes_smooths_features_too_and_leaves_padding_alone():
    x0 = torch.randn(2, 6, 1, 10)
    mask = torch.ones(2, 1, 1, 10, dtype=torch.bool)
    mask[1, ..., 7:] = False
    noise = torch.zeros_like(x0)
    denoise, seen = _recorder(x0)
    compare.spg_both_axes(denoise, x0, 1.0, 0.3, 3, mask=mask, noise=noise)
    both = spg_core.smooth(spg_core.smooth(x0, 3, -1, mask), 3, 1, mask)
    assert torch.allclose(seen[0], both)  # abar 1: the weak input is the smoothed x0
    assert not torch.allclose(seen[0], spg_core.smooth(x0, 3, -1, mask))
    assert torch.equal(seen[0][1, ..., 7:], x0[1, ..., 7:])


@pytest.mark.parametrize(
    "call",
    [
        lambda d, x: compare.icg(
            d, x, 0, lambda: compare.random_labels(6, x[:, 0, 0, 0].long())
        ),
        lambda d, x: compare.sg(d, x, torch.zeros(2, dtype=torch.long), 0.0, 2, 50),
        lambda d, x: compare.spg_posterior_noise(d, x, x, 0.5, 0, 3),
        lambda d, x: compare.spg_both_axes(d, x, 0.5, 0.0, 3),
        lambda d, x: compare.guided_diffusion(
            lambda *a, **k: d(a), x, torch.zeros(2), x, {"y": {}}, 50, 0.0, 0.0, None
        ),
    ],
)
def test_scale_zero_returns_the_prediction_with_no_call_and_no_draw(call):
    x0 = torch.randn(2, 3, 1, 4)
    denoise, seen = _recorder(x0)
    before = torch.get_rng_state()
    assert call(denoise, x0) is x0
    assert seen == [] and torch.equal(torch.get_rng_state(), before)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda d, x: compare.icg(d, x, float("nan"), lambda: 0), "scale"),
        (lambda d, x: compare.random_labels(0, x), "n_classes"),
        (lambda d, x: compare.sg(d, x, torch.zeros(2), 0.3, 0, 50), "shift"),
        (lambda d, x: compare.sg(d, x, torch.zeros(2), 0.3, 1.5, 50), "shift"),
        (lambda d, x: compare.sg(d, x, torch.zeros(2), 0.3, 2, 0), "num_timesteps"),
        (lambda d, x: compare.spg_posterior_noise(d, x, x, 0.5, 0.2, 4), "kernel"),
        (lambda d, x: compare.spg_both_axes(d, x, 0.5, 0.2, 2), "kernel"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    x0 = torch.randn(2, 3, 1, 4)
    with pytest.raises(ValueError, match=name):
        call(_recorder(x0)[0], x0)


def test_every_method_matches_its_reference_transcription():
    rows = checks.comparison_methods(seed=1, cases=10)
    assert len(rows) == 5 and all(r.ok for r in rows), rows


def test_random_embedding_is_gaussian_at_the_embedding_s_scale():
    emb = torch.randn(64, 512) * 3.0 + 1.0
    torch.manual_seed(5)
    r = compare.random_embedding(emb)
    torch.manual_seed(5)
    want = torch.randn(64, 512) * emb.std()
    assert torch.equal(r, want) and r.shape == emb.shape and r.dtype == emb.dtype
    assert abs(float(r.std()) - float(emb.std())) < 0.05 and abs(float(r.mean())) < 0.05
    # independent of the sample: the same draw for any embedding with this std
    assert float((r * emb).mean()) < 0.2


def test_sg_steps_maps_1000_step_units():
    assert (
        compare.sg_steps(40, 1000) == 40
    )  # respaced 1000-step models see original timesteps
    assert compare.sg_steps(40, 50) == 2 and compare.sg_steps(20, 50) == 1
    assert (
        compare.sg_steps(80, 50) == 4 and compare.sg_steps(5, 50) == 1
    )  # at least one step
    with pytest.raises(ValueError, match="delta_t"):
        compare.sg_steps(0, 50)


def test_only_one_weak_model_guidance_at_a_time():
    assert compare.check_one([("--spg_scale", 0.0), ("--icg_scale", 0.0)]) is None
    assert (
        compare.check_one([("--spg_scale", 0.0), ("--icg_scale", 0.5)]) == "--icg_scale"
    )
    with pytest.raises(ValueError) as e:
        compare.check_one(
            [("--spg_scale", 0.3), ("--icg_scale", 0.5), ("--sg_scale", 0)]
        )
    assert "--spg_scale and --icg_scale" in str(e.value)


# The paper's Table 7 (supplementary, "Parameters"), transcribed here independently of compare.py:
# (ICG s, SG s, SG delta t) per model and dataset; "-cfg" = the CFG + X column.
TABLE7 = {
    "mdm-humanml3d": (1.5, 0.7, 20),
    "mdm-humanml3d-cfg": (1.0, 1.0, 20),
    "mdm-kit": (1.2, 0.5, 20),
    "mdm-kit-cfg": (0.5, 0.1, 40),
    "motionclr": (0.3, 0.1, 40),
    "motionclr-cfg": (0.3, 0.1, 40),
    "gmd": (0.5, 0.5, 40),
    "gmd-cfg": (0.5, 0.75, 40),
    "omnicontrol-spatial": (0.5, 0.3, 20),
    "omnicontrol-spatial-prompt": (0.7, 1.0, 20),
    "mdm-a2m": (0.5, 0.3, 40),
    "mdm-unconstrained": (None, 0.7, 20),
}


def test_presets_are_table_7():
    assert sorted(compare.PRESETS) == sorted(TABLE7)
    for name, (icg, sg, shift) in TABLE7.items():
        assert compare.resolve(sg_preset=name) == (0.0, sg, shift)
        if icg is None:
            with pytest.raises(ValueError, match="'%s' has no ICG" % name):
                compare.resolve(icg_preset=name)
        else:
            assert compare.resolve(icg_preset=name) == (icg, 0.0, None)
    # every SPG preset's model has ICG/SG presets of the same name
    assert set(spg_core.PRESETS) <= set(compare.PRESETS)


def test_presets_explicit_values_win_and_unknown_names_are_errors():
    assert compare.resolve("mdm-kit", "mdm-kit", 0.25, None, 7) == (0.25, 0.5, 7)
    with pytest.raises(ValueError, match="preset must be one of .*'nope'"):
        compare.resolve(sg_preset="nope")
