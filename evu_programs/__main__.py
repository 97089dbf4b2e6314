"""`python -m evu_programs` is the `evu` command."""

from evu_programs.cli.app import main

main()
