"""Command line of the sdff toolkit: ``sdff fig3 | fig6 | table1 | ilc-demo | demo``.

Machine-readable output (``--json``) is exactly one JSON object on stdout; progress
and messages go to stderr. Only :mod:`click` and the standard library are imported at
start-up; numpy, scipy, python-control and matplotlib are imported inside the commands,
so ``sdff --help`` and ``sdff --version`` return at once.

A user's mistake is one line on stderr and exit code 2 (:mod:`sdff.cli.usererrors`, the same
codes as ``hil``), checked before anything is computed or written. Trials are numbered
from 0; the axes are y [m] and rz [rad].
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from sdff.defaults import N_TRIALS
from sdff.cli.usererrors import OneLineErrorGroup, out_dir_callback, registry_option

__all__ = ["main"]


def emit_json(obj) -> None:
    """Print exactly one JSON object on stdout (numpy scalars as floats; NaN refused)."""
    click.echo(json.dumps(obj, indent=2, allow_nan=False, default=float))


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


@click.group(cls=OneLineErrorGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(None, "--version", "-V", package_name="sdff-hil", prog_name="sdff",
                      message="%(prog)s (sdff-hil) %(version)s")
def main() -> None:
    """Reproduce the results of Mae et al., "Fixed-structure sampled-data feedforward
    control for multivariable motion systems", Mechatronics 106 (2025).

    Exit status: 0 success, 2 bad input, 130 interrupted.
    """


@main.command(short_help="Reproduce Fig. 3: acceleration feedforward, three differentiators.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("out"),
              show_default=True, callback=out_dir_callback("--out"), help="Directory for fig3.png.")
@click.option("--json", "as_json", is_flag=True, help="Print the RMS errors as one JSON object.")
def fig3(out_dir: Path, as_json: bool) -> None:
    """Reproduce Fig. 3: acceleration feedforward of 1/(m s^2) with the three differentiators.

    Writes fig3.png and prints the RMS of e[k] and e(t) per differentiator.
    """
    from sdff.paper.siso import fig3 as run

    res = run(out_dir)
    click.echo(f"wrote {out_dir / 'fig3.png'}", err=True)
    if as_json:
        emit_json(res)
    else:
        for name, v in res["results"].items():
            click.echo(f"{name:12s} RMS e[k] = {v['rms_ek']:.3e}   RMS e(t) = {v['rms_et']:.3e}")


@main.command(short_help="Reproduce Fig. 6: e(t) of MRFF and LPFF for G2 and G4.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("out"),
              show_default=True, callback=out_dir_callback("--out"), help="Directory for fig6.png.")
def fig6(out_dir: Path) -> None:
    """Reproduce Fig. 6: the tracking error e(t) of MRFF and LPFF for G2 and G4.

    Writes fig6.png with the reference (a) and the errors for G2 (b) and G4 (c).
    """
    from sdff.paper.siso import fig6 as run

    click.echo(f"wrote {run(out_dir)}", err=True)


@main.command(short_help="Reproduce Table 1: RMS of e(t) for MRFF and LPFF, G2 and G4.")
@click.option("--reference", type=click.Choice(["paper", "steep"]), default="paper", show_default=True,
              help="The 4th-order reference: 'paper' reproduces the paper's four ratios within 1.5x; "
                   "'steep' is the earlier, steeper one (see the README, Table 1).")
@click.option("--plant", "plant_name", default="exact", show_default=True, metavar="NAME",
              help="What computes the open-loop outputs: 'exact' (the ZOH discretisation) or a plug-in of the "
                   "entry-point group sdff.table1_plants; hil registers 'mujoco' (G2 and G4 stepped by MuJoCo).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def table1(reference: str, plant_name: str, as_json: bool) -> None:
    """Reproduce Table 1: RMS(e(t)) of MRFF and LPFF (model / tuned) for G2 and G4.

    Prints the paper's values and ours, and the four ratios LPFF / MRFF side by side with a
    flag whether each is within a factor 1.5 of the paper's.
    """
    from sdff.plugins import load_table1_plant, table1_plant_names

    if plant_name not in table1_plant_names():
        raise click.BadParameter(f"must be one of {', '.join(table1_plant_names())}; got {plant_name!r}",
                                 param_hint="'--plant'")
    from sdff.paper.siso import table1 as run

    res = run(reference, plant=load_table1_plant(plant_name))
    if as_json:
        emit_json(res)
        return
    click.echo(f"{'RMS(e(t))':28s} {'G2 ours':>10s} {'G2 paper':>10s} {'G4 ours':>10s} {'G4 paper':>10s}")
    labels = {"mrff": "MRFF with model parameters", "lpff_model": "LPFF with model parameters",
              "lpff_tuned": "LPFF tuned min ||e[k]||_2"}
    for key, label in labels.items():
        click.echo(f"{label:28s} {res['G2'][key]:10.2e} {res['paper']['G2'][key]:10.2e} "
                   f"{res['G4'][key]:10.2e} {res['paper']['G4'][key]:10.2e}")
    click.echo(f"\n{'ratio':28s} {'ours':>10s} {'paper':>10s} {'ours/paper':>10s}  within 1.5x")
    for key, v in res["ratios"].items():
        if key != "all_within":
            click.echo(f"{key:28s} {v['ours']:10.3g} {v['paper']:10.3g} {v['factor']:10.3f}  {_yes(v['within_1.5x'])}")
    click.echo(f"all four within 1.5x: {_yes(res['ratios']['all_within'])}")
    click.echo("ordering as in the paper: " + ", ".join(f"{k} {_yes(v)}" for k, v in res["ordering_matches_paper"].items()))
    click.echo(f"plant: {res['plant']}")
    click.echo("reference: " + ", ".join(f"{k} = {v:g}" if isinstance(v, (int, float)) else f"{k} = {v}"
                                        for k, v in res["reference"].items()))


@main.command("ilc-demo", short_help="Run the section-6 MIMO ILC in linear simulation.")
@registry_option("--structure", "structure", "full")
@registry_option("--differentiator", "differentiator", "multirate")
@click.option("--trials", type=click.IntRange(1, 10_000), default=N_TRIALS, show_default=True,
              help="Number of learning trials (the paper uses 20), numbered from 0.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              callback=out_dir_callback("--out"), help="Write figures (errors, RMS per trial, parameters per trial) here.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def ilc_demo(structure: str, differentiator: str, trials: int, out_dir: Path | None, as_json: bool) -> None:
    """Run section 6 in linear simulation: MIMO norm-optimal ILC with basis functions.

    Prints the RMS errors per trial (numbered from 0; progress on stderr); --json also
    gives the learned parameters, the values learning converges to ("targets") and the
    plain model values ("model_parameters").
    """
    from sdff.paper.ilc_demo import ilc_demo as run

    def progress(j, n, rms):
        click.echo(f"sdff ilc-demo: trial {j} ({j + 1} of {n}): RMS e[k] y {rms['y']:.3e} m, "
                   f"rz {rms['rz']:.3e} rad", err=True)

    res = run(structure, differentiator, trials, out_dir=out_dir, progress=progress)
    if as_json:
        emit_json(res)
        return
    click.echo(f"{'trial':>5s} {'RMS e[k] y':>12s} {'RMS e(t) y':>12s} {'RMS e[k] rz':>12s} {'RMS e(t) rz':>12s}")
    click.echo(f"{'':>5s} {'[m]':>12s} {'[m]':>12s} {'[rad]':>12s} {'[rad]':>12s}")
    for i, t in enumerate(res["trials"]):
        click.echo(f"{i:5d} {t['rms_ek']['y']:12.3e} {t['rms_et']['y']:12.3e} "
                   f"{t['rms_ek']['rz']:12.3e} {t['rms_et']['rz']:12.3e}")


@main.command(short_help="Reproduce Fig. 3, Fig. 6 and Table 1 in one go.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("out"),
              show_default=True, callback=out_dir_callback("--out"), help="Directory for fig3.png and fig6.png.")
def demo(out_dir: Path) -> None:
    """Reproduce the SISO results: write Fig. 3 and Fig. 6 into OUT and print Table 1."""
    from sdff.paper import siso as paper_siso

    paper_siso.fig3(out_dir)
    paper_siso.fig6(out_dir)
    click.echo(f"wrote {out_dir / 'fig3.png'} and {out_dir / 'fig6.png'}", err=True)
    ctx = click.get_current_context()
    ctx.invoke(table1, reference="paper", plant_name="exact", as_json=False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
