"""Running a session's runs: a run's inputs and course, the 100 Hz run loop, the run job that owns the logs, and the background warm-up of the simulation kernels."""
