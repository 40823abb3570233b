"""Shared names with no behaviour: the batch keys of the coarse models (:mod:`.batch`) and the
demonstration file layout (:mod:`.demo`). Both the data and the coarse packages use them, so they
live below both and import nothing from the project.
"""
