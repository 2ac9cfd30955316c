"""manipgraph.factors — see DESIGN.md."""
