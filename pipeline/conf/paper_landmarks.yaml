# paper_all_frontiers (the paper config then) with two more vertex features (train.net.features:
# landmarks): per vertex, how many known landmarks lie within the sonar range and how near the
# nearest one is, so that an exploration frontier's value can see what re-observing landmarks there
# would anchor (the GCN otherwise sees an exploration frontier only through its distance, its
# virtual-map cell and the current pose it hangs from). A lever screened for the paper's claim
# (docs/training.md, "Landmark features per vertex": tried, not kept; seeds 0 and 1 trained,
# nothing shipped).
base: paper_all_frontiers
train:
  net:
    features: landmarks
