# paper_all_frontiers (the paper config then) whose learner is also charged its map's error as it
# changes (train.dqn.sigma_shaping: k (sigma_prev - sigma) per transition, k = 100 per metre): over
# an episode these terms sum to -100 x the robot's final map RMSE, the quantity the evaluation
# scores, where r_incre pays only drops above 0.05 m and a growing error costs nothing until
# sigma_max. Training episodes only; held-out, validation and evaluation returns are the paper's. A
# lever screened for the paper's claim (docs/training.md, "Charging the map's error").
base: paper_all_frontiers
train:
  dqn:
    sigma_shaping: 100.0
