"""`python -m calib.cli` is the `snowcal` command too (as `python -m calib`)."""

from calib.cli import main

main(prog_name="snowcal")
