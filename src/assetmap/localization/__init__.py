"""Pose refinement against the fused map: frame-to-model tracking with structure
landmarks and a motion prior (:mod:`~assetmap.localization.tracking`), revisits and
the keyframe pose graph (:mod:`~assetmap.localization.loops`,
:mod:`~assetmap.localization.posegraph`), trajectories and their errors
(:mod:`~assetmap.localization.trajectory`). The mapper's stage is
:class:`assetmap.stages.localization.LocalizationStage`; docs/localization.md."""
