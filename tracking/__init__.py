"""manipgraph.tracking — recorded or simulated measurement streams to tracked object trajectories.

:mod:`.graph` builds the tracking graph from detections, clouds and touches
(the ``can`` scenario's), :mod:`.grasps` the graph of a grasp sequence from
joint states, ToF sweeps and grasp events (the ``rubiks`` scenario's
``graph_online``) — the one construction the scenarios use too; :mod:`.pipeline`
runs a recording through either: iSAM2 online, then the batch smoother, written
as TUM trajectories with covariances.
"""
