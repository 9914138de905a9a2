"""``python -m jaxtrav.compare RESULTS.json[.gz] [--markdown OUT.md]``: the markdown tables of a saved comparison
(``eval.py --json`` or ``python -m jaxtrav.bench seeds --json`` output), as ``eval.py`` prints them. The tables in
docs/ are pasted from this, so they do not drift from what the code measured."""
import argparse
import sys
from pathlib import Path

import jaxtrav

jaxtrav.configure_xla()  # an entry point: before jax starts, and before mjx prints on import

from jaxtrav.compare import report  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.compare", description=__doc__.split("\n")[0])
    p.add_argument("results", help="eval.py --json or bench seeds --json output (.json or .json.gz)")
    p.add_argument("--markdown", default=None, metavar="OUT.md", help="also write the tables to this file")
    args = p.parse_args(argv)
    try:
        md = report.tables(report.read_results(args.results))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.markdown:
        Path(args.markdown).write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
