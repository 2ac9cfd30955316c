"""The ``pretouch`` scenario: ToF pre-touch scans of household objects and where to scan (pre-touch Rubik's cube
thesis, chapters 4–5).

:mod:`.config` (every choice a key), :mod:`.world` (one object's table, miscalibrated Kinect and scans),
:mod:`.proposals` (random, NARF surrogate, learned, information gain), :mod:`.methods` (the thesis's ICP and
the factor graph), :mod:`.scenario` (trial, Table 5.1 / 4.1 summaries, figures; registered as ``pretouch``).
"""
