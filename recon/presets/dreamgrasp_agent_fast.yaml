# dreamgrasp_builtin_fast with the prior's solids of revolution only and the plain hull region: the dreamgrasp
# agent's preset. The "auto" prior (packs) and the occlusion-aware region score better in recon-bench, but a
# pack-shaped belief of a round bottle that a neighbour half hides gives the grasp planner flat faces the bottle
# does not have. On the first 20 retrieval-4 scenes the agent cleared 14 with both on, 15 with the solids of
# revolution and the occlusion-aware region, and 16 with this (the same 16 as before either existed); making
# the collision hulls take in both shapes did not help (11 of the first 16 scenes).
base: dreamgrasp_builtin_fast
prior:
  symmetry: rotational
  occlusion_aware: false
