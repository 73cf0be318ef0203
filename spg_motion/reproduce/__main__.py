"""``python -m spg_motion.reproduce list | run TABLE --upstream DIR | miniature DIR --upstream NAME``: the paper's tables, one command each.

``list`` names the tables (``spg_motion.reproduce.tables``). ``run`` runs the upstream's own
evaluation script once per row (X, ICG, SG, SPG, CFG, CFG + ICG, CFG + SG, CFG + SPG; several
times where the script makes one repetition per run) in the checkout DIR, which needs the SPG and
the comparison patch (``spg-patch apply NAME DIR --compare``), the upstream's data and weights.
It first checks that every file the script reads is there (an error names the path and the
upstream's flag for it). After each row it finds the output the script wrote (a new or grown
file; for a log the script appends to, only what the run added), parses it in the upstream's own
format (``spg_motion.reproduce.logs``) and records it in ``<model folder>/spg_reproduce/TABLE.json``
at once: a row that fails leaves the finished rows on disk, the table names it as missing and
why, and a re-run skips the rows already complete (``--force`` runs them again). The markdown
table puts the paper's numbers (``spg_motion.reproduce.paper``) and the difference beside the
measured ones. ``--check`` runs every row in the script's cheapest mode (a pipeline check before
committing GPU hours); ``--dry-run`` prints the commands and runs nothing. ``miniature`` writes a
tiny stand-in of an upstream's inputs into a patched checkout, to run ``run`` end to end on a CPU
(``spg_motion.reproduce.miniature``).
"""

import argparse
import glob
import json
import math
import os
import shlex
import subprocess
import sys
import time
from typing import Dict, List, Optional, Tuple

from spg_motion.reproduce import logs
from spg_motion.reproduce.tables import (
    PAPER,
    ROW_NAMES,
    ROWS,
    TABLES,
    Table,
    command,
    runs,
)

MINIATURE = "SPG_MINIATURE.json"  # written by ``miniature`` at the top of the checkout
NOTICE = (
    "MINIATURE RUN: random weights and a few dozen stand-in motions; these numbers mean nothing. "
    "It shows that every row runs end to end through the upstream's own scripts and parsers."
)


def parser() -> argparse.ArgumentParser:
    """The command line of python -m spg_motion.reproduce."""
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.reproduce", description=__doc__.split("\n")[0]
    )
    sub = p.add_subparsers(dest="cmd")
    sub.required = True
    sub.add_parser("list", help="the tables")
    r = sub.add_parser("run", help="run one table's rows in an upstream checkout")
    r.add_argument("table", choices=sorted(TABLES))
    r.add_argument(
        "--upstream", required=True, metavar="DIR", help="the patched checkout"
    )
    r.add_argument(
        "--model", default=None, help="the model path (default: the upstream's)"
    )
    r.add_argument(
        "--rows", default=None, help="a comma-separated subset of %s" % (ROWS,)
    )
    r.add_argument(
        "--python", default="python", help="the upstream environment's interpreter"
    )
    r.add_argument(
        "--out",
        default=None,
        help="the markdown table (default: in the model's folder, spg_reproduce/TABLE.md)",
    )
    r.add_argument(
        "--check",
        action="store_true",
        help="the pipeline check: every row once, in the script's cheapest mode",
    )
    r.add_argument(
        "--force", action="store_true", help="run the rows already complete again"
    )
    r.add_argument(
        "--dry-run", action="store_true", help="print the commands, run nothing"
    )
    m = sub.add_parser(
        "miniature", help="write a tiny stand-in of an upstream's inputs into DIR"
    )
    m.add_argument(
        "dir", metavar="DIR", help="a patched checkout (a copy: it is written into)"
    )
    m.add_argument("--upstream", required=True, help="the upstream's name (mdm)")
    m.add_argument(
        "--python",
        default=sys.executable,
        help="the upstream environment's interpreter (it builds the networks)",
    )
    return p


def _rows(table: Table, rows: Optional[str]) -> List[str]:
    """The rows asked for (all by default); ValueError naming a row that does not exist."""
    if rows is None:
        return list(ROWS)
    out = [r.strip() for r in rows.split(",") if r.strip()]
    bad = [r for r in out if r not in ROWS]
    if bad:
        raise ValueError("--rows: unknown row %s; rows are %s" % (bad, ", ".join(ROWS)))
    return out


def plan(
    table: Table,
    rows: List[str],
    model: Optional[str],
    python: str,
    check: bool = False,
) -> List[Tuple[str, Optional[List[List[str]]], str]]:
    """(row, [argv of each run] or None, why not) for each row."""
    out = []
    for row in rows:
        if table.rows.get(row) is None:
            out.append((row, None, table.na.get(row, "not applicable")))
            continue
        argv = command(table, row, model, check)
        argv = [python] + argv[1:] if argv[0] == "python" else argv
        out.append((row, [argv + extra for extra in runs(table, check)], ""))
    return out


def _snapshot(folder: str, pattern: str) -> Dict[str, Tuple[int, int]]:
    """{path: (size, mtime in ns)} of the outputs matching pattern in folder."""
    out = {}
    for p in glob.glob(os.path.join(folder, pattern)):
        st = os.stat(p)
        out[p] = (st.st_size, st.st_mtime_ns)
    return out


def _new_output(
    before: Dict[str, Tuple[int, int]], after: Dict[str, Tuple[int, int]], append: bool
) -> Tuple[str, int]:
    """(the output a run wrote, the offset where its part starts): the one new or rewritten file
    (from its old end, for a script that appends to one log)."""
    changed = [p for p in after if before.get(p) != after[p]]
    if len(changed) != 1:
        raise ValueError(
            "cannot tell the run's output among the changed files %s" % sorted(changed)
        )
    p = changed[0]
    return p, (before[p][0] if append and p in before else 0)


def read_output(
    table: Table, path: str, offset: int = 0
) -> Dict[str, Dict[str, logs.Value]]:
    """{loader: {metric: (mean, ci)}} of one run's output file (from offset: what an appending run added)."""
    with open(path) as f:
        f.seek(offset)
        text = f.read()
    parsed = logs.PARSERS[table.parse](text)
    if (
        table.parse == "summary" and not parsed
    ):  # a single replication: no Summary blocks
        parsed = logs.replications(text)
    return parsed


def combine(values: List[Dict[str, logs.Value]]) -> Dict[str, logs.Value]:
    """One run's metrics, or the mean over several runs with 1.96 std / sqrt(n) (the upstreams' get_metric_statistics)."""
    if len(values) == 1:
        return dict(values[0])
    keys = [k for k in values[0] if all(k in v for v in values)]
    return {k: logs.mean_ci([v[k][0] for v in values]) for k in keys}


def which(table: Table) -> str:
    """'the paper's Table 2'."""
    return "the paper's %s" % table.paper


def _cell(v: Optional[logs.Value]) -> str:
    if v is None:
        return "—"
    mean, ci = v
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "nan"
    return "%.4f" % mean + ("" if ci is None else " ± %.4f" % ci)


def _row_cells(got, want, cols, applies: bool) -> List[str]:
    """One markdown row's cells: measured (or '—' not measured, 'n/a' not applicable), then paper and difference."""
    cells = []
    for key, col, has_paper in cols:
        mine = (got or {}).get(key)
        cells.append(_cell(mine) if got is not None else ("—" if applies else "n/a"))
        if has_paper:
            paper = want.get(col)
            cells.append("—" if paper is None else "%g" % paper)
            diff = mine is not None and paper is not None and mine[0] == mine[0]
            cells.append("%+.4f" % (mine[0] - paper) if diff else "—")
    return cells


def markdown(
    table: Table,
    results: Dict[str, Dict[str, logs.Value]],
    missing: Optional[Dict[str, str]] = None,
    check: bool = False,
    miniature: bool = False,
    gt_row: str = "none",
) -> str:
    """The table: one line per row, measured (mean ± 95% interval), the paper's number and the
    difference; the ground truth as the script printed it in gt_row's run."""
    paper = PAPER.get(table.key, {})
    missing = missing or {}
    with_paper = {c for r in paper.values() for c in r}
    cols = [(key, col, col in with_paper) for key, col in table.metrics]
    head = ["row"]
    for _, col, has_paper in cols:
        head += [col, "paper", "Δ"] if has_paper else [col]
    mode = (
        (table.check_note + " (--check: a pipeline check)")
        if check
        else table.mode_note
    )
    lines = [NOTICE, ""] if miniature else []
    lines += [
        "# %s (%s)" % (table.title, which(table)),
        "",
        "Settings: %s." % table.settings,
        "Mode: %s." % mode,
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    for row in ("gt",) + ROWS:
        applies = row == "gt" or table.rows.get(row) is not None
        if row not in results and row not in paper and (row == "gt" or not applies):
            continue
        cells = _row_cells(results.get(row), paper.get(row, {}), cols, applies)
        lines.append("| %s | %s |" % (ROW_NAMES[row], " | ".join(cells)))
    lines.append("")
    if "gt" in results:
        lines.append(
            "Ground truth: the script's own real-motion loader (%s) in the %s row's run."
            % (table.gt_loader, ROW_NAMES[gt_row])
        )
    lines += [
        "Missing: %s (%s)." % (ROW_NAMES[r], missing[r]) for r in ROWS if r in missing
    ]
    lines += [
        "Not run: %s (%s)." % (ROW_NAMES[r], table.na.get(r, "n/a"))
        for r in ROWS
        if table.rows.get(r) is None
    ]
    return "\n".join(lines).rstrip() + "\n"


def _list() -> str:
    lines = [
        "| table | the paper's | what | upstream | rows |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key in sorted(TABLES):
        t = TABLES[key]
        rows = ", ".join(ROW_NAMES[r] for r in ROWS if t.rows.get(r) is not None)
        lines.append(
            "| %s | %s | %s | %s | %s |" % (key, t.paper, t.title, t.upstream, rows)
        )
    return "\n".join(lines)


def _patched(table: Table, top: str) -> Optional[str]:
    """None if the checkout has both patches' vendored files, else what is missing."""
    from spg_motion.patches import core_path

    core = core_path(table.upstream)
    compare = os.path.join(os.path.dirname(core), "spg_compare.py")
    missing = [p for p in (core, compare) if not os.path.exists(os.path.join(top, p))]
    if missing:
        return "%s lacks %s: run `spg-patch apply %s %s --compare` first" % (
            top,
            " and ".join(missing),
            table.upstream,
            top,
        )
    return None


def missing_inputs(table: Table, cwd: str, model: str) -> List[str]:
    """What the script would not find, one line each naming the path and the upstream's flag for it."""
    out = []
    if not os.path.isfile(os.path.join(cwd, model)):
        out.append("the model %s (%s)" % (os.path.join(cwd, model), table.model_flag))
    folder = os.path.dirname(model)
    for i in table.inputs:
        path = os.path.join(cwd, i.path.replace("{model}", folder))
        if not os.path.exists(path):
            how = (
                "its flag: %s" % i.flag
                if i.flag
                else "the script reads this path relative to %s (no flag)" % cwd
            )
            out.append("%s, %s (%s)" % (path, i.what, how))
    return out


def _load(path: str) -> dict:
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    return {}


def _save(path: str, state: dict) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(state, f, indent=1)
    os.replace(tmp, path)


def _complete(record: Optional[dict], argvs: List[List[str]]) -> bool:
    """Whether a recorded row ran these commands to the end and each run's output parsed."""
    return bool(
        record
        and record.get("argv") == argvs
        and len(record.get("runs", [])) == len(argvs)
        and all(r.get("result") for r in record["runs"])
    )


def run_row(
    table: Table, argvs: List[List[str]], cwd: str, folder: str, out: str
) -> dict:
    """Run one row (each of its runs), parse each run's output; a record {argv, runs, result} or {error}."""
    record = dict(argv=argvs, runs=[])  # type: dict
    for k, argv in enumerate(argvs):
        before = _snapshot(folder, table.output)
        t0 = time.time()
        name = out if len(argvs) == 1 else out.replace(".out", "_%d.out" % k)
        with open(name, "w") as f:
            p = subprocess.run(argv, cwd=cwd, stdout=f, stderr=subprocess.STDOUT)
        minutes = (time.time() - t0) / 60
        shown = os.path.relpath(name, folder)
        if p.returncode != 0:
            record["error"] = "exit %d after %.1f min; its output: %s" % (
                p.returncode,
                minutes,
                shown,
            )
            return record
        try:
            path, offset = _new_output(
                before, _snapshot(folder, table.output), table.append
            )
            parsed = read_output(table, path, offset)
            result = logs.pick(parsed, table.loader)
        except (ValueError, OSError) as e:
            record["error"] = "%s (its output: %s)" % (e, shown)
            return record
        record["runs"].append(
            dict(
                output=os.path.relpath(path, folder),
                offset=offset,
                result=result,
                gt=parsed.get(table.gt_loader) if table.gt_loader else None,
                minutes=minutes,
            )
        )
    record["result"] = combine([r["result"] for r in record["runs"]])
    gts = [r["gt"] for r in record["runs"] if r.get("gt")]
    if gts:
        record["gt"] = combine(gts)
    return record


def run(a) -> int:
    table = TABLES[a.table]
    rows = _rows(table, a.rows)
    steps = plan(table, rows, a.model, a.python, a.check)
    cwd = os.path.join(a.upstream, table.cwd)
    if a.dry_run:
        print("# %s: %s (%s)" % (table.key, table.title, which(table)))
        print("# settings: %s" % table.settings)
        print(
            "# mode: %s"
            % ((table.check_note + " (--check)") if a.check else table.mode_note)
        )
        print("cd %s" % shlex.quote(cwd))
        for row, argvs, why in steps:
            if argvs is None:
                print("# %s: not run: %s" % (ROW_NAMES[row], why))
                continue
            for argv in argvs:
                print(
                    "%s  # %s"
                    % (" ".join(shlex.quote(x) for x in argv), ROW_NAMES[row])
                )
        return 0
    why = _patched(table, a.upstream)
    if why:
        print("error: " + why, file=sys.stderr)
        return 2
    model = a.model or table.model
    lacking = missing_inputs(table, cwd, model)
    if lacking:
        print(
            "error: %s: the script would not find:\n  %s"
            % (table.key, "\n  ".join(lacking)),
            file=sys.stderr,
        )
        return 2
    miniature = os.path.exists(os.path.join(a.upstream, MINIATURE))
    if miniature:
        print(NOTICE)
    folder = os.path.dirname(os.path.join(cwd, model))
    tag = table.key + ("-check" if a.check else "")
    work = os.path.join(folder, "spg_reproduce")
    os.makedirs(work, exist_ok=True)
    state_path = os.path.join(work, tag + ".json")
    state = _load(state_path)
    state.update(table=table.key, check=a.check, miniature=miniature)
    records = state.setdefault("rows", {})
    for row, argvs, _ in steps:
        if argvs is None:
            continue
        if not a.force and _complete(records.get(row), argvs):
            print(
                "%s: complete in %s, skipped (--force runs it again)"
                % (ROW_NAMES[row], state_path)
            )
            continue
        print("%s: %d run(s) ..." % (ROW_NAMES[row], len(argvs)), flush=True)
        rec = run_row(
            table, argvs, cwd, folder, os.path.join(work, "%s_%s.out" % (tag, row))
        )
        records[row] = rec
        _save(state_path, state)
        print(
            "%s: %s" % (ROW_NAMES[row], rec.get("error") or rec["result"]), flush=True
        )
    results, missing, gt_row = {}, {}, "none"
    for row, argvs, _ in steps:
        if argvs is None:
            continue
        rec = records.get(row, {})
        if _complete(rec, argvs):
            results[row] = rec["result"]
            if "gt" not in results and rec.get("gt"):
                results["gt"], gt_row = rec["gt"], row
        else:
            missing[row] = rec.get("error", "not run")
    text = markdown(table, results, missing, a.check, miniature, gt_row)
    path = a.out or os.path.join(work, tag + ".md")
    with open(path, "w") as f:
        f.write(text)
    state["markdown"] = os.path.relpath(path, work) if not a.out else path
    _save(state_path, state)
    print(text)
    return 1 if missing else 0


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    if a.cmd == "list":
        print(_list())
        return 0
    try:
        if a.cmd == "miniature":
            from spg_motion.reproduce import miniature

            return miniature.main(a)
        return run(a)
    except ValueError as e:
        print("error: %s" % e, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
