"""GTSAM factors of the diacube model: gyro preintegration, delta, epsilon, random walks."""
