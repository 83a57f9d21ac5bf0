"""ud2e: unsupervised, template-free dense correspondence between non-rigid 3D shapes (UD2E-Net)."""

__version__ = "0.1.0"
