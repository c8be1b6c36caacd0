"""The estimators' parts: the paper's discrete controller, the fused Kalman filter, sample validation, source
selection, innovation monitoring, disturbance adaptation, failsafe.
"""
