# The paper's plain GCN-DQN, kept as a named variant for the ablation: the paper_margin config with
# uniform exploratory actions (no guide, no large-margin loss) and the 40 000-decision budget it
# was measured with.
base: paper_margin
train:
  decisions: 40000
  dqn:
    explore_guide: 0.0
    margin_weight: 0.0
