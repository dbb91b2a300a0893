# The papers' parameters on top of the nodes' files: one filter a part type for the whole
# view (no tiles), N = 1000 particles, at most M = 5 parts, 256 birth candidates a step, and
# the 21×21×15 shape-factor window (first paper, section V). The parameters issue 7's speed
# targets are set at; `bench` (offline) uses the same values unless --as-configured.
#   chair-perception launch --params config/paper.yaml
#   chair-perception bench --graph --params config/paper.yaml
#   chair-perception detect REC -o out.jsonl --params config/paper.yaml
/**:
  ros__parameters:
    num_particles: 1000
    max_parts: 5
    tile_size_m: 0.0
    birth_candidates: 256
    window_voxels: [21, 21, 15]
