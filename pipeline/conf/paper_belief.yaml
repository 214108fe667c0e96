# paper_all_frontiers (the paper config then) whose learner is also charged the map error it
# expects from its own covariances (train.dqn.belief_shaping: k (map_sd_prev - map_sd) per
# transition, k = 500 per metre): over an episode these terms sum to -500 x the local-map RMSE the
# robot expects at the end, the expectation over the noise of what paper_sigma charges one draw of.
# Training episodes only; held-out, validation and evaluation returns are the paper's. A lever
# screened for the paper's claim (docs/training.md, "Charging the error the team expects").
base: paper_all_frontiers
train:
  dqn:
    belief_shaping: 500.0
