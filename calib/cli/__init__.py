"""The `snowcal` command line: parse, call a library function, print. No science lives here."""

from __future__ import annotations

import importlib
import sys

import click

from calib.errors import UserError


class _Group(click.Group):
    """Turns a UserError anywhere below into one line on stderr and its exit code (2; 75 for the machine)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except UserError as err:
            click.echo(f"error: {err}", err=True)
            sys.exit(err.exit_code)


@click.group(cls=_Group)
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
