# dreamgrasp_fast with the built-in shelf prior: runs on a CPU with no downloads (recon-bench's fast row; the
# dreamgrasp agent and `make demo` use it through dreamgrasp_agent_fast). It starts from the prior's believed
# solids instead of filling the visual hull (whose ghosts and solid insides took most of the Gaussians and
# iterations), so the coarse stage only has to fit
# colours, opacities and the front surface, and the refinement is short: 80 + 45 iterations, 6000 Gaussians.
# On the 4-object scene of benchmarks/recon_time.py on 2 cores: 16 s against 85-118 s for the former 300 + 300
# schedule from the hull (kept as dreamgrasp_builtin_300). recon-bench, 2-5 objects x seeds 0-9 (mesh):
# instance d0.05 0.737, scene 0.763, F@1cm 0.902, Chamfer-L1 5.3 mm (the former: 0.735 / 0.774 on seeds 0-19).
base: dreamgrasp_fast
guidance: builtin
instance_guidance: builtin
model:
  init: belief            # Gaussians on the solids + 20 % in the visual hull near them; features per instance
  init_opacity: 0.5       # surface samples, not a filled volume
  num_gaussians: 6000
prior:
  start: 0                # the solids exist from the start (they seeded the model)
  camera_bank: 32         # belief renders made once per bank camera instead of per call
coarse:
  iterations: 80
  render_ramp_begin: 5
  render_ramp_end: 20
  feature_losses_start: 10
strategy:                 # no densification within the 80 iterations: the init already places the Gaussians
  densify_start: 80
  densify_stop: 81
  densify_every: 80
refine:
  iterations: 45
  instance_guidance_switch: 5
  dbscan_every: 15
export:
  # Fused over 24 views at 64 px, a 12 mm truncation left hulls 4 % under the objects' volume (holes in the
  # splat coverage carve rays through thin objects); 16 mm: 2 % over (measured when this schedule was made).
  truncation: 0.016
