# Appendix E ablation: Zero123* with SIFR in place of CGC's spatial-similarity regulariser.
base: zero123star
coarse:
  spatial_weight: 0.0
  sifr_weight: 0.0001
