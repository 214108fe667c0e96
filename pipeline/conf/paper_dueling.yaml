# paper_margin (the paper's reward) with a dueling head (train.net.head: dueling;
# pipeline/agents/gcn_dqn.py, dueling_q): Q = V(graph) + A(vertex) - the mean A over the allowed
# frontiers, V read from the current-pose and mean vertex embeddings, so every transition trains
# the state's value, not only the taken frontier's. A lever screened for the paper's claim
# (docs/training.md, "Prioritised replay, a dueling head, a curriculum from small maps").
base: paper_margin
train:
  # three training seeds, as the paper config (seed 0 screened first, docs/training.md)
  seeds: [0, 1, 2]
  net:
    head: dueling
