# The learned team the paper config shipped before it chose among loops: the learner chooses
# among every frontier (the paper's action set and vertex features), every exploratory decision
# takes nearest frontier's goal, the large-margin loss on nearest's choice at weight 0.1, paid
# 5 x r_incre in training, an episode cut at the step limit bootstrapped past it; evaluating the
# learned team alone. Kept with its shipped policies (`policies/paper_all_frontiers/`, shipped
# as the paper config's until then: only each bundle.json's config_name changed) as the base
# of the learner variants screened on it (docs/training.md, "Told the time"). Built on
# paper_all_landmarks: every known landmark revisitable, as when it was screened.
base: paper_all_landmarks
train:
  net:
    actions: all
    features: paper
  dqn:
    explore_guide: 1.0
    margin_weight: 0.1
    truncation: bootstrap
