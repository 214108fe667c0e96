# paper_margin (the paper's reward) with edge-type aware GCN layers (train.net.conv: typed, one
# weight matrix per edge type and one for the self-loops; pipeline/agents/gcn_dqn.py,
# TypedGCNConv), kept as a named variant for the ablation: the paper's GCN reads the graph's five
# edge types only through the edge weights (docs/training.md, "Edge types in the convolution").
base: paper_margin
train:
  # one training seed: a screen of the lever (the paper config ships three)
  seeds: [0]
  net:
    conv: typed
