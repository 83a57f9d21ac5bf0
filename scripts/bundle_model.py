"""Copy a training run's checkpoint into the package as the bundled model (weights and config only).

    python scripts/bundle_model.py RUN_DIR [--out src/ud2e/assets/ud2e_synth_cpu.pt]

The optimizer state and RNG states are dropped (they only serve `--resume`); the result loads with
`ud2e.core.checkpoint.load_checkpoint` like any checkpoint. The model card (docs/MODEL_CARD.md) records the
command, data, steps and the evaluation of the bundled file.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

from ud2e.core.checkpoint import load_checkpoint, save_checkpoint
from ud2e.nn.model import UD2ENet, count_parameters

ASSETS = Path(__file__).resolve().parents[1] / "src" / "ud2e" / "assets"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--out", default=str(ASSETS / "ud2e_synth_cpu.pt"))
    args = parser.parse_args()
    state = load_checkpoint(Path(args.run_dir) / "checkpoint.pt")
    config = state["config"]
    model = UD2ENet(config.model)
    model.load_state_dict(state["model"])
    save_checkpoint(args.out, model, None, state["step"], state["tracker"], config)
    digest = hashlib.sha256(Path(args.out).read_bytes()).hexdigest()[:16]
    size = Path(args.out).stat().st_size
    print(f"{args.out}: step {state['step']}, {count_parameters(model):,} parameters, {size / 1e6:.2f} MB, sha256 {digest}")


if __name__ == "__main__":
    main()
