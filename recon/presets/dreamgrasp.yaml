# DreamGrasp (the paper): coarse stage with Zero123 + contrastive + SIFR (Appendix B), then 2000
# iterations of instance-wise refinement with Zero123 and text SDS, DBSCAN every 500 (Appendix C).
# Needs local Zero123 and Stable Diffusion weights (diffusion.zero123_path / text_path, or
# $DREAMGRASP_ZERO123 / $DREAMGRASP_TEXT_SD) and, in practice, a GPU.
base: zero123star_sifr
instance_guidance: text
refine:
  iterations: 2000
  render_weight: 1000.0
  mask_weight: 500.0
  instance_render_weight: 1000.0
  guidance_weight: 0.1
  instance_guidance_weight_start: 0.1
  instance_guidance_weight_end: 0.01
  instance_guidance_switch: 100
  dbscan_every: 500
  dbscan_eps: 0.04
  dbscan_min_samples: 1
