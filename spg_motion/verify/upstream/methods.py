"""The comparison methods' rows, one shape for every upstream: ICG, SG and SAG's noise in the upstream's own loop.

Role ``compare`` of an upstream child runs in a tree with the SPG patch and the comparison patch
(``spg_motion/patches/compare/NAME.patch``) and returns ``rows(up)``. ``up`` is an ``Upstream``:
what differs between upstreams (how to build the diffusion with a method's settings, one sampling
loop with a logging mock, the float64 reference of that loop, the CLI cases); everything else is
here, once:

- the tree imports its ``spg_compare.py``, a byte-identical copy of ``spg_motion/compare.py``;
- with every method off, the tree's loops give the unpatched tree's bits (saved by role ``base``)
  with the same model calls;
- each method (named in the row) in the tree's loop, run in float64, matches the float64
  reference (``spg_motion.verify.reference.sample``'s ``weak=`` or ``spg=dict(noise='posterior')``)
  to ``F64_TOL``, and in float32 to the upstream's tolerance;
- each method adds exactly one model call per step (two with CFG, whose wrapper makes two) and,
  in grad-enabled loops, makes it without grad;
- the CLI: flags reach the diffusion, bad values and two methods at once are parser errors naming
  the flags, absent settings (training args, old args.json) are off.
"""

import os
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import torch

from spg_motion.patches import COMPARE
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common

F64_TOL = 1e-9  # the tree's loop in float64 against the float64 reference

# settings (the diffusion's attributes) of every method off
OFF = dict(spg_scale=0.0, icg_scale=0.0, sg_scale=0.0, sg_shift=None, spg_noise="fresh")
METHOD_NAMES = {
    "icg": "ICG",
    "sg": "SG",
    "spg_posterior": "SPG with SAG's deterministic noise",
}


class Case(NamedTuple):
    """One compare case: a method in a loop of the upstream (extra: what the upstream needs)."""

    name: str
    method: str  # icg, sg or spg_posterior
    settings: Dict[
        str, Any
    ]  # the diffusion's settings (OF OFF's keys) this case turns on
    cfg: bool = False
    grad: bool = False  # a grad-enabled loop: the weak call must run without grad
    extra: Dict[str, Any] = {}


class Upstream(NamedTuple):
    """What the shared rows need from an upstream child (functions of the tree on sys.path)."""

    name: str
    cases: Sequence[Case]
    diffusion: Callable[
        [Case, Optional[Dict[str, Any]]], Any
    ]  # settings None = all off
    # sample(diffusion, case, seed) -> (output, [(timestep of a model call, grad enabled)])
    sample: Callable[[Any, Case, int], Tuple[torch.Tensor, List[Tuple[int, bool]]]]
    reference: Callable[[Case, int], torch.Tensor]  # float64, the method on
    float64: Optional[
        Callable[[], Any]
    ]  # the tree's loop in float64 (a context manager; None: none)
    calls_per_step: Callable[[Case], int]  # model calls of one unguided step
    # steps(diffusion) -> (the original timesteps of a run, in run order; the model's number of
    # original timesteps, SG's clip and the unit of its shift)
    steps: Callable[[Any], Tuple[Sequence[int], int]]
    f32_tol: float
    # off_runs(): [(name, output, steps log)] of the tree with every method off, for the cases whose
    # unpatched runs role base saved as base_off[name] = (output, steps log)
    off_runs: Callable[[], List[Tuple[str, torch.Tensor, List[Tuple[int, bool]]]]]
    base_off: Dict[str, Tuple[torch.Tensor, List[Tuple[int, bool]]]]
    cli: Callable[[], List[Row]]
    seed: Callable[[int], int] = lambda i: 2000 + i


def flags(settings: Dict[str, Any]) -> List[str]:
    """The patched CLI's flags for compare settings (OFF's keys; SPG only with its scale and noise)."""
    out = []
    if settings.get("icg_scale"):
        out += ["--icg_scale", repr(settings["icg_scale"])]
    if settings.get("sg_scale"):
        out += [
            "--sg_scale",
            repr(settings["sg_scale"]),
            "--sg_shift",
            str(settings["sg_shift"]),
        ]
    if settings.get("spg_scale"):
        out += [
            "--spg_scale",
            repr(settings["spg_scale"]),
            "--spg_noise",
            settings["spg_noise"],
        ]
    return out


def vendored_row(tree: str, core_dir: str = "") -> Row:
    """The tree's spg_compare.py is the project's compare.py, and the one imported."""
    import spg_compare

    path = os.path.join(tree, core_dir, "spg_compare.py")
    with open(path, "rb") as f:
        a = f.read()
    with open(COMPARE, "rb") as f:
        b = f.read()
    used = os.path.realpath(spg_compare.__file__) == os.path.realpath(path)
    return Row(
        "compare: the tree imports its spg_compare.py == project's compare.py",
        1,
        float(not (a == b and used)),
        0.0,
    )


def told(case: Case, run: Sequence[int], original: int, k: int) -> List[int]:
    """The timesteps the model is told, call by call: at each step k main calls, then k weak ones
    (SG's at min(t + shift, original - 1), shift = compare.sg_steps(sg_shift, original)).
    """
    from spg_motion import compare

    out = []
    for t in run:
        weak = t
        if case.method == "sg":
            shift = compare.sg_steps(case.settings["sg_shift"], original)
            weak = min(t + shift, original - 1)
        out += [int(t)] * k + [int(weak)] * k
    return out


def _calls_err(log: Sequence[Tuple[int, bool]], want: Sequence[int]) -> int:
    """Calls out of place: |len difference| + positions where the told timestep differs."""
    got = [t for t, _ in log]
    return abs(len(got) - len(want)) + sum(int(a != b) for a, b in zip(got, want))


def _grad_err(log: Sequence[Tuple[int, bool]], k: int) -> int:
    """Steps whose calls are not k main calls with grad, then k weak ones without."""
    flags = [g for _, g in log]
    want = ([True] * k + [False] * k) * (len(flags) // (2 * k))
    return abs(len(flags) - len(want)) + sum(int(a != b) for a, b in zip(flags, want))


def rows(up: Upstream, tree: str, core_dir: str = "") -> List[Row]:
    """Every compare row of one upstream (names prefixed 'compare:', the method named in each)."""
    out = [vendored_row(tree, core_dir)]
    bits = calls = 0.0
    off = up.off_runs()
    for name, got, log in off:
        want, want_log = up.base_off[name]
        bits = common.worst(bits, common.bit_diff(got, want))
        calls += abs(len(log) - len(want_log))
        calls += int([t for t, _ in log] != [t for t, _ in want_log])
    out += [
        Row(
            "compare: every method off: loops bit-identical to unpatched",
            len(off),
            bits,
            0.0,
        ),
        Row("compare: every method off: same model calls", len(off), calls, 0.0),
    ]
    by = {}  # type: Dict[str, Dict[str, List[float]]]
    for i, case in enumerate(up.cases):
        d = up.diffusion(case, dict(OFF, **case.settings))
        seed = up.seed(i)
        got, log = up.sample(d, case, seed)
        ref = up.reference(case, seed)
        k = up.calls_per_step(case)
        run, original = up.steps(d)
        acc = by.setdefault(case.method, dict(f64=[], f32=[], calls=[], grad=[]))
        if up.float64 is not None:
            with up.float64():
                got64, _ = up.sample(d, case, seed)
            acc["f64"].append(common.rel_err(got64, ref))
        acc["f32"].append(common.rel_err(got, ref))
        acc["calls"].append(_calls_err(log, told(case, run, original, k)))
        if case.grad:
            acc["grad"].append(_grad_err(log, k))
    for method, acc in by.items():
        what, n = METHOD_NAMES[method], len(acc["f32"])
        if acc["f64"]:
            out.append(
                Row(
                    "compare: %s (float64 run) vs reference" % what,
                    n,
                    common.worst(*acc["f64"]),
                    F64_TOL,
                )
            )
        out += [
            Row(
                "compare: %s (float32) vs reference" % what,
                n,
                common.worst(*acc["f32"]),
                up.f32_tol,
            ),
            Row(
                "compare: %s: +1 model call per step, at its timestep" % what,
                n,
                sum(acc["calls"]),
                0.0,
            ),
        ]
        if acc["grad"]:
            out.append(
                Row(
                    "compare: %s: weak call without grad" % what,
                    len(acc["grad"]),
                    sum(acc["grad"]),
                    0.0,
                )
            )
    return out + up.cli()


def cli_rows(
    good: Sequence[Tuple[str, Sequence[str], Dict[str, Any]]],
    bad: Sequence[Tuple[str, Sequence[str], str]],
    parse: Callable[[str, Sequence[str]], Any],
    make: Callable[[Any], Any],
    absent: Sequence[Any],
    kwargs: Callable[[Dict[str, Any]], Any],
) -> List[Row]:
    """The CLI rows: good (parser, flags, settings) reach args and make(args) (the diffusion); bad
    (parser, flags, flag) exit 2 naming flag (two methods at once name both); absent (arg namespaces)
    give settings off; kwargs(bad settings) raise a ValueError naming the setting."""
    import contextlib
    import io
    import sys

    def settings(obj) -> Dict[str, Any]:
        return {k: getattr(obj, k, OFF[k]) for k in OFF if k != "spg_scale"}

    n_good = 0
    for parser, flags, want in good:
        want = {k: v for k, v in dict(OFF, **want).items() if k != "spg_scale"}
        try:
            args = parse(parser, flags)
            ok = settings(args) == want and settings(make(args)) == want
        except BaseException as e:  # SystemExit too
            sys.stderr.write("compare flags %s %s: %r\n" % (parser, flags, e))
            ok = False
        if not ok:
            sys.stderr.write(
                "compare flags %s %s did not give %s\n" % (parser, flags, want)
            )
        n_good += int(not ok)
    n_bad = 0
    for parser, flags, name in bad:
        err, code = io.StringIO(), None
        try:
            with contextlib.redirect_stderr(err):
                parse(parser, flags)
        except SystemExit as e:
            code = e.code
        ok = code == 2 and all(n in err.getvalue() for n in name.split(" and "))
        if not ok:
            sys.stderr.write(
                "compare bad flags %s %s: exit %r, %r\n"
                % (parser, flags, code, err.getvalue())
            )
        n_bad += int(not ok)
    off = sum(int(settings(make(a)) != settings(argparse_off())) for a in absent)
    kw = common.value_error_err(
        kwargs,
        [
            (dict(icg_scale=float("nan")), "icg_scale"),
            (dict(sg_scale=0.3, sg_shift=0), "sg_shift"),
            (dict(sg_scale=0.3), "sg_shift"),
            (dict(spg_noise="pink"), "spg_noise"),
            (dict(icg_scale=0.5, sg_scale=0.3, sg_shift=4), "icg_scale and sg_scale"),
        ],
    )
    return [
        Row("compare: flags parse and reach the diffusion", len(good), n_good, 0.0),
        Row(
            "compare: bad flags / two methods at once: parser error naming the flags",
            len(bad),
            n_bad,
            0.0,
        ),
        Row(
            "compare: absent settings (train args, old args.json): off",
            len(absent),
            off,
            0.0,
        ),
        Row("compare: bad kwargs: ValueError naming the setting", 5, kw, 0.0),
    ]


def argparse_off():
    """A namespace with every method off, as settings() reads it."""
    import argparse

    return argparse.Namespace(**OFF)


def reproduce_rows(
    upstream: str, parse: Callable[[str, Sequence[str]], Any]
) -> List[Row]:
    """One row per spg_motion.reproduce table of this upstream: every row's command line, parsed by the
    tree's own parser (parse(parser name, the script's arguments)), gives the settings it names
    (comparison methods, SPG's preset, the CFG scale)."""
    import sys

    import spg_core
    from spg_motion.reproduce import tables

    out = []
    for key, table in sorted(tables.TABLES.items()):
        if table.upstream != upstream:
            continue
        bad = n = 0
        for row in tables.applicable(table):
            argv = tables.command(table, row)
            i = argv.index(table.model_flag)
            script = [a for k, a in enumerate(argv[3:], 3) if k not in (i, i + 1)]
            n += 1
            try:
                args = parse(table.parser, script)
                want = tables.expected_settings(script)
                got = {k: getattr(args, k) for k in want}
                ok = got == want
                if "--spg_preset" in script:
                    preset = script[script.index("--spg_preset") + 1]
                    ok = ok and args.spg_scale == spg_core.PRESETS[preset]["scale"]
                if "--guidance_param" in script:
                    g = float(script[script.index("--guidance_param") + 1])
                    ok = ok and float(args.guidance_param) == g
            except BaseException as e:  # SystemExit too
                sys.stderr.write("reproduce %s %s: %r\n" % (key, row, e))
                ok = False
            if not ok:
                sys.stderr.write(
                    "reproduce %s %s: %s did not parse to its settings\n"
                    % (key, row, script)
                )
            bad += int(not ok)
        out.append(
            Row(
                "compare: reproduce %s: every row's command parses to its settings"
                % key,
                n,
                bad,
                0.0,
            )
        )
    return out


def reference_methods(
    case: Case,
    steps: int,
    mask=None,
    kernel: int = 5,
    dim: int = -1,
    encode: Optional[Callable] = None,
    independent: Optional[Callable] = None,
) -> Dict[str, Any]:
    """The spg= / weak= arguments of reference.sample for a compare case: SAG's noise, SG's shift
    (sg_steps in the model's `steps`), ICG's independent condition (independent(kwargs), default:
    y['text_embed'] = reference.random_embedding(encode(y['text'])))."""
    from spg_motion import compare
    from spg_motion.verify import reference as ref

    s = case.settings
    if case.method == "spg_posterior":
        spg = dict(
            scale=s["spg_scale"], kernel=kernel, dim=dim, mask=mask, noise="posterior"
        )
        return dict(spg=spg, weak=None)
    if case.method == "sg":
        weak = dict(
            method="sg",
            scale=s["sg_scale"],
            shift=compare.sg_steps(s["sg_shift"], steps),
        )
        return dict(spg=None, weak=weak)
    if independent is None:

        def independent(kwargs):
            emb = ref.random_embedding(encode(kwargs["y"]["text"]))
            return dict(kwargs, y=dict(kwargs["y"], text_embed=emb))

    return dict(
        spg=None, weak=dict(method="icg", scale=s["icg_scale"], kwargs=independent)
    )
