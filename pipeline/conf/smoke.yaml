# Tiny and fast, for CI: a few small maps at the paper's landmark density (20 per 80 m x 80 m),
# short episodes, a few hundred training decisions, every method and one cell of each sweep.
maps:
  count: 3
  size: 40.0
  landmarks: 5
  robots: 3
sim:
  episode:
    max_steps: 60
train:
  decisions: 300
  heldout_maps: 3
  heldout_seeds: 1
  checkpoint_every: 5
  snapshot_every: 10
  dqn:
    learning_starts: 64
    batch_size: 16
    target_every: 50
select:
  validation_maps: 2
evaluate:
  map_sets:
    - {name: tiny, size: 24.0, landmarks: 2}
  sweeps:
    - {name: team_size, methods: [learned, nearest], team_sizes: [2], comms: [perfect],
       map_sets: [main]}
    - {name: comms, methods: [learned, nearest], team_sizes: [3], comms: [drop50],
       map_sets: [main]}
    - {name: map_size, methods: [learned], team_sizes: [3], comms: [perfect],
       map_sets: [tiny]}
    - {name: noise, methods: [nearest], team_sizes: [3], comms: [perfect], map_sets: [main],
       noises: [harsh]}
figures:
  smooth: 5
  dpi: 100
