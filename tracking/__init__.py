"""manipgraph.tracking — recorded or simulated measurement streams to tracked object trajectories.

:mod:`.graph` builds the tracking graph from records (the one construction the
scenarios use too); :mod:`.pipeline` runs a recording through it: iSAM2 online,
then the batch smoother, written as TUM trajectories with covariances.
"""
