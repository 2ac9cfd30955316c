"""The ``can`` scenario: visuotactile pose of a tomato-soup can (Tiago GelSight thesis, §4.3).

:mod:`.config` (the 16-parameter setup as fields), :mod:`.world` (one trial's
random draw and the simulated GelSight output), :mod:`.methods` (image, the
thesis's ICP of eq. 4.7, the factor graph with one or two GelSight pads),
:mod:`.scenario` (trial, summary, figures; registered as ``can``).
"""
