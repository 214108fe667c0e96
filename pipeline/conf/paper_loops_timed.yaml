# paper_loops (nearest frontier's goal or a loop, in training and evaluation) without the
# large-margin loss, the learner told the time: the episode's clock and the robot's exploration
# ratio at every vertex (`train.net.features: clock`), and an episode cut at the step limit ended
# in its targets (`train.dqn.truncation: terminal`), as the paper's return and success end it.
# Without the margin loss paper_loops's TD loss looped until the 300-step limit (27-28 % of its
# decisions off nearest's choice, success 0.19), its targets bootstrapping past the limit as if
# r_goal were still to come; here a loop that runs the team out of steps costs what it costs in
# the evaluation (docs/training.md, "Told the time").
base: paper_loops
train:
  net:
    features: clock
  dqn:
    margin_weight: 0.0
    truncation: terminal
