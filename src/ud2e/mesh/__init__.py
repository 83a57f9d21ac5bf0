"""Geometry only, no learning: mesh I/O, validation, decimation, Graclus and the mesh hierarchy."""
