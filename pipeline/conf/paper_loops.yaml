# paper_all_frontiers (the paper config then: guided, the large-margin loss, the learner paid 5 x
# r_incre in training) choosing only among nearest frontier's goal and the allowed revisiting and
# rendezvous frontiers, in training and in evaluation (`train.net.actions: loops`): the learned
# team confined so (`learned_loops`, the shipped networks) was the first learned method whose
# accuracy lead over nearest frontier held out of sample, and here the learner is trained for that
# choice alone. Half of its exploratory decisions are uniform over the narrowed set (mostly loops)
# instead of all of them nearest's, else a loop is tried only where the greedy choice already takes
# one. A lever screened for the paper's claim and not kept: the large-margin loss on nearest's
# choice teaches it nearest frontier's choice, 3 loops in 10 000 decisions; at a fifth of the
# weight (train.dqn.margin_weight=0.02) one seed in three loops and loses an eighth of its
# successes, two learn nearest's (docs/training.md, "Trained to choose only loops").
base: paper_all_frontiers
train:
  net:
    actions: loops
  dqn:
    explore_guide: 0.5
