# The paper's setting (Huang, Lin, Englot): 20 evaluation maps of 80 m x 80 m with 20 landmarks.
# Every key not given here takes its default from pipeline/config.py, where each value's origin is
# commented.
maps:
  count: 20
  size: 80.0
  landmarks: 20
  # five starts per map so the team-size sweep (2-5 robots) uses a prefix of the same starts
  robots: 5
