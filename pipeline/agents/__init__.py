"""Who decides: the learned GCN-DQN policy and the baselines, all behind `choose(obs)`."""
