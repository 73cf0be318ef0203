"""Helpers that several upstream children share (they run inside the upstream's process).

Python 3.7 + torch 1.7.1 compatible. Nothing here imports upstream code at import time:
the guided-diffusion helpers (``float64_sampling``, ``parse``, ``write_args_json``,
``absent_err``, ``spaced_x0``) import ``diffusion`` / ``utils`` of the tree on ``sys.path``
when called.
"""

import argparse
import contextlib
import importlib.util
import io
import json
import os
import sys
import warnings
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence
from typing import Tuple
from unittest import mock

import torch

from spg_motion.patches import CORE
from spg_motion.verify.mocks import MockDenoiser
from spg_motion.verify.table import Row

OFF = (0.0, 5, 0.0, 1.0)  # (scale, kernel, start, stop) of absent SPG settings
# Python-level reads of tensor values on the host.
HOST_READS = ("item", "tolist", "__int__", "__float__", "__bool__", "__index__")


# ---------------------------------------------------------------- process setup and roles


def setup(np_float: bool = False) -> None:
    """One torch thread (same arithmetic in both roles' processes); optionally the np.float shim."""
    torch.set_num_threads(1)
    if np_float:
        shim_np_float()


def shim_np_float() -> None:
    """np.float = float when numpy lacks it (removed in 1.24; upstream quaternion modules read it)."""
    import numpy as np

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if not hasattr(np, "float"):
            np.float = float


def save_base(work: str, name: str, saved: Any) -> None:
    """torch.save what role base hands to role patched, as WORK/NAME_base.pt."""
    torch.save(saved, os.path.join(work, name + "_base.pt"))


def load_base(work: str, name: str) -> Any:
    """What role base saved with save_base(work, name, ...)."""
    return torch.load(os.path.join(work, name + "_base.pt"))


def load_by_path(name: str, path: str, register: bool = False):
    """Execute the Python file path as module name (in sys.modules first if register)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    if register:
        sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------- counting


@contextlib.contextmanager
def count_calls(owner: Any, names: Iterable[str], counter: List[int]):
    """Count calls of owner's attributes names (a class's methods or an instance's) in counter[0]."""
    saved = {}
    for name in names:
        orig = getattr(owner, name, None)
        if orig is None:
            continue
        saved[name] = (orig, name in vars(owner))
        setattr(owner, name, _counting(orig, counter))
    try:
        yield counter
    finally:
        for name, (orig, own) in saved.items():
            if own:
                setattr(owner, name, orig)
            else:
                delattr(owner, name)


def _counting(orig: Callable, counter: List[int]) -> Callable:
    """orig, adding 1 to counter[0] per call."""

    def wrap(*a, **k):
        counter[0] += 1
        return orig(*a, **k)

    return wrap


def count_host_reads(counter: List[int]):
    """Count Python-level reads of tensor values (item, int, float, bool, index, tolist) inside the block."""
    return count_calls(torch.Tensor, HOST_READS, counter)


def host_reads(fn: Callable[[], Any], outside: Optional[type] = None) -> int:
    """How many host reads of tensor values fn() makes (outside: not inside calls of that class,
    e.g. a network that reads its lengths)."""
    reads, inside = [0], [0]

    def call(self, *args, **kwargs):
        with count_host_reads(inside):
            return torch.nn.Module.__call__(self, *args, **kwargs)

    with contextlib.ExitStack() as stack:
        if outside is not None:
            stack.enter_context(
                mock.patch.object(outside, "__call__", call, create=True)
            )
        with count_host_reads(reads):
            fn()
    return reads[0] - inside[0]


def host_read_row(reads: int, base: Dict[str, Any]) -> Row:
    """Host reads of one loop: patched with SPG on (reads) and the adapter == unpatched (base's counts)."""
    err = abs(reads - base["host_reads_off"])
    err += abs(base["host_reads_adapter"] - base["host_reads_off"])
    check = "SPG on, default interval: no extra host read (patch, adapter)"
    return Row(check, 2, err, 0.0)


class LoggingMock(MockDenoiser):
    """MockDenoiser logging (timesteps, grad enabled) + record(x) per call, without a host read."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.log = []  # type: List[Tuple[Any, ...]]

    def record(self, x: torch.Tensor) -> Tuple[Any, ...]:
        """Extra fields of a log entry (none here)."""
        return ()

    def forward(self, x, timesteps, y=None):
        entry = (timesteps.detach().clone(), torch.is_grad_enabled())
        self.log.append(entry + self.record(x))
        return super().forward(x, timesteps, y)


def calls_err(steps: Iterable[int], want: Dict[int, int]) -> int:
    """sum over timesteps of |calls seen - calls wanted| (steps: the timestep of every call)."""
    seen = {}  # type: Dict[int, int]
    for ts in steps:
        seen[ts] = seen.get(ts, 0) + 1
    return sum(abs(seen.get(t, 0) - want.get(t, 0)) for t in set(seen) | set(want))


def no_grad_err(log: Iterable[Tuple[int, bool]], want: Dict[int, int], k=1) -> int:
    """Timesteps whose calls (timestep, grad) are not k main calls with grad then the weak ones without."""
    by_t = {}  # type: Dict[int, List[bool]]
    for ts, g in log:
        by_t.setdefault(ts, []).append(g)
    bad = 0
    for t, grads in by_t.items():
        bad += int(grads != [True] * k + [False] * (want.get(t, k) - k))
    return bad


# ---------------------------------------------------------------- errors


def rel_err(a: torch.Tensor, want: torch.Tensor) -> float:
    """max |a - want| / max(1, |want|) (NaN if the shapes differ)."""
    if tuple(a.shape) != tuple(want.shape):
        return float("nan")
    a, want = a.double(), want.double()
    return float(((a - want).abs() / want.abs().clamp(min=1.0)).max())


def worst(*errs: float) -> float:
    """The largest of errs, NaN if any is NaN (Python's max drops a NaN that is not first)."""
    return float("nan") if any(e != e for e in errs) else max(errs)


def scaled_err(a: torch.Tensor, want: torch.Tensor) -> float:
    """max |a - want| / max(1, max |want|): on the sample's scale (NaN if the shapes differ)."""
    if tuple(a.shape) != tuple(want.shape):
        return float("nan")
    d = (a.double() - want.double()).abs().max()
    return float(d / want.double().abs().max().clamp(min=1.0))


def bit_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| exactly (0 iff bit-identical; NaN if shapes/dtypes differ or a NaN appears)."""
    if tuple(a.shape) != tuple(b.shape) or a.dtype != b.dtype:
        return float("nan")
    return float((a.double() - b.double()).abs().max())


def vendored(path: str, project: str, module) -> bool:
    """The file at path is byte-identical to the project's file, and module was imported from it."""
    with open(path, "rb") as f, open(project, "rb") as g:
        same = f.read() == g.read()
    return same and os.path.realpath(module.__file__) == os.path.realpath(path)


def vendored_row(tree: str, spg_core, upstream=None) -> Row:
    """The patched tree's spg_core.py is the project's and the one imported (and upstream's module from TREE)."""
    tree = os.path.realpath(tree)
    ok = vendored(os.path.join(tree, "spg_core.py"), CORE, spg_core)
    if upstream is not None:
        ok = ok and os.path.realpath(upstream.__file__).startswith(tree + os.sep)
    check = "patched tree imports its spg_core.py == project's"
    return Row(check, 1, float(not ok), 0.0)


# ---------------------------------------------------------------- guided-diffusion loops


@contextlib.contextmanager
def float64_sampling(module: str = "diffusion.gaussian_diffusion"):
    """Guided-diffusion sampling in float64 with the same random numbers (float32 draws, widened,
    as the reference draws them): ``_extract_into_tensor`` without its ``.float()``, float64 by
    default (x_T); draws with a generator (mock weights) untouched. module: the tree's.
    """
    gd = importlib.import_module(module)

    saved = gd._extract_into_tensor, torch.randn, torch.randn_like
    randn, dtype = torch.randn, torch.get_default_dtype()

    def extract64(arr, timesteps, broadcast_shape):
        res = torch.from_numpy(arr).to(device=timesteps.device)[timesteps]
        while len(res.shape) < len(broadcast_shape):
            res = res[..., None]
        return res.expand(broadcast_shape)

    def randn32(*size, **kw):
        if kw.get("generator") is not None:
            return randn(*size, **kw)
        want = kw.pop("dtype", None) or torch.get_default_dtype()
        return randn(*size, dtype=torch.float32, **kw).to(want)

    def randn_like32(x, **kw):
        return randn(x.shape, dtype=torch.float32, device=x.device).to(x.dtype)

    new = extract64, randn32, randn_like32
    gd._extract_into_tensor, torch.randn, torch.randn_like = new
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        gd._extract_into_tensor, torch.randn, torch.randn_like = saved
        torch.set_default_dtype(dtype)


def spaced_x0(n: int, spacing, **kw):
    """The tree's SpacedDiffusion over the n-step cosine schedule (x0, fixed small) with extra kwargs."""
    from diffusion import gaussian_diffusion as gd
    from diffusion.respace import SpacedDiffusion, space_timesteps

    return SpacedDiffusion(
        use_timesteps=space_timesteps(n, spacing),
        betas=gd.get_named_beta_schedule("cosine", n),
        model_mean_type=gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        **kw,
    )


# ---------------------------------------------------------------- the upstream CLI


@contextlib.contextmanager
def argv(args: Sequence[str]):
    """sys.argv = args inside the block."""
    old = sys.argv
    sys.argv = list(args)
    try:
        yield
    finally:
        sys.argv = old


def parse(parser: str, argv_model: str, flags, **kwargs):
    """The tree's utils.parser_util.PARSER(**kwargs) on --model_path argv_model + flags (quiet).

    flags: a list of arguments, or one string of them separated by spaces."""
    from utils import parser_util

    flags = flags.split() if isinstance(flags, str) else list(flags)
    with argv([parser, "--model_path", argv_model] + flags):
        with contextlib.redirect_stdout(io.StringIO()):
            return getattr(parser_util, parser)(**kwargs)


def settings_of(obj) -> Tuple[Any, ...]:
    """(spg_scale, spg_kernel, spg_start, spg_stop) of a settings dict, args or a diffusion."""
    keys = ("spg_scale", "spg_kernel", "spg_start", "spg_stop")
    if isinstance(obj, dict):
        return tuple(obj[k] for k in keys)
    return tuple(getattr(obj, k) for k in keys)


def write_args_json(folder: str, model_file: str, **overrides: Any) -> str:
    """args.json of the tree's data/model/diffusion option defaults (+ overrides) in folder; the model path."""
    from utils import parser_util

    p = argparse.ArgumentParser()
    parser_util.add_data_options(p)
    parser_util.add_model_options(p)
    parser_util.add_diffusion_options(p)
    d = vars(p.parse_args([]))
    d.update(overrides)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "args.json"), "w") as f:
        json.dump(d, f, indent=1)
    return os.path.join(folder, model_file)  # never loaded


def old_args(model_path: str) -> argparse.Namespace:
    """The args.json next to model_path as a namespace (as an old run's args load)."""
    with open(os.path.join(os.path.dirname(model_path), "args.json")) as f:
        return argparse.Namespace(**json.load(f))


def flags_err(cases: Sequence[Tuple[str, Any, Any]], parse, ok: Callable) -> int:
    """(parser, flags, want) cases where ok(parse(parser, flags), want) is false or raises (exit too)."""
    bad = 0
    for parser, flags, want in cases:
        try:
            good = ok(parse(parser, flags), want)
        except BaseException as e:  # SystemExit too
            sys.stderr.write("%s %s: %r\n" % (parser, flags, e))
            good = False
        if not good:
            sys.stderr.write("flags %s %s did not give %s\n" % (parser, flags, want))
        bad += int(not good)
    return bad


def good_flags_err(good: Sequence[Tuple[str, Any, Any]], model_path: str, steps: int):
    """(parser, flags, settings) cases whose args or create_gaussian_diffusion(args) differ (or steps do)."""
    from utils.model_util import create_gaussian_diffusion

    def ok(args, want):
        d = create_gaussian_diffusion(args)
        return settings_of(args) == want == settings_of(d) and d.num_timesteps == steps

    return flags_err(good, lambda p, f: parse(p, model_path, f), ok)


def bad_flags_err(bad: Sequence[Tuple[str, Any, str]], parse_flags) -> int:
    """(parser, flags, names) cases that do not exit 2 with a parser error naming each of names
    ('--a' or '--a and --b'); parse_flags(parser, flags), or a model path for parse().
    """
    if isinstance(parse_flags, str):
        path = parse_flags
        parse_flags = lambda p, f: parse(p, path, f)  # noqa: E731
    n = 0
    for parser, flags, names in bad:
        err, code = io.StringIO(), None
        try:
            with contextlib.redirect_stderr(err):
                parse_flags(parser, flags)
        except SystemExit as e:
            code = e.code
        ok = code == 2 and all(x in err.getvalue() for x in names.split(" and "))
        if not ok:
            msg = "bad flags %s %s: exit %r, %r\n"
            sys.stderr.write(msg % (parser, flags, code, err.getvalue()))
        n += int(not ok)
    return n


def absent_err(save_dir: str, old: Optional[argparse.Namespace]) -> int:
    """Diffusions of train args (save_dir) and of an old args namespace whose SPG settings are not off."""
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    with argv(["train", "--save_dir", save_dir]):
        train = parser_util.train_args()
    return sum(settings_of(create_gaussian_diffusion(a)) != OFF for a in (train, old))


def value_error_err(make: Callable[[Any], Any], cases: Sequence[Tuple[Any, str]]):
    """(arg, name) cases where make(arg) does not raise a ValueError naming name."""
    n = 0
    for arg, name in cases:
        try:
            make(arg)
            n += 1
        except ValueError as e:
            n += int(name not in str(e))
    return n


# bad spg_* keyword arguments of a diffusion, and the argument its ValueError must name
BAD_KWARGS = [
    (dict(spg_kernel=4), "spg_kernel"),
    (dict(spg_stop=1.5), "spg_stop"),
    (dict(spg_scale=float("inf")), "spg_scale"),
    (dict(spg_start=0.7, spg_stop=0.2), "spg_start"),
]


def spg_cli_rows(check, good, bad, model_path, steps, absent, make) -> List[Row]:
    """SPG's CLI rows of an MDM-style parser_util: good (parser, flags, settings) reach args and the
    diffusion (row named check); bad exit 2 naming the flag; absent (the upstream's row, or None);
    make(kwargs) raises a ValueError naming each of BAD_KWARGS."""
    bad_check = "bad SPG flags: parser error naming the flag"
    rows = [Row(check, len(good), good_flags_err(good, model_path, steps), 0.0)]
    rows += [Row(bad_check, len(bad), bad_flags_err(bad, model_path), 0.0)]
    check = "bad spg_* kwargs: ValueError naming the argument"
    kwargs = Row(check, len(BAD_KWARGS), value_error_err(make, BAD_KWARGS), 0.0)
    return rows + ([absent] if absent is not None else []) + [kwargs]


def compare_cli_rows(
    work, model_path, good, bad, old=None, make=None, parse_flags=None
):
    """methods.cli_rows through the tree's parsers on the model at model_path: absent = train args
    (WORK/train-compare) and old (default: model_path's args.json); bad kwargs through make
    (default: spaced_x0 over 50 steps); parse_flags(parser, flags) (default: parse on model_path).
    """
    from utils import parser_util
    from utils.model_util import create_gaussian_diffusion

    from spg_motion.verify.upstream import methods

    with argv(["train", "--save_dir", os.path.join(work, "train-compare")]):
        absent = [parser_util.train_args(), old or old_args(model_path)]
    parse_flags = parse_flags or (lambda p, f: parse(p, model_path, f))
    make = make or (lambda kw: spaced_x0(50, [50], **kw))
    return methods.cli_rows(
        good, bad, parse_flags, create_gaussian_diffusion, absent, make
    )
