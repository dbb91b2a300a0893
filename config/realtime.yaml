# On top of the nodes' files for a live camera on a small machine (two cores):
#   chair-perception launch --params config/realtime.yaml
#   chair-perception detect REC -o out.jsonl --params config/realtime.yaml
# A point counts at most 2.78 towards min_points_per_voxel (the weight of 5 m with r0 = 3 m):
# a lone far point never makes a voxel, so a far wall costs 12k voxels a frame, not 43k.
# Measured (README "Speed", "Quality"): offline 11.5 against 6.2-6.9 frames/s; through the
# graph from a 15 Hz recording 351 against 197 of 450 clouds reach /chairs, and in-view
# recall 0.456 (two runs) against 0.223-0.357 on the held-out suite (precision 1.000); offline (every
# cloud) recall 0.493-0.524 against 0.514-0.579, precision 0.884-1.000 against 0.983-1.000.
/**:
  ros__parameters:
    support_max_weight: 2.78
