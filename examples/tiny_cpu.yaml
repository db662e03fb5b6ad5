# A smoke test of the reconstruction pipeline on a CPU, not a reconstruction to measure: cgc_fast at 96 px with
# 60 coarse iterations, no refinement, small TSDF renders. Use it as `--preset examples/tiny_cpu.yaml` to check
# that capture -> reconstruct -> meshes -> report runs. Measured on 2 cores shared with a running eval (load
# average 8-9; an idle machine is faster): the pipeline 6.0 s (coarse 3.8 s), the whole `dreamgrasp reconstruct`
# command 26 s wall, 8.2 s CPU. Its meshes are blobs: on `capture --objects 4 --seed 2` a 25.1 cm bottle came
# out 2.3 cm tall, a 20.3 cm bottle 10.6 cm, a 19.1 cm cup 18.2 cm, and the wine glass was lost (Chamfer-L1
# 11-47 mm, F@1cm 0.00-0.41). For meshes to look at or measure, use a fuller preset (docs/recon.md#configs-and-presets).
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
