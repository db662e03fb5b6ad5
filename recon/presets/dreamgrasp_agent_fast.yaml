# dreamgrasp_builtin_fast with the prior's solids of revolution only: the dreamgrasp agent's preset.
# The "auto" prior (packs, prisms) scores better in recon-bench, but a pack-shaped belief of a round bottle that
# a neighbour half hides gives the grasp planner flat faces the bottle does not have: on the first 20
# retrieval-4 scenes the agent cleared 14 with "auto" and 16 with this (carried objects against the board or a
# neighbour were the difference; making the collision hulls take in both shapes did not help).
base: dreamgrasp_builtin_fast
prior:
  symmetry: rotational
