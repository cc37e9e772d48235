"""Estimation: the target tracker (a Kalman filter over bus detections) and the wind estimate."""
