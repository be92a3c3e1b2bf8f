"""Ready-made scene pieces: opener geometry and soil-bin set-ups (submodules import lazily)."""
