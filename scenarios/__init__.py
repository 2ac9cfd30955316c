"""manipgraph.scenarios — the seed experiments on one harness (docs/architecture.md)."""
