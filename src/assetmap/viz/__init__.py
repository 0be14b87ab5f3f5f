"""Visualisation of runs (rerun recordings); an optional extra: ``pip install assetmap[viz]``."""
