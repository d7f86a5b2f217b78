"""Forward kinematics, the per-message estimator, calibration, their χ² statistics."""
