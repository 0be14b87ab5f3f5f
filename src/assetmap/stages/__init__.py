"""The stages of the mapping pipeline, each an object with typed inputs and outputs that
owns its state and its part of a checkpoint. ``assetmap.mapper.Mapper`` schedules them:

    frame -> FrameGate -> FrameGeometry -> StructureStage -> FramePerception -> slots
    slots -> FittingStage (RetrievalStage + registration) -> candidates
    candidates -> ReconcileStage -> kept -> assemble_map -> SettleStage -> SceneMap
"""
