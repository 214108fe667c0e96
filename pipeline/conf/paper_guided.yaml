# The guided GCN-DQN without the large-margin loss, kept as a named variant for the ablation: the
# paper_margin learner (the paper's reward) with every exploratory decision taking the nearest
# exploration frontier and nothing else pulling the greedy policy toward it (docs/training.md).
base: paper_margin
train:
  # the budget its shipped policies were trained with
  decisions: 20000
  dqn:
    margin_weight: 0.0
