"""manipgraph.io — readers for problem and data files (``manipgraph.io.g2o``: g2o / TORO pose graphs)."""
