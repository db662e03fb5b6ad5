"""The pipeline's stages in order: `coarse` (fit Gaussians with instance features), `segment` (features ->
instances, masks matched across views), `refine` (instance-wise refinement)."""
