"""The CLI reference page, rendered from the typer app itself (never typed twice).

    python scripts/cli_reference.py            # print the markdown
    python scripts/cli_reference.py -o FILE    # write it

The MkDocs hook ``scripts/mkdocs_hooks.py`` calls ``render()`` at build time and puts the result
in place of the ``<!-- cli-reference -->`` marker of ``docs/cli.md``, so the page always shows
the options of the installed ``dtsbench``.
"""
from __future__ import annotations

import argparse
import sys


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def render() -> str:
    import typer

    from dtsbench.cli import app

    group = typer.main.get_command(app)
    root_ctx = group.make_context("dtsbench", [], resilient_parsing=True)
    out = [f"`dtsbench --help`: {_cell(group.help or '').split(' Streams ')[0]}", ""]
    out += ["| command | what it does |", "|---|---|"]
    for name, cmd in group.commands.items():
        if not cmd.hidden:
            out.append(f"| [`{name}`](#dtsbench-{name}) | {_cell(cmd.get_short_help_str(limit=200))} |")
    for name, cmd in group.commands.items():
        if cmd.hidden:
            continue
        ctx = cmd.make_context(name, [], parent=root_ctx, resilient_parsing=True)
        usage = " ".join(cmd.collect_usage_pieces(ctx))
        out += ["", f"## dtsbench {name}", "", "```text", f"dtsbench {name} {usage}", "```", ""]
        for para in (cmd.help or "").split("\n\n"):
            out += [" ".join(para.split()), ""]
        args = [p for p in cmd.params if p.param_type_name == "argument" and not getattr(p, "hidden", False)]
        opts = [p for p in cmd.params if p.param_type_name == "option" and not getattr(p, "hidden", False)]
        if args:
            out += ["| argument | |", "|---|---|"]
            for p in args:
                need = "required" if p.required else "optional"
                out.append(f"| `{p.name.upper()}` | {_cell(p.help or '')} ({need}) |")
            out.append("")
        if opts:
            out += ["| option | |", "|---|---|"]
            for p in opts:
                rec = p.get_help_record(ctx)
                if rec is None:
                    continue
                decl, help_text = rec
                out.append(f"| `{_cell(decl)}` | {_cell(help_text)} |")
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output")
    args = ap.parse_args(argv)
    text = render()
    if args.output:
        with open(args.output, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
