"""The comparison methods' rows, one shape for every upstream: ICG, SG and SAG's noise in the upstream's own loop.

Role ``compare`` of an upstream child runs in a tree with the SPG patch and the comparison patch
(``spg_motion/patches/compare/NAME.patch``) and returns ``rows(up, ...)`` of the upstream's
``contract.Upstream`` (its diffusion with a method's settings, its loop with a logging mock, its
float64 reference, its comparison cases and CLI); everything else is here, once:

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
from typing import Any, Callable, Dict, List, NamedTuple, Sequence, Tuple

from spg_motion.patches import COMPARE
from spg_motion.verify.table import Row
from spg_motion.verify.upstream import common

F64_TOL = 1e-9  # the tree's loop in float64 against the float64 reference
SEED = 2000  # the compare case i's seed: SEED + i

# settings (the diffusion's attributes) of every method off
OFF = dict(spg_scale=0.0, icg_scale=0.0, sg_scale=0.0, sg_shift=None, spg_noise="fresh")
METHOD_NAMES = dict(icg="ICG", sg="SG")
METHOD_NAMES["spg_posterior"] = "SPG with SAG's deterministic noise"


class Case(NamedTuple):
    """One compare case: a method in a loop of the upstream (extra: what the upstream needs)."""

    name: str
    method: str  # icg, sg or spg_posterior
    settings: Dict[
        str, Any
    ]  # the diffusion's settings (of OFF's keys) this case turns on
    cfg: bool = False
    grad: bool = False  # a grad-enabled loop: the weak call must run without grad
    extra: Dict[str, Any] = {}


def flags(settings: Dict[str, Any]) -> List[str]:
    """The patched CLI's flags for compare settings (OFF's keys; SPG only with its scale and noise)."""
    s, out = settings, []
    if s.get("icg_scale"):
        out += ["--icg_scale", repr(s["icg_scale"])]
    if s.get("sg_scale"):
        out += ["--sg_scale", repr(s["sg_scale"]), "--sg_shift", str(s["sg_shift"])]
    if s.get("spg_scale"):
        out += ["--spg_scale", repr(s["spg_scale"]), "--spg_noise", s["spg_noise"]]
    return out


def vendored_row(tree: str, core_dir: str = "") -> Row:
    """The tree's spg_compare.py is the project's compare.py, and the one imported."""
    import spg_compare

    path = os.path.join(tree, core_dir, "spg_compare.py")
    ok = common.vendored(path, COMPARE, spg_compare)
    check = "compare: the tree imports its spg_compare.py == project's compare.py"
    return Row(check, 1, float(not ok), 0.0)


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


def rows(up: Any, base: Dict[str, Any], run: Callable, tree: str) -> List[Row]:
    """Every compare row of one upstream (a contract.Upstream: its compare cases, compare_tol and
    compare_cli; base: role base's saved runs; run(diffusion, case, seed) -> (output, steps log)).
    """
    out = [vendored_row(tree, up.core_dir)]
    bits = calls = 0.0
    for i, case in enumerate(up.cases):  # every method off: SPG's cases, off
        got, log = run(up.diffusion(case, None), case, up.seed(i))
        want, want_log = base[case.name]["off"]
        bits = common.worst(bits, common.bit_diff(got, want))
        calls += abs(len(log) - len(want_log))
        calls += int([t for t, _ in log] != [t for t, _ in want_log])
    n, check = len(up.cases), "compare: every method off: "
    check += "loops bit-identical to unpatched"
    out += [Row(check, n, bits, 0.0)]
    out += [Row("compare: every method off: same model calls", n, calls, 0.0)]
    by = {}  # type: Dict[str, Dict[str, List[float]]]
    for i, case in enumerate(up.compare):
        d, seed = up.diffusion(case, dict(OFF, **case.settings)), SEED + i
        got, log = run(d, case, seed)
        want = up.reference(case, seed)
        k, (steps, original) = up.calls_per_step(case), up.steps(d)
        acc = by.setdefault(case.method, dict(f64=[], f32=[], calls=[], grad=[]))
        if up.float64 is not None:
            with up.float64():
                got64, _ = run(d, case, seed)
            acc["f64"].append(common.rel_err(got64, want))
        acc["f32"].append(common.rel_err(got, want))
        acc["calls"].append(_calls_err(log, told(case, steps, original, k)))
        if case.grad:
            acc["grad"].append(_grad_err(log, k))
    for method, acc in by.items():
        what, n, worst = METHOD_NAMES[method], len(acc["f32"]), common.worst
        if acc["f64"]:
            check = "compare: %s (float64 run) vs reference" % what
            out.append(Row(check, n, worst(*acc["f64"]), F64_TOL))
        check = "compare: %s (float32) vs reference" % what
        out.append(Row(check, n, worst(*acc["f32"]), up.compare_tol))
        check = "compare: %s: +1 model call per step, at its timestep" % what
        out.append(Row(check, n, sum(acc["calls"]), 0.0))
        if acc["grad"]:
            check = "compare: %s: weak call without grad" % what
            out.append(Row(check, len(acc["grad"]), sum(acc["grad"]), 0.0))
    return out + up.compare_cli()


def cli_rows(good, bad, parse, make, absent: Sequence[Any], kwargs) -> List[Row]:
    """The CLI rows: good (parser, flags, settings) reach args and make(args) (the diffusion); bad
    (parser, flags, flag) exit 2 naming flag (two methods at once name both); absent (arg namespaces)
    give settings off; kwargs(bad settings) raise a ValueError naming the setting."""

    def settings(obj) -> Dict[str, Any]:
        return {k: getattr(obj, k, OFF[k]) for k in OFF if k != "spg_scale"}

    def ok(args, want) -> bool:
        want = {k: v for k, v in dict(OFF, **want).items() if k != "spg_scale"}
        return settings(args) == want == settings(make(args))

    n_good = common.flags_err(good, parse, ok)
    off = sum(int(settings(make(a)) != settings(argparse_off())) for a in absent)
    kw = common.value_error_err(kwargs, BAD_KWARGS)
    bad_check = (
        "compare: bad flags / two methods at once: parser error naming the flags"
    )
    absent_check = "compare: absent settings (train args, old args.json): off"
    return [
        Row("compare: flags parse and reach the diffusion", len(good), n_good, 0.0),
        Row(bad_check, len(bad), common.bad_flags_err(bad, parse), 0.0),
        Row(absent_check, len(absent), off, 0.0),
        Row("compare: bad kwargs: ValueError naming the setting", 5, kw, 0.0),
    ]


# bad comparison kwargs of a diffusion, and the setting(s) its ValueError must name
BAD_KWARGS = [
    (dict(icg_scale=float("nan")), "icg_scale"),
    (dict(sg_scale=0.3, sg_shift=0), "sg_shift"),
    (dict(sg_scale=0.3), "sg_shift"),
    (dict(spg_noise="pink"), "spg_noise"),
    (dict(icg_scale=0.5, sg_scale=0.3, sg_shift=4), "icg_scale and sg_scale"),
]


def argparse_off():
    """A namespace with every method off, as settings() reads it."""
    import argparse

    return argparse.Namespace(**OFF)


def reproduce_rows(upstream: str, parse: Callable[[str, Sequence[str]], Any]):
    """One row per spg_motion.reproduce table of this upstream: every row's command line, parsed by the
    tree's own parser (parse(parser name, the script's arguments)), gives the settings it names
    (comparison methods, SPG's preset, the CFG scale)."""
    import spg_core
    from spg_motion.reproduce import tables

    def ok(args, script) -> bool:
        want = tables.expected_settings(script)
        good = {k: getattr(args, k) for k in want} == want
        if "--spg_preset" in script:
            preset = script[script.index("--spg_preset") + 1]
            good = good and args.spg_scale == spg_core.PRESETS[preset]["scale"]
        if "--guidance_param" in script:
            g = float(script[script.index("--guidance_param") + 1])
            good = good and float(args.guidance_param) == g
        return good

    out = []
    for key, table in sorted(tables.TABLES.items()):
        if table.upstream != upstream:
            continue
        cases = []
        for row in tables.applicable(table):
            argv = tables.command(table, row)
            i = argv.index(table.model_flag)
            script = [a for k, a in enumerate(argv[3:], 3) if k not in (i, i + 1)]
            cases.append((table.parser, script, script))
        check = "compare: reproduce %s: " % key
        check += "every row's command parses to its settings"
        out.append(Row(check, len(cases), common.flags_err(cases, parse, ok), 0.0))
    return out


def reference_methods(
    case, steps, mask=None, kernel=5, dim=-1, encode=None, independent=None
):
    """The spg= / weak= arguments of reference.sample for a compare case: SAG's noise, SG's shift
    (sg_steps in the model's `steps`), ICG's independent condition (independent(kwargs), default:
    y['text_embed'] = reference.random_embedding(encode(y['text'])))."""
    from spg_motion import compare
    from spg_motion.verify import reference as ref

    s = case.settings
    if case.method == "spg_posterior":
        spg = dict(scale=s["spg_scale"], kernel=kernel, dim=dim, mask=mask)
        return dict(spg=dict(spg, noise="posterior"), weak=None)
    if case.method == "sg":
        shift = compare.sg_steps(s["sg_shift"], steps)
        return dict(spg=None, weak=dict(method="sg", scale=s["sg_scale"], shift=shift))
    if independent is None:

        def independent(kwargs):
            emb = ref.random_embedding(encode(kwargs["y"]["text"]))
            return dict(kwargs, y=dict(kwargs["y"], text_embed=emb))

    weak = dict(method="icg", scale=s["icg_scale"], kwargs=independent)
    return dict(spg=None, weak=weak)
