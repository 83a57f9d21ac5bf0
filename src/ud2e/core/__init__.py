"""The middle floor: what training, matching and evaluation share.

Shapes prepared for the network (`prepare`, `inference.prepare_shape`), a pair predicted (`inference`), the
training objective (`objective`), the optimizer of the test-time loops (`optim`), checkpoints (`checkpoint`),
the network fine-tuned on one pair (`adapt`, training reused at test time) and the errors of a map (`metrics`).
It imports the layer packages (mesh, deform, nn, losses, data) and `ud2e.config`, never a flow package (train,
match, evaluate, apps, experiments), so that every flow may stand on it.
"""
