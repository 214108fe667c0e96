# The issue's targets, tested once on episodes no choice had seen, as declared before they ran
# (docs/training.md, "The shipped seeds on 800 episodes no choice has seen"): paper's policies
# (its shipped bundles, or its training: the train and select sections are paper's, so are their
# cache keys), the 20 paper maps x 40 episode seeds of their own base seed (800 pairs), the
# seeds' own teams and the seeds as one team against the three classic planners; every bar in
# results/paper_confirm/targets.md. `make shipped CONFIG=paper_confirm`, ~55 min on 2 cores.
base: paper
evaluate:
  shipped_config: paper
  methods: [learned, learned_ensemble, nearest, cost_utility, em]
  seeds: 40
  base_seed: 9300
  sweeps: []
  map_sets: []
figures:
  # the paper's figures stay those of the paper config's grid
  docs: false
