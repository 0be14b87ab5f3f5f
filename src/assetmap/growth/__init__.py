"""Open-set growth: assets made from observation when the library has no match.

- :mod:`~assetmap.growth.protocol`: the ``AssetGenerator`` protocol and its data;
- :mod:`~assetmap.growth.observed`: the CPU default, a mesh carved from the fused
  observations;
- :mod:`~assetmap.growth.sam3d`: the SAM 3D Objects adapter;
- :mod:`~assetmap.growth.canonical`: the library frame of a new asset;
- :mod:`~assetmap.growth.writer`: the new asset written into the library, atomically;
- :mod:`~assetmap.growth.quality`: Chamfer distance and IoU of a mesh against the truth.

The stage that decides when to grow and refits the slots is
:mod:`assetmap.stages.growth`.
"""
