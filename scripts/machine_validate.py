#!/usr/bin/env python
"""``hil validate --machine NAME`` into the machine's README (between ``<!-- generated:validate -->`` markers).

Runs the command (modes of MuJoCo's linearisation against the machine's own linear model, the
closed-loop multisine FRF measured on the emulator, the measured resonances) and writes its
table, as printed, into ``hil/models/NAME/README.md``; ``--docs-dir DIR`` writes into a copy
``DIR/README.md`` instead (the tests). ``--periods N`` is passed on (default: the command's).

Usage: ``python scripts/machine_validate.py --machine NAME [--periods N] [--write-docs | --docs-dir DIR]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from _docgen import add_docs_options, docs_target, write_into  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machine", required=True)
    ap.add_argument("--periods", type=int, default=None)
    add_docs_options(ap)
    args = ap.parse_args(argv)
    readme = ROOT / "hil" / "models" / args.machine / "README.md"
    if args.machine == "flexible_beam" or not readme.is_file() or "<!-- generated:validate -->" not in readme.read_text():
        ap.error(f"--machine must name a machine folder whose README holds the validate markers; got --machine "
                 f"{args.machine}")
    if args.periods is not None and args.periods < 2:
        ap.error(f"--periods must be >= 2; got --periods {args.periods}")
    write, docs_dir = docs_target(ap, args)
    cmd = ["validate", "--machine", args.machine] + ([] if args.periods is None else ["--periods", str(args.periods)])
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    r = subprocess.run([sys.executable, "-c", "from hil.cli.main import main; main()", *cmd], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        print(f"hil {' '.join(cmd)} failed (exit {r.returncode}): {(r.stderr.strip().splitlines() or ['?'])[-1]}",
              file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    print(r.stdout)
    if write:
        if docs_dir:
            Path(docs_dir).mkdir(parents=True, exist_ok=True)
            readme = shutil.copyfile(readme, Path(docs_dir) / "README.md")
        body = (f"`hil {' '.join(cmd)}` ({wall:.0f} s wall, 1-min load {load0:.1f} at the start, "
                f"{os.getloadavg()[0]:.1f} at the end):\n\n```\n{r.stdout.rstrip()}\n```")
        write_into(readme, "validate", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
