# Tiny and fast, for CI: a few small maps at the paper's landmark density (20 per 80 m x 80 m).
maps:
  count: 3
  size: 40.0
  landmarks: 5
  robots: 3
