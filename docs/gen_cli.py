"""Generate the command-line reference at build time (mkdocs-gen-files) from the click commands.

One section per command of ``hil`` and ``sdff`` (groups recursively): its help, its usage
line, and a table of its options with their real defaults (click 8.3's ``UNSET`` sentinel
shown as "none", flags as on/off), so that ``--help`` and this page cannot drift apart.
"""

from __future__ import annotations

import inspect

import click
import mkdocs_gen_files

from hil.cli.main import main as hil_main
from sdff.cli.commands import main as sdff_main


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _default(ctx: click.Context, param: click.Parameter) -> str:
    if isinstance(param, click.Option) and isinstance(param.show_default, str):
        return _cell(param.show_default)
    try:
        value = param.get_default(ctx, call=True)
    except Exception:
        value = None
    if isinstance(param, click.Option) and param.is_flag and not param.multiple:
        if param.secondary_opts:
            on = param.opts[0] if value else param.secondary_opts[0]
            return f"`{on}`"
        return "on" if value else "off"
    if value is None or type(value).__name__ == "Sentinel" or value == () or value == []:
        return "required" if param.required else "none"
    if isinstance(value, (list, tuple)):
        value = " ".join(map(str, value))
    return f"`{_cell(str(value))}`"


def _type(param: click.Parameter) -> str:
    t = param.type
    if isinstance(t, click.Choice):
        return " \\| ".join(f"`{c}`" for c in t.choices)
    if isinstance(t, click.Path):
        return "path"
    return {"float": "number", "integer": "integer", "text": "text", "boolean": "flag"}.get(t.name, t.name)


def _section(cmd: click.Command, path: list[str], out, level: int) -> None:
    ctx = click.Context(cmd, info_name=path[-1])
    out.write(f"{'#' * level} `{' '.join(path)}`\n\n")
    if cmd.help:
        out.write(inspect.cleandoc(cmd.help).split("\f")[0].strip() + "\n\n")
    pieces = " ".join(cmd.collect_usage_pieces(ctx))
    out.write(f"```text\n{' '.join(path)} {pieces}\n```\n\n")
    opts = [p for p in cmd.get_params(ctx) if isinstance(p, click.Option) and not p.hidden]
    if opts:
        out.write("| option | value | default | meaning |\n|---|---|---|---|\n")
        for p in opts:
            names = ", ".join(f"`{o}`" for o in p.opts)
            if p.secondary_opts:
                names += " / " + ", ".join(f"`{o}`" for o in p.secondary_opts)
            value = "" if (p.is_flag and not p.count) else _type(p)
            out.write(f"| {names} | {value} | {_default(ctx, p)} | {_cell(p.help or '')} |\n")
        out.write("\n")
    if isinstance(cmd, click.Group):
        for name in cmd.list_commands(ctx):
            sub = cmd.get_command(ctx, name)
            if sub is not None and not sub.hidden:
                _section(sub, [*path, name], out, min(level + 1, 4))


with mkdocs_gen_files.open("reference/cli.md", "w") as f:
    f.write("# Command-line reference\n\n"
            "Generated from the commands themselves when the site is built (`--help` prints the same). "
            "Exit codes: see [Using the commands](../guide/usage.md#exit-codes).\n\n")
    for prog, cmd in (("hil", hil_main), ("sdff", sdff_main)):
        _section(cmd, [prog], f, 2)
