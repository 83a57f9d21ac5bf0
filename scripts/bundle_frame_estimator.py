"""Copy a `ud2e train-frame` run's best file into the package as the bundled frame estimator.

    python scripts/bundle_frame_estimator.py RUN_DIR [--out src/ud2e/assets/frame_estimator.pt]

`best.pt` holds the weights, the network config, the training config and the validation history (no
optimizer state); it is loaded and written again so that a file that does not load is never bundled.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import torch

from ud2e.core.frame_estimator import FrameEstimator, bundled_frame_estimator_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, default=bundled_frame_estimator_path())
    args = parser.parse_args()
    source = args.run_dir / "best.pt"
    FrameEstimator.from_file(source)  # refuses a file that does not load
    payload = torch.load(source, map_location="cpu", weights_only=True)
    torch.save(payload, args.out)
    best = json.loads(payload["best"])
    digest = hashlib.sha256(args.out.read_bytes()).hexdigest()[:16]
    print(f"{args.out}: step {best['step']}, validation median {best['median_deg']:.2f} deg, "
          f"{100 * best['within_20']:.1f}% within 20 deg, {args.out.stat().st_size / 1e6:.2f} MB, sha256 {digest}")


if __name__ == "__main__":
    main()
