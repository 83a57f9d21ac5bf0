"""6-D rotations, node-to-vertex assignment and embedded deformation (eq. 1)."""
