"""`python -m calib` is the `snowcal` command."""

from calib.cli import main

main(prog_name="snowcal")
