# Zero123* (paper baseline): the CGC coarse stage (contrastive + spatial regulariser) with Zero123
# score distillation from both input views; no refinement. Needs local Zero123 weights
# (diffusion.zero123_path or $DREAMGRASP_ZERO123) and, in practice, a GPU.
base: cgc
guidance: zero123
coarse:
  guidance_weight: 0.1      # lambda_Zero123 (Appendix B)
