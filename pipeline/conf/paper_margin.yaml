# The learner of paper_all_frontiers (the paper config then) paid the paper's reward in training
# (r_incre 10, no scale): guided by nearest frontier, with the large-margin loss toward it; the
# paper config's default until the learner paid 5 x r_incre mapped more accurately
# (docs/training.md, "The learner paid for accuracy"). Kept as a named variant for the ablation,
# and the base of the variants screened before that (their shipped policies were trained with it).
base: paper_all_frontiers
train:
  dqn:
    incre_scale: 1.0
