"""Reading and writing data the field's tools use: rig files, ROS bags / MCAP (:mod:`.bag`), TUM trajectories,
g2o / TORO pose graphs (:mod:`.g2o`).

Submodules are imported explicitly (``from manipgraph.io import bag``); this package imports nothing itself.
"""
