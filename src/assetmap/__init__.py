"""assetmap: asset-centric metric-semantic maps of indoor spaces from posed RGB-D."""

__version__ = "0.1.0"
