"""Qt-free swarm simulation: courses, pybullet world, Olfati-Saber flocking, events, logging."""
