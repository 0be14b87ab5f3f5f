"""Writers of the map's output files (USD here; JSON, GLB and PNG in sibling modules)."""

from __future__ import annotations
