"""Test-suite set-up: jaxtyping shape annotations are checked at run time with beartype."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from jaxtyping import install_import_hook  # noqa: E402

# Must run before anything imports ud2e, so that every annotated function in the package is checked.
install_import_hook("ud2e", "beartype.beartype")

import torch  # noqa: E402

torch.set_num_threads(1)
