"""The two complete estimators behind one interface: the fused default and the paper's LQG/LTR loop."""
