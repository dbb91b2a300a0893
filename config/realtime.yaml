# On top of the nodes' files for a live camera on a small machine (two cores):
#   chair-perception launch --params config/realtime.yaml
#   chair-perception detect REC -o out.jsonl --params config/realtime.yaml
# A point counts at most 2.78 towards min_points_per_voxel (the weight of 5 m with r0 = 3 m):
# a lone far point never makes a voxel, so a far wall costs 12k voxels a frame, not 43k.
# Measured: README "Real time" and "Results", docs/measurements.md "Speed" (fewer frames
# lost through the graph, fewer far chairs).
/**:
  ros__parameters:
    support_max_weight: 2.78
