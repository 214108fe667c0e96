"""What the team knows: SLAM, virtual maps, frontiers, the exploration graph."""
