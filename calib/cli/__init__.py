"""The `snowcal` command line: parse, call a library function, print. No science lives here."""

from __future__ import annotations

import importlib
import sys

import click

from calib.errors import UserError

# The commands in the order of the work, for `snowcal --help` (a command missing here is listed under
# "other", so none can vanish from the help).
SECTIONS = (
    ("Set up a study", ("init", "check", "export", "geometry", "runs")),
    ("Simulate", ("simulate",)),
    ("Measure photographs", ("measure",)),
    ("Calibrate to one target angle", ("calibrate", "seek", "report")),
    ("The paper's route, stage by stage", ("scan-cohesion", "run-pb", "ascent", "run-ccd", "optimize")),
    (
        "The measurement loop (many measured rows)",
        ("compare", "diagnose", "plan", "extend", "effects", "synth"),
    ),
    ("Tools", ("design", "fit", "verify")),
)


class _Group(click.Group):
    """Lists the commands by workflow, and turns a UserError or a usage error anywhere below into one
    line on stderr and its exit code (2 for bad input; 75 for a failure of the machine, run again)."""

    def list_commands(self, ctx):
        return list(self.commands)

    def format_commands(self, ctx, formatter):
        listed = set()
        limit = formatter.width - 6 - max(len(n) for n in self.commands)
        for title, names in (*SECTIONS, ("Other", tuple(sorted(self.commands)))):
            rows = []
            for name in names:
                cmd = self.commands.get(name)
                if cmd is None or cmd.hidden or name in listed:
                    continue
                listed.add(name)
                rows.append((name, cmd.get_short_help_str(limit)))
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except UserError as err:
            click.echo(f"error: {err}", err=True)
            sys.exit(err.exit_code)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.UsageError as err:
            where = err.ctx.command_path if err.ctx else "snowcal"
            click.echo(f"error: {where}: {err.format_message()} (see `{where} --help`)", err=True)
            sys.exit(UserError.exit_code)
        except click.ClickException as err:
            err.show()
            sys.exit(err.exit_code)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=_Group, context_settings={"max_content_width": 110})
@click.version_option(package_name="snowcal")
def main():
    """Calibrate DEM contact parameters of snow (and any cohesive granular material) with LIGGGHTS."""


def _register():
    """Attach the sub-commands that live in the modules of calib/cli/."""
    for name in ("sim", "measure", "stats", "route", "diag", "verify"):
        try:
            mod = importlib.import_module(f"calib.cli.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"calib.cli.{name}":
                raise
            continue
        for cmd in getattr(mod, "COMMANDS", []):
            main.add_command(cmd)


_register()

if __name__ == "__main__":
    main()
