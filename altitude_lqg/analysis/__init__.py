"""Loop analysis: robustness bounds, the flown loop's margins, command quality."""
