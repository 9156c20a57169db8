"""Sizes the compiled core's arrays are made with, which the configuration checks values against.

A module of its own, importing nothing: the core's sources (`backends.corecache.core_sources`) include
it, and an edit of config.py then leaves the compiled core as it is (config.py held these before, and
every edit of it compiled the core afresh in a checkout, ~15-50 s).
"""

MOVE_SAMPLES_MAX = 32  # the compiled core keeps the last this-many-plus-one distance samples of a robot
