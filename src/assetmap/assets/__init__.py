"""The asset library: procedural furniture, the on-disk catalog (GLB + USD), contact sheets."""
