# The paper config as shipped until its select stage took 200 validation episodes: the same
# training, each seed's snapshot chosen by the best mean return on 20 validation maps x 3
# episode seeds (60 episodes). Kept with its shipped policies (`policies/paper_select60/`,
# trained on another CPU and shipped as the paper config's until then; every bar of the
# 800-pair test met) for the ablation and the history of the claim (docs/training.md,
# "Selecting on 200 validation episodes"). Its base, paper_learned, evaluates the learned team
# alone.
base: paper_learned
select:
  validation_seeds: 3
