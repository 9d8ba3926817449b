"""One run of a task tree: the tick loop, one whole assembly, safety limits, fault injection,
signals (SIGINT / SIGTERM / SIGHUP halt the robot), provenance of a run's inputs."""
