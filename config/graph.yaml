# The chair_perception graph, started by `chair-perception launch` (one process a node).
# Parameter files are relative to this file. `source: true` marks the data source, which
# `--bag BAG` replaces by bag_player (and then every node runs on /clock).
nodes:
  - name: camera_sim
    executable: camera_sim
    params: [camera_sim.yaml]
    source: true
  - name: voxel_preprocessor
    executable: voxel_preprocessor
    params: [voxel_preprocessor.yaml]
  - name: part_filter_leg
    executable: part_filter
    params: [part_leg.yaml]
  - name: part_filter_seat
    executable: part_filter
    params: [part_seat.yaml]
  - name: part_filter_back
    executable: part_filter
    params: [part_back.yaml]
  - name: structure_verifier
    executable: structure_verifier
    params: [structure_verifier.yaml]
