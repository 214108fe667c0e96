# The paper config with the learner paid five times the paper's r_incre (50 for a local-RMSE
# decrease of more than delta_sigma_min, train.dqn.incre_scale), enough for a revisit to pay for
# the r_goal it delays; the held-out, validation and evaluation returns stay the paper's. A
# lever screened for the paper's claim (docs/training.md, "The learner paid for accuracy").
base: paper
train:
  seeds: [0, 1, 2]
  dqn:
    incre_scale: 5.0
evaluate:
  # the ablation pairs these learned rows with the paper config's episodes (same maps and
  # episode seeds), so the baselines and sweeps are not run again
  methods: [learned]
  sweeps: []
  map_sets: []
