"""The upstreams' own evaluation outputs, parsed: metric -> (mean, 95% half-width or None).

The formats are the upstreams' logging code, not ours (file:line at the pinned commits):

- ``summary``: the ``========== NAME Summary ==========`` blocks that MDM's ``eval/eval_humanml.py``
  (l.210-227) writes, and its copies in GMD, OmniControl, CondMDI, PriorMDM, MotionCLR
  (``eval/eval_t2m.py`` l.200-219, only with ``--replication_times`` > 1) and MotionDiffuse:
  ``---> [LOADER] Mean: %.4f CInterval: %.4f``, ``---> [LOADER](top 1) Mean: %.4f CInt: %.4f;...``,
  and CondMDI's / GMD's ``(traj_fail_20cm): Mean: %.4f CInt: %.4f; ...`` (1.96 std / sqrt(R));
- ``replications``: the per-replication lines ``---> [LOADER] FID: %.4f`` and
  ``---> [LOADER] R_precision: (top 1): %.4f ...`` (MDM's l.61-127, MotionCLR's l.54-119), averaged
  here, for a run without a summary (MotionCLR's default single replication);
- ``a2m_yaml``: MDM's ``eval/eval_humanact12_uestc.py`` yaml (l.40-46): per-seed strings under
  ``feats`` (``fid_gen``, ``accuracy_gen``, ...; UESTC per split: ``fid_gen_test``), averaged here
  with 1.96 std / sqrt(n); the unconstrained metrics in ``feats`` too (``fid_unconstrained``: a
  numpy scalar, or one value per repetition with the comparison patch's
  ``--unconstrained_repetitions``), read without running any code.

The generated motions' loader is the one that is not ``ground truth`` (MDM's ``vald``, MotionCLR's
``text2motion``); ``pick`` takes it.
"""

import base64
import math
import re
from typing import Dict, List, Optional, Tuple

Value = Tuple[
    float, Optional[float]
]  # (mean, 95% half-width, None when the log has none)

SUMMARY = re.compile(r"^========== (.+) Summary ==========\s*$")
SCALAR = re.compile(r"^---> \[(.+?)\] Mean: (\S+) CInterval: (\S+)\s*$")
TOPK = re.compile(r"\(top (\d+)\) Mean: (\S+?) CInt: (\S+?);")
NAMED = re.compile(r"\(([^()]+(?:\(m\))?)\): Mean: (\S+?) CInt: (\S+?);")
LOADER = re.compile(r"^---> \[(.+?)\]")
REPLICATION_LINE = re.compile(r"^---> \[(.+?)\] ([A-Za-z_ ]+?): (\S+?)s?\s*$")
REPLICATION_TOPK = re.compile(r"\(top (\d+)\): (\S+)")
# per-replication names that the Summary blocks spell otherwise (eval_t2m.py / eval_humanml.py)
SUMMARY_NAMES = {"Multimodality": "MultiModality"}


def _f(text: str) -> float:
    return float(text)


def summary(text: str) -> Dict[str, Dict[str, Value]]:
    """{loader: {metric: (mean, ci)}} of the Summary blocks; top-k metrics as 'R_precision top1' etc."""
    out = {}  # type: Dict[str, Dict[str, Value]]
    metric = None
    for line in text.splitlines():
        m = SUMMARY.match(line)
        if m:
            metric = m.group(1)
            continue
        if metric is None or not line.startswith("---> ["):
            continue
        loader = LOADER.match(line).group(1)
        row = out.setdefault(loader, {})
        m = SCALAR.match(line)
        if m:
            row[metric] = (_f(m.group(2)), _f(m.group(3)))
            continue
        topk = TOPK.findall(line)
        if topk:
            for k, mean, ci in topk:
                row["%s top%s" % (metric, k)] = (_f(mean), _f(ci))
            continue
        for key, mean, ci in NAMED.findall(line):
            row["%s %s" % (metric, key)] = (_f(mean), _f(ci))
    return out


def replications(text: str) -> Dict[str, Dict[str, Value]]:
    """{loader: {metric: (mean over the replications' lines, ci or None for one)}}."""
    values = {}  # type: Dict[str, Dict[str, List[float]]]
    for line in text.splitlines():
        if not line.startswith("---> [") or " Mean: " in line:
            continue
        loader = LOADER.match(line).group(1)
        if "R_precision:" in line:
            for k, v in REPLICATION_TOPK.findall(line):
                values.setdefault(loader, {}).setdefault(
                    "R_precision top%s" % k, []
                ).append(_f(v))
            continue
        m = REPLICATION_LINE.match(line)
        if m and m.group(2) != "batch_generate_time":
            try:
                v = _f(m.group(3))
            except ValueError:
                continue
            name = SUMMARY_NAMES.get(m.group(2), m.group(2))
            values.setdefault(loader, {}).setdefault(name, []).append(v)
    return {
        loader: {k: mean_ci(v) for k, v in metrics.items()}
        for loader, metrics in values.items()
    }


def mean_ci(v: List[float]) -> Value:
    """(mean, 1.96 std / sqrt(n)) with the population std, as the upstreams' get_metric_statistics; ci None for n = 1."""
    n = len(v)
    mean = sum(v) / n
    if n < 2:
        return mean, None
    std = math.sqrt(sum((x - mean) ** 2 for x in v) / n)
    return mean, 1.96 * std / math.sqrt(n)


def _yaml_loader():
    """A yaml SafeLoader that also reads numpy scalars and tuples (as yaml.dump writes them), running no code."""
    import numpy as np
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def dtype(loader, node):
        args = loader.construct_mapping(node, deep=True)["args"]
        return np.dtype(args[0])

    def scalar(loader, node):
        d, raw = loader.construct_sequence(node, deep=True)
        data = raw if isinstance(raw, bytes) else base64.b64decode(raw)
        return float(np.frombuffer(data, dtype=d)[0])

    for prefix in ("numpy.core", "numpy._core"):
        Loader.add_constructor(
            "tag:yaml.org,2002:python/object/apply:%s.multiarray.scalar" % prefix,
            scalar,
        )
    Loader.add_constructor("tag:yaml.org,2002:python/object/apply:numpy.dtype", dtype)
    Loader.add_constructor(
        "tag:yaml.org,2002:python/tuple",
        lambda loader, node: tuple(loader.construct_sequence(node, deep=True)),
    )
    return Loader


def a2m_yaml(text: str) -> Dict[str, Dict[str, Value]]:
    """{'gen' / 'gt' / 'gt2' / 'unconstrained': {metric: (mean, ci)}} of MDM's action-to-motion yaml."""
    import yaml

    d = yaml.load(text, Loader=_yaml_loader()) or {}
    out = {}  # type: Dict[str, Dict[str, Value]]
    for key, vals in (d.get("feats") or {}).items():
        metric, _, loader = key.rpartition("_")
        if not isinstance(vals, list):  # the unconstrained metrics of one repetition
            vals = [vals]
        nums = [float(v) for v in vals if v is not None and str(v) != "nan"]
        if nums:
            out.setdefault(loader, {})[metric] = mean_ci(nums)
    return out


PARSERS = {"summary": summary, "replications": replications, "a2m_yaml": a2m_yaml}


def pick(
    parsed: Dict[str, Dict[str, Value]], prefer: Tuple[str, ...] = ()
) -> Dict[str, Value]:
    """The generated motions' metrics: the first of prefer found, else the one loader not 'ground truth'."""
    for name in prefer:
        if name in parsed:
            return parsed[name]
    rest = [k for k in parsed if k != "ground truth"]
    if len(rest) != 1:
        raise ValueError(
            "cannot tell the generated motions' loader among %s" % sorted(parsed)
        )
    return parsed[rest[0]]
