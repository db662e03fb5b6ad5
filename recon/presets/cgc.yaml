# The paper's CGC baseline (Silva et al. 2024): render + contrastive + spatial regulariser, no prior.
# Coarse-stage schedule of Appendix B at the paper's size (1000 iterations).
resolution: 256
guidance: none
model:
  num_gaussians: 30000
  feature_dim: 8
  init: visual_hull
coarse:
  iterations: 1000
  render_weight_start: 500.0
  render_weight_end: 1000.0
  render_ramp_begin: 100
  render_ramp_end: 400
  feature_losses_start: 500
  contrastive_weight: 0.001
  sifr_weight: 0.0      # CGC has no SIFR
  spatial_weight: 0.0001
strategy:
  densify_start: 100
  densify_stop: 700
  densify_every: 100
