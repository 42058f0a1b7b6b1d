"""The patent's error-state extended Kalman filter (EP 3403054 section D), kept as baseline."""
