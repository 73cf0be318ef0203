"""`python -m spg_motion.verify`: prove that core, adapters (and patched upstreams) compute the reference's numbers.

With no arguments it runs every check that needs no upstream checkout; each
``--upstream NAME=PATH`` adds the checks of one upstream checkout (run in a separate
process, under ``--upstream-python`` if given). Exit status 0 only if every row passes.
"""

import argparse
import sys
import time

from spg_motion.verify.table import all_ok, render


def _upstream(text: str):
    """NAME=PATH -> (name, path)."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError("expected NAME=PATH, got %r" % text)
    return name.lower(), path


def parser() -> argparse.ArgumentParser:
    """The command line of spg-verify (python -m spg_motion.verify)."""
    p = argparse.ArgumentParser(
        prog="python -m spg_motion.verify", description=__doc__.splitlines()[0]
    )
    p.add_argument(
        "--upstream", type=_upstream, action="append", default=[], metavar="NAME=PATH"
    )
    p.add_argument(
        "--upstream-python",
        default=None,
        metavar="PY",
        help="interpreter for upstream checks",
    )
    p.add_argument(
        "--upstream-only",
        action="store_true",
        help="skip the checks that need no checkout",
    )
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv=None) -> int:
    """Run the checks, print the table, return the exit status."""
    args = parser().parse_args(argv)

    import torch

    # the checks run tiny tensors: one thread is fastest, and stable
    torch.set_num_threads(1)
    rows, t0 = [], time.time()
    if not args.upstream_only:
        from spg_motion.verify import checks

        rows += checks.run(seed=args.seed)
    for name, path in args.upstream:
        from spg_motion.verify import upstream

        try:
            rows += upstream.run(name, path, python=args.upstream_python)
        except upstream.UpstreamError as e:
            print("verify: %s: %s" % (name, e), file=sys.stderr)
            return 2
    print(render(rows))
    ok = all_ok(rows)
    print(
        "%d checks, %s (%.0f s)"
        % (len(rows), "all pass" if ok else "FAILED", time.time() - t0)
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
