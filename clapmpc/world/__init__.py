"""The perceived collision world: what the fine stage avoids when it knows no simulator.

Built from the fused RGB-D cloud the coarse stage sees (:mod:`clapmpc.world.perceived`), plus the
cell's calibrated fixtures (:mod:`clapmpc.world.calibration`). Nothing here imports ``sim``.
"""
