# CGC on a CPU budget: the same losses and schedule shape, fewer iterations at a lower resolution.
resolution: 128
guidance: none
model:
  num_gaussians: 8000
  feature_dim: 8
  init: visual_hull
coarse:
  iterations: 300
  render_weight_start: 500.0
  render_weight_end: 1000.0
  render_ramp_begin: 30
  render_ramp_end: 120
  feature_losses_start: 150
  contrastive_weight: 0.001
  sifr_weight: 0.0
  spatial_weight: 0.0001
  knn_every: 25
strategy:
  densify_start: 50
  densify_stop: 200
  densify_every: 50
  max_gaussians: 20000
export:
  views: 24
  resolution: 64
