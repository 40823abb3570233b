"""Learned coarse stage: language and view encoders, heads (step planner, keypoints, masks, tokens).

Kept light: import the submodules you need (``clapmpc.coarse.text``, ``clapmpc.coarse.step_planner``).
"""
