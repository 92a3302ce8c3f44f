#!/usr/bin/env python
"""The beam's modal comparison (MuJoCo undamped and discrete vs the Euler-Bernoulli FE model) into its README.

Runs ``hil.linear.mujoco_model``'s report (``python -m hil.linear.mujoco_model`` prints the same) and,
with ``--write-docs``, writes it between the ``<!-- generated:modes -->`` markers of
``hil/models/flexible_beam/README.md``; ``--docs-dir DIR`` writes into a copy ``DIR/README.md`` instead
(the tests). Usage: ``python scripts/beam_modes.py [--write-docs | --docs-dir DIR]``
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _docgen import write_into  # noqa: E402

README = ROOT / "hil" / "models" / "flexible_beam" / "README.md"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write-docs", action="store_true", help="write the table into the beam's README")
    ap.add_argument("--docs-dir", default=None, help="write into a copy of the README in this folder")
    args = ap.parse_args(argv)
    if args.docs_dir is not None and Path(args.docs_dir).exists() and not Path(args.docs_dir).is_dir():
        ap.error(f"--docs-dir must be a folder; got --docs-dir {args.docs_dir}")
    from hil.models.flexible_beam.beam_report import modes_report

    text = modes_report()
    print(text)
    if args.write_docs or args.docs_dir:
        readme = README
        if args.docs_dir:
            Path(args.docs_dir).mkdir(parents=True, exist_ok=True)
            readme = Path(args.docs_dir) / "README.md"
            shutil.copyfile(README, readme)
        write_into(readme, "modes", "```text\n" + text + "\n```")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
