# The paper config (the timed loops team) at half its margin weight (0.005): its seed 0 departs
# from nearest frontier's choice at 1-2 % of its decisions and is nearest's twin, seeds 1 and 2 at
# 5-7 % meet the accuracy bar on their own, so the lever tried is a weaker pull toward nearest's
# choice (docs/training.md, "Half the timed team's margin weight"). Evaluates the learned team
# alone, every known landmark revisitable (its base, paper_all_landmarks, as when it was
# screened); its rows pair with the paper config's episodes.
base: paper_all_landmarks
train:
  dqn:
    margin_weight: 0.005
