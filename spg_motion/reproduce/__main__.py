"""``python -m spg_motion.reproduce list | run TABLE --upstream DIR``: the paper's comparison tables, one command per table.

``list`` names the tables (``spg_motion.reproduce.tables``). ``run`` runs the upstream's own
evaluation script once per row (X, ICG, SG, SPG, CFG, CFG + ICG, CFG + SG, CFG + SPG) in the
checkout DIR, which needs the SPG and the comparison patch (``spg-patch apply NAME DIR
--compare``), the upstream's data and weights and its GPU. After each row it finds the output
the script wrote (a new or grown file; for a log the script appends to, only what the run added),
parses it in the upstream's own format (``spg_motion.reproduce.logs``) and at the end writes a
markdown table with the paper's numbers beside the measured ones. ``--dry-run`` prints the
commands, one per row, and runs nothing: it needs no weights, GPU or model path (the
upstream's default paths are shown).
"""

import argparse
import glob
import json
import os
import shlex
import subprocess
import sys
import time
from typing import Dict, List, Optional, Tuple

from spg_motion.reproduce import logs
from spg_motion.reproduce.tables import PAPER, ROW_NAMES, ROWS, TABLES, Table, command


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
        help="the markdown table (default: in the model's directory)",
    )
    r.add_argument(
        "--dry-run", action="store_true", help="print the commands, run nothing"
    )
    return p


def _rows(table: Table, rows: Optional[str]) -> List[str]:
    """The rows asked for (all that apply by default); ValueError naming a row that does not exist."""
    if rows is None:
        return list(ROWS)
    out = [r.strip() for r in rows.split(",") if r.strip()]
    bad = [r for r in out if r not in ROWS]
    if bad:
        raise ValueError("--rows: unknown row %s; rows are %s" % (bad, ", ".join(ROWS)))
    return out


def plan(
    table: Table, rows: List[str], model: Optional[str], python: str
) -> List[Tuple[str, Optional[List[str]], str]]:
    """(row, argv or None, why not) for each row."""
    out = []
    for row in rows:
        flags = table.rows.get(row)
        if flags is None:
            out.append((row, None, table.na.get(row, "not applicable")))
            continue
        argv = command(table, row, model)
        out.append((row, [python] + argv[1:] if argv[0] == "python" else argv, ""))
    return out


def _snapshot(folder: str, pattern: str) -> Dict[str, int]:
    """{path: size} of the outputs matching pattern in folder."""
    return {p: os.path.getsize(p) for p in glob.glob(os.path.join(folder, pattern))}


def _new_output(before: Dict[str, int], after: Dict[str, int]) -> Tuple[str, int]:
    """(the output a run wrote, the offset where its part starts): a new file, else the one that grew."""
    new = [p for p in after if p not in before]
    grown = [p for p in after if p in before and after[p] != before[p]]
    if len(new) == 1:
        return new[0], 0
    if not new and len(grown) == 1:
        return grown[0], before[grown[0]]
    raise ValueError("cannot tell the run's output: new %s, changed %s" % (new, grown))


def read_result(table: Table, path: str, offset: int = 0) -> Dict[str, logs.Value]:
    """The metrics of one row's output file (from offset: what an appending run added)."""
    with open(path) as f:
        f.seek(offset)
        text = f.read()
    parsed = logs.PARSERS[table.parse](text)
    if (
        table.parse == "summary" and not parsed
    ):  # a single replication: no Summary blocks
        parsed = logs.replications(text)
    return logs.pick(parsed, table.loader)


def _cell(v: Optional[logs.Value]) -> str:
    if v is None:
        return "—"
    mean, ci = v
    return "%.4f" % mean + ("" if ci is None else " ± %.4f" % ci)


def which(table: Table) -> str:
    """'the paper's Table 2', or that it is not known here."""
    if table.paper:
        return "the paper's %s" % table.paper
    return "which table of the paper: not established here"


def markdown(table: Table, results: Dict[str, Dict[str, logs.Value]]) -> str:
    """The table: one line per row, measured (mean ± the script's 95% interval) and the paper's."""
    paper = PAPER.get(table.key, {})
    cols = [c for _, c in table.metrics]
    lines = [
        "%s (%s); %s." % (table.title, which(table), table.settings_source),
        "",
        "| row | " + " | ".join("%s | paper" % c for c in cols) + " |",
        "|" + " --- |" * (1 + 2 * len(cols)),
    ]
    for row in ROWS:
        if table.rows.get(row) is None:
            continue
        got = results.get(row, {})
        cells = []
        for key, col in table.metrics:
            want = paper.get(row, {}).get(col)
            cells += [_cell(got.get(key)), "—" if want is None else "%.4f" % want]
        lines.append("| %s | %s |" % (ROW_NAMES[row], " | ".join(cells)))
    if not paper:
        lines += [
            "",
            "The paper's numbers are not in this project's sources: the paper columns are empty "
            "(fill spg_motion/reproduce/tables.py PAPER).",
        ]
    na = [(r, table.na[r]) for r in ROWS if table.rows.get(r) is None]
    if na:
        lines += [""] + ["Not run: %s (%s)." % (ROW_NAMES[r], why) for r, why in na]
    return "\n".join(lines)


def _list() -> str:
    lines = [
        "| table | the paper's | what | upstream | rows |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key in sorted(TABLES):
        t = TABLES[key]
        rows = ", ".join(ROW_NAMES[r] for r in ROWS if t.rows.get(r) is not None)
        lines.append(
            "| %s | %s | %s | %s | %s |"
            % (key, t.paper or "not established here", t.title, t.upstream, rows)
        )
    return "\n".join(lines)


def _patched(table: Table, top: str) -> Optional[str]:
    """None if the checkout has both patches' vendored files, else what is missing."""
    from spg_motion.verify.upstream import core_path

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


def run(a) -> int:
    table = TABLES[a.table]
    rows = _rows(table, a.rows)
    steps = plan(table, rows, a.model, a.python)
    cwd = os.path.join(a.upstream, table.cwd)
    if a.dry_run:
        print(
            "# %s: %s (%s); %s"
            % (table.key, table.title, which(table), table.settings_source)
        )
        print("cd %s" % shlex.quote(cwd))
        for row, argv, why in steps:
            if argv is None:
                print("# %s: not run: %s" % (ROW_NAMES[row], why))
            else:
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
    folder = os.path.dirname(os.path.join(cwd, model))
    results, record = {}, {}
    os.makedirs(os.path.join(folder, "spg_reproduce"), exist_ok=True)
    for row, argv, _ in steps:
        if argv is None:
            continue
        before = _snapshot(folder, table.output)
        out = os.path.join(folder, "spg_reproduce", "%s_%s.out" % (table.key, row))
        t0 = time.time()
        with open(out, "w") as f:
            p = subprocess.run(argv, cwd=cwd, stdout=f, stderr=subprocess.STDOUT)
        if p.returncode != 0:
            print(
                "error: %s: exit %d (see %s)" % (ROW_NAMES[row], p.returncode, out),
                file=sys.stderr,
            )
            return 1
        path, offset = _new_output(before, _snapshot(folder, table.output))
        results[row] = read_result(table, path, offset)
        record[row] = dict(
            argv=argv,
            output=os.path.relpath(path, folder),
            minutes=(time.time() - t0) / 60,
        )
        print("%s: %s" % (ROW_NAMES[row], results[row]))
    text = markdown(table, results)
    path = a.out or os.path.join(folder, "spg_reproduce", table.key + ".md")
    with open(path, "w") as f:
        f.write(text + "\n")
    with open(os.path.splitext(path)[0] + ".json", "w") as f:
        json.dump(dict(table=table.key, results=results, runs=record), f, indent=1)
    print(text)
    return 0


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    if a.cmd == "list":
        print(_list())
        return 0
    try:
        return run(a)
    except ValueError as e:
        print("error: %s" % e, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
