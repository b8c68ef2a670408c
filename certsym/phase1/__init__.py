"""Phase 1, the barrier: fit (p to the mean network), sos_program (the cvxpy layer), problem
(models, scaling, vertices), search (alternating SOS search), exact (rounding, projection, PSD),
proof (exact SOS claims and the barrier section)."""
