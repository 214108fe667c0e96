# The paper config until it offered revisiting frontiers only beyond the sonar range: every
# known landmark gets revisiting frontiers, the ones a robot observes now too. Kept with its
# shipped policies (`policies/paper_all_landmarks/`, shipped as the paper config's until then) for
# the ablation; the learner variants screened before (paper_all_frontiers and the configs built
# on it, paper_half_margin) ran in this world too and build on it (docs/training.md,
# "Revisiting only landmarks out of sonar range").
# Its base, paper_nearest_demo (nearest frontier the demonstrator), evaluates the learned team
# alone: its rows pair with the paper config's episodes (the same maps, starts and noise; nearest
# frontier's and cost-utility's rows are the same in both worlds).
base: paper_nearest_demo
sim:
  frontiers:
    revisit_min_distance: 0.0
