"""`python -m calib` is the `snowcal` command."""

from .cli import main

main(prog_name="snowcal")
