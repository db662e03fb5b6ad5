# zero123star on a CPU budget (the cgc_fast sizes and schedule); still needs the Zero123 weights.
base: cgc_fast
guidance: zero123
diffusion:
  resolution: 128
