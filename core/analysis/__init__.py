"""Stage 5, the trial analysed: the pendulum model, the release and recoil phase, the hybrid EKF, the frequency
cross-check, and the pipeline from two videos to a result."""
