#!/usr/bin/env python
"""Redraw the figures of docs/img/ that show the emulator's physics, each with the command its page names.

========================  ==========================================================================
figure                    command (run into a temporary folder, the PNG copied)
========================  ==========================================================================
``validate_bode.png``     ``hil validate --out DIR`` (docs/guide/emulator.md)
``campaign_errors.png``   ``hil campaign --out DIR --rerun off``: ``DIR/figures/errors.png``
                          (docs/tutorials/first-campaign.md)
``sweep.png``             ``hil sweep docs/sweep.toml --workers 2 --out DIR``: ``DIR/sweep.png``
                          (docs/tutorials/sweep.md)
========================  ==========================================================================

The others have their own scripts: ``gantry_xc.png`` (``scripts/gantry_xc.py``),
``realism_findings.png`` (``scripts/realism_findings.py``), ``soak_jitter.png``
(``scripts/bench_soak.py``), ``rerun_viewer.png`` (``scripts/rerun_screenshot.py``).

Usage: ``python scripts/docs_figures.py [--only NAME ...] [--img-dir docs/img] [--small]``;
``--small`` runs each command with the fewest trials / periods (the tests) and is refused
with the default ``--img-dir`` (a small figure never replaces a committed one).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HIL = [sys.executable, "-c", "from hil.cli.main import main; main()"]
FIGURES = ("validate_bode", "campaign_errors", "sweep")


def _commands(name: str, tmp: Path, small: bool) -> tuple[list[list[str]], Path]:
    if name == "validate_bode":
        return [HIL + ["validate", "--out", str(tmp)] + (["--periods", "2"] if small else [])], tmp / "validate_bode.png"
    if name == "campaign_errors":
        return ([HIL + ["campaign", "--out", str(tmp / "run"), "--rerun", "off"] + (["--trials", "2"] if small else [])],
                tmp / "run" / "figures" / "errors.png")
    spec = ROOT / "docs" / "sweep.toml"
    if small:
        text = spec.read_text().replace("samples = 12", "samples = 1").replace("trials = 10", "trials = 2")
        spec = tmp / "sweep.toml"
        spec.write_text(text)
    return ([HIL + ["sweep", str(spec), "--workers", "1" if small else "2", "--out", str(tmp / "sweep")]],
            tmp / "sweep" / "sweep.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=list(FIGURES), help=f"some of {', '.join(FIGURES)}")
    ap.add_argument("--img-dir", type=Path, default=ROOT / "docs" / "img")
    ap.add_argument("--small", action="store_true", help="the fewest trials / periods (a quick check)")
    args = ap.parse_args(argv)
    bad = [n for n in args.only if n not in FIGURES]
    if bad:
        ap.error(f"--only must name figures of {', '.join(FIGURES)}; got {' '.join(bad)}")
    if args.small and args.img_dir.resolve() == (ROOT / "docs" / "img").resolve():
        ap.error("--small draws check figures: give --img-dir a folder other than docs/img")
    if args.img_dir.exists() and not args.img_dir.is_dir():
        ap.error(f"--img-dir must be a folder; got --img-dir {args.img_dir}")
    args.img_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    for name in args.only:
        with tempfile.TemporaryDirectory(prefix=f"fig_{name}_") as td:
            cmds, png = _commands(name, Path(td), args.small)
            for cmd in cmds:
                r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
                if r.returncode != 0:
                    print(f"{name}: {' '.join(cmd[3:])} failed (exit {r.returncode}): "
                          f"{(r.stderr.strip().splitlines() or ['?'])[-1]}", file=sys.stderr)
                    return 1
            shutil.copyfile(png, args.img_dir / f"{name}.png")
            print(f"{name}.png <- hil {' '.join(cmds[-1][3:])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
