# The paper config until its demonstrator was nearest_revisit: guided exploration and the
# large-margin loss follow nearest frontier's choice. Kept with its shipped policies
# (`policies/paper_nearest_demo/`, shipped as the paper config's until then) for the ablation;
# the learner variants screened before (paper_all_landmarks and the configs built on it) follow
# nearest frontier too and build on it (docs/training.md, "The revisiting demonstrator, revisits
# out of sonar range"). Its base, paper_learned, evaluates the learned team alone.
base: paper_learned
train:
  dqn:
    demonstrator: nearest
select:
  # selected on 60 validation episodes, as every bundle of its chain was shipped
  validation_seeds: 3
