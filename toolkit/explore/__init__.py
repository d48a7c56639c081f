"""Exploration (thesis Section 4.2): touch an object at many sites and merge the patches.

Data flow: :mod:`.site` (one site's patch, plain data) is what every later stage reads.
"""
