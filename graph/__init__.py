"""Factor-graph smoothers (iSAM2, fixed-lag, batch) over attitude, scale-factor and drift keys."""
