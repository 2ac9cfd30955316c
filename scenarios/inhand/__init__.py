"""The ``inhand`` scenario: in-hand pose from two palm cameras and two GelSight pads (the in-hand RGB+GelSight paper).

:mod:`.config` (rig resolutions, handover ranges, mask noise, matcher grids, graph noise),
:mod:`.world` (one handover: the true in-hand pose and the four sensor images),
:mod:`.methods` (``template``: the thesis's learned template matcher; ``graph``: its top-k
refined by silhouette + tactile-patch factors), :mod:`.scenario` (trial, summary, figures;
registered as ``inhand``).
"""
