"""`python -m ud2e ...` (and `torchrun -m ud2e train ...`) run the command line."""

import sys

from ud2e.cli import main

sys.exit(main())
