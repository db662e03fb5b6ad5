# zero123star_sifr on a CPU budget.
base: zero123star_fast
coarse:
  spatial_weight: 0.0
  sifr_weight: 0.0001
