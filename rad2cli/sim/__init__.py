"""BEV-Warp: the batched closed-loop simulator, its observations, metrics and rewards."""
