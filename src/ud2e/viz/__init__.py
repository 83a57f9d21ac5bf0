"""Pictures: match renderings, contact sheets, curves."""
