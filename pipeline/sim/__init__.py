"""The world and the team in it: geometry, kinematics, noise, sensing, planning, episodes."""
