"""The coarse-to-fine policy: a coarse planner, an intent buffer, the fine stage at control rate."""
