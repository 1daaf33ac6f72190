"""Simulator speed: env-steps per second and memory of ``NavEnv`` (``env_speed``), the same scene in VMAS
(``vmas_peer``) and the tracker's cost inside the env loop (``tracker_overhead``); docs/benchmarks.md."""
