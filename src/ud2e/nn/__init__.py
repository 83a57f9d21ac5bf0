"""UD2E-Net layers and model. Never reads files."""
