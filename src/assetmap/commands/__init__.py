"""CLI command groups: one module each, exposing ``COMMANDS``; see ``assetmap.cli``."""
