"""`python -m ud2e ...` (and `torchrun -m ud2e train ...`) run the command line."""

from ud2e.cli import run_command_line

run_command_line()
