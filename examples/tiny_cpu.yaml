# A few-second reconstruction for trying things out on a CPU (coarse, blobby meshes): cgc_fast at 96 px with
# 60 coarse iterations and small TSDF renders. Use it as `--preset examples/tiny_cpu.yaml`.
base: cgc_fast
resolution: 96
model:
  num_gaussians: 3000
coarse:
  iterations: 60
  feature_losses_start: 20
  render_ramp_begin: 5
  render_ramp_end: 30
strategy:
  densify_start: 20
  densify_stop: 50
  densify_every: 20
export:
  views: 12
  resolution: 48
