# The paper config evaluating the learned team alone: its rows pair with the paper config's
# episodes (same maps and episode seeds), so the baselines and sweeps are not run again;
# `tables --config paper_learned 'train.seeds=[3,4]'` reads more training seeds of the paper
# config itself (the same train and select keys).
base: paper
evaluate:
  methods: [learned]
  sweeps: []
  map_sets: []
