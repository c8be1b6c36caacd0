"""Controller synthesis: the LQR / Kalman / LTR design, the digital gains and their file."""
