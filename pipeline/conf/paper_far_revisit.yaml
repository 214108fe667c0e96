# The paper config, but a robot is offered revisiting frontiers only for the landmarks beyond its
# sonar range (sim.frontiers.revisit_min_distance: 7.5 m), the ones it does not observe now: a
# revisiting frontier lies 3 m from its landmark and only 2 m from the robot need it be, so under
# `paper` a robot can take one after another and circle a landmark it already sees (seed 2 on
# the 40 m maps, docs/training.md, "Seven training seeds of the paper config"). A lever screened
# for the paper's claim (docs/training.md, "Revisiting only landmarks out of sonar range").
base: paper
sim:
  frontiers:
    revisit_min_distance: 7.5
