# dreamgrasp on a CPU budget: cgc_fast coarse sizes, 300 refinement iterations, DBSCAN every 100.
base: zero123star_sifr_fast
instance_guidance: text
refine:
  iterations: 300
  instance_guidance_switch: 30
  dbscan_every: 100
