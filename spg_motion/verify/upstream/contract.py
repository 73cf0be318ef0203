"""The upstream harness contract: an upstream file says what is special about it, every row is made here.

An upstream's harness file (``spg_motion/verify/upstream/NAME.py``) builds one ``Upstream``: its
SPG cases and comparison cases (``Case``), how to build its diffusion with given settings, its
sampling loop around a logging mock, its float64 reference, its adapter and its CLI rows; and
ends with ``child = contract.child(make)``, ``make(tree, work, role) -> Upstream``. The rows, by role:

- ``base`` (the unpatched tree): every SPG case sampled with SPG off and through the runtime
  adapter, and the host reads of the first case, saved to WORK for role ``patched``;
- ``patched`` (the SPG patch): the tree imports its ``spg_core.py``; SPG off gives the unpatched
  bits with the same model calls; SPG on, run in float64 and in float32, matches
  ``spg_motion.verify.reference.sample`` (tolerance per group of cases); one extra model call per
  guided step (``calls_per_step`` main calls, as many weak ones), none on unguided steps; the weak
  calls without grad in grad-enabled loops; the adapter on the unpatched tree gives the patched
  bits and calls; no extra host read; an args namespace with only ``spg_scale`` and ``spg_kernel``
  guides every step; then the upstream's own rows (``extra``) and its CLI rows;
- ``compare`` (the comparison patch on top): ``spg_motion.verify.upstream.methods.rows`` on the
  comparison cases (``compare``, ``compare_tol``, ``compare_cli``).

``sample`` returns the mock's own call log (``common.LoggingMock.log``: the timesteps tensor told
to the model and whether grad was enabled, one entry per call), read here after the loop, so that
the host reads counted are the loop's own. Python 3.7 compatible.
"""

from typing import Any, Callable, Dict, Iterator, List, NamedTuple, Optional, Sequence
from typing import Tuple

import torch

from spg_motion.verify import reference as ref
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common, methods

F64_TOL = methods.F64_TOL  # the tree's loop in float64 against the float64 reference
Case = methods.Case  # method "spg": settings spg_scale, spg_kernel, spg_start, spg_stop
Log = List[Tuple[int, bool]]
# an args namespace of one's own: scale and kernel, no interval
SPG_ONLY = dict(spg_scale=0.3, spg_kernel=7)


def spg(name: str, scale: float, kernel: int, start=0.0, stop=1.0, **kw) -> Case:
    """An SPG case (kw: cfg, grad, extra)."""
    s = dict(spg_scale=scale, spg_kernel=kernel, spg_start=start, spg_stop=stop)
    return Case(name, "spg", s, **kw)


class Upstream(NamedTuple):
    """What the shared rows need from an upstream (functions of the tree on sys.path)."""

    name: str
    cases: Sequence[Case]  # SPG's
    compare: Sequence[Case]  # ICG, SG, SAG's noise
    # diffusion(case, settings) with these method settings (None: every method off)
    diffusion: Callable[[Case, Optional[Dict[str, Any]]], Any]
    # adapter(unpatched diffusion, case): SPG switched on at the case's settings
    adapter: Callable[[Any, Case], Any]
    # sample(diffusion, case, seed) -> (output, the mock's call log)
    sample: Callable[[Any, Case, int], Tuple[torch.Tensor, List]]
    # reference(case, seed): float64, the case's method on
    reference: Callable[[Case, int], torch.Tensor]
    # float64(): a context running the tree's loop in float64 (None: none)
    float64: Optional[Callable[[], Any]]
    # calls_per_step(case): model calls of one unguided step
    calls_per_step: Callable[[Case], int]
    # steps(diffusion) -> (original timesteps of a run in run order, original count)
    steps: Callable[[Any], Tuple[Sequence[int], int]]
    # groups(case) -> (float64 row label or None, float32 row label, float32 tolerance);
    # None, or a float32 label None: the reference does not model this case's loop
    groups: Callable[[Case], Tuple[Optional[str], str, float]]
    compare_tol: float  # the comparison methods' float32 loops against the reference
    vendored: Callable[
        [], Row
    ]  # the tree imports its spg_core.py (common.vendored_row)
    # from_args(overrides): the diffusion of an args namespace with these set
    from_args: Callable[[Dict[str, Any]], Any]
    cli: Callable[[], List[Row]]  # SPG's flags
    compare_cli: Callable[[], List[Row]]  # the comparison flags (+ reproduce rows)
    # extra(role, saved) -> rows: base adds to saved (returns []), patched reads it
    extra: Callable[[str, Dict[str, Any]], List[Row]] = lambda role, saved: []
    core_dir: str = ""  # where the patch puts spg_core.py / spg_compare.py
    # host_reads(fn): the host reads of fn() that are the loop's (default: all of them)
    host_reads: Callable[[Callable[[], Any]], int] = common.host_reads
    # f32_err(output, reference): the error of the float32 (or float16) rows (default: per element)
    f32_err: Callable[[torch.Tensor, torch.Tensor], float] = common.rel_err
    seed: Callable[[int], int] = lambda i: 1000 + i


def guided(
    tree: str,
    enable_spg: Callable[..., Any],
    module: str = "diffusion.gaussian_diffusion",
    old: Optional[Callable[[], Any]] = None,
) -> Dict[str, Any]:
    """The fields a guided-diffusion fork shares: its adapter, float64 loop, CFG's two calls,
    respaced steps and vendored core, and with old() (a fresh old args namespace) from_args
    through the tree's create_gaussian_diffusion (splat into Upstream; override what differs).
    """
    import importlib

    gd = importlib.import_module(module)
    extra = {}  # type: Dict[str, Any]
    if old is not None:

        def from_args(overrides: Dict[str, Any]):
            from utils.model_util import create_gaussian_diffusion

            args = old()
            vars(args).update(overrides)
            return create_gaussian_diffusion(args)

        extra["from_args"] = from_args
    return dict(
        **extra,
        adapter=lambda d, case: enable_spg(d, *common.settings_of(case.settings)),
        float64=common.float64_sampling,
        calls_per_step=lambda case: 2 if case.cfg else 1,
        steps=lambda d: (d.timestep_map[::-1], d.original_num_steps),
        vendored=lambda: common.vendored_row(tree, __import__("spg_core"), gd),
    )


def child(make: Callable[[str, str, str], Upstream]):
    """The child(role, tree, work) of an upstream file from make(tree, work, role)."""

    def run(role: str, tree: str, work: str) -> Iterator[Row]:
        up = make(tree, work, role)
        if role == "base":
            return iter(_base(up, work))
        if role == "patched":
            return iter(_patched(up, work))
        if role == "compare":
            run = lambda d, case, seed: _run(up, d, case, seed)  # noqa: E731
            return iter(methods.rows(up, common.load_base(work, up.name), run, tree))
        raise ValueError("role must be 'base', 'patched' or 'compare', got %r" % role)

    return run


def _spg_on(up: Upstream, case: Case):
    return up.diffusion(case, case.settings)


def steps_log(log: Sequence[Tuple[Any, ...]]) -> Log:
    """A mock's call log as (original timestep, grad enabled) per call (reads the timesteps)."""
    return [(int(torch.as_tensor(e[0]).reshape(-1)[0]), bool(e[1])) for e in log]


def _run(up: Upstream, d: Any, case: Case, seed: int) -> Tuple[torch.Tensor, Log]:
    """up.sample with its log read: (output, [(original timestep, grad enabled)])."""
    out, log = up.sample(d, case, seed)
    return out, steps_log(log)


def _base(up: Upstream, work: str) -> List[Row]:
    """Unpatched: each case with SPG off and through the adapter; host reads; saved to WORK."""
    saved = {}  # type: Dict[str, Any]
    for i, case in enumerate(up.cases):
        off = _run(up, up.diffusion(case, None), case, up.seed(i))
        on = _run(up, up.adapter(up.diffusion(case, None), case), case, up.seed(i))
        saved[case.name] = dict(off=off, adapter=on)
    case, seed = up.cases[0], up.seed(0)
    d_off = up.diffusion(case, None)
    d_on = up.adapter(up.diffusion(case, None), case)
    saved["host_reads_off"] = up.host_reads(lambda: up.sample(d_off, case, seed))
    saved["host_reads_adapter"] = up.host_reads(lambda: up.sample(d_on, case, seed))
    up.extra("base", saved)
    common.save_base(work, up.name, saved)
    return []


def want_calls(up: Upstream, case: Case, d: Any, on: bool) -> Dict[int, int]:
    """Model calls per original timestep: calls_per_step, twice that on a guided step; a timestep
    that steps() lists again (a second take) adds its calls again, guided as at its first place.
    """
    run, _ = up.steps(d)
    k = up.calls_per_step(case)
    first = {}  # type: Dict[int, int]
    for t in run:
        first.setdefault(int(t), len(first))  # the step's index in the schedule
    _, _, start, stop = common.settings_of(case.settings)
    want = {}  # type: Dict[int, int]
    for t in run:
        g = on and ref.guided_step(first[int(t)], len(first), start, stop)
        want[int(t)] = want.get(int(t), 0) + k * (1 + int(g))
    return want


def _calls(log: Log) -> List[int]:
    return [t for t, _ in log]


def _patched(up: Upstream, work: str) -> List[Row]:
    """SPG's rows of the patched tree (module docstring), then the upstream's extra and CLI rows."""
    base = common.load_base(work, up.name)
    off_bits = off_calls = on_calls = ad_bits = ad_calls = no_grad = 0.0
    n_grad = 0
    f64 = {}  # type: Dict[str, List[float]]
    f32 = {}  # type: Dict[Tuple[str, str, float], List[float]]
    for i, case in enumerate(up.cases):
        seed, got = up.seed(i), base[case.name]
        d_off = up.diffusion(case, None)
        off, log = _run(up, d_off, case, seed)
        off_bits = common.worst(off_bits, common.bit_diff(off, got["off"][0]))
        off_calls += abs(len(log) - len(got["off"][1]))
        off_calls += common.calls_err(_calls(log), want_calls(up, case, d_off, False))
        d_on = _spg_on(up, case)
        on, log = _run(up, d_on, case, seed)
        want = want_calls(up, case, d_on, True)
        on_calls += common.calls_err(_calls(log), want)
        ad_bits = common.worst(ad_bits, common.bit_diff(on, got["adapter"][0]))
        ad_calls += abs(len(log) - len(got["adapter"][1]))
        ad_calls += int(_calls(log) != _calls(got["adapter"][1]))
        if case.grad:
            k = up.calls_per_step(case)
            no_grad += common.no_grad_err(log, want, k)
            no_grad += common.no_grad_err(got["adapter"][1], want, k)
            n_grad += 2
        g64, g32, tol = up.groups(case) or (None, None, 0.0)
        if g32 is None:  # no whole-loop reference for this case (extra rows check it)
            continue
        want_ref = up.reference(case, seed)
        if g64 is not None and up.float64 is not None:
            with up.float64():
                on64, _ = up.sample(d_on, case, seed)
            f64.setdefault(g64, []).append(common.rel_err(on64, want_ref))
        key = (str(on.dtype).replace("torch.", ""), g32, tol)
        f32.setdefault(key, []).append(up.f32_err(on, want_ref))
    n = len(up.cases)
    rows = [
        up.vendored(),
        Row("SPG off: patched loops bit-identical to unpatched", n, off_bits, 0.0),
        Row("SPG off: same model calls as unpatched", n, off_calls, 0.0),
    ]
    for label, errs in f64.items():
        check = "SPG on: %s (float64 run) vs reference" % label
        rows.append(Row(check, len(errs), common.worst(*errs), F64_TOL))
    for (dtype, label, tol), errs in f32.items():
        check = "SPG on: loops (%s) vs reference, %s" % (dtype, label)
        rows.append(Row(check, len(errs), common.worst(*errs), tol))
    check = "SPG on: +1 model call per guided step, 0 unguided"
    rows.append(Row(check, n, on_calls, 0.0))
    if n_grad:
        check = "SPG on: weak call under no_grad (with_grad loop)"
        rows.append(Row(check, n_grad, no_grad, 0.0))
    rows += [
        Row("adapter on unpatched == patched (bit-identical)", n, ad_bits, 0.0),
        Row("adapter on unpatched: same model calls as patched", n, ad_calls, 0.0),
        _host_read_row(up, base),
        only_scale_and_kernel_row(up),
    ]
    return rows + up.extra("patched", base) + up.cli()


def _host_read_row(up: Upstream, base: Dict[str, Any]) -> Row:
    """Host reads of the first case's loop: patched with SPG on, and the adapter, == unpatched."""
    case = up.cases[0]
    d = _spg_on(up, case)
    reads = up.host_reads(lambda: up.sample(d, case, up.seed(0)))
    return common.host_read_row(reads, base)


def only_scale_and_kernel_row(up: Upstream) -> Row:
    """An args namespace with spg_scale and spg_kernel only: SPG on every step of the first case's loop."""
    import sys

    case = up.cases[0]
    try:
        d = up.from_args(dict(SPG_ONLY))
        ok = common.settings_of(d) == common.settings_of(
            dict(SPG_ONLY, spg_start=0.0, spg_stop=1.0)
        )
        _, log = _run(up, d, case, up.seed(0))
        k = up.calls_per_step(case)
        ok = ok and _calls(log) == [t for t in up.steps(d)[0] for _ in range(2 * k)]
    except Exception as e:
        sys.stderr.write("only spg_scale and spg_kernel given: %r\n" % e)
        ok = False
    check = (
        "SPG on, only spg_scale and spg_kernel given (no interval): every step guided"
    )
    return Row(check, 1, float(not ok), 0.0)
