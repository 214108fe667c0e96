# Tiny and fast, for CI: a few small maps at the paper's landmark density (20 per 80 m x 80 m).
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
  checkpoint_every: 5
  snapshot_every: 10
  dqn:
    learning_starts: 64
    batch_size: 16
    target_every: 50
